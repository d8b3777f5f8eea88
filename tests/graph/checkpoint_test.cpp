// safetensors and checkpoints: round trip, and every kind of damage gives a clear loom::Error.
#include "graph/checkpoint.h"

#include <gtest/gtest.h>

#include <cstring>
#include <filesystem>
#include <fstream>

#include "common/hash.h"
#include "graph/safetensors.h"
#include "tests/test_util.h"

namespace loom::graph {
namespace {

namespace fs = std::filesystem;

struct Model {
  ParamStore params;
  Model() {
    auto& w = params.add("down_modules.0.0.blocks.0.block.0.weight", {4, 2, 5});
    auto& b = params.add("down_modules.0.0.blocks.0.block.0.bias", {4});
    for (std::int64_t i = 0; i < w.value.size(); ++i) w.value.data()[i] = 0.25f * static_cast<float>(i) - 3.0f;
    for (std::int64_t i = 0; i < b.value.size(); ++i) b.value.data()[i] = -1.5f * static_cast<float>(i);
  }
};

std::uint64_t hash_store(const ParamStore& s) {
  Hasher h;
  for (const auto& e : s) h.add(std::span<const float>(e.value.data(), static_cast<std::size_t>(e.value.size())));
  return h.digest();
}

std::string read_all(const fs::path& p) {
  std::ifstream in(p, std::ios::binary);
  return {std::istreambuf_iterator<char>(in), {}};
}

void expect_error(const fs::path& p, Checkpoint& ck, const std::string& needle) {
  try {
    load_checkpoint(p, ck);
    FAIL() << "expected an error containing '" << needle << "'";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find(needle), std::string::npos) << e.what();
  }
}

TEST(Checkpoint, RoundTripRestoresWeightsOptimizerEmaStepAndConfig) {
  const fs::path dir = test::scratch_dir();
  Model          m;
  AdamW          opt(m.params, {});
  std::vector<float> g1(40, 0.5f), g2(4, -0.25f);
  const std::vector<std::span<const float>> grads{g1, g2};
  opt.step(grads, SerialParallel{});
  Ema ema(m.params);
  ema.update(m.params, SerialParallel{});
  save_checkpoint(dir / "ck.safetensors", {&m.params, &opt, &ema, 123, R"({"lr": 1e-4})"});

  Model      m2;
  AdamW      opt2(m2.params, {});
  Ema        ema2(m2.params);
  m2.params.at("down_modules.0.0.blocks.0.block.0.bias").value.data()[0] = 99.0f;
  Checkpoint ck{&m2.params, &opt2, &ema2};
  load_checkpoint(dir / "ck.safetensors", ck);
  EXPECT_EQ(hash_store(m2.params), hash_store(m.params));
  EXPECT_EQ(hash_store(opt2.exp_avg()), hash_store(opt.exp_avg()));
  EXPECT_EQ(hash_store(opt2.exp_avg_sq()), hash_store(opt.exp_avg_sq()));
  EXPECT_EQ(hash_store(ema2.weights()), hash_store(ema.weights()));
  EXPECT_EQ(ck.step, 123);
  EXPECT_EQ(ck.config, R"({"lr": 1e-4})");
  EXPECT_EQ(opt2.steps(), 1);
  EXPECT_EQ(ema2.updates(), 1);
}

TEST(Checkpoint, DamagedFilesAreClearErrors) {
  const fs::path dir = test::scratch_dir();
  Model          m;
  save_checkpoint(dir / "ok.safetensors", {&m.params});
  const std::string good = read_all(dir / "ok.safetensors");
  auto write = [&](const std::string& name, const std::string& bytes) {
    std::ofstream(dir / name, std::ios::binary) << bytes;
    return dir / name;
  };
  Model      target;
  Checkpoint ck{&target.params};
  const std::uint64_t before = hash_store(target.params);

  expect_error(write("trunc.safetensors", good.substr(0, good.size() - 7)), ck, "truncated");
  expect_error(write("tiny.safetensors", good.substr(0, 5)), ck, "not a safetensors file");
  std::string big = good;
  const std::uint64_t huge = 1ull << 40;
  std::memcpy(big.data(), &huge, 8);
  expect_error(write("hdr.safetensors", big), ck, "header length");
  std::string badjson = good;
  badjson[8] = '!';
  expect_error(write("json.safetensors", badjson), ck, "not valid JSON");
  std::string f16 = good;
  f16.replace(f16.find("F32"), 3, "F16");
  expect_error(write("f16.safetensors", f16), ck, "dtype \"F16\"");
  expect_error(write("extra.safetensors", good + "abcd"), ck, "after the last tensor");
  expect_error(dir / "missing.safetensors", ck, "cannot open");
  EXPECT_EQ(hash_store(target.params), before) << "a failed load must not change the parameters";

  // a different model: shape mismatch, missing and unexpected tensors
  ParamStore other;
  other.add("down_modules.0.0.blocks.0.block.0.weight", {4, 3, 5});
  other.add("down_modules.0.0.blocks.0.block.0.bias", {4});
  Checkpoint cko{&other};
  expect_error(dir / "ok.safetensors", cko, "has shape [4, 2, 5], the model expects [4, 3, 5]");
  ParamStore more;
  more.add("down_modules.0.0.blocks.0.block.0.weight", {4, 2, 5});
  more.add("down_modules.0.0.blocks.0.block.0.bias", {4});
  more.add("final_conv.1.weight", {2, 4, 1});
  Checkpoint ckm{&more};
  expect_error(dir / "ok.safetensors", ckm, "lacks tensor 'final_conv.1.weight'");
  ParamStore fewer;
  fewer.add("down_modules.0.0.blocks.0.block.0.weight", {4, 2, 5});
  Checkpoint ckf{&fewer};
  expect_error(dir / "ok.safetensors", ckf, "unexpected tensor 'down_modules.0.0.blocks.0.block.0.bias'");
  AdamW      opt(target.params, {});
  Checkpoint cka{&target.params, &opt};
  expect_error(dir / "ok.safetensors", cka, "lacks tensor 'optimizer.exp_avg.");
}

// A safetensors file from its header text and data_bytes zero bytes of data.
fs::path raw_safetensors(const fs::path& path, const std::string& header, std::size_t data_bytes) {
  std::string   bytes(8, '\0');
  std::uint64_t n = header.size();
  std::memcpy(bytes.data(), &n, 8);
  bytes += header + std::string(data_bytes, '\0');
  std::ofstream(path, std::ios::binary) << bytes;
  return path;
}

std::string read_error(const fs::path& p) {
  try {
    read_safetensors(p);
  } catch (const Error& e) {
    return e.what();
  }
  return "no error";
}

// issue 29: element products that overflow int64 (signed overflow in Shape::numel), and one whose
// byte count wrapped to the 48 bytes present and passed the size check
TEST(Safetensors, ShapeOverflowIsAnErrorNamingTheTensor) {
  const fs::path dir = test::scratch_dir();
  const std::pair<const char*, std::size_t> cases[] = {
      {"[2097152, 2097152, 2097152]", 0}, {"[3037000500, 3037000500]", 0}, {"[4611686018427387916]", 48},
      {"[0, 4611686018427387904, 4611686018427387904]", 0}, {"[18446744073709551615]", 0}};
  int i = 0;
  for (const auto& [shape, bytes] : cases) {
    const std::string header = fmt::format(R"({{"big": {{"dtype": "F32", "shape": {}, "data_offsets": [0, {}]}}}})",
                                           shape, bytes);
    const std::string msg = read_error(raw_safetensors(dir / fmt::format("s{}.safetensors", i++), header, bytes));
    EXPECT_NE(msg.find("tensor 'big'"), std::string::npos) << shape << ": " << msg;
    EXPECT_NE(msg.find("more than 2^48 elements"), std::string::npos) << shape << ": " << msg;
  }
  Shape s{1 << 20, 1 << 20};
  EXPECT_THROW(s.push_back(1 << 20), Error);  // 2^60 elements
}

// issue 29: a header nested 100k levels deep overflowed the stack when an error message printed it
TEST(Safetensors, DeeplyNestedHeaderIsAnError) {
  const fs::path    dir  = test::scratch_dir();
  const std::string deep = std::string(100000, '[') + std::string(100000, ']');
  for (const std::string& header : {R"({"t": {"dtype": "F32", "shape": )" + deep + R"(, "data_offsets": [0, 4]}})",
                                    R"({"__metadata__": {"k": )" + deep + "}}"}) {
    const std::string msg = read_error(raw_safetensors(dir / "deep.safetensors", header, 4));
    EXPECT_NE(msg.find("nested deeper than 64 levels"), std::string::npos) << msg.substr(0, 300);
    EXPECT_LT(msg.size(), 400u);
  }
}

// issue 29: "1e3" was read as step 1 by evaluation; negative counters resumed training before step 0
TEST(Checkpoint, StepMetadataMustBeANonNegativeInteger) {
  const fs::path dir = test::scratch_dir();
  Model          m;
  for (const char* step : {"1e3", "-100", "12abc", "", "99999999999999999999"}) {
    write_safetensors(dir / "ck.safetensors",
                      {{"down_modules.0.0.blocks.0.block.0.weight", {4, 2, 5}, std::vector<float>(40)},
                       {"down_modules.0.0.blocks.0.block.0.bias", {4}, std::vector<float>(4)}},
                      {{"format", "loom-checkpoint-v1"}, {"step", step}, {"config", "{}"}});
    Checkpoint ck{&m.params};
    expect_error(dir / "ck.safetensors", ck, fmt::format("metadata 'step' = '{}' is not a non-negative integer", step));
  }
}

TEST(Checkpoint, WriteIsAtomic) {
  Model m;
  EXPECT_THROW(save_checkpoint(test::scratch_dir() / "no_such_dir" / "ck.safetensors", {&m.params}), Error);
  EXPECT_FALSE(fs::exists(test::scratch_dir() / "no_such_dir"));
}

TEST(Safetensors, HeaderIsStandardJsonWithOffsets) {
  const fs::path          dir = test::scratch_dir();
  const std::vector<float> a{1, 2, 3, 4, 5, 6}, b{7};
  write_safetensors(dir / "t.safetensors", {{"a", {2, 3}, a}, {"b", {1}, b}}, {{"k", "v"}});
  const std::string bytes = read_all(dir / "t.safetensors");
  std::uint64_t     n     = 0;
  std::memcpy(&n, bytes.data(), 8);
  EXPECT_EQ(n % 8, 0u);
  EXPECT_NE(bytes.find(R"("a":{"dtype":"F32","shape":[2,3],"data_offsets":[0,24]})"), std::string::npos);
  EXPECT_NE(bytes.find(R"("b":{"dtype":"F32","shape":[1],"data_offsets":[24,28]})"), std::string::npos);
  const SafetensorsFile f = read_safetensors(dir / "t.safetensors");
  ASSERT_NE(f.find("a"), nullptr);
  EXPECT_EQ(f.find("a")->data[5], 6.0f);
  EXPECT_EQ(f.find("b")->data[0], 7.0f);
  EXPECT_EQ(f.metadata.at("k"), "v");
}

}  // namespace
}  // namespace loom::graph
