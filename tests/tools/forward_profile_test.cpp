// `loom forward` against the committed PyTorch golden (tests/golden/unet_small.safetensors, a
// replica of DP's ConditionalUnet1D written by make_golden.py): weights and inputs are split out
// of it into separate files, the CLI's output must match torch's to 1e-4 relative; bad weights,
// inputs and configs fail with one line naming the key and the expected shape, and write nothing.
// `loom profile model` on a tiny U-Net: its tables parse and their numbers are consistent.
#include <gtest/gtest.h>

#include <cmath>
#include <cstring>
#include <fstream>
#include <sstream>

#include "graph/safetensors.h"
#include "tests/test_util.h"

namespace loom {
namespace {

namespace fs = std::filesystem;
using test::run_loom;
using test::scratch_dir;

struct Files {
  fs::path                     dir, config, weights, inputs, out;
  graph::SafetensorsFile       golden;
  std::vector<graph::SafeTensor> params, ins;
};

Files split_golden() {
  Files f;
  f.dir     = scratch_dir();
  f.golden  = graph::read_safetensors(fs::path(LOOM_GOLDEN_DIR) / "unet_small.safetensors");
  f.config  = f.dir / "config.json";
  f.weights = f.dir / "weights.safetensors";
  f.inputs  = f.dir / "inputs.safetensors";
  f.out     = f.dir / "out.safetensors";
  std::ofstream(f.config) << R"({"input_dim": 2, "global_cond_dim": 6, "diffusion_step_embed_dim": 16,
                                 "down_dims": [8, 16, 32], "kernel_size": 5, "n_groups": 8, "horizon": 16})";
  for (const graph::SafeTensor& st : f.golden.tensors) {
    if (st.name == "input.target") continue;  // the loss target of the gradient golden
    if (st.name.rfind("input.", 0) == 0) f.ins.push_back({st.name.substr(6), st.shape, st.data});
    else if (st.name.rfind("grad.", 0) != 0 && st.name != "output" && st.name != "loss") f.params.push_back(st);
  }
  graph::write_safetensors(f.weights, f.params, {});
  graph::write_safetensors(f.inputs, f.ins, {});
  return f;
}

std::vector<std::string> forward_args(const Files& f) {
  return {"forward", "--model", "cond_unet1d", "--config", f.config.string(), "--weights", f.weights.string(),
          "--inputs", f.inputs.string(), "--out", f.out.string()};
}

TEST(ForwardCommand, MatchesTorchGolden) {
  const Files f = split_golden();
  ASSERT_EQ(f.ins.size(), 3u);
  const auto r = run_loom(forward_args(f));
  ASSERT_EQ(r.exit_code, 0) << r.err;
  const graph::SafetensorsFile out  = graph::read_safetensors(f.out);
  const graph::SafeTensor*     got  = out.find("output");
  const graph::SafeTensor*     want = f.golden.find("output");
  ASSERT_NE(got, nullptr);
  ASSERT_EQ(got->shape, want->shape);
  float scale = 0;
  for (float v : want->data) scale = std::max(scale, std::fabs(v));
  for (std::size_t i = 0; i < want->data.size(); ++i) ASSERT_NEAR(got->data[i], want->data[i], 1e-4f * scale) << i;
}

// Rewrites one file with a change, runs, expects failure with `needle` in stderr and no output.
void expect_error(const std::string& what, Files f, const std::string& needle) {
  const auto r = run_loom(forward_args(f));
  EXPECT_EQ(r.exit_code, 1) << what;
  EXPECT_NE(r.err.find(needle), std::string::npos) << what << ": " << r.err;
  EXPECT_EQ(std::count(r.err.begin(), r.err.end(), '\n'), 1) << what << ": one line\n" << r.err;
  EXPECT_FALSE(fs::exists(f.out)) << what;
}

