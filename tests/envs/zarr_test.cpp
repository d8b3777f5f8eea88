#include "envs/dataset/zarr.h"

#include <gtest/gtest.h>

#include <fstream>

#include "common/error.h"
#include "common/shared_data.h"
#include "tests/test_util.h"

namespace loom::envs {
namespace {

namespace fs = std::filesystem;

fs::path pusht_zarr() { return shared_path("data/pusht/pusht_cchi_v7_replay.zarr"); }

TEST(Zarr, ReadsThePushTDatasetShapes) {
  const auto state = ZarrArray::open(pusht_zarr() / "data/state");
  EXPECT_EQ(state.shape(), (std::vector<std::int64_t>{25650, 5}));
  const auto ends = ZarrArray::open(pusht_zarr() / "meta/episode_ends").read_i64();
  ASSERT_EQ(ends.size(), 206u);
  EXPECT_EQ(ends[0], 161);
  EXPECT_EQ(ends[1], 279);
  EXPECT_EQ(ends[2], 420);
  EXPECT_EQ(ends.back(), 25650);
  const auto action = ZarrArray::open(pusht_zarr() / "data/action").read_f32();
  ASSERT_EQ(action.size(), 25650u * 2);
  // Actions are integer mouse pixels in x 12..511, y 25..511 (reference section 2.2).
  float lo[2] = {1e9f, 1e9f}, hi[2] = {-1e9f, -1e9f};
  for (std::size_t i = 0; i < action.size(); ++i) {
    EXPECT_EQ(action[i], std::round(action[i]));
    lo[i % 2] = std::min(lo[i % 2], action[i]);
    hi[i % 2] = std::max(hi[i % 2], action[i]);
  }
  EXPECT_EQ(lo[0], 12);
  EXPECT_EQ(lo[1], 25);
  EXPECT_EQ(hi[0], 511);
  EXPECT_EQ(hi[1], 511);
}

TEST(Zarr, RowRangesAcrossChunkBoundariesMatchWholeRead) {
  const auto kp  = ZarrArray::open(pusht_zarr() / "data/keypoint");
  const auto all = kp.read_f32();
  std::vector<float> part(static_cast<std::size_t>(200) * kp.row_elements());
  kp.read_rows(100, 300, std::as_writable_bytes(std::span(part)));
  for (std::size_t i = 0; i < part.size(); ++i) ASSERT_EQ(part[i], all[100 * 18 + i]) << i;
}

TEST(Zarr, CorruptChunkIsAnErrorNamingTheChunk) {
  const auto dir = test::scratch_dir() / "arr";
  fs::create_directories(dir);
  fs::copy_file(pusht_zarr() / "data/state/.zarray", dir / ".zarray");
  fs::copy_file(pusht_zarr() / "data/state/0.0", dir / "0.0");
  // Truncate chunk 0 and drop chunk 1.
  fs::resize_file(dir / "0.0", fs::file_size(dir / "0.0") / 2);
  const auto arr = ZarrArray::open(dir);
  std::vector<float> out(5 * 10);
  try {
    arr.read_rows(0, 10, std::as_writable_bytes(std::span(out)));
    FAIL() << "expected an error";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("0.0"), std::string::npos) << e.what();
  }
  try {
    arr.read_rows(200, 210, std::as_writable_bytes(std::span(out)));
    FAIL() << "expected an error";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("1.0"), std::string::npos) << e.what();
  }
}

TEST(Zarr, BadMetadataNamesTheField) {
  const auto dir = test::scratch_dir() / "arr";
  fs::create_directories(dir);
  std::ofstream(dir / ".zarray") << R"({"zarr_format": 2, "shape": [10, 2], "chunks": [5, 2],
      "dtype": "<f4", "order": "F", "filters": null, "compressor": {"id": "blosc"}})";
  try {
    ZarrArray::open(dir);
    FAIL();
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("'order'"), std::string::npos) << e.what();
  }
  std::ofstream(dir / ".zarray") << "{not json";
  EXPECT_THROW(ZarrArray::open(dir), Error);
  EXPECT_THROW(ZarrArray::open(dir / "missing"), Error);
}

// Found by tests/fuzz/zarr_fuzz: "dtype": "<f+" threw std::invalid_argument out of std::stoi (exit 3
// from `loom import`); the item size, the dimensions and the sizes they multiply to were unchecked.
TEST(Zarr, MalformedDtypesAndShapesAreErrorsBeforeAnySizeIsComputed) {
  const auto dir = test::scratch_dir() / "arr";
  fs::create_directories(dir);
  auto zarray = [&](const std::string& dtype, const std::string& shape, const std::string& chunks) {
    std::ofstream(dir / ".zarray") << R"({"zarr_format": 2, "shape": )" << shape << R"(, "chunks": )" << chunks
                                   << R"(, "dtype": ")" << dtype
                                   << R"(", "order": "C", "filters": null, "compressor": {"id": "blosc"}})";
  };
  auto expect_error = [&](const std::string& needle) {
    try {
      ZarrArray::open(dir);
      ADD_FAILURE() << "no error; expected one mentioning " << needle;
    } catch (const Error& e) {
      EXPECT_NE(std::string(e.what()).find(needle), std::string::npos) << e.what();
    }
  };
  for (const char* dtype : {"<f+", "<f99999999999", "<f0", "<f3", "<f-4", "<f", "<f44", "<4f", ">f4"}) {
    zarray(dtype, "[10, 2]", "[5, 2]");
    expect_error("'dtype'");
  }
  zarray("<f4", "[1099511627776, 1099511627776]", "[1, 1099511627776]");
  expect_error("2^48");
  zarray("<f4", "[0, 1099511627776, 1099511627776]", "[1, 1099511627776, 1099511627776]");
  expect_error("2^48");
  zarray("<f4", "[4, -2]", "[2, -2]");
  expect_error("dimensions must be >= 0");
  zarray("<f4", "[4294967296, 1]", "[4294967296, 1]");
  expect_error("exceeds Blosc");
  zarray("<f4", "[10, 2]", "[5, 2]");  // still fine
  EXPECT_EQ(ZarrArray::open(dir).item_size(), 4u);
}

// Found by tests/fuzz/zarr_fuzz: a .zarray (or a chunk) that is a directory threw std::ios_failure
// out of the read (exit 3 from `loom import`).
TEST(Zarr, DirectoriesWhereFilesBelongAreErrors) {
  const auto dir = test::scratch_dir() / "arr";
  fs::create_directories(dir / ".zarray");
  EXPECT_THROW(ZarrArray::open(dir), Error);
  fs::remove_all(dir);
  fs::create_directories(dir / "0");
  std::ofstream(dir / ".zarray") << R"({"zarr_format": 2, "shape": [4], "chunks": [4], "dtype": "<f4",
      "order": "C", "filters": null, "compressor": {"id": "blosc"}})";
  const auto a = ZarrArray::open(dir);
  try {
    (void)a.read_f32();
    ADD_FAILURE() << "no error for a chunk that is a directory";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("not a regular file"), std::string::npos) << e.what();
  }
}

}  // namespace
}  // namespace loom::envs
