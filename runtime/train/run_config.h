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

// "cpu" / "paper" presets, or a JSON file {"policy": {...}, "train": {...}} (e.g. a run's
// config.json). Errors name the file and field. `backbone` ("unet" | "transformer") picks the
// presets' denoiser and its optimizer (the transformer: DP's AdamW betas (0.9, 0.95), weight decay
// 0.1 on Linear/attention weights, 1000 warm-up steps, pusht.md 3.5); empty = "unet". A file
// carries its own backbone; a different non-empty `backbone` is an error naming both.
std::pair<models::PolicyConfig, TrainConfig> resolve_train_config(const std::string& config, const std::string& regime,
                                                                  const std::string& backbone = "");

}  // namespace loom::runtime
