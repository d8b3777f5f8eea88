// ClothFold's image and privileged regimes through the generic runtime (issue 25, item 2), and
// `loom eval --task clothfold --videos K`: each regime trains a few steps on a tiny `loom demos`
// set with 32x32 images and evaluates on DMfD's protocol cut short (DDIM 2); the images-only
// option reads no picker positions; the privileged policy ignores any state at inference and
// follows the image; the same bytes at 1 and 2 threads; 64x64 demos train with a 64 config and
// are a one-line error with the 32 one; a dataset without images is a one-line error; videos
// decode with one frame per step, the first the reset cloth. 8 demos of 10 steps keep each test
// to seconds.
#include <gtest/gtest.h>
#include <unistd.h>

#include <opencv2/core.hpp>
#include <opencv2/imgproc.hpp>
#include <opencv2/videoio.hpp>

#include <algorithm>
#include <cmath>
#include <fstream>
#include <map>
#include <nlohmann/json.hpp>

#include "envs/dataset/hdf5_dataset.h"
#include "runtime/eval/policy_runner.h"
#include "runtime/task/task.h"
#include "tests/test_util.h"

namespace loom {
namespace {

namespace fs = std::filesystem;
using test::run_loom;

// 8 demos (one training variation) of 10 steps with S x S images (0: none), from a set of 20 ids:
// training ids [0, 16), evaluation ids [16, 20). Made once per process and size.
fs::path tiny_demos(int images) {
  static std::map<int, fs::path> made;
  if (made.count(images)) return made[images];
  const fs::path dir = fs::path(LOOM_TEST_TMP) / ("clothfold_regimes_" + std::to_string(::getpid()));
  fs::create_directories(dir);
  const fs::path out = dir / ("d8_img" + std::to_string(images) + ".h5");
  fs::remove(out);
  const auto r = run_loom({"demos", "--task", "clothfold", "--episodes", "8", "--horizon", "10", "--images",
                           std::to_string(images), "--particles", "none", "--variations", "20", "--seed", "3", "--envs",
                           "1", "--out", out.string()});
  EXPECT_EQ(r.exit_code, 0) << r.err;
  return made[images] = out;
}

nlohmann::json read_json(const fs::path& p) {
  std::ifstream in(p);
  return nlohmann::json::parse(in);
}

std::vector<std::string> train_args(const std::string& regime, const fs::path& out, int threads,
                                    const std::vector<std::string>& more = {}) {
  std::vector<std::string> a = {"train", "--task", "clothfold", "--regime", regime, "--config", "tiny", "--dataset",
                                tiny_demos(32).string(), "--threads", std::to_string(threads), "--out", out.string()};
  a.insert(a.end(), more.begin(), more.end());
  return a;
}

std::vector<std::string> eval_args(const fs::path& run, const fs::path& out, int threads) {
  return {"eval", "--task", "clothfold", "--checkpoint", (run / "checkpoint.safetensors").string(), "--seeds", "100,201",
          "--episodes-per-seed", "2", "--max-steps", "3", "--threads", std::to_string(threads), "--out", out.string()};
}

// A regime's tiny run: the policy reads the 32x32 image with 28x28 crops and the pickers' 6
// values, normalized by their own limits; the evaluation scores 4 episodes on evaluation ids.
void expect_trains_and_evaluates(const std::string& regime) {
  const fs::path dir = test::scratch_dir();
  const auto     t   = run_loom(train_args(regime, dir / "run", 2));
  ASSERT_EQ(t.exit_code, 0) << t.err;
  const auto cfg = read_json(dir / "run/config.json");
  EXPECT_EQ(cfg["policy"]["regime"], regime);
  EXPECT_EQ(cfg["policy"]["backbone"], "transformer");
  EXPECT_EQ(cfg["policy"]["image"]["image_size"], 32);
  EXPECT_EQ(cfg["policy"]["image"]["crop"], 28);
  EXPECT_EQ(cfg["policy"]["agent_dim"], 6);
  EXPECT_EQ(cfg["normalizer"]["agent_pos"]["scale"].size(), 6u);
  EXPECT_EQ(cfg["normalizer"]["action"]["scale"].size(), 8u);
  EXPECT_EQ(cfg["normalizer"].contains("state"), regime == "privileged");  // the fused key points
  if (regime == "privileged") {
    EXPECT_EQ(cfg["normalizer"]["state"]["scale"].size(), 18u);
  }
  EXPECT_EQ(read_json(dir / "run/config.json")["train"]["steps"], 4);

  const auto e = run_loom(eval_args(dir / "run", dir / "eval", 2));
  ASSERT_EQ(e.exit_code, 0) << e.err;
  const auto r = read_json(dir / "eval/eval.json");
  ASSERT_EQ(r["episodes"].size(), 4u);
  for (const auto& ep : r["episodes"]) {
    EXPECT_EQ(ep["steps"], 3);
    EXPECT_GE(ep["variation"].get<double>(), 16.0);
    EXPECT_TRUE(std::isfinite(ep["score"].get<double>()));
  }
  EXPECT_EQ(r["test_score"]["episodes"], 4);
}

TEST(ClothFoldRegimes, ImageRegimeTrainsAndEvaluates) { expect_trains_and_evaluates("image"); }
TEST(ClothFoldRegimes, PrivilegedRegimeTrainsAndEvaluates) { expect_trains_and_evaluates("privileged"); }

// DMfD's image actor sees the image alone: agent_dim 0 reads no picker positions (no agent_pos
// normalizer, a narrower condition), and evaluates.
TEST(ClothFoldRegimes, ImagesOnlyOptionReadsNoPickerPositions) {
  const fs::path dir = test::scratch_dir();
  const auto     t   = run_loom(train_args("image", dir / "run", 2, {"--set", "policy.agent_dim=0"}));
  ASSERT_EQ(t.exit_code, 0) << t.err;
  const auto cfg = read_json(dir / "run/config.json");
  EXPECT_EQ(cfg["policy"]["agent_dim"], 0);
  EXPECT_FALSE(cfg["normalizer"].contains("agent_pos")) << cfg["normalizer"].dump();
  const auto e = run_loom(eval_args(dir / "run", dir / "eval", 2));
  ASSERT_EQ(e.exit_code, 0) << e.err;
  EXPECT_EQ(read_json(dir / "eval/eval.json")["episodes"].size(), 4u);
}

// Two envs' observation histories (To = 2): rows r, r + 1 of the dataset's images, pickers and key points.
struct History {
  std::vector<std::uint8_t> image;
  std::vector<float>        agent, state;
  runtime::FieldBatch       batch(bool with_state) const {
    runtime::FieldBatch b;
    b.set("image", runtime::FieldView::of(std::span<const std::uint8_t>(image), {32, 32, 3}));
    b.set("agent_pos", runtime::FieldView::of(std::span<const float>(agent), {6}));
    if (with_state) b.set("state", runtime::FieldView::of(std::span<const float>(state), {18}));
    return b;
  }
};

History history(const envs::Episode& demo, std::initializer_list<std::size_t> rows) {
  const auto img = demo.at("obs/image").u8();
  const auto kp  = demo.at("obs/key_point").f32();
  History    h;
  for (std::size_t r : rows) {
    h.image.insert(h.image.end(), img.begin() + static_cast<std::ptrdiff_t>(r * 3072),
                   img.begin() + static_cast<std::ptrdiff_t>((r + 1) * 3072));
    h.agent.insert(h.agent.end(), kp.begin() + static_cast<std::ptrdiff_t>(r * 18 + 12),
                   kp.begin() + static_cast<std::ptrdiff_t>(r * 18 + 18));
    h.state.insert(h.state.end(), kp.begin() + static_cast<std::ptrdiff_t>(r * 18),
                   kp.begin() + static_cast<std::ptrdiff_t>(r * 18 + 18));
  }
  return h;
}

// The privileged policy at inference: any key points (two different sets, or none) give the same
// actions bit for bit; other images give other actions.
TEST(ClothFoldRegimes, PrivilegedPolicyIgnoresTheStateAndFollowsTheImage) {
  const fs::path dir = test::scratch_dir();
  const auto     t   = run_loom(train_args("privileged", dir / "run", 2));
  ASSERT_EQ(t.exit_code, 0) << t.err;
  runtime::PolicyRunner runner(dir / "run/checkpoint.safetensors", 2, 2);
  EXPECT_EQ(runner.inputs(), (std::vector<std::string>{"image", "agent_pos"}));
  const auto reader = envs::DatasetReader::open(tiny_demos(32));
  const auto demo   = reader.read_demo(reader.demos()[0]);
  History    h      = history(demo, {2, 3, 6, 7});
  History    other  = history(demo, {6, 7, 2, 3});  // the key points of the other env's steps
  ASSERT_NE(h.state, other.state);
  h.agent = other.agent = history(demo, {2, 3, 6, 7}).agent;
  other.image           = h.image;
  std::vector<float> a(2 * 8 * 8), b(a.size()), c(a.size()), d(a.size());
  runner.act(h.batch(true), a, 7, 0);
  runner.act(other.batch(true), b, 7, 0);
  runner.act(h.batch(false), c, 7, 0);
  EXPECT_EQ(a, b);
  EXPECT_EQ(a, c);
  for (float v : a) EXPECT_TRUE(std::isfinite(v));
  h.image = history(demo, {8, 9, 0, 1}).image;  // other cloth states
  ASSERT_NE(h.image, other.image);
  runner.act(h.batch(true), d, 7, 0);
  EXPECT_NE(a, d);
}

// metrics.jsonl without its one timing field (steps_per_s).
std::vector<nlohmann::json> metrics(const fs::path& run) {
  std::vector<nlohmann::json> lines;
  std::ifstream               in(run / "metrics.jsonl");
  for (std::string line; std::getline(in, line);) {
    auto j = nlohmann::json::parse(line);
    j.erase("steps_per_s");
    lines.push_back(j);
  }
  return lines;
}

// Training (checkpoint, metrics but their speed) and evaluation give the same bytes at 1 and 2 threads.
TEST(ClothFoldRegimes, SameBitsAtOneAndTwoThreads) {
  const fs::path dir = test::scratch_dir();
  for (const std::string regime : {"image", "privileged"}) {
    for (int threads : {1, 2}) {
      const auto out = dir / regime / ("t" + std::to_string(threads));
      const auto t   = run_loom(train_args(regime, out / "run", threads));
      ASSERT_EQ(t.exit_code, 0) << t.err;
      const auto e = run_loom(eval_args(out / "run", out / "eval", threads));
      ASSERT_EQ(e.exit_code, 0) << e.err;
    }
    const auto r = dir / regime;
    EXPECT_EQ(test::slurp(r / "t1/run/checkpoint.safetensors"), test::slurp(r / "t2/run/checkpoint.safetensors")) << regime;
    EXPECT_EQ(metrics(r / "t1/run"), metrics(r / "t2/run")) << regime;
    auto a = read_json(r / "t1/eval/eval.json"), b = read_json(r / "t2/eval/eval.json");
    for (const char* k : {"seconds", "checkpoint"}) {  // the run directories differ, nothing else
      a.erase(k);
      b.erase(k);
    }
    EXPECT_EQ(a, b) << regime;
    EXPECT_EQ(metrics(r / "t1/run").size(), 4u) << regime;  // log_every 1: the comparison has lines
  }
}

// 64x64 demos (`loom demos --images 64`) train with a 64 config (crop 56); the 32 preset on them is
// one line naming the file, the field and both sizes.
TEST(ClothFoldRegimes, LargerImagesTrainWithAMatchingConfigAndAMismatchIsAOneLineError) {
  const fs::path dir  = test::scratch_dir();
  const fs::path file = tiny_demos(64);
  auto args = [&](const fs::path& out) {
    return std::vector<std::string>{"train", "--task", "clothfold", "--regime", "image", "--config", "tiny",
                                    "--dataset", file.string(), "--steps", "2", "--out", out.string()};
  };
  auto good = args(dir / "good");
  for (const char* s : {"policy.image.image_size=64", "policy.image.crop=56"}) {
    good.push_back("--set");
    good.push_back(s);
  }
  const auto ok = run_loom(good);
  ASSERT_EQ(ok.exit_code, 0) << ok.err;
  EXPECT_EQ(read_json(dir / "good/config.json")["policy"]["image"]["image_size"], 64);

  const auto r = run_loom(args(dir / "bad"));
  EXPECT_EQ(r.exit_code, 1) << r.err;
  EXPECT_NE(r.err.find(file.string()), std::string::npos) << r.err;
  EXPECT_NE(r.err.find("obs/image"), std::string::npos) << r.err;
  EXPECT_NE(r.err.find("64x64"), std::string::npos) << r.err;
  EXPECT_NE(r.err.find("image_size is 32"), std::string::npos) << r.err;
  EXPECT_EQ(std::count(r.err.begin(), r.err.end(), '\n'), 1) << r.err;
  EXPECT_FALSE(fs::exists(dir / "bad/checkpoint.safetensors"));
}

// DP's spatial softmax on the trunk's 1x1 map at a 28 px crop would ignore the image: the config
// is refused in one line naming the section and the crop.
TEST(ClothFoldRegimes, SpatialSoftmaxOnAOneCellMapIsRefused) {
  const fs::path dir = test::scratch_dir();
  const auto     r   = run_loom({"train", "--task", "clothfold", "--regime", "image", "--config", "tiny", "--set",
                                 "policy.image.pool=spatial_softmax", "--dataset", tiny_demos(0).string(), "--out",
                                 (dir / "run").string()});
  EXPECT_EQ(r.exit_code, 1) << r.err;
  EXPECT_NE(r.err.find(".image: a 28x28 crop leaves a 1x1 feature map"), std::string::npos) << r.err;
  EXPECT_EQ(std::count(r.err.begin(), r.err.end(), '\n'), 1) << r.err;
}

// Demos made without images (`--images 0`) for the image and privileged regimes: one line naming
// the file and the field.
TEST(ClothFoldRegimes, DatasetWithoutImagesIsAOneLineErrorNamingFileAndField) {
  const fs::path dir  = test::scratch_dir();
  const fs::path file = tiny_demos(0);
  for (const char* regime : {"image", "privileged"}) {
    const auto r = run_loom({"train", "--task", "clothfold", "--regime", regime, "--config", "tiny", "--dataset",
                             file.string(), "--out", (dir / regime).string()});
    EXPECT_EQ(r.exit_code, 1) << r.err;
    EXPECT_NE(r.err.find(file.string()), std::string::npos) << r.err;
    EXPECT_NE(r.err.find("obs/image"), std::string::npos) << r.err;
    EXPECT_EQ(std::count(r.err.begin(), r.err.end(), '\n'), 1) << r.err;
  }
}

// `loom eval --task clothfold --videos 2 --video-size 128`: two H.264 files of the first two test
// episodes, 128x128, one frame after reset plus one per env step; the first frame is the task's
// rendering of the reset cloth (H.264 is lossy: compared by PSNR).
TEST(ClothFoldRegimes, EvalWritesKValidVideos) {
  const fs::path dir = test::scratch_dir();
  const auto     t   = run_loom(train_args("image", dir / "run", 2));
  ASSERT_EQ(t.exit_code, 0) << t.err;
  auto args = eval_args(dir / "run", dir / "eval", 2);
  for (const char* a : {"--videos", "2", "--video-size", "128"}) args.push_back(a);
  const auto e = run_loom(args);
  ASSERT_EQ(e.exit_code, 0) << e.err;
  const auto j = read_json(dir / "eval/eval.json");
  ASSERT_EQ(j.at("videos").size(), 2u);
  const runtime::Task task = runtime::task_for_dataset("clothfold", tiny_demos(32));
  for (std::size_t v = 0; v < 2; ++v) {
    const auto&    ep    = j["episodes"][v];
    const fs::path video = dir / "eval" / j["videos"][v].get<std::string>();
    EXPECT_EQ(video.filename(), "test_" + std::to_string(ep["seed"].get<std::uint64_t>()) + ".mp4");
    cv::VideoCapture cap(video.string(), cv::CAP_FFMPEG);
    ASSERT_TRUE(cap.isOpened()) << video;
    cv::Mat frame, first;
    int     frames = 0;
    while (cap.read(frame)) {
      EXPECT_EQ(frame.cols, 128);
      EXPECT_EQ(frame.rows, 128);
      if (frames == 0) first = frame.clone();
      ++frames;
    }
    EXPECT_EQ(frames, ep["steps"].get<int>() + 1) << video;
    auto env = task.make_env(1, {"key_point"}, 3);
    const std::vector<std::uint64_t> seed{ep["seed"].get<std::uint64_t>()};
    env->reset(seed);
    std::vector<std::uint8_t> want(128 * 128 * 3);
    task.render(task.snapshot(*env, 0), nullptr, 128, want);
    cv::Mat want_bgr;
    cv::cvtColor(cv::Mat(128, 128, CV_8UC3, want.data()), want_bgr, cv::COLOR_RGB2BGR);
    EXPECT_GT(cv::PSNR(first, want_bgr), 30.0) << video;
    // The PSNR can fail: the frame is a picture (cloth on the checkered floor), not a flat colour.
    cv::Scalar mean, dev;
    cv::meanStdDev(first, mean, dev);
    EXPECT_GT(dev[0] + dev[1] + dev[2], 10.0) << video;
  }
}

}  // namespace
}  // namespace loom
