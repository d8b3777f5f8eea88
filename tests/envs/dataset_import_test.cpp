// `loom import`: the real PushT Zarr dataset round-trips bitwise through HDF5, the stored
// attributes and subsets, and bad input (synthetic Zarr stores written here with c-blosc) gives a
// one-line error naming the file or field and leaves no output file.
#include <blosc.h>
#include <gtest/gtest.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstring>
#include <fstream>
#include <nlohmann/json.hpp>
#include <set>

#include "common/error.h"
#include "common/shared_data.h"
#include "envs/dataset/hdf5_dataset.h"
#include "envs/dataset/subsets.h"
#include "envs/dataset/zarr.h"
#include "envs/dataset/zarr_import.h"
#include "tests/test_util.h"
#include "tests/zarr_writer.h"

namespace loom::envs {
namespace {

namespace fs = std::filesystem;

fs::path pusht_zarr() {
  return shared_path("data/pusht/pusht_cchi_v7_replay.zarr");
}

// Writes a Zarr v2 array as Diffusion Policy does (tests/zarr_writer.h).
void write_zarr(const fs::path& dir, const std::string& dtype, std::vector<std::int64_t> shape,
                std::int64_t chunk_rows, const void* data) {
  fs::create_directories(dir);
  for (const auto& [name, bytes] : test::zarr_array_files(dtype, std::move(shape), chunk_rows, data))
    std::ofstream(dir / name, std::ios::binary) << bytes;
}

// A small replay buffer: 9 steps in episodes [0,3) [3,5) [5,9), chunks of 4 rows.
struct TinyZarr {
  std::vector<float>        action, state, img;
  std::vector<std::int64_t> ends = {3, 5, 9};
  TinyZarr() {
    for (int i = 0; i < 18; ++i) action.push_back(static_cast<float>(10 + i));
    for (int i = 0; i < 45; ++i) state.push_back(static_cast<float>(i) * 0.25f - 3.0f);
    for (int i = 0; i < 9 * 12; ++i) img.push_back(static_cast<float>((i * 37) % 256));
  }
  void write(const fs::path& root) const {
    write_zarr(root / "data/action", "<f4", {9, 2}, 4, action.data());
    write_zarr(root / "data/state", "<f4", {9, 5}, 4, state.data());
    write_zarr(root / "data/img", "<f4", {9, 2, 2, 3}, 4, img.data());
    write_zarr(root / "meta/episode_ends", "<i8", {static_cast<std::int64_t>(ends.size())}, 8,
               ends.data());
  }
};

bool same_bits(const float* a, const float* b, std::size_t n) {
  return std::memcmp(a, b, n * sizeof(float)) == 0;
}

TEST(ZarrImport, RealPushTDatasetRoundTripsBitwise) {
  const fs::path out   = test::scratch_dir() / "pusht.h5";
  const auto     start = std::chrono::steady_clock::now();
  const auto     r     = test::run_loom({"import", pusht_zarr().string(), "--out", out.string()});
  ASSERT_EQ(r.exit_code, 0) << r.err;
  EXPECT_NE(r.err.find("206/206 episodes"), std::string::npos) << r.err;
  std::printf("import took %.1f s\n",
              std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count());

  const auto reader = DatasetReader::open(out);
  const auto ends   = ZarrArray::open(pusht_zarr() / "meta/episode_ends").read_i64();
  ASSERT_EQ(reader.demos().size(), ends.size());
  EXPECT_EQ(reader.info().task, "pusht");
  EXPECT_EQ(reader.info().num_demos, 206);
  EXPECT_EQ(reader.info().total, 25650);
  EXPECT_EQ(reader.info().format_version, kLoomFormatVersion);
  EXPECT_EQ(nlohmann::json::parse(reader.info().env_args).at("env_name"), "pusht");
  EXPECT_EQ(
      nlohmann::json::parse(reader.info().source).at("arrays").at("data/img").at("stored_dtype"),
      "uint8");

  // Subsets: the reference split (pusht.md 2.5) and the nested first-N subsets.
  EXPECT_EQ(reader.subset("valid"),
            (std::vector<std::string>{"demo_18", "demo_90", "demo_134", "demo_157"}));
  EXPECT_EQ(reader.subset("train").size(), 90u);
  EXPECT_EQ(reader.subset("train").front(), "demo_7");
  EXPECT_EQ(reader.subset("train").back(), "demo_203");
  EXPECT_EQ(reader.subset("train_all").size(), 202u);
  for (const auto n : kFirstNCounts)
    EXPECT_EQ(reader.subset(fmt::format("first_{}", n)), first_n_demos(reader.demos(), n));
  // `loom dataset --read` loads the training subset: 11,356 frames (pusht.md 2.5).
  const auto info = test::run_loom({"dataset", out.string(), "--read", "--subset", "train"});
  ASSERT_EQ(info.exit_code, 0) << info.err;
  const auto j = nlohmann::json::parse(info.out);
  EXPECT_EQ(j.at("num_demos"), 206);
  EXPECT_EQ(j.at("subsets").at("valid"), 4);
  EXPECT_EQ(j.at("arrays").at("obs/img").at("dtype"), "uint8");
  EXPECT_EQ(j.at("read").at("demos"), 90);
  EXPECT_EQ(j.at("read").at("samples"), 11356);

  // Every non-image array in full, bitwise, against an independent read of the Zarr store.
  const std::vector<std::pair<std::string, std::string>> arrays = {
      {"action", "actions"},
      {"state", "obs/state"},
      {"keypoint", "obs/keypoint"},
      {"n_contacts", "obs/n_contacts"}};
  const Dataset lowdim =
      reader.read_all({"actions", "obs/state", "obs/keypoint", "obs/n_contacts"});
  EXPECT_EQ(lowdim.episode_ends(), ends);
  for (std::size_t e = 0; e < ends.size(); ++e) {
    EXPECT_EQ(lowdim.episodes[e].seed, static_cast<std::int64_t>(e));
    EXPECT_EQ(reader.demo_info(demo_name(static_cast<std::int64_t>(e))).num_samples,
              ends[e] - (e ? ends[e - 1] : 0));
  }
  for (const auto& [name, key] : arrays) {
    const auto                zarr   = ZarrArray::open(pusht_zarr() / "data" / name);
    const auto                values = zarr.read_f32();
    const auto                joined = lowdim.concat(key);
    std::vector<std::int64_t> shape  = zarr.shape();
    EXPECT_EQ(joined.shape(), shape) << name;
    ASSERT_EQ(joined.f32().size(), values.size()) << name;
    EXPECT_TRUE(same_bits(joined.f32().data(), values.data(), values.size())) << name;
  }

  // Every image, bitwise: the uint8 pixels converted back equal the stored float32 values.
  const auto         img        = ZarrArray::open(pusht_zarr() / "data/img");
  const std::int64_t chunk_rows = img.chunks()[0];
  const std::size_t  row        = img.row_elements();
  ASSERT_EQ(row, 96u * 96u * 3u);
  std::vector<float> chunk;
  std::int64_t       cached = -1, mismatched_rows = 0;
  for (std::size_t e = 0; e < ends.size(); ++e) {
    const Array pixels =
        reader.read_demo(demo_name(static_cast<std::int64_t>(e)), {"obs/img"}).at("obs/img");
    ASSERT_EQ(pixels.dtype(), DType::u8);
    const std::uint8_t* u8    = pixels.u8().data();
    const std::int64_t  begin = e ? ends[e - 1] : 0;
    for (std::int64_t t = begin; t < ends[e]; ++t) {
      if (t / chunk_rows != cached) {
        cached                = t / chunk_rows;
        const std::int64_t hi = std::min(img.rows(), (cached + 1) * chunk_rows);
        chunk.resize(static_cast<std::size_t>(hi - cached * chunk_rows) * row);
        img.read_rows(cached * chunk_rows, hi, std::as_writable_bytes(std::span(chunk)));
      }
      const std::uint8_t* a    = u8 + (t - begin) * row;
      const float*        b    = chunk.data() + (t - cached * chunk_rows) * row;
      bool                same = true;
      // Same bits: for a byte value v (never NaN or -0.0), float(v) == b and b not -0.0.
      for (std::size_t i = 0; i < row; ++i)
        same &= static_cast<float>(a[i]) == b[i] && !std::signbit(b[i]);
      mismatched_rows += !same;
    }
  }
  EXPECT_EQ(mismatched_rows, 0);
  std::printf("import + full check took %.1f s\n",
              std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count());
}

TEST(ZarrImport, ImagesStayFloat32UnlessEveryValueIsAByte) {
  const fs::path dir = test::scratch_dir();
  for (const float spoiler : {0.5f, -0.0f, 256.0f}) {
    TinyZarr z;
    z.img[50] = spoiler;
    z.write(dir / "zarr");
    const auto stats = import_zarr(dir / "zarr", dir / "out.h5", {});
    EXPECT_EQ(stats.stored_dtype.at("data/img"), "float32") << spoiler;
    const Dataset d   = DatasetReader::open(dir / "out.h5").read_all();
    const Array   img = d.concat("obs/img");
    ASSERT_EQ(img.dtype(), DType::f32);
    EXPECT_TRUE(same_bits(img.f32().data(), z.img.data(), z.img.size())) << spoiler;
  }
  TinyZarr z;
  z.write(dir / "zarr");
  const auto stats = import_zarr(dir / "zarr", dir / "out.h5", {});
  EXPECT_EQ(stats.stored_dtype.at("data/img"), "uint8");
  EXPECT_EQ(stats.episodes, 3);
  const Dataset d = DatasetReader::open(dir / "out.h5").read_all();
  EXPECT_EQ(d.episode_ends(), z.ends);
  EXPECT_EQ(d.concat("obs/img").to_f32(), z.img);
  EXPECT_TRUE(same_bits(d.concat("actions").f32().data(), z.action.data(), z.action.size()));
  EXPECT_TRUE(same_bits(d.concat("obs/state").f32().data(), z.state.data(), z.state.size()));
  // Too few demos for a first_10 subset or for a split with 4 validation demos: what fits.
  EXPECT_EQ(d.subsets.at("valid").size(), 1u);
  EXPECT_EQ(d.subsets.count("first_10"), 0u);
}

struct BadCase {
  std::string                               name;
  std::function<void(const fs::path& zarr)> spoil;
  std::vector<std::string>                  needles;  // in the error line
};

TEST(ZarrImport, BadInputIsAOneLineErrorAndLeavesNoFile) {
  const fs::path dir       = test::scratch_dir();
  auto           set_shape = [](const fs::path& array, std::int64_t rows) {
    nlohmann::json meta = nlohmann::json::parse(std::ifstream(array / ".zarray"));
    meta["shape"][0]    = rows;
    std::ofstream(array / ".zarray") << meta.dump();
  };
  auto set_ends = [](const fs::path& zarr, std::vector<std::int64_t> ends) {
    fs::remove_all(zarr / "meta/episode_ends");
    write_zarr(zarr / "meta/episode_ends", "<i8", {static_cast<std::int64_t>(ends.size())}, 8,
               ends.data());
  };
  const std::vector<BadCase> cases = {
      {"missing dir", [](const fs::path& z) { fs::remove_all(z); }, {"zarr", "not found"}},
      {"no actions",
       [](const fs::path& z) { fs::remove_all(z / "data/action"); },
       {"data/action", "not found"}},
      {"truncated chunk",
       [](const fs::path& z) { fs::resize_file(z / "data/state/1.0", 20); },
       {"data/state/1.0"}},
      {"missing chunk",
       [](const fs::path& z) { fs::remove(z / "data/img/2.0.0.0"); },
       {"data/img/2.0.0.0"}},
      {"corrupt header",
       [](const fs::path& z) {
         std::fstream f(z / "data/action/0.0", std::ios::in | std::ios::out | std::ios::binary);
         f.seekp(4);
         f.write("\0\0\0\0\0\0\0\0", 8);
       },
       {"data/action/0.0"}},
      {"bad zarray",
       [](const fs::path& z) { std::ofstream(z / "data/state/.zarray") << "{not json"; },
       {"data/state/.zarray", "JSON"}},
      {"short array",
       [&](const fs::path& z) { set_shape(z / "data/state", 8); },
       {"data/state/.zarray", "8 rows", "9"}},
      {"not increasing",
       [&](const fs::path& z) {
         set_ends(z, {3, 3, 9});
       },
       {"meta/episode_ends", "episode_ends[1] = 3", "strictly increasing"}},
      {"not ending at rows",
       [&](const fs::path& z) {
         set_ends(z, {3, 5, 8});
       },
       {"meta/episode_ends", "last episode end is 8", "9 rows"}},
      {"no episode_ends",
       [](const fs::path& z) { fs::remove_all(z / "meta"); },
       {"meta/episode_ends/.zarray", "not found"}},
      {"float64",
       [](const fs::path& z) {
         const std::vector<double> v(9, 1.0);
         fs::remove_all(z / "data/state");
         write_zarr(z / "data/state", "<f8", {9, 1}, 4, v.data());
       },
       {"data/state/.zarray", "<f8", "not supported"}},
  };
  for (const auto& c : cases) {
    const fs::path zarr = dir / "zarr";
    const fs::path out  = dir / "out" / "x.h5";
    fs::remove_all(dir / "zarr");
    fs::remove_all(dir / "out");
    fs::create_directories(dir / "out");
    TinyZarr{}.write(zarr);
    c.spoil(zarr);
    const auto r = test::run_loom({"import", zarr.string(), "--out", out.string()});
    EXPECT_EQ(r.exit_code, 1) << c.name << ": " << r.err;
    // The error is the last line of stderr (progress lines come before it) and is one line.
    const std::string err = r.err.substr(0, r.err.size() - 1);
    const std::string last =
        err.substr(err.rfind('\n') == std::string::npos ? 0 : err.rfind('\n') + 1);
    EXPECT_EQ(last.rfind("loom: error: ", 0), 0u) << c.name << ": " << r.err;
    for (const auto& n : c.needles)
      EXPECT_NE(last.find(n), std::string::npos) << c.name << ": '" << last << "' lacks " << n;
    EXPECT_TRUE(fs::is_empty(dir / "out")) << c.name << ": output left behind";
  }
}

// issue 29: on a full disk (here a 4 KB file-size limit: writes past it fail with EFBIG) the
// error was printed, then HDF5's shutdown at exit crashed with SIGSEGV; its message held newlines
TEST(ZarrImport, FullDiskIsAOneLineErrorAndACleanExit) {
  const fs::path dir = test::scratch_dir();
  TinyZarr{}.write(dir / "zarr");
  fs::create_directories(dir / "out");
  const auto r = test::run_loom_with_file_limit({"import", (dir / "zarr").string(), "--out", (dir / "out/x.h5").string()},
                                                4096);
  EXPECT_EQ(r.exit_code, 1) << r.err;
  const std::string last = r.err.substr(r.err.rfind("loom: error: ") == std::string::npos ? 0 : r.err.rfind("loom: error: "));
  EXPECT_NE(last.find("File too large"), std::string::npos) << r.err;
  EXPECT_EQ(std::count(last.begin(), last.end(), '\n'), 1) << "one line: " << last;
  EXPECT_TRUE(fs::is_empty(dir / "out")) << "output or temporary left behind";
}

// issue 29, item 3: a write killed mid-way leaves ".<stem>.tmp.<pid>.<n>.h5"; the next write of
// the same file removes those whose process is gone, and nothing else
TEST(ZarrImport, StaleTemporariesOfTheOutputAreRemoved) {
  const fs::path dir = test::scratch_dir();
  TinyZarr{}.write(dir / "zarr");
  fs::create_directories(dir / "out");
  const std::string live = ".x.tmp." + std::to_string(::getpid()) + ".0.h5";  // this test process: alive
  for (const std::string& name : std::vector<std::string>{".x.tmp.999999999.0.h5", ".x.tmp.999999999.3.h5", live, ".y.tmp.999999999.0.h5",
                                 ".x.tmp.999999999.0.txt", "x.tmp.999999999.0.h5"})
    std::ofstream(dir / "out" / name) << "partial";
  const auto r = test::run_loom({"import", (dir / "zarr").string(), "--out", (dir / "out/x.h5").string()});
  ASSERT_EQ(r.exit_code, 0) << r.err;
  std::set<std::string> left;
  for (const auto& e : fs::directory_iterator(dir / "out")) left.insert(e.path().filename().string());
  EXPECT_EQ(left, (std::set<std::string>{"x.h5", live, ".y.tmp.999999999.0.h5", ".x.tmp.999999999.0.txt",
                                         "x.tmp.999999999.0.h5"}));
}

TEST(ZarrImport, CorruptChunkOfTheRealDatasetLeavesNoFile) {
  const fs::path dir = test::scratch_dir();
  fs::copy(pusht_zarr(), dir / "zarr", fs::copy_options::recursive);
  fs::resize_file(dir / "zarr/data/img/2.0.0.0", 1000);
  fs::create_directories(dir / "out");
  const auto r =
      test::run_loom({"import", (dir / "zarr").string(), "--out", (dir / "out/p.h5").string()});
  EXPECT_EQ(r.exit_code, 1);
  EXPECT_NE(r.err.find("loom: error: "), std::string::npos) << r.err;
  EXPECT_NE(r.err.find("data/img/2.0.0.0"), std::string::npos) << r.err;
  EXPECT_TRUE(fs::is_empty(dir / "out"));
}

TEST(ZarrImport, MissingOutputDirectoryIsAnError) {
  const fs::path dir = test::scratch_dir();
  TinyZarr{}.write(dir / "zarr");
  const auto r =
      test::run_loom({"import", (dir / "zarr").string(), "--out", (dir / "nodir/x.h5").string()});
  EXPECT_EQ(r.exit_code, 1);
  EXPECT_NE(r.err.find("nodir"), std::string::npos) << r.err;
}

}  // namespace
}  // namespace loom::envs
