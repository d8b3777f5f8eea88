// Every zoo model builds from its JSON config with the reference parameter count (pusht.md 3),
// rejects unknown config keys by name, and the image policy is DP's encoder + image U-Net.
#include <gtest/gtest.h>

#include "common/error.h"
#include "models/policy/obs_encoder.h"
#include "models/zoo.h"

namespace loom::models {
namespace {

std::int64_t zoo_params(const std::string& name, const nlohmann::json& cfg) {
  graph::Graph g;
  zoo_find(name).build(g, cfg, 1);
  return g.param_count();
}

TEST(Zoo, ReferenceConfigsHaveTheReferenceParameterCounts) {
  EXPECT_EQ(zoo_params("cond_unet1d", {{"input_dim", 2}, {"global_cond_dim", 40}, {"diffusion_step_embed_dim", 256},
                                       {"down_dims", {256, 512, 1024}}}),
            65783298);
  EXPECT_EQ(zoo_params("resnet18_gn", nlohmann::json::object()), 11197088);
  EXPECT_EQ(zoo_params("transformer_for_diffusion", nlohmann::json::object()), 8965122);
  EXPECT_EQ(zoo_params("resnet18_gn", {{"width", 32}, {"image_h", 96}, {"image_w", 96}}),
            zoo_params("resnet18_gn", {{"width", 32}}));  // the count does not depend on the input size
}

TEST(Zoo, UnknownKeysAndModelsAreNamed) {
  graph::Graph g;
  try {
    zoo_find("resnet18_gn").build(g, {{"widht", 64}}, 1);
    ADD_FAILURE();
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("unknown field 'widht'"), std::string::npos) << e.what();
  }
  try {
    zoo_find("resnet50");
    ADD_FAILURE();
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("transformer_for_diffusion"), std::string::npos) << e.what();
  }
}

// DP's image policy: the robomimic encoder (11,197,088) in front of the image U-Net (251,511,938).
TEST(Zoo, PaperImagePolicyIsEncoderPlusImageUnet) {
  const auto   cfg = policy_preset("paper", "image");
  graph::Graph g;
  const auto   enc = build_obs_encoder(g, cfg, 1);
  build_denoiser(g, cfg, 1, enc.cond);
  EXPECT_EQ(cfg.global_cond_dim(), 132);
  EXPECT_EQ(g.param_count(), 11197088 + 251511938);
  EXPECT_TRUE(g.find("obs_encoder.obs_nets.image.backbone.nets.0.weight").valid());  // DP's policy key
}

}  // namespace
}  // namespace loom::models
