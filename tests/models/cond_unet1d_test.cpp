// ConditionalUnet1D: parameter names/shapes equal DP's state_dict keys, parameter counts of the
// PushT configs, shape errors naming the block.
#include "models/cond_unet1d.h"

#include <gtest/gtest.h>

#include <fstream>
#include <map>
#include <sstream>

#include "common/shared_data.h"

namespace loom::models {
namespace {

// "name [d0, d1, ...]" per line -> name -> shape string "[d0, d1, ...]"
std::map<std::string, std::string> dp_keys(const std::string& file) {
  std::ifstream                      in(shared_path("reference/dp_keys/" + file));
  std::map<std::string, std::string> keys;
  std::string                        line;
  while (std::getline(in, line)) {
    if (line.empty()) continue;
    const auto sp = line.find(' ');
    keys[line.substr(0, sp)] = line.substr(sp + 1);
  }
  return keys;
}

std::map<std::string, std::string> loom_keys(graph::Graph& g) {
  std::map<std::string, std::string> keys;
  for (const graph::Tensor& p : g.params()) keys[p.node().name] = p.shape().str();
  return keys;
}

std::int64_t build(graph::Graph& g, const CondUnet1dConfig& cfg, std::int64_t b = 2) {
  graph::Tensor y = cond_unet1d(graph::Scope(g), g.input("sample", {b, 16, cfg.input_dim}), g.input("t", {b}),
                                g.input("cond", {b, cfg.global_cond_dim}), cfg);
  EXPECT_EQ(y.shape(), (graph::Shape{b, 16, cfg.input_dim}));
  return g.param_count();
}

TEST(CondUnet1d, LowdimParameterNamesAndShapesAreDpKeys) {
  graph::Graph g;
  EXPECT_EQ(build(g, unet_lowdim_pusht()), 65'783'298);
  EXPECT_EQ(loom_keys(g), dp_keys("unet_lowdim.txt"));
}

TEST(CondUnet1d, ImageConfigParameterNamesAndCount) {
  graph::Graph g;
  EXPECT_EQ(build(g, unet_image_pusht()), 251'511'938);
  EXPECT_EQ(loom_keys(g), dp_keys("unet_image.txt"));
}

TEST(CondUnet1d, BadConditionShapeNamesTheModel) {
  graph::Graph g;
  try {
    cond_unet1d(graph::Scope(g) / "model", g.input("sample", {2, 16, 2}), g.input("t", {2}), g.input("cond", {2, 39}),
                unet_lowdim_pusht());
    FAIL() << "expected a graph error";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("global_cond must be [2, 40]"), std::string::npos) << e.what();
    EXPECT_NE(std::string(e.what()).find("at model"), std::string::npos) << e.what();
  }
}

}  // namespace
}  // namespace loom::models

#include <cmath>
#include <cstring>

#include "graph/program.h"
#include "graph/safetensors.h"
#include "ops/ops.h"

