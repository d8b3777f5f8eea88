#include "runtime/train/run_config.h"

#include <fstream>

#include "common/error.h"
#include "envs/dataset/hdf5_dataset.h"

namespace loom::runtime {

std::pair<models::PolicyConfig, TrainConfig> resolve_train_config(const std::string& config, const std::string& regime) {
  if (config == "paper" || config == "cpu") {
    auto        policy = models::policy_preset(config, regime);
    TrainConfig train;
    if (config == "paper") {
      train.batch_size = 256;  // DP low-dim: batch 256, 5000 epochs of the 90-demo split (~210k steps)
      train.steps      = 210000;
    } else {
      train.batch_size = 64;  // cpu: fits a 2-core machine (see docs/results.md)
      train.steps      = 20000;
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
  return {models::PolicyConfig::from_json(j["policy"], config + ": policy"),
          TrainConfig::from_json(j.value("train", nlohmann::json::object()), config + ": train")};
}

TrainingData load_training_data(const std::filesystem::path& dataset, const std::vector<std::string>& demos,
                                const models::PolicyConfig& policy, bool normalize_on_all) {
  const auto               reader = envs::DatasetReader::open(dataset);
  std::vector<std::string> keys   = {"actions", "obs/keypoint", "obs/state"};
  if (policy.uses_images()) keys.push_back("obs/img");
  TrainingData data = pusht_training_data(reader.read(demos, keys), policy.uses_images());
  if (normalize_on_all)
    data.normalizers = fit_normalizers(pusht_training_data(reader.read(reader.demos(), {"actions", "obs/keypoint", "obs/state"}), false));
  return data;
}

}  // namespace loom::runtime
