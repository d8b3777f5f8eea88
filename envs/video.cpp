#include "envs/video.h"

#include <opencv2/core.hpp>
#include <opencv2/core/utils/logger.hpp>
#include <opencv2/imgproc.hpp>
#include <opencv2/videoio.hpp>

#include <fstream>

#include "common/atomic_file.h"
#include "common/error.h"

namespace loom::envs {

namespace fs = std::filesystem;

namespace {

// Whether the MP4 at `path` is whole: its top-level boxes tile the file exactly and include the
// ftyp, mdat and moov (the index, written last). OpenCV's writer reports no write errors, so a
// full disk otherwise gives a truncated video that looks finished.
bool mp4_complete(const fs::path& path) {
  std::ifstream in(path, std::ios::binary | std::ios::ate);
  if (!in) return false;
  const std::uint64_t size = static_cast<std::uint64_t>(in.tellg());
  std::uint64_t       at   = 0;
  bool                ftyp = false, mdat = false, moov = false;
  while (at < size) {
    unsigned char h[16];
    in.seekg(static_cast<std::streamoff>(at));
    if (size - at < 8 || !in.read(reinterpret_cast<char*>(h), 8)) return false;
    std::uint64_t box = (std::uint64_t{h[0]} << 24) | (std::uint64_t{h[1]} << 16) | (std::uint64_t{h[2]} << 8) | h[3];
    if (box == 1) {  // a 64-bit size follows the type
      if (size - at < 16 || !in.read(reinterpret_cast<char*>(h + 8), 8)) return false;
      box = 0;
      for (int i = 8; i < 16; ++i) box = (box << 8) | h[i];
    }
    if (box < 8 || box > size - at) return false;  // 0 ("to the end") is how an unfinished mdat looks
    const std::string type(reinterpret_cast<const char*>(h + 4), 4);
    ftyp |= type == "ftyp";
    mdat |= type == "mdat";
    moov |= type == "moov";
    at += box;
  }
  return ftyp && mdat && moov;
}

}  // namespace

struct VideoWriter::Impl {
  cv::VideoWriter writer;
  cv::Mat         bgr;
};

VideoWriter::VideoWriter(const fs::path& path, const VideoConfig& config)
    : impl_(std::make_unique<Impl>()), path_(path), config_(config) {
  if (path.extension() != ".mp4") fail("video {}: expected a .mp4 file name", path.string());
  if (config.width < 2 || config.height < 2 || config.width % 2 || config.height % 2)
    fail("video {}: frame size {}x{} must be even and at least 2 (H.264 4:2:0)", path.string(), config.width,
         config.height);
  if (!(config.fps > 0.0 && config.fps <= 1000.0)) fail("video {}: fps {} is outside (0, 1000]", path.string(), config.fps);
  const fs::path dir = path.parent_path().empty() ? fs::path(".") : path.parent_path();
  if (!fs::is_directory(dir)) fail("cannot write video {}: directory {} does not exist", path.string(), dir.string());
  if (::access(dir.c_str(), W_OK) != 0) fail("cannot write video {}: directory {} is not writable", path.string(), dir.string());
  if (fs::is_directory(path)) fail("cannot write video {}: it is a directory", path.string());

  tmp_ = temp_path_beside(path);  // keeps .mp4: FFMPEG picks the container from the name
  cv::utils::logging::setLogLevel(cv::utils::logging::LOG_LEVEL_SILENT);  // errors come back as loom::Error
  const int fourcc = cv::VideoWriter::fourcc('a', 'v', 'c', '1');
  impl_->writer.open(tmp_.string(), cv::CAP_FFMPEG, fourcc, config.fps, cv::Size(config.width, config.height), true);
  if (!impl_->writer.isOpened()) {
    std::error_code ec;
    fs::remove(tmp_, ec);
    fail("cannot write video {}: OpenCV's FFMPEG writer could not open an H.264 (avc1) encoder", path.string());
  }
}

VideoWriter::~VideoWriter() {
  if (finished_) return;
  impl_->writer.release();
  std::error_code ec;
  fs::remove(tmp_, ec);
}

void VideoWriter::write(std::span<const std::uint8_t> rgb) {
  LOOM_CHECK(!finished_, "write after finish on {}", path_.string());
  const std::size_t expect = static_cast<std::size_t>(config_.width) * static_cast<std::size_t>(config_.height) * 3;
  if (rgb.size() != expect)
    fail("video {}: frame {} holds {} bytes, expected {} ({}x{} RGB)", path_.string(), frames_, rgb.size(), expect,
         config_.width, config_.height);
  const cv::Mat frame(config_.height, config_.width, CV_8UC3, const_cast<std::uint8_t*>(rgb.data()));
  cv::cvtColor(frame, impl_->bgr, cv::COLOR_RGB2BGR);  // OpenCV writers take BGR
  impl_->writer.write(impl_->bgr);
  ++frames_;
}

void VideoWriter::finish() {
  LOOM_CHECK(!finished_, "finish called twice on {}", path_.string());
  if (frames_ == 0) fail("video {}: no frames to write", path_.string());
  impl_->writer.release();
  std::error_code ec;
  if (!fs::exists(tmp_) || fs::file_size(tmp_, ec) == 0)
    fail("cannot write video {}: the encoder produced no output", path_.string());
  if (!mp4_complete(tmp_))
    fail("cannot write video {}: the file came out truncated (disk full or a write error)", path_.string());
  commit_temp_file(tmp_, path_);
  finished_ = true;
}

}  // namespace loom::envs
