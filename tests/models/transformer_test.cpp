// TransformerForDiffusion, the transformer encoder and the MLP: DP's state_dict keys and the PushT
// parameter count, forward and gradients against PyTorch replicas (tests/golden/make_golden.py),
// dropout only in training graphs, and a few AdamW steps: the loss falls, bits equal at 1 and 2
// threads.
#include <gtest/gtest.h>

#include <cmath>
#include <cstring>
#include <fstream>
#include <map>
#include <nlohmann/json.hpp>

#include "common/hash.h"
#include "common/shared_data.h"
#include "graph/optim.h"
#include "graph/program.h"
#include "common/rng.h"
#include "graph/safetensors.h"
#include "models/transformer/mlp.h"
#include "models/transformer/transformer_encoder.h"
#include "models/transformer/transformer_for_diffusion.h"
#include "ops/ops.h"
#include "runtime/tbb_parallel.h"

namespace loom::models {
namespace {

using graph::Tensor;

std::map<std::string, std::string> dp_keys(const std::string& file) {
  std::ifstream                      in(shared_path("reference/dp_keys/" + file));
  std::map<std::string, std::string> keys;
  std::string                        line;
  while (std::getline(in, line))
    if (!line.empty()) keys[line.substr(0, line.find(' '))] = line.substr(line.find(' ') + 1);
  return keys;
}

TEST(TransformerForDiffusion, PushtKeysShapesAndParameterCountAreDps) {
  graph::Graph g;
  const auto   cfg = transformer_lowdim_pusht();
  const Tensor y   = transformer_for_diffusion(graph::Scope(g), g.input("sample", {4, 16, 2}), g.input("t", {4}),
                                               g.input("cond", {4, 2, 20}), cfg);
  EXPECT_EQ(y.shape(), (graph::Shape{4, 16, 2}));
  EXPECT_EQ(g.param_count(), 8'965'122);
  std::map<std::string, std::string> keys;
  for (const Tensor& p : g.params()) keys[p.node().name] = p.shape().str();
  for (const StateEntry& b : transformer_for_diffusion_buffers(cfg)) {
    EXPECT_TRUE(keys.emplace(b.name, b.shape.str()).second) << b.name << " is both a buffer and a parameter";
    EXPECT_EQ(static_cast<std::int64_t>(b.values.size()), b.shape.numel()) << b.name;
  }
  const auto want = dp_keys("transformer_lowdim.txt");
  ASSERT_EQ(want.size(), 161u) << "the reference list has 161 entries";
  EXPECT_EQ(keys, want);
}

TEST(TransformerForDiffusion, BadConditionShapeNamesTheModel) {
  graph::Graph g;
  try {
    transformer_for_diffusion(graph::Scope(g) / "model", g.input("sample", {2, 16, 2}), g.input("t", {2}),
                              g.input("cond", {2, 3, 20}), transformer_lowdim_pusht());
    FAIL() << "expected a graph error";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("cond must be [2, 2, 20]"), std::string::npos) << e.what();
    EXPECT_NE(std::string(e.what()).find("at model"), std::string::npos) << e.what();
  }
}

TEST(TransformerForDiffusion, DpInitAndWeightDecayGroups) {
  graph::Graph g;
  const auto   cfg = transformer_lowdim_pusht();
  transformer_for_diffusion(graph::Scope(g), g.input("sample", {1, 16, 2}), g.input("t", {1}), g.input("cond", {1, 2, 20}), cfg);
  apply_dp_transformer_init(g, cfg);
  graph::ParamStore ps;
  ps.init_from(g, 5);
  auto stdev = [&](const std::string& n) {
    auto&       e = ps.at(n);
    double      s = 0;
    for (float v : e.value.span()) s += static_cast<double>(v) * v;
    return std::sqrt(s / static_cast<double>(e.value.size()));
  };
  EXPECT_NEAR(stdev("decoder.layers.3.self_attn.in_proj_weight"), 0.02, 0.001);
  EXPECT_NEAR(stdev("pos_emb"), 0.02, 0.002);
  EXPECT_NEAR(stdev("cond_pos_emb"), 0.02, 0.003);
  EXPECT_EQ(stdev("decoder.layers.0.linear1.bias"), 0.0);
  EXPECT_EQ(ps.at("ln_f.weight").value.span()[7], 1.0f);
  const auto nd = transformer_no_decay_params(g);
  // DP's no_decay group: pos_emb, cond_pos_emb, 4 stem/encoder biases, 12 per decoder layer (4
  // attention biases, 2 FFN biases, 3 norms x 2), ln_f x 2, head.bias
  EXPECT_EQ(nd.size(), 2u + 4 + 8 * 12 + 2 + 1);
  EXPECT_TRUE(std::find(nd.begin(), nd.end(), "pos_emb") != nd.end());
  EXPECT_TRUE(std::find(nd.begin(), nd.end(), "decoder.layers.0.self_attn.in_proj_weight") == nd.end());
}

// ---- goldens ---------------------------------------------------------------------------------

struct Golden {
  graph::SafetensorsFile    f;
  TransformerForDiffusionConfig cfg;
};

Golden load_tfd(const std::string& file) {
  Golden gd{graph::read_safetensors(std::string(LOOM_GOLDEN_DIR) + "/" + file), {}};
  EXPECT_EQ(gd.f.metadata.at("magic"), "loom-golden-v1") << "HINT: rerun tests/golden/make_golden.py";
  const auto j          = nlohmann::json::parse(gd.f.metadata.at("config"));
  gd.cfg.input_dim      = j["input_dim"];
  gd.cfg.output_dim     = j["output_dim"];
  gd.cfg.horizon        = j["horizon"];
  gd.cfg.n_obs_steps    = j["n_obs_steps"];
  gd.cfg.cond_dim       = j["cond_dim"];
  gd.cfg.n_layer        = j["n_layer"];
  gd.cfg.n_head         = j["n_head"];
  gd.cfg.n_emb          = j["n_emb"];
  gd.cfg.n_cond_layers  = j["n_cond_layers"];
  return gd;
}

void load_params(const graph::SafetensorsFile& f, graph::Graph& g, graph::ParamStore& ps) {
  for (const Tensor& p : g.params()) {
    const graph::SafeTensor* st = f.find(p.node().name);
    ASSERT_NE(st, nullptr) << p.node().name << " missing in the torch state_dict";
    ASSERT_EQ(st->shape, p.shape()) << p.node().name;
    auto& e = ps.add(st->name, st->shape);
    std::memcpy(e.value.data(), st->data.data(), st->data.size() * 4);
  }
}

void feed(graph::Program& p, const graph::SafetensorsFile& f, const std::string& name, Tensor dst) {
  const auto src = f.find(name)->data;
  ASSERT_EQ(src.size(), p.input(dst).size()) << name;
  std::copy(src.begin(), src.end(), p.input(dst).begin());
}

// |got - want| <= tol * max(floor, max |want|)
void expect_close(std::span<const float> got, std::span<const float> want, float tol, float floor, const std::string& what) {
  ASSERT_EQ(got.size(), want.size()) << what;
  float scale = floor;
  for (float v : want) scale = std::max(scale, std::fabs(v));
  for (std::size_t i = 0; i < want.size(); ++i) ASSERT_NEAR(got[i], want[i], tol * scale) << what << " element " << i;
}

void check_tfd_golden(const std::string& file) {
  const Golden gd = load_tfd(file);
  const auto&  c  = gd.cfg;
  graph::Graph g;
  const Tensor sample = g.input("sample", {3, c.horizon, c.input_dim}), t = g.input("t", {3});
  const Tensor cond = g.input("cond", {3, c.n_obs_steps, c.cond_dim}), target = g.input("target", {3, c.horizon, c.output_dim});
  const Tensor y    = transformer_for_diffusion(graph::Scope(g), sample, t, cond, c);
  const Tensor loss = ops::mse_loss(y, target);
  const auto   params = g.params();
  const auto   grads  = ops::gradients(loss, params);
  graph::ParamStore ps;
  load_params(gd.f, g, ps);
  // every torch parameter is a loom parameter (buffers are checked against DP's formulas)
  int torch_params = 0;
  for (const auto& st : gd.f.tensors) {
    const bool extra = st.name.rfind("input.", 0) == 0 || st.name.rfind("grad.", 0) == 0 ||
                       st.name.rfind("buffer.", 0) == 0 || st.name == "output" || st.name == "loss";
    torch_params += !extra;
  }
  EXPECT_EQ(torch_params, static_cast<int>(params.size()));
  for (const StateEntry& b : transformer_for_diffusion_buffers(c)) {
    if (b.values.empty()) continue;
    const auto want = gd.f.find("buffer." + b.name)->data;
    ASSERT_EQ(want.size(), b.values.size());
    for (std::size_t i = 0; i < want.size(); ++i) EXPECT_EQ(b.values[i], want[i]) << b.name << " " << i;
  }
  std::vector<Tensor> outs{y, loss};
  outs.insert(outs.end(), grads.begin(), grads.end());
  graph::Program p(g, outs, ps);
  feed(p, gd.f, "input.sample", sample);
  feed(p, gd.f, "input.timestep", t);
  feed(p, gd.f, "input.cond", cond);
  feed(p, gd.f, "input.target", target);
  for (bool reference : {false, true}) {
    SCOPED_TRACE(reference ? "reference kernels" : "fast kernels");
    p.run(graph::SerialParallel{}, reference);
    expect_close(p.value(y), gd.f.find("output")->data, 1e-4f, 0.0f, file + " output");
    EXPECT_NEAR(p.value(loss)[0], gd.f.find("loss")->data[0], 1e-5f * gd.f.find("loss")->data[0]);
  }
  p.run(graph::SerialParallel{});
  float all = 0;  // gradient tolerance floored at 1e-2 of the largest gradient anywhere
  for (const Tensor& pt : params)
    for (float v : gd.f.find("grad." + pt.node().name)->data) all = std::max(all, std::fabs(v));
  for (std::size_t k = 0; k < params.size(); ++k)
    expect_close(p.value(grads[k]), gd.f.find("grad." + params[k].node().name)->data, 2e-4f, 1e-2f * all,
                 "d loss / d " + params[k].node().name);
}

TEST(TransformerForDiffusion, ForwardAndGradientsMatchTorchReplica) { check_tfd_golden("transformer_small.safetensors"); }

TEST(TransformerForDiffusion, WithEncoderLayersMatchesTorchReplica) {
  check_tfd_golden("transformer_small_cond_layers.safetensors");
}

TEST(TransformerEncoder, ForwardAndGradientsWithPaddingMatchTorch) {
  const graph::SafetensorsFile f = graph::read_safetensors(std::string(LOOM_GOLDEN_DIR) + "/transformer_encoder_small.safetensors");
  const auto                   j = nlohmann::json::parse(f.metadata.at("config"));
  TransformerEncoderConfig     cfg{.d_model = j["d_model"], .heads = j["n_head"], .layers = j["n_layer"], .ffn = j["ffn"],
                                   .final_norm = j["final_norm"]};
  graph::Graph g;
  const Tensor x = g.input("x", {3, 5, cfg.d_model}), r = g.input("r", {3, 5, cfg.d_model});
  std::vector<bool> padded;
  for (float v : f.find("input.padding")->data) padded.push_back(v != 0.0f);
  const Tensor mask = ops::mask_constant(g, {3, 1, 5}, padding_mask_values(padded));
  const Tensor y    = transformer_encoder(graph::Scope(g), x, cfg, mask);
  std::vector<Tensor> wrt = g.params();
  wrt.push_back(x);
  const auto        grads = ops::gradients(ops::sum(ops::mul(y, r)), wrt);
  graph::ParamStore ps;
  load_params(f, g, ps);
  std::vector<Tensor> outs{y};
  outs.insert(outs.end(), grads.begin(), grads.end());
  graph::Program p(g, outs, ps);
  feed(p, f, "input.x", x);
  feed(p, f, "input.r", r);
  p.run(graph::SerialParallel{});
  expect_close(p.value(y), f.find("output")->data, 1e-4f, 0.0f, "encoder output");
  for (std::size_t k = 0; k < wrt.size(); ++k) {
    const std::string name = k + 1 == wrt.size() ? "input.x" : wrt[k].node().name;
    expect_close(p.value(grads[k]), f.find("grad." + name)->data, 2e-4f, 1e-2f, "d / d " + name);
  }
}

// ---- MLP ---------------------------------------------------------------------------------------

TEST(Mlp, NamesShapesAndForwardMatchAHostComputation) {
  graph::Graph g;
  const Tensor x = g.input("x", {3, 4});
  const Tensor y = mlp(graph::Scope(g) / "state_encoder", x, {.widths = {5, 2}, .activation = Activation::relu});
  std::vector<std::string> names;
  for (const Tensor& p : g.params()) names.push_back(p.node().name + " " + p.shape().str());
  EXPECT_EQ(names, (std::vector<std::string>{"state_encoder.0.weight [5, 4]", "state_encoder.0.bias [5]",
                                             "state_encoder.2.weight [2, 5]", "state_encoder.2.bias [2]"}));
  graph::ParamStore ps;
  ps.init_from(g, 3);
  graph::Program p(g, {y}, ps);
  Rng            rng(1);
  for (float& v : p.input(x)) v = rng.uniform(-1, 1);
  p.run(graph::SerialParallel{});
  const auto w0 = ps.at("state_encoder.0.weight").value.span(), b0 = ps.at("state_encoder.0.bias").value.span();
  const auto w1 = ps.at("state_encoder.2.weight").value.span(), b1 = ps.at("state_encoder.2.bias").value.span();
  for (int b = 0; b < 3; ++b)
    for (int o = 0; o < 2; ++o) {
      double acc = b1[static_cast<std::size_t>(o)];
      for (int h = 0; h < 5; ++h) {
        double z = b0[static_cast<std::size_t>(h)];
        for (int i = 0; i < 4; ++i) z += static_cast<double>(w0[static_cast<std::size_t>(h * 4 + i)]) * p.value(x)[static_cast<std::size_t>(b * 4 + i)];
        acc += w1[static_cast<std::size_t>(o * 5 + h)] * std::max(z, 0.0);
      }
      EXPECT_NEAR(p.value(y)[static_cast<std::size_t>(b * 2 + o)], acc, 1e-5) << b << " " << o;
    }
  EXPECT_THROW(activation_from_name("swish"), Error);
  EXPECT_EQ(activation_from_name("mish"), Activation::mish);
}

// ---- dropout and training ------------------------------------------------------------------------

TransformerForDiffusionConfig small_config() {
  TransformerForDiffusionConfig c;
  c.n_emb       = 32;
  c.n_layer     = 2;
  c.cond_dim    = 6;
  c.p_drop_attn = 0.1f;
  c.p_drop_emb  = 0.1f;
  return c;
}

int count_op(const graph::Graph& g, const char* op) {
  int n = 0;
  for (int i = 0; i < g.size(); ++i) n += g.node(i).op && std::string(g.node(i).op->name) == op;
  return n;
}

TEST(TransformerForDiffusion, DropoutOnlyInTrainingGraphs) {
  const auto   cfg = small_config();
  graph::Graph train, infer;
  for (graph::Graph* g : {&train, &infer}) {
    const DropoutCtx d{g == &train ? ops::dropout_seed(*g) : Tensor{}};
    transformer_for_diffusion(graph::Scope(*g), g->input("sample", {2, 16, 2}), g->input("t", {2}),
                              g->input("cond", {2, 2, 6}), cfg, d);
  }
  // per decoder layer: dropout1..3 and the FFN's dropout; drop on the cond and action tokens
  EXPECT_EQ(count_op(train, "dropout"), 2 * 4 + 2);
  EXPECT_EQ(count_op(infer, "dropout"), 0);
  EXPECT_EQ(train.param_count(), infer.param_count());
}

struct TrainRun {
  std::vector<float> losses;
  std::uint64_t      hash = 0;
};

// `steps` AdamW steps (DP's transformer settings) on one fixed batch, a fresh dropout seed per step.
TrainRun train(const graph::Parallel& par, int steps) {
  const auto   cfg = small_config();
  graph::Graph g;
  const Tensor sample = g.input("sample", {8, 16, 2}), t = g.input("t", {8}), cond = g.input("cond", {8, 2, 6});
  const Tensor noise = g.input("noise", {8, 16, 2}), seed = ops::dropout_seed(g);
  const Tensor loss  = ops::mse_loss(transformer_for_diffusion(graph::Scope(g), sample, t, cond, cfg, {seed}), noise);
  apply_dp_transformer_init(g, cfg);
  const auto        params = g.params();
  const auto        grads  = ops::gradients(loss, params);
  graph::ParamStore ps;
  ps.init_from(g, 42);
  std::vector<Tensor> outs{loss};
  outs.insert(outs.end(), grads.begin(), grads.end());
  graph::Program p(g, outs, ps, {.workers = par.workers()});
  Rng            rng(3);
  for (float& v : p.input(sample)) v = rng.normal();
  for (float& v : p.input(noise)) v = rng.normal();
  for (float& v : p.input(cond)) v = rng.uniform(-1, 1);
  for (float& v : p.input(t)) v = static_cast<float>(rng.below(100));
  graph::AdamW opt(ps, {.lr = 1e-3, .beta1 = 0.9, .beta2 = 0.95, .weight_decay = 0.1});
  for (const std::string& n : transformer_no_decay_params(g)) opt.exclude_from_weight_decay(n);
  TrainRun run;
  for (int s = 0; s < steps; ++s) {
    ops::set_dropout_seed(p.input(seed), Rng(7).split(static_cast<std::uint64_t>(s)).next_u64());
    p.run(par);
    run.losses.push_back(p.value(loss)[0]);
    std::vector<std::span<const float>> gs;
    for (const Tensor& gt : grads) gs.push_back(p.value(gt));
    opt.step(gs, par);
  }
  Hasher h;
  for (const auto& e : ps) h.add(std::span<const float>(e.value.data(), static_cast<std::size_t>(e.value.size())));
  run.hash = h.digest();
  return run;
}

TEST(TransformerTrainStep, LossFallsAndBitsEqualAt1And2Threads) {
  const TrainRun a = train(runtime::TbbParallel(1), 20);
  const TrainRun b = train(runtime::TbbParallel(2), 20);
  EXPECT_LT(a.losses.back(), 0.8f * a.losses.front()) << "first " << a.losses.front() << " last " << a.losses.back();
  EXPECT_EQ(a.losses, b.losses);
  EXPECT_EQ(a.hash, b.hash);
}

}  // namespace
}  // namespace loom::models
