// Test data for the policy tests: the first two PushT demonstrations, read straight from the
// shared Zarr (keypoints + agent position as the 20-D state, actions, and the 96x96 frames when
// asked), as the PushT task's named fields; and observation histories as field batches.
#pragma once

#include <cstdint>
#include <span>
#include <string>
#include <vector>

#include "common/shared_data.h"
#include "envs/dataset/zarr.h"
#include "runtime/task/task.h"
#include "runtime/train/trainer.h"

namespace loom::runtime {

inline const Task& pusht() { return task("pusht"); }

// A policy small enough for tests in any regime and backbone (DDIM 3 at inference).
inline models::PolicyConfig tiny_regime_policy(const std::string& regime, const std::string& backbone = "unet") {
  models::PolicyConfig p;
  p.regime                = regime;
  p.backbone              = backbone;
  p.unet.down_dims        = {16, 32, 64};
  p.unet.step_embed_dim   = 32;
  p.image.width           = 16;
  p.fusion.d_model        = 32;
  p.fusion.heads          = 4;
  p.fusion.layers         = 1;
  p.fusion.ffn_dim        = 64;
  p.fusion.state_mlp      = {32};
  p.transformer.n_layer   = 1;
  p.transformer.n_emb     = 32;
  p.transformer.p_drop_attn = 0.3f;  // large, so masks that differ show in every test
  p.sampler               = "ddim";
  p.num_inference_steps   = 3;
  return models::PolicyConfig::from_json(p.to_json(), "tiny " + regime + " " + backbone);
}

// 4 steps of batch 4, a checkpoint every 2 and a metrics line every step.
inline TrainConfig tiny_regime_train(int threads) {
  TrainConfig c;
  c.batch_size       = 4;
  c.steps            = 4;
  c.warmup_steps     = 1;
  c.checkpoint_every = 2;
  c.log_every        = 1;
  c.seed             = 11;
  c.threads          = threads;
  return c;
}

// PushT training data from raw Zarr arrays: the first n_episodes of `ends`.
inline TrainingData pusht_data(const std::vector<float>& state5, const std::vector<float>& keypoint,
                               const std::vector<float>& action, const std::vector<std::int64_t>& ends, int n_episodes) {
  TrainingData t;
  t.episode_ends.assign(ends.begin(), ends.begin() + n_episodes);
  const auto         rows = static_cast<std::size_t>(t.episode_ends.back());
  std::vector<float> obs, agent;
  for (std::size_t r = 0; r < rows; ++r) {
    for (int k = 0; k < 18; ++k) obs.push_back(keypoint[r * 18 + static_cast<std::size_t>(k)]);
    for (int k = 0; k < 2; ++k) {
      obs.push_back(state5[r * 5 + static_cast<std::size_t>(k)]);
      agent.push_back(state5[r * 5 + static_cast<std::size_t>(k)]);
    }
  }
  const auto n = static_cast<std::int64_t>(rows);
  t.fields.set("state", envs::Array::f32({n, 20}, std::move(obs)));
  t.fields.set("agent_pos", envs::Array::f32({n, 2}, std::move(agent)));
  t.fields.set("action", envs::Array::f32({n, 2}, std::vector<float>(action.begin(), action.begin() + n * 2)));
  return t;
}

inline TrainingData two_demos(bool images) {
  const auto   z    = shared_path("data/pusht/pusht_cchi_v7_replay.zarr");
  const auto   ends = envs::ZarrArray::open(z / "meta/episode_ends").read_i64();
  TrainingData t    = pusht_data(envs::ZarrArray::open(z / "data/state").read_f32(),
                                 envs::ZarrArray::open(z / "data/keypoint").read_f32(),
                                 envs::ZarrArray::open(z / "data/action").read_f32(), ends, 2);
  if (images) {
    std::vector<float> img(static_cast<std::size_t>(ends[1]) * 96 * 96 * 3);  // float32 pixel values 0..255 in the Zarr
    envs::ZarrArray::open(z / "data/img").read_rows(0, ends[1], std::as_writable_bytes(std::span(img)));
    std::vector<std::uint8_t> u8(img.size());
    for (std::size_t i = 0; i < img.size(); ++i) u8[i] = static_cast<std::uint8_t>(img[i]);
    t.fields.set("image", envs::Array::u8({ends[1], 96, 96, 3}, std::move(u8)));
  }
  return t;
}

// An observation history (or any rows) of PushT's policy inputs; empty spans are left out.
inline FieldBatch obs_batch(std::span<const float> state, std::span<const float> agent,
                            std::span<const std::uint8_t> images) {
  FieldBatch f;
  if (!state.empty()) f.set("state", FieldView::of(state, {20}));
  if (!agent.empty()) f.set("agent_pos", FieldView::of(agent, {2}));
  if (!images.empty()) f.set("image", FieldView::of(images, {96, 96, 3}));
  return f;
}

}  // namespace loom::runtime
