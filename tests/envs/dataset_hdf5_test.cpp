// loom's HDF5 dataset format: write -> read round trips (bitwise), attributes, subsets, atomic
// writes, and the errors a reader gives for bad files.
#include "envs/dataset/hdf5_dataset.h"

#include <gtest/gtest.h>
#include <hdf5.h>
#include <sys/resource.h>
#include <zlib.h>

#include <chrono>
#include <cmath>
#include <cstring>
#include <fstream>
#include <limits>
#include <thread>

#include "common/error.h"
#include "common/hash.h"
#include "envs/dataset/hdf5_util.h"
#include "envs/dataset/subsets.h"
#include "tests/test_util.h"

namespace loom::envs {
namespace {

namespace fs = std::filesystem;

// An episode with awkward float values (-0.0, NaN with payload, inf, denormal) and a byte image.
Episode make_episode(int index, std::int64_t steps) {
  Episode e;
  e.seed = 1000 + index;
  std::vector<float> actions(static_cast<std::size_t>(steps) * 2),
      state(static_cast<std::size_t>(steps) * 5), rewards(static_cast<std::size_t>(steps));
  for (std::size_t i = 0; i < actions.size(); ++i)
    actions[i] = static_cast<float>(index * 100 + i) * 0.37f;
  for (std::size_t i = 0; i < state.size(); ++i) state[i] = std::sin(static_cast<float>(i + index));
  std::uint32_t nan_bits = 0x7fc01234u;
  std::memcpy(&state[0], &nan_bits, 4);
  state[1] = -0.0f;
  state[2] = std::numeric_limits<float>::infinity();
  state[3] = std::numeric_limits<float>::denorm_min();
  for (std::size_t i = 0; i < rewards.size(); ++i)
    rewards[i] = static_cast<float>(i) / static_cast<float>(steps);
  std::vector<std::uint8_t> img(static_cast<std::size_t>(steps) * 4 * 6 * 3);
  for (std::size_t i = 0; i < img.size(); ++i)
    img[i] = static_cast<std::uint8_t>((i * 7 + index) % 256);
  e.arrays["actions"]   = Array::f32({steps, 2}, std::move(actions));
  e.arrays["obs/state"] = Array::f32({steps, 5}, std::move(state));
  e.arrays["obs/img"]   = Array::u8({steps, 4, 6, 3}, std::move(img));
  e.arrays["rewards"]   = Array::f32({steps}, std::move(rewards));
  return e;
}

Dataset make_dataset() {
  Dataset d;
  d.info.task                = "unit";
  d.info.env_args            = R"({"a": 1, "text": "gr\u00fc\u00df"})";
  d.info.source              = R"({"made_by": "dataset_hdf5_test"})";
  const std::int64_t steps[] = {7, 1, 40};
  for (int i = 0; i < 3; ++i) {
    d.episodes.push_back(make_episode(i, steps[i]));
    d.names.push_back(demo_name(i));
  }
  d.subsets["pair"]  = {"demo_2", "demo_0"};
  d.subsets["none"]  = {};
  d.subsets["first"] = {"demo_0"};
  return d;
}

void expect_error(const std::function<void()>& f, const std::vector<std::string>& needles) {
  try {
    f();
    ADD_FAILURE() << "expected a loom::Error";
  } catch (const Error& e) {
    for (const auto& n : needles)
      EXPECT_NE(std::string(e.what()).find(n), std::string::npos) << e.what() << " lacks " << n;
  }
}

std::vector<std::string> files_in(const fs::path& dir) {
  std::vector<std::string> out;
  for (const auto& e : fs::directory_iterator(dir)) out.push_back(e.path().filename().string());
  return out;
}

TEST(Hdf5Dataset, RoundTripsArraysAttributesAndSubsetsBitwise) {
  const fs::path path = test::scratch_dir() / "d.h5";
  const Dataset  d    = make_dataset();
  // Tiny chunks so arrays span several chunks.
  write_dataset(path, d, {.deflate_level = 6, .shuffle = true, .chunk_bytes = 64});
  const auto r = DatasetReader::open(path);
  EXPECT_EQ(r.info().task, "unit");
  EXPECT_EQ(r.info().env_args, d.info.env_args);
  EXPECT_EQ(r.info().source, d.info.source);
  EXPECT_EQ(r.info().total, 48);
  EXPECT_EQ(r.info().num_demos, 3);
  EXPECT_EQ(r.info().format_version, kLoomFormatVersion);
  EXPECT_EQ(r.demos(), (std::vector<std::string>{"demo_0", "demo_1", "demo_2"}));
  EXPECT_EQ(r.subset_names(), (std::vector<std::string>{"first", "none", "pair"}));
  EXPECT_EQ(r.subset("pair"), (std::vector<std::string>{"demo_2", "demo_0"}));
  EXPECT_TRUE(r.subset("none").empty());
  EXPECT_EQ(r.keys("demo_1"),
            (std::vector<std::string>{"actions", "obs/img", "obs/state", "rewards"}));
  EXPECT_EQ(r.demo_info("demo_2").num_samples, 40);
  EXPECT_EQ(r.demo_info("demo_2").seed, 1002);

  const Dataset back = r.read_all();
  ASSERT_EQ(back.episodes.size(), 3u);
  for (int i = 0; i < 3; ++i) {
    EXPECT_EQ(back.episodes[i].seed, d.episodes[i].seed);
    ASSERT_EQ(back.episodes[i].arrays.size(), d.episodes[i].arrays.size());
    for (const auto& [key, a] : d.episodes[i].arrays)
      EXPECT_TRUE(back.episodes[i].at(key) == a) << i << " " << key;
  }
  EXPECT_EQ(back.episode_ends(), (std::vector<std::int64_t>{7, 8, 48}));
  EXPECT_EQ(back.subsets, d.subsets);

  // Subset and key selection.
  const Dataset pair = r.read_subset("pair", {"obs/img"});
  EXPECT_EQ(pair.names, (std::vector<std::string>{"demo_2", "demo_0"}));
  EXPECT_EQ(pair.episodes[0].arrays.size(), 1u);
  EXPECT_TRUE(pair.episodes[0].at("obs/img") == d.episodes[2].at("obs/img"));
  const Dataset picked = back.select({"demo_2", "demo_1"});
  EXPECT_EQ(picked.episode_ends(), (std::vector<std::int64_t>{40, 41}));
  EXPECT_EQ(picked.info.total, 41);
  EXPECT_THROW(back.select({"demo_7"}), Error);
  const Array all_actions = back.concat("actions");
  EXPECT_EQ(all_actions.shape(), (std::vector<std::int64_t>{48, 2}));
  EXPECT_EQ(all_actions.f32()[2 * 7], d.episodes[1].at("actions").f32()[0]);
}

std::uint64_t file_hash(const fs::path& p) {
  std::ifstream     in(p, std::ios::binary);
  std::vector<char> bytes((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  Hasher            h;
  h.add_bytes(bytes.data(), bytes.size());
  return h.digest();
}

TEST(Hdf5Dataset, SameContentGivesTheSameFileBytes) {
  // HDF5 stores object modification times unless told not to; loom's files are reproducible.
  const fs::path dir = test::scratch_dir();
  write_dataset(dir / "a.h5", make_dataset());
  std::this_thread::sleep_for(std::chrono::milliseconds(1100));  // a different second on the clock
  write_dataset(dir / "b.h5", make_dataset());
  EXPECT_EQ(fs::file_size(dir / "a.h5"), fs::file_size(dir / "b.h5"));
  EXPECT_EQ(file_hash(dir / "a.h5"), file_hash(dir / "b.h5"));
}

TEST(Hdf5Dataset, UncompressedWritesReadBackToo) {
  const fs::path path = test::scratch_dir() / "raw.h5";
  const Dataset  d    = make_dataset();
  write_dataset(path, d, {.deflate_level = 0});
  const Dataset back = DatasetReader::open(path).read_all();
  for (int i = 0; i < 3; ++i)
    for (const auto& [key, a] : d.episodes[i].arrays) EXPECT_TRUE(back.episodes[i].at(key) == a);
}

TEST(Hdf5Dataset, InconsistentDemosAreErrorsAndLeaveNoFile) {
  const fs::path dir        = test::scratch_dir();
  const fs::path path       = dir / "bad.h5";
  auto           write_with = [&](const std::function<void(Episode&)>& spoil) {
    Dataset d = make_dataset();
    spoil(d.episodes[1]);
    write_dataset(path, d);
  };
  expect_error([&] { write_with([](Episode& e) { e.arrays.erase("rewards"); }); },
               {"demo_1", "rewards"});
  expect_error(
      [&] {
        write_with([](Episode& e) {
          e.arrays["obs/img"] = Array::f32({1, 4, 6, 3}, std::vector<float>(72));
        });
      },
      {"demo_1/obs/img", "uint8", "float32"});
  expect_error(
      [&] {
        write_with([](Episode& e) {
          e.arrays["obs/state"] = Array::f32({1, 4}, std::vector<float>(4));
        });
      },
      {"demo_1/obs/state", "[L, 5]"});
  expect_error(
      [&] {
        write_with([](Episode& e) {
          e.arrays["obs/state"] = Array::f32({2, 5}, std::vector<float>(10));
        });
      },
      {"demo_1", "'obs/state' has 2 rows"});
  expect_error(
      [&] { write_with([](Episode& e) { e.arrays["obs/bad key"] = e.arrays["rewards"]; }); },
      {"bad array key"});
  expect_error([&] { write_with([](Episode& e) { e.arrays.erase("actions"); }); },
               {"demo_1", "actions"});
  EXPECT_TRUE(files_in(dir).empty()) << fmt::format("{}", fmt::join(files_in(dir), ", "));
}

TEST(Hdf5Dataset, FailedWriteLeavesTheOldFileUntouched) {
  const fs::path dir  = test::scratch_dir();
  const fs::path path = dir / "d.h5";
  write_dataset(path, make_dataset());
  const auto size = fs::file_size(path);
  expect_error(
      [&] {
        write_dataset(path, DatasetInfo{.task = "x"}, {}, [](DatasetWriter& w) {
          w.add_demo(make_episode(0, 3));
          fail("stopped mid-write");
        });
      },
      {"stopped mid-write"});
  expect_error(
      [&] {
        write_dataset(path, DatasetInfo{.task = "x"}, {},
                      [](DatasetWriter& w) { w.add_subset("s", {"demo_0"}); });
      },
      {"subset 's'", "demo_0", "not been added"});
  expect_error([&] { write_dataset(path, DatasetInfo{.task = "x"}, {}, [](DatasetWriter&) {}); },
               {"at least one demo"});
  expect_error(
      [&] {
        write_dataset(path, DatasetInfo{.task = "x", .env_args = "{oops"}, {},
                      [](DatasetWriter&) {});
      },
      {"env_args", "JSON"});
  EXPECT_EQ(files_in(dir), (std::vector<std::string>{"d.h5"}));
  EXPECT_EQ(fs::file_size(path), size);
  EXPECT_EQ(DatasetReader::open(path).info().num_demos, 3);
}

TEST(Hdf5Dataset, ReaderErrorsNameTheFileAndObject) {
  const fs::path dir = test::scratch_dir();
  expect_error([&] { DatasetReader::open(dir / "missing.h5"); }, {"missing.h5", "not found"});
  std::ofstream(dir / "text.h5") << "just some text, not HDF5\n";
  expect_error([&] { DatasetReader::open(dir / "text.h5"); }, {"text.h5", "not an HDF5 file"});

  // An HDF5 file from another tool.
  const fs::path other = dir / "other.h5";
  {
    const hid_t f = H5Fcreate(other.c_str(), H5F_ACC_TRUNC, H5P_DEFAULT, H5P_DEFAULT);
    H5Gclose(H5Gcreate2(f, "data", H5P_DEFAULT, H5P_DEFAULT, H5P_DEFAULT));
    H5Fclose(f);
  }
  expect_error([&] { DatasetReader::open(other); },
               {"other.h5", "not a loom dataset", "loom_format_version"});

  const fs::path good = dir / "good.h5";
  write_dataset(good, make_dataset());
  const auto r = DatasetReader::open(good);
  expect_error([&] { r.read_demo("demo_9"); }, {"good.h5", "no demo 'demo_9'"});
  expect_error([&] { r.read_demo("demo_0", {"obs/depth"}); },
               {"good.h5", "/data/demo_0/obs/depth", "not found"});
  expect_error([&] { r.subset("train"); }, {"good.h5", "no subset 'train'", "first, none, pair"});
}

// Edits a good file with the HDF5 C API, then checks the reader's complaint.
TEST(Hdf5Dataset, WrongDtypeShapeOrMissingAttributeAreNamed) {
  const fs::path path = test::scratch_dir() / "edit.h5";
  write_dataset(path, make_dataset());
  {
    const hid_t   f       = H5Fopen(path.c_str(), H5F_ACC_RDWR, H5P_DEFAULT);
    const hsize_t dims[2] = {7, 3};
    const hid_t   space   = H5Screate_simple(2, dims, nullptr);
    H5Dclose(H5Dcreate2(f, "/data/demo_0/obs/ints", H5T_STD_I32LE, space, H5P_DEFAULT, H5P_DEFAULT,
                        H5P_DEFAULT));
    const hsize_t dims2[2] = {8, 3};
    const hid_t   space2   = H5Screate_simple(2, dims2, nullptr);
    H5Dclose(H5Dcreate2(f, "/data/demo_0/obs/long", H5T_IEEE_F32LE, space2, H5P_DEFAULT,
                        H5P_DEFAULT, H5P_DEFAULT));
    H5Adelete_by_name(f, "/data/demo_1", "seed", H5P_DEFAULT);
    H5Adelete_by_name(f, "/data", "task", H5P_DEFAULT);
    H5Sclose(space);
    H5Sclose(space2);
    H5Fclose(f);
  }
  expect_error([&] { DatasetReader::open(path); },
               {"edit.h5", "attribute 'task' of /data is missing"});
  {
    const hid_t f    = H5Fopen(path.c_str(), H5F_ACC_RDWR, H5P_DEFAULT);
    const hid_t g    = H5Gopen2(f, "/data", H5P_DEFAULT);
    const hid_t type = H5Tcopy(H5T_C_S1);
    H5Tset_size(type, H5T_VARIABLE);
    const hid_t space = H5Screate(H5S_SCALAR);
    const hid_t a     = H5Acreate2(g, "task", type, space, H5P_DEFAULT, H5P_DEFAULT);
    const char* v     = "unit";
    H5Awrite(a, type, &v);
    H5Aclose(a);
    // A mask of variable-length strings (what h5py writes for a list of str) reads too.
    const hsize_t n[1]   = {2};
    const hid_t   mspace = H5Screate_simple(1, n, nullptr);
    const hid_t   ds =
        H5Dcreate2(f, "/mask/vlen", type, mspace, H5P_DEFAULT, H5P_DEFAULT, H5P_DEFAULT);
    const char* names[2] = {"demo_1", "demo_2"};
    H5Dwrite(ds, type, H5S_ALL, H5S_ALL, H5P_DEFAULT, names);
    H5Dclose(ds);
    H5Sclose(mspace);
    H5Sclose(space);
    H5Tclose(type);
    H5Gclose(g);
    H5Fclose(f);
  }
  const auto r = DatasetReader::open(path);
  EXPECT_EQ(r.info().task, "unit");
  EXPECT_EQ(r.subset("vlen"), (std::vector<std::string>{"demo_1", "demo_2"}));
  expect_error([&] { r.read_demo("demo_0", {"obs/ints"}); },
               {"edit.h5", "/data/demo_0/obs/ints", "int32", "float32 or uint8"});
  expect_error([&] { r.read_demo("demo_0", {"obs/long"}); },
               {"/data/demo_0/obs/long", "8 rows", "num_samples", "7"});
  expect_error([&] { r.read_demo("demo_1"); }, {"attribute 'seed' of /data/demo_1 is missing"});
  // Array::expect is what training uses to check what it reads.
  expect_error(
      [&] {
        r.read_demo("demo_0", {"obs/state"}).at("obs/state").expect(DType::f32, {20}, "obs/state");
      },
      {"obs/state", "expected float32 [L, 20]", "got float32 [7, 5]"});
}

TEST(Hdf5Dataset, MissingDemoGroupIsNamed) {
  const fs::path path = test::scratch_dir() / "gap.h5";
  write_dataset(path, make_dataset());
  {
    const hid_t f = H5Fopen(path.c_str(), H5F_ACC_RDWR, H5P_DEFAULT);
    H5Ldelete(f, "/data/demo_1", H5P_DEFAULT);
    H5Fclose(f);
  }
  expect_error([&] { DatasetReader::open(path); },
               {"gap.h5", "num_demos of /data is 3", "2 demo_<i> groups"});
  {
    const hid_t        f   = H5Fopen(path.c_str(), H5F_ACC_RDWR, H5P_DEFAULT);
    const hid_t        g   = H5Gopen2(f, "/data", H5P_DEFAULT);
    const hid_t        a   = H5Aopen(g, "num_demos", H5P_DEFAULT);
    const std::int64_t two = 2;
    ASSERT_GE(H5Awrite(a, H5T_NATIVE_INT64, &two), 0);
    H5Aclose(a);
    H5Gclose(g);
    H5Fclose(f);
  }
  expect_error([&] { DatasetReader::open(path); }, {"gap.h5", "group /data/demo_1 is missing"});
  expect_error([&] { write_dataset(path.parent_path(), make_dataset()); }, {"is a directory"});
}

// issue 29: a demo group holding a hard or soft link back to itself sent the key walk into an
// endless recursion (7 GB in 40 s); links other than hard ones, and groups reached twice, are errors
TEST(Hdf5Dataset, LinkCyclesAreErrorsNotEndlessWalks) {
  const fs::path path = test::scratch_dir() / "cycle.h5";
  write_dataset(path, make_dataset());
  {
    const hid_t f = H5Fopen(path.c_str(), H5F_ACC_RDWR, H5P_DEFAULT);
    ASSERT_GE(H5Lcreate_hard(f, "/data/demo_0", f, "/data/demo_0/obs/loop", H5P_DEFAULT, H5P_DEFAULT), 0);
    ASSERT_GE(H5Lcreate_soft("/data/demo_1", f, "/data/demo_1/back", H5P_DEFAULT, H5P_DEFAULT), 0);
    H5Fclose(f);
  }
  const auto r = DatasetReader::open(path);
  expect_error([&] { r.keys("demo_0"); }, {"cycle.h5", "/data/demo_0/obs/loop links to a group already seen"});
  expect_error([&] { r.read_demo("demo_1"); }, {"cycle.h5", "/data/demo_1/back is a soft link"});
  EXPECT_EQ(r.keys("demo_2").size(), 4u);  // the untouched demo still reads
}

// issue 29: 64 zero bytes in the global heap (where the variable-length string attributes live)
// sent libhdf5 into an endless loop inside H5Aread; the read is probed in a child process first
TEST(Hdf5Dataset, DamagedGlobalHeapIsAnErrorNotAHang) {
  const fs::path path = test::scratch_dir() / "heap.h5";
  write_dataset(path, make_dataset());
  std::string bytes = test::slurp(path);
  const auto  heap  = bytes.find("GCOL");
  ASSERT_NE(heap, std::string::npos);
  std::fill_n(bytes.begin() + static_cast<std::ptrdiff_t>(heap + 16), 64, '\0');  // the first object's header on
  std::ofstream(path, std::ios::binary | std::ios::trunc) << bytes;
  ::setenv("LOOM_HDF5_READ_TIMEOUT", "0.5", 1);
  const auto t0 = std::chrono::steady_clock::now();
  expect_error([&] { DatasetReader::open(path); }, {"heap.h5", "attribute 'task' of /data", "HDF5 did not finish within 0.5 s"});
  ::unsetenv("LOOM_HDF5_READ_TIMEOUT");
  EXPECT_LT(std::chrono::steady_clock::now() - t0, std::chrono::seconds(10));
}

// issue 29: a dataset declaring a huge shape with no data threw std::bad_alloc (exit 3)
TEST(Hdf5Dataset, HugeOrUnwrittenArraysAreErrorsBeforeAllocating) {
  const fs::path path = test::scratch_dir() / "huge.h5";
  write_dataset(path, make_dataset());
  {
    const hid_t f = H5Fopen(path.c_str(), H5F_ACC_RDWR, H5P_DEFAULT);
    for (const auto& [name, width] : {std::pair{"/data/demo_0/obs/huge", hsize_t{1} << 40}, std::pair{"/data/demo_0/obs/empty", hsize_t{1} << 20}}) {
      const hsize_t dims[2] = {7, width};
      const hid_t   space   = H5Screate_simple(2, dims, nullptr);
      const hid_t   dcpl    = H5Pcreate(H5P_DATASET_CREATE);
      const hsize_t chunk[2] = {1, 1024};
      H5Pset_chunk(dcpl, 2, chunk);
      H5Dclose(H5Dcreate2(f, name, H5T_IEEE_F32LE, space, H5P_DEFAULT, dcpl, H5P_DEFAULT));
      H5Pclose(dcpl);
      H5Sclose(space);
    }
    H5Fclose(f);
  }
  const auto r = DatasetReader::open(path);
  expect_error([&] { r.read_demo("demo_0", {"obs/huge"}); }, {"huge.h5", "/data/demo_0/obs/huge has shape 7 x 1099511627776",
                                                              "more than the 64 GB"});
  expect_error([&] { r.read_demo("demo_0", {"obs/empty"}); }, {"/data/demo_0/obs/empty", "no data written"});
}

// A dataset under /data/demo_0 (7 rows, like the demo) made by hand with the HDF5 API: `dcpl`
// sets its layout and filters, `write` fills it.
template <class Write>
void add_raw_dataset(const fs::path& path, const char* name, hid_t file_type, std::vector<hsize_t> dims, hid_t dcpl,
                     Write&& write) {
  const hid_t f     = H5Fopen(path.c_str(), H5F_ACC_RDWR, H5P_DEFAULT);
  const hid_t space = H5Screate_simple(static_cast<int>(dims.size()), dims.data(), nullptr);
  const hid_t ds    = H5Dcreate2(f, name, file_type, space, H5P_DEFAULT, dcpl, H5P_DEFAULT);
  ASSERT_GE(ds, 0) << name;
  write(ds);
  H5Dclose(ds);
  H5Sclose(space);
  H5Pclose(dcpl);
  H5Fclose(f);
}
hid_t chunked(std::vector<hsize_t> chunk, bool deflate) {
  const hid_t dcpl = H5Pcreate(H5P_DATASET_CREATE);
  H5Pset_chunk(dcpl, static_cast<int>(chunk.size()), chunk.data());
  if (deflate) {
    H5Pset_shuffle(dcpl);
    H5Pset_deflate(dcpl, 4);
  }
  return dcpl;
}

// issue 29 (fuzzing): HDF5 1.10 copies a chunk by the dataset's chunk size, not by what the chunk
// holds, so a damaged file (here an unfiltered chunk of 113 bytes where the shape needs 140, as a
// lost filter message leaves it) made H5Dread read past its buffer. The reader decodes chunks
// itself and checks each one's size, and that the chunks tile the dataset.
TEST(Hdf5Dataset, ChunksThatDoNotHoldTheirShapeAreErrorsNotOverreads) {
  const fs::path path = test::scratch_dir() / "chunks.h5";
  write_dataset(path, make_dataset());
  std::vector<std::byte> junk(140, std::byte{0x41});
  add_raw_dataset(path, "/data/demo_0/obs/short", H5T_IEEE_F32LE, {7, 5}, chunked({7, 5}, false), [&](hid_t ds) {
    const hsize_t at[2] = {0, 0};
    ASSERT_GE(H5Dwrite_chunk(ds, H5P_DEFAULT, 0, at, 113, junk.data()), 0);
  });
  add_raw_dataset(path, "/data/demo_0/obs/short_deflated", H5T_IEEE_F32LE, {7, 5}, chunked({7, 5}, true), [&](hid_t ds) {
    std::vector<Bytef> z(256);
    uLongf             n = z.size();
    ASSERT_EQ(compress2(z.data(), &n, reinterpret_cast<const Bytef*>(junk.data()), 100, 4), Z_OK);
    const hsize_t at[2] = {0, 0};
    ASSERT_GE(H5Dwrite_chunk(ds, H5P_DEFAULT, 0, at, n, z.data()), 0);
  });
  add_raw_dataset(path, "/data/demo_0/obs/gap", H5T_IEEE_F32LE, {7, 5}, chunked({4, 5}, false), [&](hid_t ds) {
    const hsize_t at[2] = {0, 0};
    ASSERT_GE(H5Dwrite_chunk(ds, H5P_DEFAULT, 0, at, 80, junk.data()), 0);  // the second chunk never written
  });
  add_raw_dataset(path, "/data/demo_0/obs/checksummed", H5T_IEEE_F32LE, {7, 5}, [] {
    const hid_t dcpl = chunked({7, 5}, false);
    H5Pset_fletcher32(dcpl);
    return dcpl;
  }(), [&](hid_t ds) { ASSERT_GE(H5Dwrite(ds, H5T_NATIVE_UINT8, H5S_ALL, H5S_ALL, H5P_DEFAULT, junk.data()), 0); });
  const auto r = DatasetReader::open(path);
  expect_error([&] { r.read_demo("demo_0", {"obs/short"}); },
               {"chunks.h5", "/data/demo_0/obs/short", "holds 113 bytes", "7 x 5 needs 140"});
  expect_error([&] { r.read_demo("demo_0", {"obs/short_deflated"}); },
               {"/data/demo_0/obs/short_deflated", "does not inflate to its 140 bytes"});
  expect_error([&] { r.read_demo("demo_0", {"obs/gap"}); }, {"/data/demo_0/obs/gap", "1 chunks stored", "needs 2"});
  expect_error([&] { r.read_demo("demo_0", {"obs/checksummed"}); },
               {"/data/demo_0/obs/checksummed", "HDF5 filter 3", "shuffle and deflate only"});
  EXPECT_EQ(r.read_demo("demo_0", {"obs/state"}).at("obs/state").f32().size(), 35u);  // the demo's own arrays still read
}

// The reader's own chunk decoding against HDF5's: partial edge chunks, shuffle + deflate, another
// byte order, and the compact and contiguous layouts read the values that were written.
TEST(Hdf5Dataset, EveryLayoutAndByteOrderReadsWhatWasWritten) {
  const fs::path path = test::scratch_dir() / "layouts.h5";
  write_dataset(path, make_dataset());
  std::vector<float> values(7 * 5 * 3);
  for (std::size_t i = 0; i < values.size(); ++i) values[i] = static_cast<float>(i) * 0.25f - 3.0f;
  const auto write_values = [&](hid_t ds) {
    ASSERT_GE(H5Dwrite(ds, H5T_NATIVE_FLOAT, H5S_ALL, H5S_ALL, H5P_DEFAULT, values.data()), 0);
  };
  const auto layout = [](H5D_layout_t l) {
    const hid_t dcpl = H5Pcreate(H5P_DATASET_CREATE);
    H5Pset_layout(dcpl, l);
    return dcpl;
  };
  add_raw_dataset(path, "/data/demo_0/obs/edges", H5T_IEEE_F32BE, {7, 5, 3}, chunked({3, 2, 2}, true), write_values);
  add_raw_dataset(path, "/data/demo_0/obs/edges_plain", H5T_IEEE_F32LE, {7, 5, 3}, chunked({4, 5, 2}, false), write_values);
  add_raw_dataset(path, "/data/demo_0/obs/compact", H5T_IEEE_F32LE, {7, 5, 3}, layout(H5D_COMPACT), write_values);
  add_raw_dataset(path, "/data/demo_0/obs/contiguous", H5T_IEEE_F32BE, {7, 5, 3}, layout(H5D_CONTIGUOUS), write_values);
  const auto r = DatasetReader::open(path);
  for (const char* key : {"obs/edges", "obs/edges_plain", "obs/compact", "obs/contiguous"}) {
    const Episode e   = r.read_demo("demo_0", {key});
    const auto    got = e.at(key).f32();
    EXPECT_TRUE(std::equal(got.begin(), got.end(), values.begin(), values.end())) << key;
  }
}

// issue 29 (fuzzing): a damaged global heap declaring a 4 GB `source` string made libhdf5 allocate
// 4 GB inside the read guard's child, and the parent then read it again itself (another 4 GB).
// The child now runs under an address-space cap and sends its strings or its error back: the
// error comes from the child, and neither process comes near the declared size.
TEST(Hdf5Dataset, ADamagedStringLengthIsAnErrorWithoutAllocatingIt) {
#if defined(__SANITIZE_ADDRESS__)
  GTEST_SKIP() << "ASan reserves terabytes of address space: the child's cap is for real builds only";
#endif
  const fs::path path = fs::path(LOOM_SOURCE_DIR) / "tests/fuzz/regressions/hdf5_dataset/vlen_attribute_declares_4gb";
  ::setenv("LOOM_HDF5_READ_TIMEOUT", "120", 1);  // the cap, not the clock, ends the read
  expect_error([&] { DatasetReader::open(path); },
               {"vlen_attribute_declares_4gb", "attribute 'source' of /data", "memory allocation failed"});
  ::unsetenv("LOOM_HDF5_READ_TIMEOUT");
  rusage self{}, children{};
  getrusage(RUSAGE_SELF, &self);
  getrusage(RUSAGE_CHILDREN, &children);
  EXPECT_LT(self.ru_maxrss, 1L << 20) << "KB: the parent read the string itself";
  EXPECT_LT(children.ru_maxrss, 2L << 20) << "KB: the child's read was not capped";
}

// The guarded read returns what the child read: many strings, one larger than a pipe's buffer.
TEST(Hdf5Dataset, StringsReadInTheChildArriveWhole) {
  std::vector<std::string> want = {"", "a", std::string(300000, 'x'), "gr\u00fc\u00df"};
  const auto got = h5::read_in_child([&] { return want; }, "f.h5", "test");
  EXPECT_EQ(got, want);
  expect_error([] { h5::read_in_child([]() -> std::vector<std::string> { fail("f.h5: inner failure"); }, "f.h5", "x"); },
               {"f.h5: inner failure"});
}

// issue 29 (fuzzing): a subset whose header declares 2^40 fixed-length names made the reader
// allocate their bytes (6 TB) before reading; the declared size is checked against what is stored.
TEST(Hdf5Dataset, ASubsetDeclaringMoreNamesThanItStoresIsAnError) {
  const fs::path path = test::scratch_dir() / "names.h5";
  write_dataset(path, make_dataset());
  {
    const hid_t   f       = H5Fopen(path.c_str(), H5F_ACC_RDWR, H5P_DEFAULT);
    const hsize_t dims[1] = {hsize_t{1} << 40};
    const hid_t   space   = H5Screate_simple(1, dims, nullptr);
    const hid_t   type    = H5Tcopy(H5T_C_S1);
    H5Tset_size(type, 6);
    const hid_t dcpl = H5Pcreate(H5P_DATASET_CREATE);
    const hsize_t chunk[1] = {1024};
    H5Pset_chunk(dcpl, 1, chunk);
    const hid_t mask = H5Gopen2(f, "/mask", H5P_DEFAULT);  // the dataset has subsets already
    H5Dclose(H5Dcreate2(mask, "huge", type, space, H5P_DEFAULT, dcpl, H5P_DEFAULT));
    H5Gclose(mask);
    H5Pclose(dcpl);
    H5Tclose(type);
    H5Sclose(space);
    H5Fclose(f);
  }
  expect_error([&] { DatasetReader::open(path).subset("huge"); },
               {"names.h5", "mask/huge declares 1099511627776 strings of 6 bytes but stores 0 bytes"});
}

TEST(Hdf5Dataset, TruncatedFileIsAClearError) {
  const fs::path path = test::scratch_dir() / "cut.h5";
  write_dataset(path, make_dataset());
  fs::resize_file(path, fs::file_size(path) / 2);
  expect_error([&] { DatasetReader::open(path).read_all(); }, {"cut.h5", "truncated"});
}

}  // namespace
}  // namespace loom::envs
