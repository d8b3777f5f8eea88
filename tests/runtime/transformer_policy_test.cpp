// The transformer backbone as a policy option (PolicyConfig.backbone = "transformer"): configs
// parse, round-trip and name bad fields; the paper preset is DP's low-dim PushT transformer
// (8,965,122 parameters, DP's keys under "model."); one condition token per observation step in
// the right order (causality through the memory mask; the privileged fusion tokens regrouped per
// step); DP's weight-decay groups checked against one AdamW step computed by hand; and on the real
// PushT data: the loss falls, training is bit-identical at 1 and 2 threads and after a resume, the
// checkpoint round-trips, a PolicyRunner samples with DDPM and DDIM, and the image regime trains
// and acts.
#include <gtest/gtest.h>

#include <cmath>
#include <fstream>
#include <set>

#include "common/shared_data.h"
#include "envs/dataset/zarr.h"
#include "graph/checkpoint.h"
#include "graph/program.h"
#include "common/rng.h"
#include "graph/safetensors.h"
#include "models/policy/obs_encoder.h"
#include "ops/ops.h"
#include "runtime/eval/policy_runner.h"
#include "runtime/tbb_parallel.h"
#include "runtime/train/run_config.h"
#include "runtime/train/trainer.h"
#include "tests/runtime/two_demos.h"
#include "tests/test_util.h"

