// Upper bounds on model configs, one place for all of them: far above any model loom trains (the
// paper's U-Net has 2048 channels, diffusion_policy 100 train timesteps, diffusers 1000), low
// enough that every shape, weight and table built from a config fits in memory and in int
// arithmetic. A config asking for more is an error naming the field, not an overflow or a 5 GB
// allocation.
#pragma once

namespace loom::models {

inline constexpr int kMaxWidth          = 16384;  // channels, embedding/feature/token widths, obs/action dims
inline constexpr int kMaxHorizon        = 1024;   // time steps of a sample, kernel sizes
inline constexpr int kMaxLayers         = 64;     // U-Net levels, transformer layers, heads
inline constexpr int kMaxTrainTimesteps = 1000;   // diffusion steps (the evaluator tabulates each)

}  // namespace loom::models
