#include "runtime/data/windows.h"

#include <gtest/gtest.h>

#include "common/shared_data.h"
#include "envs/dataset/subsets.h"
#include "envs/dataset/zarr.h"

namespace loom::runtime {
namespace {

TEST(Windows, EpisodeOfLengthLGivesLMinus7WithEdgePadding) {
  const std::vector<std::int64_t> ends{10, 25};
  const auto                      w = make_windows(ends, {});
  ASSERT_EQ(w.size(), (10u - 7) + (15u - 7));
  // First window starts one step before the episode: row 0 repeated into slot 0.
  EXPECT_EQ(w[0].buffer_start, 0);
  EXPECT_EQ(w[0].sample_start, 1);
  std::vector<float> data(25);
  for (int i = 0; i < 25; ++i) data[static_cast<std::size_t>(i)] = static_cast<float>(i);
  std::vector<float> out(16);
  gather_window(w[0], 16, data, 1, out);
  EXPECT_EQ(out[0], 0.0f);
  EXPECT_EQ(out[1], 0.0f);
  EXPECT_EQ(out[2], 1.0f);
  EXPECT_EQ(out[10], 9.0f);
  EXPECT_EQ(out[15], 9.0f);  // past the end of episode 0: its last frame repeated
  // The last window of episode 1 ends 7 steps past it, never reading episode 0.
  gather_window(w.back(), 16, data, 1, out);
  EXPECT_EQ(out[0], 16.0f);  // start L - 16 + 7 = 6 of the episode
  EXPECT_EQ(out[8], 24.0f);
  EXPECT_EQ(out[15], 24.0f);
  for (const auto& x : w) {
    EXPECT_GE(x.buffer_start, x.buffer_start < 10 ? 0 : 10);
    EXPECT_LE(x.buffer_end - x.buffer_start, 16);
  }
}

TEST(Windows, ReferenceTrainingSplitHas10726Windows) {
  // pusht.md 2.5: the 90 training episodes give 10,726 windows, the 4 validation ones 404.
  const auto ends_all = envs::ZarrArray::open(shared_path("data/pusht/pusht_cchi_v7_replay.zarr/meta/episode_ends")).read_i64();
  const auto split    = envs::dp_split(static_cast<std::int64_t>(ends_all.size()));
  auto count = [&](const std::vector<std::int64_t>& episodes) {
    std::vector<std::int64_t> ends;
    std::int64_t              total = 0;
    for (auto e : episodes) {
      const std::int64_t start = e == 0 ? 0 : ends_all[static_cast<std::size_t>(e - 1)];
      total += ends_all[static_cast<std::size_t>(e)] - start;
      ends.push_back(total);
    }
    return make_windows(ends, {}).size();
  };
  EXPECT_EQ(count(split.train), 10726u);
  EXPECT_EQ(count(split.valid), 404u);
}

}  // namespace
}  // namespace loom::runtime