namespace loom::runtime {
namespace {

namespace fs = std::filesystem;
using models::PolicyConfig;

PolicyConfig tiny(const std::string& regime) {
  PolicyConfig p;
  p.regime                  = regime;
  p.backbone                = "transformer";
  p.transformer.n_layer     = 2;
  p.transformer.n_head      = 2;
  p.transformer.n_emb       = 16;
  p.transformer.p_drop_attn = 0.1f;  // dropout on, so its seed stream is exercised
  p.image.width             = 16;
  p.fusion.d_model          = 16;
  p.fusion.heads            = 2;
  p.fusion.layers           = 1;
  p.fusion.ffn_dim          = 32;
  p.fusion.state_mlp        = {16};
  p.sampler                 = "ddim";
  p.num_inference_steps     = 3;
  return PolicyConfig::from_json(p.to_json(), "tiny " + regime);
}

void expect_error(const nlohmann::json& bad, const std::string& needle) {
  try {
    PolicyConfig::from_json(bad, "cfg.json");
    ADD_FAILURE() << "accepted: " << bad.dump();
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find(needle), std::string::npos) << e.what();
  }
}

TEST(TransformerPolicyConfig, RoundTripsAndNamesBadFields) {
  for (const char* r : {"state", "image", "privileged"}) {
    const auto c = tiny(r);
    EXPECT_EQ(PolicyConfig::from_json(c.to_json(), "again").to_json(), c.to_json()) << r;
    EXPECT_TRUE(c.to_json().contains("transformer"));
    EXPECT_FALSE(c.to_json().contains("unet"));  // the resolved config holds the backbone it built
  }
  EXPECT_EQ(tiny("state").cond_step_dim(), 20);   // DP's cond_dim for the low-dim policy
  EXPECT_EQ(tiny("image").cond_step_dim(), 66);   // image features + agent position per step
  EXPECT_EQ(tiny("privileged").cond_step_dim(), 2 * 16);
  // A config written before backbones existed is a U-Net.
  auto old = models::policy_preset("cpu", "state").to_json();
  EXPECT_EQ(old.at("backbone"), "unet");
  old.erase("backbone");
  EXPECT_EQ(PolicyConfig::from_json(old, "old").backbone, "unet");

  const auto j = tiny("state").to_json();
  auto       b = j;
  b["backbone"] = "rnn";
  expect_error(b, "cfg.json: field 'backbone' must be \"unet\" or \"transformer\", got \"rnn\"");
  b = j;
  b["transformer"]["n_head"] = 3;
  expect_error(b, "cfg.json.transformer: field 'n_emb' must be even and a multiple of 'n_head'");
  b = j;
  b["transformer"]["p_drop_attn"] = 1.0;
  expect_error(b, "cfg.json.transformer: field 'p_drop_attn' must be in [0, 1)");
  b = j;
  b["transformer"]["obs_as_cond"] = false;
  expect_error(b, "cfg.json.transformer: field 'obs_as_cond' must be true");
  b = j;
  b["transformer"]["n_layers"] = 3;
  expect_error(b, "cfg.json.transformer: unknown field 'n_layers'");
  b = j;
  b["transformer"]["n_layer"] = "8";
  expect_error(b, "cfg.json.transformer: field 'n_layer' has the wrong type");
  b = j;
  b["transformer"] = 5;
  expect_error(b, "cfg.json.transformer: must be a JSON object");
}

std::int64_t params_under(graph::Graph& g, const std::string& prefix) {
  std::int64_t n = 0;
  for (const graph::Tensor& p : g.params())
    if (p.node().name.rfind(prefix, 0) == 0) n += p.shape().numel();
  return n;
}

TEST(TransformerPolicyConfig, PresetsAreDpsConfigs) {
  const auto paper = models::policy_preset("paper", "state", "transformer");
  const auto& t    = paper.transformer;
  EXPECT_EQ(std::tie(t.n_layer, t.n_head, t.n_emb, t.n_cond_layers), std::make_tuple(8, 4, 256, 0));
  EXPECT_EQ(std::tie(t.p_drop_emb, t.p_drop_attn), std::make_tuple(0.0f, 0.01f));
  EXPECT_TRUE(t.causal_attn && t.time_as_cond && t.obs_as_cond);
  graph::Graph g;
  const auto   enc = models::build_obs_encoder(g, paper, 1);
  models::build_denoiser(g, paper, 1, enc.cond, /*training=*/true);
  EXPECT_EQ(params_under(g, "model."), 8'965'122);  // pusht.md 3.5
  EXPECT_EQ(g.param_count(), 8'965'122);            // the state regime has no encoder parameters
  // Every denoiser parameter is one of DP's TransformerForDiffusion keys, with its shape.
  std::ifstream           keys(shared_path("reference/dp_keys/transformer_lowdim.txt"));
  std::set<std::string>   dp;
  for (std::string line; std::getline(keys, line);) dp.insert(line);
  for (const graph::Tensor& p : g.params())
    EXPECT_TRUE(dp.count(p.node().name.substr(6) + " " + p.shape().str())) << p.node().name << " " << p.shape().str();

  const auto cpu = models::policy_preset("cpu", "state", "transformer");
  EXPECT_EQ(std::tie(cpu.transformer.n_layer, cpu.transformer.n_emb), std::make_tuple(4, 128));
  EXPECT_FLOAT_EQ(models::policy_preset("cpu", "image", "transformer").transformer.p_drop_attn, 0.3f);
  // DP's transformer optimizer (pusht.md 3.5).
  const auto [p, train] = resolve_train_config("cpu", "state", "transformer");
  EXPECT_EQ(p.backbone, "transformer");
  EXPECT_EQ(std::tie(train.lr, train.beta1, train.beta2, train.weight_decay), std::make_tuple(1e-4, 0.9, 0.95, 0.1));
  EXPECT_EQ(train.warmup_steps, 1000);
  EXPECT_EQ(resolve_train_config("cpu", "state").first.backbone, "unet");
  EXPECT_EQ(resolve_train_config("cpu", "state").second.beta1, 0.95);  // the U-Net keeps DP's U-Net optimizer
}

// Fills every input of `prog` that the test names with seeded uniform values.
void fill_uniform(graph::Program& prog, const std::vector<graph::Tensor>& ins, std::uint64_t seed) {
  Rng rng(seed);
  for (const auto& t : ins)
    for (float& v : prog.input(t)) v = rng.uniform(-1, 1);
}

TEST(TransformerPolicy, OneConditionTokenPerObservationStep) {
  // With causal attention an action token t sees condition tokens <= t + 1 (time, obs 0, obs 1, ..),
  // so changing the last observation step changes the prediction at actions 1.. but not at 0.
  auto c = tiny("state");
  graph::Graph      g;
  const auto        enc = models::build_obs_encoder(g, c, 2);
  const auto        den = models::build_denoiser(g, c, 2, enc.cond);
  g.mark_output(den.eps_hat);
  graph::ParamStore ps;
  ps.init_from(g, 5);
  graph::Program    prog(g, {den.eps_hat}, ps, {.workers = 1});
  const auto        state = enc.inputs.at("obs.state");
  fill_uniform(prog, {state, den.noisy}, 1);
  for (float& v : prog.input(den.timestep)) v = 30;
  prog.run(graph::SerialParallel{});
  const std::vector<float> before(prog.value(den.eps_hat).begin(), prog.value(den.eps_hat).end());
  prog.input(state)[20 + 3] += 0.5f;  // sample 0, step 1, value 3
  prog.run(graph::SerialParallel{});
  const auto after = prog.value(den.eps_hat);
  const std::size_t per_sample = 16 * 2;
  for (std::size_t k = 0; k < 2; ++k) EXPECT_EQ(after[k], before[k]) << "action 0 must not see obs step 1";
  bool later_changed = false;
  for (std::size_t k = 2; k < per_sample; ++k) later_changed |= after[k] != before[k];
  EXPECT_TRUE(later_changed);
  for (std::size_t k = per_sample; k < 2 * per_sample; ++k) EXPECT_EQ(after[k], before[k]) << "sample 1 untouched";
}

TEST(TransformerPolicy, PrivilegedConditionIsRegroupedPerStep) {
  // The fusion block's parameters have the same names under both backbones, so with one seed the
  // two conditions hold the same tokens: modality-major for the U-Net, step-major for the transformer.
  auto ct = tiny("privileged");
  auto cu = ct;
  cu.backbone = "unet";
  const std::int64_t b = 2, to = 2, m = 2, d = 16;
  auto cond_of = [&](const PolicyConfig& c) {
    graph::Graph      g;
    const auto        enc = models::build_obs_encoder(g, c, b);
    g.mark_output(enc.cond);
    graph::ParamStore ps;
    ps.init_from(g, 9);
    graph::Program    prog(g, {enc.cond}, ps, {.workers = 1});
    std::vector<graph::Tensor> ins;
    for (const auto& [name, t] : enc.inputs) ins.push_back(t);
    fill_uniform(prog, ins, 2);
    prog.run(graph::SerialParallel{});
    return std::vector<float>(prog.value(enc.cond).begin(), prog.value(enc.cond).end());
  };
  const auto u = cond_of(cu), t = cond_of(ct);
  ASSERT_EQ(u.size(), static_cast<std::size_t>(b * m * to * d));
  for (std::int64_t i = 0; i < b; ++i)
    for (std::int64_t mi = 0; mi < m; ++mi)
      for (std::int64_t s = 0; s < to; ++s)
        for (std::int64_t k = 0; k < d; ++k)
          ASSERT_EQ(t[static_cast<std::size_t>(((i * to + s) * m + mi) * d + k)],
                    u[static_cast<std::size_t>(((i * m + mi) * to + s) * d + k)]);
}

TEST(TransformerPolicy, WeightDecayGroupsMatchOneAdamWStepByHand) {
  for (const char* regime : {"state", "image"}) {
    const auto c = tiny(regime);
    graph::Graph g;
    const auto   enc = models::build_obs_encoder(g, c, 1);
    models::build_denoiser(g, c, 1, enc.cond, true);
    TrainConfig tc;
    tc.weight_decay             = 0.1;
    tc.obs_encoder_weight_decay = 0.25;  // distinct, so a mix-up shows
    std::map<std::string, double> wd;
    for (const auto& [name, w] : weight_decay_groups(g, c, tc)) wd[name] = w;
    EXPECT_EQ(wd.at("model.decoder.layers.0.linear1.weight"), 0.1);
    EXPECT_EQ(wd.at("model.decoder.layers.0.self_attn.in_proj_weight"), 0.1);
    EXPECT_EQ(wd.at("model.cond_obs_emb.weight"), 0.1);
    EXPECT_EQ(wd.at("model.decoder.layers.0.linear1.bias"), 0.0);
    EXPECT_EQ(wd.at("model.decoder.layers.0.norm1.weight"), 0.0);
    EXPECT_EQ(wd.at("model.pos_emb"), 0.0);
    EXPECT_EQ(wd.at("model.cond_pos_emb"), 0.0);
    for (const auto& [name, w] : wd)
      if (name.rfind("model.", 0) != 0) {
        EXPECT_EQ(w, 0.25) << name;  // the image encoder
      }
    if (std::string(regime) == "image") {
      EXPECT_EQ(wd.at("obs_encoder.obs_nets.image.backbone.nets.0.weight"), 0.25);
    }

    // One AdamW step on the store, then each parameter against PyTorch's formula in double:
    // p1 = p0 (1 - lr wd) - lr / (1 - b1) * m / (sqrt(v) / sqrt(1 - b2) + eps), m = (1 - b1) g,
    // v = (1 - b2) g^2 (step 1).
    graph::ParamStore ps;
    ps.init_from(g, 3);
    graph::AdamW opt(ps, {.lr = 1e-3, .beta1 = 0.9, .beta2 = 0.95, .weight_decay = 0.1});
    for (const auto& [name, w] : wd) opt.set_weight_decay(name, w);
    std::vector<std::vector<float>> grads;
    std::vector<std::vector<float>> p0;
    Rng                             rng(4);
    for (const auto& e : ps) {
      grads.emplace_back(static_cast<std::size_t>(e.value.size()));
      for (float& v : grads.back()) v = rng.uniform(-1, 1);
      p0.emplace_back(e.value.data(), e.value.data() + e.value.size());
    }
    std::vector<std::span<const float>> gs(grads.begin(), grads.end());
    opt.step(gs, graph::SerialParallel{});
    std::size_t i = 0;
    for (const auto& e : ps) {
      const double w = wd.at(e.name);
      EXPECT_EQ(opt.weight_decay(e.name), w);
      for (std::size_t k = 0; k < p0[i].size(); k += 7) {
        const double g1 = grads[i][k], m = 0.1 * g1, v = 0.05 * g1 * g1;
        const double want = p0[i][k] * (1 - 1e-3 * w) - 1e-3 / 0.1 * m / (std::sqrt(v) / std::sqrt(0.05) + 1e-8);
        ASSERT_NEAR(e.value.data()[k], want, 2e-7 + 1e-6 * std::abs(want)) << e.name << "[" << k << "]";
      }
      ++i;
    }
  }
}

TrainConfig tiny_train(int threads, std::int64_t steps = 4) {
  TrainConfig c;
  c.batch_size       = 8;
  c.steps            = steps;
  c.lr               = 1e-3;
  c.beta1            = 0.9;
  c.beta2            = 0.95;
  c.weight_decay     = 0.1;
  c.warmup_steps     = 1;
  c.checkpoint_every = 2;
  c.log_every        = 1;
  c.seed             = 13;
  c.threads          = threads;
  return c;
}

std::vector<double> losses(const fs::path& metrics) {
  std::vector<double> out;
  std::ifstream       in(metrics);
  for (std::string line; std::getline(in, line);) {
    const auto j = nlohmann::json::parse(line);
    if (j.contains("loss")) out.push_back(j["loss"].get<double>());
  }
  return out;
}

TEST(TransformerPolicy, StateTrainingLearnsAndIsDeterministic) {
  const TrainingData data = two_demos(false);
  const auto         root = test::scratch_dir();
  const auto         c    = tiny("state");

  // The loss falls: the first 10 steps against the last 10 of 60.
  auto longer      = tiny_train(2, 60);
  longer.log_every = 10;
  train_policy(pusht(), c, longer, data, root / "learn", false);
  const auto l = losses(root / "learn/metrics.jsonl");
  ASSERT_EQ(l.size(), 6u);
  EXPECT_LT(l.back(), 0.7 * l.front()) << l.front() << " -> " << l.back();

  train_policy(pusht(), c, tiny_train(1), data, root / "t1", false);
  train_policy(pusht(), c, tiny_train(2), data, root / "t2", false);
  const auto want = test::slurp(root / "t1/checkpoint.safetensors");
  ASSERT_FALSE(want.empty());
  EXPECT_EQ(test::slurp(root / "t2/checkpoint.safetensors"), want) << "1 vs 2 threads";
  // Interrupted after step 3 (checkpoint at 2), then resumed.
  EXPECT_THROW(train_policy(pusht(), c, tiny_train(2), data, root / "cut", false,
                            progress_hooks([](const TrainProgress& p) { if (p.step == 3) throw std::runtime_error("killed"); })),
               std::runtime_error);
  train_policy(pusht(), c, tiny_train(2), data, root / "cut", true);
  EXPECT_EQ(test::slurp(root / "cut/checkpoint.safetensors"), want) << "resumed";
  // Dropout matters: without it the same run ends elsewhere (the seed input is really fed).
  auto no_drop                    = c;
  no_drop.transformer.p_drop_attn = 0.0f;
  train_policy(pusht(), no_drop, tiny_train(2), data, root / "nodrop", false);
  const auto head = [](const fs::path& p) {
    const auto f = graph::read_safetensors(p);
    const auto d = f.find("model.head.weight")->data;
    return std::vector<float>(d.begin(), d.end());
  };
  EXPECT_NE(head(root / "nodrop/checkpoint.safetensors"), head(root / "t1/checkpoint.safetensors"));

  // Checkpoint round trip: load into fresh stores of the training graph and save again, same bytes.
  graph::Graph g;
  const auto   enc = models::build_obs_encoder(g, c, 8);
  models::build_denoiser(g, c, 8, enc.cond, true);
  graph::ParamStore ps;
  ps.init_from(g, 0);
  graph::AdamW      opt(ps, {});
  graph::Ema        ema(ps);
  graph::Checkpoint ck{.params = &ps, .opt = &opt, .ema = &ema};
  graph::load_checkpoint(root / "t1/checkpoint.safetensors", ck);
  EXPECT_EQ(ck.step, 4);
  graph::save_checkpoint(root / "again.safetensors", ck);
  EXPECT_EQ(test::slurp(root / "again.safetensors"), want);

  // The runner samples with DDIM (the config's) and DDPM: finite, seeded, and the samplers differ.
  PolicyRunner runner(root / "t1/checkpoint.safetensors", 2, 2);
  EXPECT_EQ(runner.config().backbone, "transformer");
  EXPECT_EQ(runner.inputs(), std::vector<std::string>{"state"});
  const auto         state = data.fields.f32("state");
  std::vector<float> obs;
  for (std::size_t r : {10u, 11u, 50u, 51u})
    obs.insert(obs.end(), state.begin() + static_cast<std::ptrdiff_t>(r * 20),
               state.begin() + static_cast<std::ptrdiff_t>(r * 20 + 20));
  std::vector<float> ddim(2 * 8 * 2), ddim2(ddim.size()), ddpm(ddim.size());
  runner.act(obs, ddim, 7, 0);
  runner.act(obs, ddim2, 7, 0);
  EXPECT_EQ(ddim, ddim2);
  runner.set_sampler("ddpm", 100);
  runner.act(obs, ddpm, 7, 0);
  EXPECT_NE(ddpm, ddim);
  for (float v : ddim) EXPECT_TRUE(std::isfinite(v));
  for (float v : ddpm) EXPECT_TRUE(std::isfinite(v));
  // Actions are unnormalized from the clipped [-1, 1] sample: inside the demonstrations' range.
  const auto actions  = data.fields.f32("action");
  const auto [lo, hi] = std::minmax_element(actions.begin(), actions.end());
  for (float v : ddpm) {
    EXPECT_GE(v, *lo - 1e-3f);
    EXPECT_LE(v, *hi + 1e-3f);
  }
}

TEST(TransformerPolicy, ImageRegimeTrainsAndActs) {
  const TrainingData data = two_demos(true);
  const auto         root = test::scratch_dir();
  auto               tc   = tiny_train(2, 1);
  tc.batch_size           = 2;
  train_policy(pusht(), tiny("image"), tc, data, root / "img", false);
  PolicyRunner runner(root / "img/checkpoint.safetensors", 1, 2);
  EXPECT_EQ(runner.inputs(), (std::vector<std::string>{"image", "agent_pos"}));
  const auto                ag = data.fields.f32("agent_pos");
  const auto                img = data.fields.u8("image");
  std::vector<float>        agent;
  std::vector<std::uint8_t> images;
  for (std::size_t r : {20u, 21u}) {
    agent.insert(agent.end(), ag.begin() + static_cast<std::ptrdiff_t>(r * 2), ag.begin() + static_cast<std::ptrdiff_t>(r * 2 + 2));
    images.insert(images.end(), img.begin() + static_cast<std::ptrdiff_t>(r * 27648),
                  img.begin() + static_cast<std::ptrdiff_t>((r + 1) * 27648));
  }
  std::vector<float> a(8 * 2);
  runner.act(obs_batch({}, agent, images), a, 3, 0);
  for (float v : a) EXPECT_TRUE(std::isfinite(v));
}

}  // namespace
}  // namespace loom::runtime
