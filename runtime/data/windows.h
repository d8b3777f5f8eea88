// Training windows over demonstrations, as Diffusion Policy's SequenceSampler (DP
// common/sampler.py; pusht.md 2.5): every start from -pad_before to L - horizon + pad_after of each
// episode, steps outside the episode filled by repeating its first / last frame. With horizon 16,
// pad_before 1 (n_obs_steps - 1) and pad_after 7 (n_action_steps - 1), an episode of L steps gives
// L - 7 windows.
#pragma once

#include <cstdint>
#include <span>
#include <vector>

namespace loom::runtime {

struct Window {
  std::int64_t buffer_start;  // first row taken from the concatenated episodes
  std::int64_t buffer_end;    // exclusive
  int          sample_start;  // where those rows land in the window; rows before repeat the first
  int          sample_end;    // exclusive; rows after repeat the last
};

struct WindowConfig {
  int horizon    = 16;
  int pad_before = 1;
  int pad_after  = 7;
};

// All windows of episodes given by their exclusive end rows (DP's episode_ends), in DP's order.
std::vector<Window> make_windows(std::span<const std::int64_t> episode_ends, const WindowConfig& cfg);

// The data row that step k (0 <= k < horizon) of window w reads, with the edge repetition.
inline std::int64_t window_row(const Window& w, int k) {
  if (k < w.sample_start) return w.buffer_start;
  if (k >= w.sample_end) return w.buffer_end - 1;
  return w.buffer_start + (k - w.sample_start);
}

// Copies one window of `data` ([rows, row_elements]) into
// out ([horizon, row_elements]), padding by edge repetition.
void gather_window(const Window& w, int horizon, std::span<const float> data, std::size_t row_elements,
                   std::span<float> out);

}  // namespace loom::runtime
