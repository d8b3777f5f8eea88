// `loom eval --videos K`: H.264 videos of the first K test episodes that OpenCV decodes, one frame
// after reset plus one per executed env step, the first frame the human view of the reset state;
// the evaluation's results are identical at 1 and 2 threads.
#include <gtest/gtest.h>

#include <opencv2/core.hpp>
#include <opencv2/imgproc.hpp>
#include <opencv2/videoio.hpp>

#include "envs/pusht/pusht.h"
#include "envs/pusht/pusht_render.h"
#include "runtime/env_pool.h"
#include "tests/test_util.h"
#include "tests/tools/train_cli_util.h"

namespace loom {
namespace {

namespace fs = std::filesystem;
using test::run_loom;

TEST(EvalCli, VideosDecodeWithOneFramePerStepAndResultsMatchAcrossThreads) {
  const fs::path dir = test::scratch_dir();
  const auto     cfg = test::write_tiny_config(dir, 6);
  const auto     tr  = run_loom({"train", "--config", cfg.string(), "--dataset", test::pusht_dataset_h5().string(),
                                 "--demos", "10", "--seed", "1", "--out", (dir / "run").string()});
  ASSERT_EQ(tr.exit_code, 0) << tr.err;
  nlohmann::json first;
  for (const char* threads : {"1", "2"}) {
    const fs::path out = dir / (std::string("eval_t") + threads);
    const auto     r   = run_loom({"eval", "--checkpoint", (dir / "run/checkpoint.safetensors").string(), "--test-episodes",
                                   "3", "--train-episodes", "1", "--max-steps", "30", "--sampler", "ddim",
                                   "--inference-steps", "2", "--videos", "2", "--video-size", "96", "--quiet",
                                   "--threads", threads, "--out", out.string()});
    ASSERT_EQ(r.exit_code, 0) << r.err;
    auto j = nlohmann::json::parse(test::slurp(out / "eval.json"));
    ASSERT_EQ(j.at("videos").size(), 2u);
    for (int v = 0; v < 2; ++v) {
      const auto& ep = j["episodes"][static_cast<std::size_t>(v)];
      const fs::path video = out / j["videos"][static_cast<std::size_t>(v)].get<std::string>();
      EXPECT_EQ(video.filename(), "test_" + std::to_string(100000 + v) + ".mp4");
      cv::VideoCapture cap(video.string(), cv::CAP_FFMPEG);
      ASSERT_TRUE(cap.isOpened()) << video;
      cv::Mat frame, first_frame;
      int     frames = 0;
      while (cap.read(frame)) {
        EXPECT_EQ(frame.cols, 96);
        EXPECT_EQ(frame.rows, 96);
        if (frames == 0) first_frame = frame.clone();
        ++frames;
      }
      EXPECT_EQ(frames, ep.at("steps").get<int>() + 1) << video;
      // Frame 0 is the reset state's human view (no marker yet); H.264 is lossy: compare by PSNR.
      envs::pusht::PushTConfig        ec;
      envs::Batch<envs::pusht::PushT> batch(ec, 1);
      const std::vector<std::uint64_t> seed{100000 + static_cast<std::uint64_t>(v)};
      runtime::reset_all(batch, seed);
      const auto                st = batch.buffers().field<float>("state");
      std::vector<std::uint8_t> want(96 * 96 * 3);
      envs::pusht::render_human_view(envs::pusht::scene_from_state(std::span<const float, 5>(st.data(), 5)), nullptr,
                                     96, want);
      cv::Mat want_bgr;
      cv::cvtColor(cv::Mat(96, 96, CV_8UC3, want.data()), want_bgr, cv::COLOR_RGB2BGR);
      EXPECT_GT(cv::PSNR(first_frame, want_bgr), 30.0) << video;
    }
    j.erase("seconds");
    if (first.is_null()) first = j;
    else EXPECT_EQ(j["episodes"], first["episodes"]);
  }
  // Bad input: more videos than test episodes, or videos without --out.
  const auto bad = run_loom({"eval", "--checkpoint", (dir / "run/checkpoint.safetensors").string(), "--test-episodes",
                             "1", "--videos", "2", "--out", (dir / "bad").string()});
  EXPECT_EQ(bad.exit_code, 1);
  EXPECT_NE(bad.err.find("--videos 2 but only 1 test episodes"), std::string::npos) << bad.err;
  EXPECT_FALSE(fs::exists(dir / "bad/eval.json"));
}

}  // namespace
}  // namespace loom
