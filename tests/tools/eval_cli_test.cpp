// `loom eval --videos K`: H.264 videos of the first K test episodes that OpenCV decodes, one frame
// after reset plus one per executed env step, the first frame the human view of the reset state;
// the evaluation's results are identical at 1 and 2 threads.
#include <gtest/gtest.h>

#include <opencv2/core.hpp>
#include <opencv2/imgproc.hpp>
#include <opencv2/videoio.hpp>

#include <algorithm>
#include <fstream>
#include <functional>
#include <map>

#include "envs/pusht/pusht.h"
#include "graph/safetensors.h"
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

// Rewrites a checkpoint: `edit` may change its tensors and metadata.
void edit_checkpoint(const fs::path& path,
                     const std::function<void(std::vector<graph::SafeTensor>&, std::map<std::string, std::string>&)>& edit) {
  const graph::SafetensorsFile f       = graph::read_safetensors(path);
  std::vector<graph::SafeTensor> tensors = f.tensors;
  auto                           md      = f.metadata;
  edit(tensors, md);
  graph::write_safetensors(path, tensors, md);
}

// issue 29: damaged checkpoints and unwritable outputs. Each of these was silent (EMA mixed with
// raw weights, a 4-entry action normalizer on 2-D actions, "1e3" read as step 1), an internal error
// (exit 3: a config that is bad JSON or lacks 'policy', an unwritable --out) or resumed at step
// 2^63-1; each is now a one-line error naming the file or flag, exit 1.
TEST(EvalCli, HostileCheckpointsAndOutputsAreOneLineErrors) {
  const fs::path dir  = test::scratch_dir();
  const auto     cfg  = test::write_tiny_config(dir, 2);
  const auto     data = test::pusht_dataset_h5().string();
  auto train = [&](const fs::path& out, bool resume) {
    std::vector<std::string> a{"train", "--config", cfg.string(), "--dataset", data, "--demos", "10", "--seed", "1",
                               "--out", out.string()};
    if (resume) a.push_back("--resume");
    return run_loom(a);
  };
  const auto tr = train(dir / "run", false);
  ASSERT_EQ(tr.exit_code, 0) << tr.err;
  const fs::path ck = dir / "run/checkpoint.safetensors";
  auto expect_one_line = [](const test::CommandResult& r, const std::string& what, const std::string& needle) {
    EXPECT_EQ(r.exit_code, 1) << what << ": " << r.err;
    const std::string last = r.err.substr(r.err.rfind("loom: ") == std::string::npos ? 0 : r.err.rfind("loom: "));
    EXPECT_EQ(last.rfind("loom: error: ", 0), 0u) << what << ": " << r.err;
    EXPECT_NE(last.find(needle), std::string::npos) << what << ": " << r.err;
  };
  auto eval = [&](const fs::path& checkpoint, const std::string& out = "") {
    std::vector<std::string> a{"eval", "--checkpoint", checkpoint.string(), "--test-episodes", "1", "--train-episodes",
                               "0", "--max-steps", "2", "--sampler", "ddim", "--inference-steps", "1", "--quiet"};
    if (!out.empty()) a.insert(a.end(), {"--out", out});
    return run_loom(a);
  };
  // one damaged copy of the run per case
  int  copies = 0;
  auto damaged = [&](const std::function<void(std::vector<graph::SafeTensor>&, std::map<std::string, std::string>&)>& edit) {
    const fs::path run = dir / ("copy" + std::to_string(copies++));
    fs::copy(dir / "run", run, fs::copy_options::recursive);
    edit_checkpoint(run / "checkpoint.safetensors", edit);
    return run;
  };
  auto with_config = [&](const std::function<void(nlohmann::json&)>& change) {
    return damaged([&](auto&, auto& md) {
      auto j = nlohmann::json::parse(md.at("config"));
      change(j);
      md["config"] = j.dump();
    });
  };

  const fs::path no_ema = damaged([](auto& t, auto&) {
    t.erase(std::find_if(t.begin(), t.end(), [](const graph::SafeTensor& x) { return x.name.rfind("ema.", 0) == 0; }));
  });
  expect_one_line(eval(no_ema / "checkpoint.safetensors"), "one EMA tensor missing", "missing tensor 'ema.");
  const fs::path wide_norm = with_config([](nlohmann::json& j) {
    j["normalizer"]["action"]["scale"]  = {1, 1, 1, 1};
    j["normalizer"]["action"]["offset"] = {0, 0, 0, 0};
  });
  expect_one_line(eval(wide_norm / "checkpoint.safetensors"), "4-entry action normalizer",
                  "normalizer 'action' has 4 entries, the policy's action_dim is 2");
  const fs::path float_step = damaged([](auto&, auto& md) { md["step"] = "1e3"; });
  expect_one_line(eval(float_step / "checkpoint.safetensors"), "step 1e3", "metadata 'step' = '1e3' is not a non-negative integer");

  // resume
  const fs::path bad_json = damaged([](auto&, auto& md) { md["config"] = "{\"policy\": "; });
  expect_one_line(train(bad_json, true), "config not JSON", "config metadata: not valid JSON");
  const fs::path no_policy = with_config([](nlohmann::json& j) { j.erase("policy"); });
  expect_one_line(train(no_policy, true), "config lacks policy", "config metadata lacks 'policy'");
  const fs::path far_step = damaged([](auto&, auto& md) { md["step"] = "9223372036854775807"; });
  expect_one_line(train(far_step, true), "step 2^63-1", "checkpoint step 9223372036854775807 is past train.steps = 2");
  const fs::path negative = damaged([](auto&, auto& md) { md["step"] = "-100"; });
  expect_one_line(train(negative, true), "step -100", "metadata 'step' = '-100' is not a non-negative integer");

  // outputs on a file system loom cannot write (/proc: read-only for files, like a read-only mount)
  expect_one_line(eval(ck, "/proc/loom_eval_out"), "eval --out read-only", "--out /proc/loom_eval_out: cannot create");
  expect_one_line(train("/proc/loom_train_out", false), "train --out read-only",
                  "run directory /proc/loom_train_out: cannot create");

  // item 3: a resumed run removes the temporaries a killed one left, and only those
  const fs::path run = dir / "run";
  for (const char* name : {".checkpoint.tmp.999999999.0.safetensors", "checkpoints/.step_5.tmp.999999999.1.safetensors",
                           ".config.tmp.999999999.2.json"}) {
    fs::create_directories((run / name).parent_path());
    std::ofstream(run / name) << "partial";
  }
  std::ofstream(run / "notes.txt") << "mine";
  const auto resumed = train(run, true);
  ASSERT_EQ(resumed.exit_code, 0) << resumed.err;
  EXPECT_FALSE(fs::exists(run / ".checkpoint.tmp.999999999.0.safetensors"));
  EXPECT_FALSE(fs::exists(run / "checkpoints/.step_5.tmp.999999999.1.safetensors"));
  EXPECT_FALSE(fs::exists(run / ".config.tmp.999999999.2.json"));
  EXPECT_TRUE(fs::exists(run / "notes.txt"));
}

}  // namespace
}  // namespace loom
