// ResNet-18-GN image encoder: DP state_dict keys, shapes and order (with the nets.0 / nets.1
// aliases and the pool's buffers), the parameter count, a PyTorch replica golden (forward and
// gradients), bit-identical results at 1 and 2 threads, and shape errors naming the block.
#include "models/vision/resnet18_gn.h"

#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

#include <cmath>
#include <fstream>

#include "common/hash.h"
#include "common/shared_data.h"
#include "graph/program.h"
#include "graph/safetensors.h"
#include "ops/ops.h"
#include "runtime/tbb_parallel.h"

namespace loom::models {
namespace {

using graph::Tensor;

// "name [d0, d1, ...]" per line, in file order
std::vector<std::pair<std::string, std::string>> dp_keys(const std::string& file) {
  std::ifstream                                     in(shared_path("reference/dp_keys/" + file));
  std::vector<std::pair<std::string, std::string>> keys;
  std::string                                       line;
  while (std::getline(in, line)) {
    if (line.empty()) continue;
    const auto sp = line.find(' ');
    keys.emplace_back(line.substr(0, sp), line.substr(sp + 1));
  }
  return keys;
}

TEST(ResNet18Gn, PushtEncoderIsDpStateDictKeyForKeyAndCountsParameters) {
  graph::Graph           g;
  const ResNet18GnConfig cfg = resnet18_gn_pusht();
  const Tensor           y   = resnet18_gn(graph::Scope(g) / "obs_nets" / "image", g.input("image", {2, 3, 84, 84}), cfg);
  EXPECT_EQ(y.shape(), (graph::Shape{2, 64}));
  EXPECT_EQ(g.param_count(), 11'197'088);  // pusht.md 3.3
  EXPECT_EQ(g.params().size(), 64u);       // + 3 pool buffers = the 67 distinct tensors of dp_keys/README.md

  std::vector<std::pair<std::string, std::string>> ours;
  for (const StateDictEntry& e : resnet18_gn_state_dict(g, "obs_nets.image", cfg)) {
    ours.emplace_back(e.key, e.shape.str());
    if (e.param.empty()) continue;
    const Tensor p = g.find(e.param);  // an alias names a real parameter of the same shape
    ASSERT_TRUE(p.valid()) << e.key;
    EXPECT_EQ(p.shape(), e.shape) << e.key;
  }
  EXPECT_EQ(ours, dp_keys("vision_encoder.txt"));  // every key and shape, in state_dict order
}

TEST(ResNet18Gn, BuffersAreRobomimics) {
  graph::Graph g;
  resnet18_gn(graph::Scope(g) / "enc", g.input("image", {1, 3, 84, 84}), resnet18_gn_pusht());
  for (const StateDictEntry& e : resnet18_gn_state_dict(g, "enc", resnet18_gn_pusht())) {
    if (!e.param.empty()) continue;
    if (e.key.ends_with("temperature")) {
      EXPECT_EQ(e.buffer, std::vector<float>{1.0f});
      continue;
    }
    ASSERT_EQ(e.buffer.size(), 9u) << e.key;
    // dp_keys/README.md: pos_x[h*3 + w] = (-1, 0, 1)[w], pos_y[h*3 + w] = (-1, 0, 1)[h]
    for (int h = 0; h < 3; ++h)
      for (int w = 0; w < 3; ++w) {
        const float v = e.buffer[static_cast<std::size_t>(h * 3 + w)];
        if (e.key.ends_with("pos_x")) {
          EXPECT_EQ(v, static_cast<float>(w - 1)) << h << "," << w;
        } else if (e.key.ends_with("pos_y")) {
          EXPECT_EQ(v, static_cast<float>(h - 1)) << h << "," << w;
        }
      }
  }
}

TEST(ResNet18Gn, PeerConfigAndSmallWidths) {
  graph::Graph g;
  const Tensor y = resnet18_gn(graph::Scope(g), g.input("image", {3, 3, 84, 84}), resnet18_gn_peer());
  EXPECT_EQ(y.shape(), (graph::Shape{3, 512}));       // global average pool, no Linear
  EXPECT_EQ(g.param_count(), 11'176'512);             // the trunk alone (pusht.md 3.3)
  graph::Graph     g2;
  ResNet18GnConfig cpu = resnet18_gn_pusht();
  cpu.width            = 32;
  cpu.image_h = cpu.image_w = 76;
  EXPECT_EQ(resnet18_gn(graph::Scope(g2), g2.input("image", {2, 3, 76, 76}), cpu).shape(), (graph::Shape{2, 64}));
  EXPECT_EQ(resnet18_gn_feature_size(cpu), (std::pair<std::int64_t, std::int64_t>{3, 3}));
}

TEST(ResNet18Gn, BadInputsNameTheModel) {
  graph::Graph g;
  try {
    resnet18_gn(graph::Scope(g) / "obs_nets" / "image", g.input("image", {2, 3, 96, 96}), resnet18_gn_pusht());
    FAIL() << "expected a graph error";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("image must be [B, 3, 84, 84]"), std::string::npos) << e.what();
    EXPECT_NE(std::string(e.what()).find("at obs_nets.image"), std::string::npos) << e.what();
  }
  ResNet18GnConfig bad = resnet18_gn_pusht();
  bad.width            = 24;
  EXPECT_THROW(resnet18_gn(graph::Scope(g), g.input("image2", {2, 3, 84, 84}), bad), Error);
}

// ---- the PyTorch replica golden (tests/golden/make_golden_vision.py) --------------------------

std::uint64_t fnv1a64(const std::string& s) {
  std::uint64_t h = 0xCBF29CE484222325ull;
  for (unsigned char c : s) h = (h ^ c) * 0x100000001B3ull;
  return h;
}

// the script's hashed_uniform: k / 2^23 - 1 for the top 24 bits k of splitmix64(fnv1a64(name) + i)
float hashed_uniform(std::uint64_t base, std::uint64_t i) {
  std::uint64_t z = base + i + 0x9E3779B97F4A7C15ull;
  z               = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
  z               = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
  z ^= z >> 31;
  return static_cast<float>(z >> 40) * 0x1p-23f - 1.0f;
}

struct Replica {
  graph::SafetensorsFile f;
  ResNet18GnConfig       cfg;
  graph::Graph           g;
  graph::ParamStore      ps;
  Tensor                 image, target, out, loss;
};

std::unique_ptr<Replica> replica() {
  auto r = std::make_unique<Replica>();
  r->f   = graph::read_safetensors(std::string(LOOM_GOLDEN_DIR) + "/resnet18_gn_small.safetensors");
  EXPECT_EQ(r->f.metadata.at("magic"), "loom-golden-v1") << "HINT: rerun tests/golden/make_golden_vision.py";
  const nlohmann::json c = nlohmann::json::parse(r->f.metadata.at("config"));
  r->cfg.width           = c["width"].get<int>();
  r->cfg.image_h         = c["image_h"].get<int>();
  r->cfg.image_w         = c["image_w"].get<int>();
  r->cfg.num_kp          = c["num_kp"].get<int>();
  r->cfg.feature_dim     = c["feature_dim"].get<int>();
  r->image               = r->g.input("image", r->f.find("input.image")->shape);
  r->target              = r->g.input("target", r->f.find("input.target")->shape);
  r->out                 = resnet18_gn(graph::Scope(r->g) / "obs_nets" / "image", r->image, r->cfg);
  r->loss                = ops::mse_loss(r->out, r->target);
  const nlohmann::json init = nlohmann::json::parse(r->f.metadata.at("init"));
  EXPECT_EQ(init.size(), r->g.params().size()) << "every torch parameter is a loom parameter";
  for (const Tensor& p : r->g.params()) {
    const std::string& name = p.node().name;
    EXPECT_TRUE(init.contains(name)) << name;
    if (!init.contains(name)) continue;
    const float         off = init[name][0].get<float>(), sc = init[name][1].get<float>();
    const std::uint64_t base = fnv1a64(name);
    auto&               e    = r->ps.add(name, p.shape());
    const std::span<float> v = e.value.span();
    for (std::size_t i = 0; i < v.size(); ++i) v[i] = off + hashed_uniform(base, i) * sc;
  }
  return r;
}

void feed(graph::Program& p, const Replica& r) {
  for (auto [name, t] : {std::pair{"input.image", r.image}, std::pair{"input.target", r.target}}) {
    const auto src = r.f.find(name)->data;
    std::copy(src.begin(), src.end(), p.input(t).begin());
  }
}

TEST(ResNet18Gn, ForwardMatchesTorchReplicaGolden) {
  auto           r = replica();
  graph::Program p(r->g, {r->out, r->loss}, r->ps);
  feed(p, *r);
  const auto want  = r->f.find("output")->data;
  float      scale = 0.0f;
  for (float v : want) scale = std::max(scale, std::fabs(v));
  for (bool reference : {false, true}) {
    p.run(graph::SerialParallel{}, reference);
    const auto got = p.value(r->out);
    ASSERT_EQ(got.size(), want.size());
    for (std::size_t i = 0; i < want.size(); ++i)
      ASSERT_NEAR(got[i], want[i], 1e-4f * scale) << (reference ? "reference" : "fast") << " kernels, element " << i;
    EXPECT_NEAR(p.value(r->loss)[0], r->f.find("loss")->data[0], 1e-4f * r->f.find("loss")->data[0]);
  }
}

TEST(ResNet18Gn, GradientsMatchTorchReplicaGolden) {
  auto                     r = replica();
  std::vector<Tensor>      wrt{r->image};
  std::vector<std::string> names{"input.image"};
  for (const graph::SafeTensor& st : r->f.tensors)
    if (st.name.rfind("grad.obs_nets.", 0) == 0) {
      names.push_back(st.name.substr(5));
      wrt.push_back(r->g.find(names.back()));
      ASSERT_TRUE(wrt.back().valid()) << names.back();
    }
  ASSERT_GE(wrt.size(), 8u);
  const auto          grads = ops::gradients(r->loss, wrt);
  runtime::TbbParallel two(2);
  graph::Program       p(r->g, grads, r->ps, {.workers = 2});
  feed(p, *r);
  p.run(two);
  // tolerance: relative to the tensor's largest gradient, floored at 1e-2 of the largest overall
  // (the keypoint conv's bias has a zero gradient up to rounding: the softmax ignores shifts)
  float all = 0.0f;
  for (const std::string& n : names)
    for (float v : r->f.find("grad." + n)->data) all = std::max(all, std::fabs(v));
  for (std::size_t k = 0; k < names.size(); ++k) {
    const auto want  = r->f.find("grad." + names[k])->data;
    const auto got   = p.value(grads[k]);
    float      scale = 1e-2f * all;
    for (float v : want) scale = std::max(scale, std::fabs(v));
    ASSERT_EQ(got.size(), want.size()) << names[k];
    for (std::size_t i = 0; i < want.size(); ++i) ASSERT_NEAR(got[i], want[i], 2e-4f * scale) << "d loss / d " << names[k] << " element " << i;
  }
}

TEST(ResNet18Gn, TrainingGradientsAreBitIdenticalAtOneAndTwoThreads) {
  graph::Graph     g;
  ResNet18GnConfig cfg = resnet18_gn_pusht();
  cfg.width            = 16;
  cfg.image_h = cfg.image_w = 40;
  const Tensor image = g.input("image", {5, 3, 40, 40}), target = g.input("target", {5, 64});
  const Tensor loss  = ops::mse_loss(resnet18_gn(graph::Scope(g), image, cfg), target);
  auto         outs  = ops::gradients(loss, g.params());
  outs.push_back(loss);
  graph::ParamStore ps;
  ps.init_from(g, 42);
  graph::Program p(g, outs, ps, {.workers = 2});
  for (auto [t, seed] : {std::pair{image, 1u}, std::pair{target, 2u}}) {
    auto v = p.input(t);
    for (std::size_t i = 0; i < v.size(); ++i) v[i] = std::sin(0.37f * static_cast<float>(i) + static_cast<float>(seed));
  }
  std::uint64_t digest[2];
  for (int threads : {1, 2}) {
    runtime::TbbParallel par(threads);
    p.run(par);
    Hasher h;
    for (const Tensor& t : outs) h.add(p.value(t));
    digest[threads - 1] = h.digest();
  }
  EXPECT_EQ(digest[0], digest[1]) << "gradients depend on the thread count";
}

}  // namespace
}  // namespace loom::models
