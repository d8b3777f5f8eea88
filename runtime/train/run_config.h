// What `loom train` and `loom study` share before training starts: resolving --config (a preset
// or a JSON file) into policy + train configs for a regime (the training data comes from the
// task's adapter: runtime/train/training_data.h).
#pragma once

#include <filesystem>
#include <string>
#include <utility>
#include <vector>

#include "runtime/train/trainer.h"

namespace loom::runtime {

// A training run's complete config: {"policy": ..., "train": ...} (a preset file, or a run's config.json).
struct TrainRunConfig {
  models::PolicyConfig policy;
  TrainConfig          train;
};
const config::Table<TrainRunConfig>& config_table(const TrainRunConfig*);

// --config: "cpu" / "paper" (the preset configs/pusht/<regime>_<backbone>_<config>.json), a
// preset's full name ("pusht/state_unet_cpu"), or a JSON file {"policy": {...}, "train": {...}}
// (e.g. a run's config.json); then each --set assignment ("train.steps=3") on the resolved config.
// Errors name the file or assignment and the key. `backbone` ("unet" | "transformer") picks the
// short names' preset (the transformer's carry DP's AdamW betas (0.9, 0.95), weight decay 0.1 on
// Linear/attention weights, 1000 warm-up steps, pusht.md 3.5); empty = "unet". A file carries its
// own backbone; a different non-empty `backbone` is an error naming both.
// `presets` is the task's (Task::presets): ClothFold's are "clothfold/train/<regime>_<backbone>_<size>"
// with the transformer as the default backbone; a short name is any <size> of the group's presets.
std::pair<models::PolicyConfig, TrainConfig> resolve_train_config(const std::string& config, const std::string& regime,
                                                                  const std::string& backbone = "",
                                                                  const std::vector<std::string>& sets = {},
                                                                  const TrainPresets& presets = {});
// The preset a --config names for a regime and backbone ("" when it names a file).
std::string train_preset_name(const std::string& config, const std::string& regime, const std::string& backbone,
                              const TrainPresets& presets = {});

}  // namespace loom::runtime
