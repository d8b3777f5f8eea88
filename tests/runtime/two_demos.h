// Test data for the policy tests: the first two PushT demonstrations, read straight from the
// shared Zarr (keypoints + agent position as the 20-D state, actions, and the 96x96 frames when asked).
#pragma once

#include <cstdint>
#include <span>
#include <vector>

#include "common/shared_data.h"
#include "envs/dataset/zarr.h"
#include "runtime/train/trainer.h"

namespace loom::runtime {

inline TrainingData two_demos(bool images) {
  const auto z    = shared_path("data/pusht/pusht_cchi_v7_replay.zarr");
  const auto ends = envs::ZarrArray::open(z / "meta/episode_ends").read_i64();
  const auto st   = envs::ZarrArray::open(z / "data/state").read_f32();
  const auto kp   = envs::ZarrArray::open(z / "data/keypoint").read_f32();
  const auto act  = envs::ZarrArray::open(z / "data/action").read_f32();
  TrainingData t;
  t.obs_dim      = 20;
  t.action_dim   = 2;
  t.episode_ends = {ends[0], ends[1]};
  const auto rows = static_cast<std::size_t>(ends[1]);
  for (std::size_t r = 0; r < rows; ++r) {
    for (int k = 0; k < 18; ++k) t.obs.push_back(kp[r * 18 + static_cast<std::size_t>(k)]);
    for (int k = 0; k < 2; ++k) {
      t.obs.push_back(st[r * 5 + static_cast<std::size_t>(k)]);
      t.agent_pos.push_back(st[r * 5 + static_cast<std::size_t>(k)]);
    }
  }
  t.actions.assign(act.begin(), act.begin() + static_cast<std::ptrdiff_t>(rows * 2));
  if (images) {
    std::vector<float> img(rows * 96 * 96 * 3);  // float32 pixel values 0..255 in the Zarr
    envs::ZarrArray::open(z / "data/img").read_rows(0, ends[1], std::as_writable_bytes(std::span(img)));
    t.image_size = 96;
    t.images.resize(img.size());
    for (std::size_t i = 0; i < img.size(); ++i) t.images[i] = static_cast<std::uint8_t>(img[i]);
  }
  return t;
}

}  // namespace loom::runtime
