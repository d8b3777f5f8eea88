// The model zoo: name -> a model recorded into a graph from a JSON config, with named inputs and
// outputs. `loom forward` and `loom profile model` build models only through it, so registering
// a model (one ZooEntry in zoo.cpp: a name, a config reader, a build function) makes it runnable
// from the CLI and profilable. Parameter names are diffusion_policy's state_dict keys.
//
//   const ZooEntry& e = zoo_find("cond_unet1d");
//   ZooModel m = e.build(g, config_json, batch);   // m.inputs {"sample", ...}, m.outputs {"output"}
#pragma once

#include <nlohmann/json.hpp>

#include <cstdint>
#include <functional>
#include <span>
#include <string>
#include <utility>
#include <vector>

#include "graph/graph.h"
#include "models/cond_unet1d.h"

namespace loom::models {

struct ZooModel {
  std::vector<std::pair<std::string, graph::Tensor>> inputs;   // in order; dim 0 is the batch
  std::vector<std::pair<std::string, graph::Tensor>> outputs;
};

struct ZooEntry {
  std::string name;
  std::string summary;  // one line: what the config keys are
  // Records the model into g for `batch` samples. Bad or unknown config keys: a loom::Error
  // naming the key ("cond_unet1d config: ...").
  std::function<ZooModel(graph::Graph& g, const nlohmann::json& config, std::int64_t batch)> build;
};

std::span<const ZooEntry> zoo();
const ZooEntry&           zoo_find(const std::string& name);  // error lists the known names

// ConditionalUnet1D's config as JSON, with diffusion_policy's argument names: input_dim,
// global_cond_dim, diffusion_step_embed_dim, down_dims, kernel_size, n_groups,
// cond_predict_scale, plus horizon (T of the sample, default 16). Missing keys keep the defaults.
CondUnet1dConfig cond_unet1d_config(const nlohmann::json& j, int* horizon = nullptr);
nlohmann::json   to_json(const CondUnet1dConfig& c, int horizon = 16);

}  // namespace loom::models