namespace loom::models {
namespace {

// tests/golden/unet_small.safetensors: weights of a PyTorch replica of DP's module tree (written
// by tests/golden/make_golden.py), its inputs and its output; the replica's configuration.
graph::SafetensorsFile golden() { return graph::read_safetensors(std::string(LOOM_GOLDEN_DIR) + "/unet_small.safetensors"); }
CondUnet1dConfig       golden_config() {
  CondUnet1dConfig cfg;
  cfg.global_cond_dim = 6;
  cfg.step_embed_dim  = 16;
  cfg.down_dims       = {8, 16, 32};
  return cfg;
}
// every golden tensor that is not an input, gradient or output, as a parameter: how many
int add_golden_params(const graph::SafetensorsFile& f, graph::ParamStore& ps) {
  int loaded = 0;
  for (const graph::SafeTensor& st : f.tensors) {
    if (st.name.rfind("input.", 0) == 0 || st.name.rfind("grad.", 0) == 0 || st.name == "output" || st.name == "loss") continue;
    auto& e = ps.add(st.name, st.shape);
    std::memcpy(e.value.data(), st.data.data(), st.data.size() * 4);
    ++loaded;
  }
  return loaded;
}

TEST(CondUnet1d, ForwardMatchesTorchReplicaGolden) {
  const graph::SafetensorsFile f = golden();
  ASSERT_EQ(f.metadata.at("magic"), "loom-golden-v1") << "HINT: rerun tests/golden/make_golden.py";
  const CondUnet1dConfig cfg = golden_config();

  graph::Graph        g;
  const graph::Tensor sample = g.input("sample", {2, 16, 2}), t = g.input("t", {2}), cond = g.input("cond", {2, 6});
  const graph::Tensor y      = cond_unet1d(graph::Scope(g), sample, t, cond, cfg);
  graph::ParamStore   ps;
  EXPECT_EQ(add_golden_params(f, ps), static_cast<int>(g.params().size())) << "every torch tensor is a loom parameter";
  graph::Program p(g, {y}, ps);
  for (auto [name, dst] : {std::pair{"input.sample", sample}, std::pair{"input.timestep", t}, std::pair{"input.global_cond", cond}}) {
    const auto src = f.find(name)->data;
    std::copy(src.begin(), src.end(), p.input(dst).begin());
  }
  const auto want  = f.find("output")->data;
  float      scale = 0.0f;
  for (float v : want) scale = std::max(scale, std::fabs(v));
  for (bool reference : {false, true}) {
    p.run(graph::SerialParallel{}, reference);
    const auto got = p.value(y);
    for (std::size_t i = 0; i < want.size(); ++i)
      ASSERT_NEAR(got[i], want[i], 1e-4f * scale) << (reference ? "reference" : "fast") << " kernels, element " << i;
  }
}

TEST(CondUnet1d, GradientsMatchTorchReplicaGolden) {
  const graph::SafetensorsFile f   = golden();
  const CondUnet1dConfig       cfg = golden_config();
  graph::Graph        g;
  const graph::Tensor sample = g.input("sample", {2, 16, 2}), t = g.input("t", {2}), cond = g.input("cond", {2, 6});
  const graph::Tensor target = g.input("target", {2, 16, 2});
  const graph::Tensor loss   = ops::mse_loss(cond_unet1d(graph::Scope(g), sample, t, cond, cfg), target);
  const auto          params = g.params();
  const auto          grads  = ops::gradients(loss, params);
  graph::ParamStore   ps;
  for (const graph::Tensor& pt : params) {
    const graph::SafeTensor* st = f.find(pt.node().name);
    ASSERT_NE(st, nullptr) << pt.node().name;
    auto& e = ps.add(st->name, st->shape);
    std::memcpy(e.value.data(), st->data.data(), st->data.size() * 4);
  }
  std::vector<graph::Tensor> outs{loss};
  outs.insert(outs.end(), grads.begin(), grads.end());
  graph::Program p(g, outs, ps);
  for (auto [name, dst] : {std::pair{"input.sample", sample}, std::pair{"input.timestep", t},
                           std::pair{"input.global_cond", cond}, std::pair{"input.target", target}}) {
    const auto src = f.find(name)->data;
    std::copy(src.begin(), src.end(), p.input(dst).begin());
  }
  p.run(graph::SerialParallel{});
  EXPECT_NEAR(p.value(loss)[0], f.find("loss")->data[0], 1e-5f * f.find("loss")->data[0]);
  // tolerance: relative to the tensor's largest gradient, floored at 1e-2 of the largest overall
  // (a conv bias feeding a one-channel GroupNorm group has a zero gradient up to rounding)
  float all = 0.0f;
  for (const graph::Tensor& pt : params)
    for (float v : f.find("grad." + pt.node().name)->data) all = std::max(all, std::fabs(v));
  for (std::size_t k = 0; k < params.size(); ++k) {
    const std::string name  = params[k].node().name;
    const auto        want  = f.find("grad." + name)->data;
    const auto        got   = p.value(grads[k]);
    float             scale = 1e-2f * all;
    for (float v : want) scale = std::max(scale, std::fabs(v));
    for (std::size_t i = 0; i < want.size(); ++i)
      ASSERT_NEAR(got[i], want[i], 2e-4f * scale) << "d loss / d " << name << " element " << i;
  }
}

// Sampling's split (cond_unet1d.h): the FiLM step terms from the timesteps, the observation terms
// from the condition, the trunk on their sum -- the PyTorch replica's output to the forward
// test's tolerance, from the same golden weights and inputs.
TEST(CondUnet1d, SplitFilmSamplingMatchesTorchReplicaGolden) {
  const graph::SafetensorsFile f   = golden();
  const CondUnet1dConfig       cfg = golden_config();
  graph::ParamStore ps;
  add_golden_params(f, ps);
  const std::int64_t w = film_width(cfg);
  ASSERT_EQ(w, 2 * (8 + 8 + 16 + 16 + 32 + 32 + 32 + 32 + 16 + 16 + 8 + 8));
  auto run = [&](graph::Graph& g, graph::Tensor in, const char* golden, graph::Tensor out) {
    graph::Program p(g, {out}, ps);
    const auto     src = f.find(golden)->data;
    std::copy(src.begin(), src.end(), p.input(in).begin());
    p.run(graph::SerialParallel{});
    return std::vector<float>(p.value(out).begin(), p.value(out).end());
  };
  graph::Graph        gs, go, gt;
  const graph::Tensor t = gs.input("t", {2}), cond = go.input("cond", {2, 6});
  const auto step = run(gs, t, "input.timestep", cond_unet1d_step_film(graph::Scope(gs), t, cfg));       // [2, W]
  const auto obs  = run(go, cond, "input.global_cond", cond_unet1d_obs_film(graph::Scope(go), cond, cfg));  // [2, W]
  const graph::Tensor sample = gt.input("sample", {2, 16, 2}), film = gt.input("film", {2, w});
  const graph::Tensor y      = cond_unet1d_trunk(graph::Scope(gt), sample, film, cfg);
  graph::Program      p(gt, {y}, ps);
  const auto          src = f.find("input.sample")->data;
  std::copy(src.begin(), src.end(), p.input(sample).begin());
  for (std::size_t e = 0; e < step.size(); ++e) p.input(film)[e] = step[e] + obs[e];
  p.run(graph::SerialParallel{});
  const auto want  = f.find("output")->data;
  float      scale = 0.0f;
  for (float v : want) scale = std::max(scale, std::fabs(v));
  for (std::size_t i = 0; i < want.size(); ++i) ASSERT_NEAR(p.value(y)[i], want[i], 1e-4f * scale) << "element " << i;
}

TEST(CondUnet1d, TrunkRejectsAFilmOfTheWrongWidth) {
  graph::Graph     g;
  CondUnet1dConfig cfg;
  cfg.down_dims = {8, 16, 32};
  try {
    cond_unet1d_trunk(graph::Scope(g), g.input("sample", {2, 16, 2}), g.input("film", {2, film_width(cfg) - 1}), cfg);
    FAIL() << "expected a graph error";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("film must be [2, 448]"), std::string::npos) << e.what();
  }
}

}  // namespace
}  // namespace loom::models
