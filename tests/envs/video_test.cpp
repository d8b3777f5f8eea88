// H.264 video writer: frames read back with the right count and size; failures leave no file.
#include "envs/video.h"

#include <gtest/gtest.h>
#include <signal.h>
#include <sys/resource.h>

#include <opencv2/videoio.hpp>

#include <fstream>

#include "common/error.h"
#include "tests/test_util.h"

namespace loom::envs {
namespace {

namespace fs = std::filesystem;

std::vector<std::uint8_t> gradient_frame(int w, int h, int t) {
  std::vector<std::uint8_t> f(static_cast<std::size_t>(w * h * 3));
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; ++x)
      for (int c = 0; c < 3; ++c) f[static_cast<std::size_t>((y * w + x) * 3 + c)] = static_cast<std::uint8_t>((x * 4 + y * 2 + t * 8 + c * 60) & 0xff);
  return f;
}

int count_entries(const fs::path& dir) {
  int n = 0;
  for ([[maybe_unused]] const auto& e : fs::directory_iterator(dir)) ++n;
  return n;
}

TEST(Video, WritesH264ThatReadsBackFrameForFrame) {
  const fs::path dir = test::scratch_dir(), out = dir / "clip.mp4";
  {
    VideoWriter v(out, {.width = 64, .height = 48, .fps = 10.0});
    for (int t = 0; t < 12; ++t) v.write(gradient_frame(64, 48, t));
    EXPECT_FALSE(fs::exists(out)) << "visible before finish()";
    v.finish();
  }
  ASSERT_TRUE(fs::exists(out));
  EXPECT_EQ(count_entries(dir), 1) << "temporary file left behind";
  cv::VideoCapture cap(out.string(), cv::CAP_FFMPEG);
  ASSERT_TRUE(cap.isOpened());
  EXPECT_EQ(cap.get(cv::CAP_PROP_FPS), 10.0);
  EXPECT_EQ(static_cast<int>(cap.get(cv::CAP_PROP_FOURCC)), cv::VideoWriter::fourcc('a', 'v', 'c', '1'));
  cv::Mat frame;
  int     n = 0;
  while (cap.read(frame)) {
    EXPECT_EQ(frame.cols, 64);
    EXPECT_EQ(frame.rows, 48);
    ++n;
  }
  EXPECT_EQ(n, 12);
}

// issue 29: on a full disk OpenCV's writer fails silently and the truncated video was renamed to
// its final name. A file-size limit (RLIMIT_FSIZE, SIGXFSZ ignored) stands in for the full disk.
TEST(Video, FullDiskIsAnErrorAndLeavesNothing) {
  const fs::path dir = test::scratch_dir(), out = dir / "clip.mp4";
  rlimit saved{};
  getrlimit(RLIMIT_FSIZE, &saved);
  struct sigaction ignore {}, old_action{};
  ignore.sa_handler = SIG_IGN;
  sigaction(SIGXFSZ, &ignore, &old_action);
  rlimit limited = saved;
  limited.rlim_cur = 6000;
  std::string error;
  {
    VideoWriter v(out, {.width = 128, .height = 128, .fps = 10.0});
    setrlimit(RLIMIT_FSIZE, &limited);
    for (int t = 0; t < 40; ++t) v.write(gradient_frame(128, 128, t * 7));
    try {
      v.finish();
    } catch (const Error& e) {
      error = e.what();
    }
  }
  setrlimit(RLIMIT_FSIZE, &saved);
  sigaction(SIGXFSZ, &old_action, nullptr);
  EXPECT_NE(error.find("clip.mp4: the file came out truncated"), std::string::npos) << error;
  EXPECT_EQ(count_entries(dir), 0) << "a truncated video or its temporary was left";
}

TEST(Video, AbandonedWriterLeavesNothing) {
  const fs::path dir = test::scratch_dir();
  {
    VideoWriter v(dir / "gone.mp4", {.width = 32, .height = 32});
    v.write(gradient_frame(32, 32, 0));
  }
  EXPECT_EQ(count_entries(dir), 0);
}

TEST(Video, BadPathsAndFramesAreErrorsNamingTheFile) {
  const fs::path dir = test::scratch_dir();
  std::ofstream(dir / "file.txt") << "x";
  for (const fs::path& bad : {dir / "missing" / "a.mp4", dir / "file.txt" / "a.mp4", dir / "a.avi"}) {
    try {
      VideoWriter v(bad, {.width = 32, .height = 32});
      ADD_FAILURE() << "no error for " << bad;
    } catch (const Error& e) {
      EXPECT_NE(std::string(e.what()).find(bad.string()), std::string::npos) << e.what();
    }
  }
  EXPECT_THROW(VideoWriter(dir / "odd.mp4", {.width = 33, .height = 32}), Error);
  VideoWriter v(dir / "b.mp4", {.width = 32, .height = 32});
  EXPECT_THROW(v.write(gradient_frame(16, 16, 0)), Error);
  EXPECT_THROW(VideoWriter(dir / "empty.mp4", {.width = 32, .height = 32}).finish(), Error);
  EXPECT_FALSE(fs::exists(dir / "empty.mp4"));
}

}  // namespace
}  // namespace loom::envs
