// The image and privileged regimes end to end on the real PushT data (first 2 demonstrations):
// configs round-trip and reject bad fields, the observation feeder crops and masks as specified
// (random crops inside the image, modality dropout at its rate, absent modalities zero at
// inference), training is bit-identical at 1 and 2 threads and after an interrupted run, and a
// privileged policy acts from images alone.
#include <gtest/gtest.h>

#include <cmath>
#include <fstream>
#include <sstream>

#include "common/hash.h"
#include "common/shared_data.h"
#include "envs/dataset/zarr.h"
#include "graph/param_store.h"
#include "models/policy/obs_encoder.h"
#include "ops/ops.h"
#include "runtime/data/obs_feed.h"
#include "runtime/eval/policy_runner.h"
#include "runtime/train/trainer.h"
#include "tests/runtime/two_demos.h"
#include "tests/test_util.h"

namespace loom::runtime {
namespace {

namespace fs = std::filesystem;

models::PolicyConfig tiny(const std::string& regime) { return tiny_regime_policy(regime); }

TEST(PolicyConfig, RegimesRoundTripAndConditionWidths) {
  for (const char* r : {"state", "image", "privileged"}) {
    const auto c = tiny(r);
    EXPECT_EQ(models::PolicyConfig::from_json(c.to_json(), "again").to_json(), c.to_json()) << r;
  }
  EXPECT_EQ(tiny("state").global_cond_dim(), 40);
  EXPECT_EQ(tiny("image").global_cond_dim(), 2 * (64 + 2));        // DP's 132
  EXPECT_EQ(tiny("privileged").global_cond_dim(), 2 * 2 * 32);     // To x modalities x d_model
  const auto p = models::policy_preset("cpu", "privileged");
  ASSERT_EQ(p.fusion.modalities.size(), 2u);
  EXPECT_EQ(p.fusion.modalities[1].name, "state");
  EXPECT_DOUBLE_EQ(p.fusion.modalities[1].dropout, 0.37);
  EXPECT_EQ(p.fusion.modalities[1].dropout_mode, "modality");
  EXPECT_TRUE(p.fusion.modalities[1].absent_at_inference);
}

TEST(PolicyConfig, BadFieldsNameThemselves) {
  auto j = tiny("privileged").to_json();
  auto expect_error = [](const nlohmann::json& bad, const std::string& needle) {
    try {
      models::PolicyConfig::from_json(bad, "cfg.json");
      ADD_FAILURE() << "accepted: " << bad.dump();
    } catch (const Error& e) {
      EXPECT_NE(std::string(e.what()).find(needle), std::string::npos) << e.what();
    }
  };
  auto b = j;
  b["fusion"]["modalities"][1]["name"] = "lidar";
  expect_error(b, "cfg.json.fusion.modalities[1]: field 'name'");
  b = j;
  b["fusion"]["modalities"][1]["dropout"] = 1.5;
  expect_error(b, "field 'dropout' must be in [0, 1)");
  b = j;
  b["fusion"]["modalities"][0]["absent_at_inference"] = true;
  expect_error(b, "every modality is absent at inference");
  b = j;
  b["image"]["width"] = 24;
  expect_error(b, "cfg.json.image: field 'width'");
  b = j;
  b["regime"] = "lidar";
  expect_error(b, "field 'regime'");
}

TEST(ObsFeed, CentreCropMapsPixelsToMinusOneOne) {
  const int                 s = 96, c = 84;
  std::vector<std::uint8_t> img(static_cast<std::size_t>(s) * s * 3);
  for (int y = 0; y < s; ++y)
    for (int x = 0; x < s; ++x)
      for (int ch = 0; ch < 3; ++ch) img[(static_cast<std::size_t>(y) * s + x) * 3 + ch] = static_cast<std::uint8_t>((y * 7 + x * 3 + ch * 50) % 256);
  std::vector<float> out(3 * c * c);
  crop_image(img, s, 6, 6, c, out);
  for (int ch = 0; ch < 3; ++ch)
    for (int y = 0; y < c; y += 13)
      for (int x = 0; x < c; x += 11) {
        const int v = ((y + 6) * 7 + (x + 6) * 3 + ch * 50) % 256;
        EXPECT_FLOAT_EQ(out[(static_cast<std::size_t>(ch) * c + y) * c + x], v / 255.0f * 2 - 1);
      }
  EXPECT_THROW(crop_image(img, s, 13, 0, c, out), Error);
}

// A graph holding just the privileged encoder's inputs, to watch what the feeder writes.
struct FeedProbe {
  graph::Graph                       g;
  models::ObsEncoderGraph            enc;
  graph::ParamStore                  ps;
  std::unique_ptr<graph::Program>    prog;
  FeedProbe(const models::PolicyConfig& c, std::int64_t b) {
    const auto to = c.n_obs_steps;
    enc.inputs["obs.image"]     = g.input("obs.image", {b * to, 3, c.image.crop, c.image.crop});
    enc.inputs["obs.agent_pos"] = g.input("obs.agent_pos", {b, to, 2});
    enc.inputs["obs.state"]     = g.input("obs.state", {b, to, 20});
    for (const auto& k : models::keep_masks(c))
      enc.inputs["keep." + k.name] = k.per_element ? g.input("keep." + k.name, {b, to, c.fusion.d_model})
                                                   : g.input("keep." + k.name, {b, 1, 1});
    std::vector<graph::Tensor> outs;
    for (auto& [name, t] : enc.inputs) outs.push_back(ops::scale(t, 1.0f));
    prog = std::make_unique<graph::Program>(g, outs, ps, graph::CompileOptions{.workers = 1});
  }
};

TEST(ObsFeed, ModalityDropoutRateAndInferenceMasks) {
  for (const char* mode : {"modality", "element"}) {
    auto c                               = tiny("privileged");
    c.fusion.modalities[1].dropout_mode  = mode;
    const std::int64_t b = 512, to = 2;
    FeedProbe          probe(c, b);
    const std::size_t  rows = static_cast<std::size_t>(b * to);
    std::vector<float> state(rows * 20), agent(rows * 2);
    for (std::size_t i = 0; i < state.size(); ++i) state[i] = static_cast<float>(i % 97) * 5.0f;
    for (std::size_t i = 0; i < agent.size(); ++i) agent[i] = static_cast<float>(i % 89) * 5.0f;
    std::vector<std::uint8_t> images(rows * 96 * 96 * 3, 128);
    std::vector<std::int64_t> idx(rows);
    for (std::size_t i = 0; i < rows; ++i) idx[i] = static_cast<std::int64_t>(i);
    FieldNormalizers norm{{"state", models::FieldNormalizer::fit_limits(state, 20)},
                          {"agent_pos", models::FieldNormalizer::fit_limits(agent, 2)}};
    const ObsFeeder feeder(c, probe.enc, norm);
    const FieldBatch src = obs_batch(state, agent, images);
    EXPECT_FALSE(feeder.needed_at_inference("state"));
    EXPECT_TRUE(feeder.needed_at_inference("image"));
    EXPECT_TRUE(feeder.needed_at_inference("agent_pos"));

    auto mask_of = [&](std::uint64_t step) {
      graph::Rng rng = graph::Rng(3).split("obs").split(step);
      feeder.fill(*probe.prog, src, idx, true, &rng);
      const auto m = probe.prog->input(probe.enc.inputs.at("keep.state"));
      return std::vector<float>(m.begin(), m.end());
    };
    const auto m0 = mask_of(0);
    double     dropped = 0;
    for (float v : m0) {
      ASSERT_TRUE(v == 0.0f || v == 1.0f);  // no rescaling: a dropped block looks like an absent one
      dropped += v == 0.0f;
    }
    const double n = static_cast<double>(m0.size()), rate = dropped / n;
    EXPECT_NEAR(rate, 0.37, 4.5 * std::sqrt(0.37 * 0.63 / n)) << mode;
    EXPECT_EQ(m0.size(), std::string(mode) == "modality" ? static_cast<std::size_t>(b) : rows * 32);
    EXPECT_EQ(mask_of(0), m0);  // same seed and step: same mask
    EXPECT_NE(mask_of(1), m0);  // next step: a fresh mask

    // Inference: the state is never read (zeros), masks zero the absent modality, crops are centred.
    feeder.fill(*probe.prog, obs_batch({}, agent, images), idx, false, nullptr);
    for (float v : probe.prog->input(probe.enc.inputs.at("keep.state"))) ASSERT_EQ(v, 0.0f);
    for (float v : probe.prog->input(probe.enc.inputs.at("obs.state"))) ASSERT_EQ(v, 0.0f);
    for (float v : probe.prog->input(probe.enc.inputs.at("obs.image"))) ASSERT_FLOAT_EQ(v, 128 / 255.0f * 2 - 1);
    const auto a = probe.prog->input(probe.enc.inputs.at("obs.agent_pos"));
    for (std::size_t i = 0; i < a.size(); ++i) ASSERT_GE(a[i], -1.0f - 1e-6f);
  }
}

TrainConfig tiny_train(int threads) { return tiny_regime_train(threads); }

using test::slurp;

TEST(Regimes, TrainingIsDeterministicAndResumesBitIdentically) {
  const TrainingData data = two_demos(true);
  const auto         base = test::scratch_dir();
  for (const char* regime : {"image", "privileged"}) {
    const auto policy = tiny(regime);
    const auto root   = base / regime;
    train_policy(pusht(), policy, tiny_train(1), data, root / "t1", false);
    train_policy(pusht(), policy, tiny_train(2), data, root / "t2", false);
    const auto want = slurp(root / "t1/checkpoint.safetensors");
    EXPECT_EQ(slurp(root / "t2/checkpoint.safetensors"), want) << regime << ": 1 vs 2 threads";
    // Interrupted after step 3 (checkpoint at 2), then resumed.
    EXPECT_THROW(train_policy(pusht(), policy, tiny_train(2), data, root / "cut", false,
                              progress_hooks([](const TrainProgress& p) { if (p.step == 3) throw std::runtime_error("killed"); })),
                 std::runtime_error);
    train_policy(pusht(), policy, tiny_train(2), data, root / "cut", true);
    EXPECT_EQ(slurp(root / "cut/checkpoint.safetensors"), want) << regime << ": resumed";
  }
}

TEST(Regimes, PrivilegedPolicyActsFromImagesAlone) {
  const TrainingData data = two_demos(true);
  const auto         root = test::scratch_dir();
  train_policy(pusht(), tiny("privileged"), tiny_train(2), data, root / "p", false);
  PolicyRunner runner(root / "p/checkpoint.safetensors", 2, 2);
  EXPECT_EQ(runner.inputs(), (std::vector<std::string>{"image", "agent_pos"}));
  // Two envs' histories: rows 10, 11 and 50, 51 of the demonstrations.
  std::vector<float>        state, agent;
  std::vector<std::uint8_t> images;
  for (std::size_t r : {10u, 11u, 50u, 51u}) {
    const auto obs = data.fields.f32("state"), ag = data.fields.f32("agent_pos");
    const auto img = data.fields.u8("image");
    state.insert(state.end(), obs.begin() + static_cast<std::ptrdiff_t>(r * 20), obs.begin() + static_cast<std::ptrdiff_t>(r * 20 + 20));
    agent.insert(agent.end(), ag.begin() + static_cast<std::ptrdiff_t>(r * 2), ag.begin() + static_cast<std::ptrdiff_t>(r * 2 + 2));
    images.insert(images.end(), img.begin() + static_cast<std::ptrdiff_t>(r * 27648),
                  img.begin() + static_cast<std::ptrdiff_t>((r + 1) * 27648));
  }
  std::vector<float> a(2 * 8 * 2), b(a.size()), c(a.size());
  runner.act(obs_batch({}, agent, images), a, 7, 0);
  runner.act(obs_batch(state, agent, images), b, 7, 0);
  EXPECT_EQ(a, b);  // the state is absent at inference: providing it changes nothing
  for (float v : a) EXPECT_TRUE(std::isfinite(v));
  for (int y = 40; y < 50; ++y)  // but the images matter (a block inside the centre crop)
    for (int x = 40; x < 50; ++x) images[(static_cast<std::size_t>(y) * 96 + x) * 3] ^= 0xff;
  runner.act(obs_batch({}, agent, images), c, 7, 0);
  EXPECT_NE(a, c);
  EXPECT_THROW(runner.act(obs_batch({}, agent, {}), a, 7, 0), Error);  // images missing: clear error
}

}  // namespace
}  // namespace loom::runtime