TEST(ForwardCommand, BadInputsNameTheKeyAndShape) {
  {
    Files f = split_golden();
    auto  p = f.params;
    p.erase(std::find_if(p.begin(), p.end(), [](const auto& t) { return t.name == "final_conv.1.weight"; }));
    graph::write_safetensors(f.weights, p, {});
    expect_error("missing weight", f, "missing 'final_conv.1.weight' (expected shape [2, 8, 1])");
  }
  {
    Files f = split_golden();
    auto  p = f.params;
    auto  it = std::find_if(p.begin(), p.end(), [](const auto& t) { return t.name == "mid_modules.0.blocks.0.block.0.bias"; });
    ASSERT_NE(it, p.end());
    it->shape = {static_cast<std::int64_t>(it->data.size()) / 2, 2};
    graph::write_safetensors(f.weights, p, {});
    expect_error("wrong weight shape", f, "'mid_modules.0.blocks.0.block.0.bias' has shape [16, 2]");
  }
  {
    Files f  = split_golden();
    auto  in = f.ins;
    in.erase(std::find_if(in.begin(), in.end(), [](const auto& t) { return t.name == "global_cond"; }));
    graph::write_safetensors(f.inputs, in, {});
    expect_error("missing input", f, "missing 'global_cond' (expected shape [2, 6])");
  }
  {
    Files f = split_golden();
    std::ofstream(f.config) << R"({"down_dims": [8, 16, 32], "global_cond_dim": 6, "diffusion_step_embed_dim": 16, "kernels": 5})";
    expect_error("unknown config key", f, "unknown field 'kernels'");
  }
  {
    Files f  = split_golden();
    auto  in = f.ins;
    in.push_back({"target", {2, 16, 2}, f.golden.find("input.target")->data});
    graph::write_safetensors(f.inputs, in, {});
    expect_error("extra input", f, "'target' is not an input of cond_unet1d");
  }
  {
    Files f  = split_golden();
    auto  a  = forward_args(f);
    a[2]     = "resnet99";
    const auto r = run_loom(a);
    EXPECT_EQ(r.exit_code, 1);
    EXPECT_NE(r.err.find("unknown model 'resnet99' (the zoo has: cond_unet1d, resnet18_gn, transformer_for_diffusion)"),
              std::string::npos) << r.err;
  }
}

// issue 29: each of these crashed (SIGFPE, SIGSEGV) or was silently accepted; now one line, exit 1
TEST(ForwardCommand, HostileConfigsAndInputsAreOneLineErrors) {
  const std::string unet = R"("global_cond_dim": 6, "diffusion_step_embed_dim": 16, "down_dims": [8, 16, 32], "horizon": 16)";
  const std::pair<std::string, std::string> configs[] = {
      {R"({"n_groups": 0, )" + unet + "}", "field 'n_groups' must be in [1, 16384], got 0"},          // was SIGFPE
      {R"({"input_dim": 2.5, )" + unet + "}", "field 'input_dim' has the wrong type (2.5; expected an integer)"},  // was 2
      {R"({"diffusion_step_embed_dim": 1073741824, "global_cond_dim": 6})", "must be in [2, 16384], got 1073741824"},
      {R"({"input_dim": 2, "input_dim": 3, )" + unet + "}", "duplicate key 'input_dim'"},            // was last-wins
      {R"({"input_dim": )" + std::string(100000, '[') + std::string(100000, ']') + "}",              // was SIGSEGV
       "nested deeper than 64 levels"}};
  for (const auto& [config, needle] : configs) {
    Files f = split_golden();
    std::ofstream(f.config) << config;
    expect_error(needle, f, needle);
  }
  {  // batch 0 divided by zero in conv1d (SIGFPE)
    Files f  = split_golden();
    auto  in = f.ins;
    for (auto& t : in) {
      t.shape[0] = 0;
      t.data     = {};
    }
    graph::write_safetensors(f.inputs, in, {});
    expect_error("batch 0", f, "has batch (dimension 0) 0, expected 1 to 65536");
  }
  {  // [2^62 + 12] over 48 bytes: the byte count wrapped past the size check, then became the batch
    Files             f      = split_golden();
    const std::string header = R"({"sample": {"dtype": "F32", "shape": [4611686018427387916], "data_offsets": [0, 48]}})";
    std::string       bytes(8, '\0');
    const std::uint64_t n = header.size();
    std::memcpy(bytes.data(), &n, 8);
    std::ofstream(f.inputs, std::ios::binary) << bytes << header << std::string(48, '\0');
    expect_error("overflowing shape", f, "tensor 'sample' has shape [4611686018427387916]: more than 2^48 elements");
  }
}

// the cells of one Markdown table row ("| a | b |" -> {" a ", " b "})
std::vector<std::string> cells_of(const std::string& line) {
  std::vector<std::string> cells;
  std::stringstream        ss(line);
  std::string              c;
  std::getline(ss, c, '|');
  while (std::getline(ss, c, '|')) cells.push_back(c);
  return cells;
}

// the cells of the first table row after a header line containing `header`
std::vector<std::string> row_after(const std::string& text, const std::string& header, int row = 0) {
  std::istringstream in(text.substr(text.find(header)));
  std::string        line;
  std::getline(in, line);  // header
  std::getline(in, line);  // |---|
  for (int i = 0; i <= row; ++i) std::getline(in, line);
  return cells_of(line);
}

