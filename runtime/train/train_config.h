// The training settings of a run (the "train" section of a run's config.json): optimizer, schedule,
// checkpointing, logging, seed and evaluation during training. Read and written through its field
// table (common/config.h); presets are files under configs/.
#pragma once

#include <cstdint>
#include <nlohmann/json.hpp>
#include <string>

#include "common/config.h"
#include "runtime/train/periodic_eval.h"

namespace loom::runtime {

struct TrainConfig {
  int           batch_size       = 256;      // DP low-dim: 256
  // The batch computed as this many equal shards of batch_size / batch_shards windows, their
  // gradients summed in shard order; a data-parallel run of N ranks gives each rank batch_shards / N
  // of them, so its result equals the one-process run with the same batch_shards bit for bit.
  int           batch_shards     = 1;
  std::int64_t  steps            = 10000;    // optimizer steps
  double        lr               = 1e-4;
  double        beta1            = 0.95;
  double        beta2            = 0.999;
  double        weight_decay     = 1e-6;     // unet: every parameter; transformer: its Linear/attention weights
  double        obs_encoder_weight_decay = 1e-6;  // transformer backbone: the observation encoder's (DP hybrid)
  std::int64_t  warmup_steps     = 500;
  bool          ema              = true;
  std::int64_t  checkpoint_every = 1000;     // steps; the last step always checkpoints
  std::int64_t  log_every        = 50;       // steps between metrics lines
  std::uint64_t seed             = 42;
  int           threads          = 0;        // 0 = all cores (not part of the config: results do not depend on it)
  PeriodicEvalConfig eval;                   // evaluation during training (off by default)

  nlohmann::json     to_json() const;
  static TrainConfig from_json(const nlohmann::json& j, const std::string& what);
};

const config::Table<TrainConfig>& config_table(const TrainConfig*);

}  // namespace loom::runtime
