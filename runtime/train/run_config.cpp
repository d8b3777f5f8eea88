#include "runtime/train/run_config.h"

#include <fstream>

#include "common/error.h"

namespace loom::runtime {

std::pair<models::PolicyConfig, TrainConfig> resolve_train_config(const std::string& config, const std::string& regime,
                                                                  const std::string& backbone) {
  if (config == "paper" || config == "cpu") {
    auto        policy = models::policy_preset(config, regime, backbone.empty() ? "unet" : backbone);
    TrainConfig train;
    if (config == "paper") {
      train.batch_size = 256;  // DP low-dim: batch 256, 5000 epochs of the 90-demo split (~210k steps)
      train.steps      = 210000;
    } else {
      train.batch_size = 64;  // cpu: fits a 2-core machine (see docs/results.md)
      train.steps      = 20000;
    }
    if (policy.backbone == "transformer") {
      // pusht.md 3.5 (state) / DP's hybrid transformer workspace (image: transformer wd 1e-3,
      // encoder 1e-6, batch 64); the state paper run is 8000 epochs of ~42 steps.
      train.beta1        = 0.9;
      train.beta2        = 0.95;
      train.warmup_steps = 1000;
      train.weight_decay = regime == "state" ? 0.1 : 1e-3;
      train.obs_encoder_weight_decay = 1e-6;
      if (config == "paper") {
        train.batch_size = regime == "state" ? 256 : 64;
        train.steps      = regime == "state" ? 336000 : 512400;  // image: 3050 epochs of 168 steps
      }
    }
    return {policy, train};
  }
  std::ifstream in(config);
  if (!in) fail("--config: '{}' is neither a preset (cpu, paper) nor a readable JSON file", config);
  nlohmann::json j;
  try {
    j = nlohmann::json::parse(in);
  } catch (const nlohmann::json::exception& e) {
    fail("--config {}: not valid JSON ({})", config, e.what());
  }
  if (!j.contains("policy")) fail("--config {}: missing field 'policy'", config);
  auto policy = models::PolicyConfig::from_json(j["policy"], config + ": policy");
  if (!backbone.empty() && backbone != policy.backbone)
    fail("--backbone {} but the config {} has backbone \"{}\" (edit its policy.backbone, or drop --backbone)", backbone,
         config, policy.backbone);
  return {policy, TrainConfig::from_json(j.value("train", nlohmann::json::object()), config + ": train")};
}

}  // namespace loom::runtime