// the cells of the first line that starts with `prefix` (empty if none)
std::vector<std::string> row_starting(const std::string& text, const std::string& prefix) {
  const std::size_t at = text.find("\n" + prefix);
  if (at == std::string::npos) return {};
  return cells_of(text.substr(at + 1, text.find('\n', at + 1) - at - 1));
}

TEST(ProfileModelCommand, TinyUnetTablesParse) {
  const auto r = run_loom({"profile", "model", "--model", "unet-small", "--down-dims", "8,16,32", "--batch", "4",
                           "--steps", "2", "--sample-batches", "1,3", "--ddpm-steps", "3", "--ddim-steps", "2",
                           "--threads", "2"});
  ASSERT_EQ(r.exit_code, 0) << r.err;
  const auto train = row_after(r.out, "| model | params |");
  ASSERT_GE(train.size(), 10u) << r.out;
  EXPECT_EQ(std::stoi(train[2]), 4);  // batch
  EXPECT_EQ(std::stoi(train[3]), 2);  // threads
  const double ms = std::stod(train[4]), sps = std::stod(train[5]);
  EXPECT_GT(ms, 0);
  EXPECT_NEAR(sps, 4 * 1000.0 / ms, 0.01 * sps + 0.1);
  EXPECT_GT(std::stod(train[6]), 0);  // GFLOP per step
  EXPECT_GT(std::stod(train[8]), 1);  // SGEMM peak

  // per-op shares sum to 100 % (ops + optimizer), and conv1d is listed with FLOPs
  std::istringstream in(r.out.substr(r.out.find("| op | ms/step |")));
  std::string        line;
  std::getline(in, line), std::getline(in, line);
  double share = 0;
  bool   conv  = false;
  while (std::getline(in, line) && line.rfind("|", 0) == 0) {
    const std::vector<std::string> c = cells_of(line);
    share += std::stod(c[2]);
    if (c[0] == " conv1d ") conv = std::stod(c[3]) > 0;
  }
  EXPECT_NEAR(share, 100.0, 1.0);
  EXPECT_TRUE(conv);

  const auto mem = row_after(r.out, "| planned arena MiB |");
  EXPECT_LT(std::stod(mem[0]), std::stod(mem[1]));  // reuse beats the naive sum
  EXPECT_GT(std::stod(mem[4]), 0);
  // 2 samplers x 2 batch sizes
  for (int i = 0; i < 4; ++i) {
    const auto s = row_after(r.out, "| sampler | steps |", i);
    ASSERT_EQ(s.size(), 5u) << r.out;
    EXPECT_EQ(std::stoi(s[2]), i < 2 ? 1 : 3);
    EXPECT_GT(std::stod(s[3]), 0);
  }
}

// The whole image model as the PyTorch peer trains it: its encoder's forward convolutions must
// cost what the peer's hooks count (../shared/peers/torch/results.md, "Models": 1.184 GFLOP per
// sample for the 2 images), and its parameters are the peer's ResNet (11,176,512) plus the U-Net.
TEST(ProfileModelCommand, ImageModelCountsThePeersEncoderFlops) {
  const auto r = run_loom({"profile", "model", "--model", "image-small", "--down-dims", "8,16,32", "--batch", "1",
                           "--steps", "1", "--sample-batches", "1", "--ddpm-steps", "2", "--ddim-steps", "1",
                           "--threads", "2"});
  ASSERT_EQ(r.exit_code, 0) << r.err;
  const auto train = row_after(r.out, "| model | params |");
  ASSERT_GE(train.size(), 10u) << r.out;
  const auto tiny = run_loom({"profile", "model", "--model", "unet-image-small", "--down-dims", "8,16,32", "--batch",
                              "1", "--steps", "1", "--sample-batches", "1", "--ddpm-steps", "1", "--ddim-steps", "1"});
  ASSERT_EQ(tiny.exit_code, 0) << tiny.err;
  const auto unet = row_after(tiny.out, "| model | params |");
  EXPECT_EQ(std::stoll(train[1]) - std::stoll(unet[1]), 11176512);
  const std::vector<std::string> c = row_starting(r.out, "| conv2d |");
  ASSERT_GE(c.size(), 4u) << r.out;
  EXPECT_NEAR(std::stod(c[3]), 1.184, 0.002);  // GFLOP/step at batch 1
  EXPECT_GE(row_after(r.out, "| sampler | steps |", 1).size(), 5u);
}

}  // namespace
}  // namespace loom
