// `loom forward --model NAME --config CFG.json --weights W.safetensors --inputs IN.safetensors
//  --out OUT.safetensors`: runs one zoo model (models/zoo.h) on given inputs, for interoperability
// with PyTorch and for debugging. Weights carry diffusion_policy's state_dict keys; inputs and
// outputs are named as the zoo entry lists them (cond_unet1d: sample, timestep, global_cond ->
// output). Every mismatch is an error naming the file, the key and the expected shape.
#include <spdlog/spdlog.h>

#include <algorithm>
#include <cstring>
#include <memory>
#include <string>

#include "common/config.h"
#include "common/error.h"
#include "graph/program.h"
#include "graph/safetensors.h"
#include "models/zoo.h"
#include "runtime/tbb_parallel.h"
#include "runtime/threads.h"
#include "tools/command.h"

namespace loom::tools {

namespace {

struct ForwardOptions {
  std::string model, config, weights, inputs, out;
};

void run_forward(const ForwardOptions& o) {
  const models::ZooEntry&      entry  = models::zoo_find(o.model);
  const nlohmann::json         config = config::parse_file(o.config);
  const graph::SafetensorsFile inputs = graph::read_safetensors(o.inputs);
  const graph::SafetensorsFile wts    = graph::read_safetensors(o.weights);
  if (inputs.tensors.empty() || inputs.tensors.front().shape.rank() < 1)
    fail("--inputs {}: holds no tensors with a batch dimension", o.inputs);
  const std::int64_t batch = inputs.tensors.front().shape[0];
  if (batch < 1 || batch > 65536)
    fail("--inputs {}: '{}' has batch (dimension 0) {}, expected 1 to 65536", o.inputs, echo(inputs.tensors.front().name),
         batch);

  graph::Graph          g;
  const models::ZooModel m = [&] {
    try {
      return entry.build(g, config, batch);
    } catch (const Error& e) {
      fail("--config {}: {}", o.config, e.what());
    }
  }();

  // weights: exactly the model's parameters, by DP key and shape
  graph::ParamStore ps;
  for (const graph::Tensor& p : g.params()) {
    const graph::Node&       node = p.node();
    const graph::SafeTensor* st   = wts.find(node.name);
    if (st == nullptr) fail("--weights {}: missing '{}' (expected shape {})", o.weights, node.name, node.shape.str());
    if (!(st->shape == node.shape))
      fail("--weights {}: '{}' has shape {}, {} expects {}", o.weights, node.name, st->shape.str(), o.model, node.shape.str());
    auto& e = ps.add(node.name, node.shape);
    std::memcpy(e.value.data(), st->data.data(), st->data.size() * 4);
  }
  if (wts.tensors.size() != g.params().size())
    for (const graph::SafeTensor& st : wts.tensors)
      if (!ps.contains(st.name)) fail("--weights {}: '{}' is not a parameter of {} with this config", o.weights, echo(st.name), o.model);

  std::vector<graph::Tensor> outs;
  for (const auto& [name, t] : m.outputs) outs.push_back(t);
  graph::Program prog(g, outs, ps, {.workers = runtime::max_threads()});
  for (const auto& [name, t] : m.inputs) {
    const graph::SafeTensor* st = inputs.find(name);
    if (st == nullptr) fail("--inputs {}: missing '{}' (expected shape {})", o.inputs, name, t.shape().str());
    if (!(st->shape == t.shape()))
      fail("--inputs {}: '{}' has shape {}, expected {} (batch {} from '{}')", o.inputs, name, st->shape.str(),
           t.shape().str(), batch, inputs.tensors.front().name);
    std::copy(st->data.begin(), st->data.end(), prog.input(t).begin());
  }
  for (const graph::SafeTensor& st : inputs.tensors)
    if (std::none_of(m.inputs.begin(), m.inputs.end(), [&](const auto& in) { return in.first == st.name; }))
      fail("--inputs {}: '{}' is not an input of {} (its inputs: sample, timestep, global_cond)", o.inputs, echo(st.name), o.model);

  runtime::TbbParallel par(runtime::max_threads());
  prog.run(par);
  std::vector<graph::SafeTensor> result;
  for (const auto& [name, t] : m.outputs) result.push_back({name, t.shape(), prog.value(t)});
  graph::write_safetensors(o.out, result, {{"model", o.model}, {"config", config.dump()}});
  spdlog::info("forward {}: batch {}, {} parameters, wrote {}", o.model, batch, g.param_count(), o.out);
}

}  // namespace

RunFn add_forward_command(CLI::App& root) {
  CLI::App* sub = root.add_subcommand("forward", "Run a zoo model on inputs from a safetensors file");
  auto      o   = std::make_shared<ForwardOptions>();
  std::string names;
  for (const auto& e : models::zoo()) names += (names.empty() ? "" : ", ") + e.name;
  sub->add_option("--model", o->model, "Zoo model (" + names + ")")->required();
  sub->add_option("--config", o->config, "Model config JSON (diffusion_policy's argument names)")->required();
  sub->add_option("--weights", o->weights, "Weights, safetensors with diffusion_policy's state_dict keys")->required();
  sub->add_option("--inputs", o->inputs, "Named inputs, safetensors (F32)")->required();
  sub->add_option("--out", o->out, "Named outputs, safetensors (written atomically)")->required();
  return [o] { run_forward(*o); };
}

}  // namespace loom::tools
