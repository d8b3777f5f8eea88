// What a policy trains on, for any task: the demonstrations' policy inputs as named fields (the
// task adapter maps dataset arrays to them: runtime/task/task.h), the episode boundaries, and the
// normalizers of the vector fields and the actions.
#pragma once

#include <cstdint>
#include <filesystem>
#include <map>
#include <nlohmann/json.hpp>
#include <optional>
#include <string>
#include <vector>

#include "models/normalizer.h"
#include "models/policy/diffusion_policy.h"
#include "runtime/data/field_batch.h"
#include "runtime/data/normalizers.h"
#include "runtime/task/task.h"

namespace loom::runtime {

struct TrainingData {
  FieldBatch                fields;  // the policy inputs and "action", [rows, ...] over all episodes
  std::vector<std::int64_t> episode_ends;
  // Normalizers fitted elsewhere (DP fits them on the whole replay buffer, not only the training
  // episodes); when unset, training fits them on this data.
  std::optional<PolicyNormalizers> normalizers;
  std::int64_t rows() const { return episode_ends.empty() ? 0 : episode_ends.back(); }
};

// The task inputs a policy trains on: its encoder's fields (models::obs_fields) and "action".
std::vector<std::string> training_inputs(const models::PolicyConfig& policy);

// Limits normalizers of every float32 field of `data` (images are u8 and not normalized).
PolicyNormalizers fit_normalizers(const TrainingData& data);

// The named demos of a dataset as the policy's training data, through the task's adapter. With
// normalize_on_all, the normalizers are fitted on every demo of the dataset, as DP fits them on its
// whole replay buffer (pusht.md 2.4); otherwise on the selected demos only.
TrainingData load_training_data(const Task& task, const std::filesystem::path& dataset,
                                const std::vector<std::string>& demos, const models::PolicyConfig& policy,
                                bool normalize_on_all = true);
// In-memory demonstrations (already read) as training data.
TrainingData training_data(const Task& task, const envs::Dataset& ds, const models::PolicyConfig& policy);

}  // namespace loom::runtime
