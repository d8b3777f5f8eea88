#include "runtime/data/windows.h"

#include <algorithm>
#include <cstring>

#include "common/error.h"

namespace loom::runtime {

std::vector<Window> make_windows(std::span<const std::int64_t> episode_ends, const WindowConfig& cfg) {
  LOOM_CHECK(cfg.horizon > 0 && cfg.pad_before >= 0 && cfg.pad_after >= 0 &&
                 cfg.pad_before < cfg.horizon && cfg.pad_after < cfg.horizon,
             "bad window config: horizon {}, pad_before {}, pad_after {}", cfg.horizon, cfg.pad_before,
             cfg.pad_after);
  std::vector<Window> windows;
  std::int64_t        start = 0;
  for (std::size_t e = 0; e < episode_ends.size(); ++e) {
    const std::int64_t end = episode_ends[e];
    const std::int64_t len = end - start;
    LOOM_CHECK(len > 0, "episode {} is empty (episode_ends not increasing at {})", e, end);
    const std::int64_t min_start = -cfg.pad_before;
    const std::int64_t max_start = len - cfg.horizon + cfg.pad_after;
    for (std::int64_t idx = min_start; idx <= max_start; ++idx) {
      const std::int64_t b0 = std::max<std::int64_t>(idx, 0) + start;
      const std::int64_t b1 = std::min<std::int64_t>(idx + cfg.horizon, len) + start;
      const std::int64_t start_offset = b0 - (idx + start);
      const std::int64_t end_offset   = (idx + cfg.horizon + start) - b1;
      windows.push_back({b0, b1, static_cast<int>(start_offset), static_cast<int>(cfg.horizon - end_offset)});
    }
    start = end;
  }
  return windows;
}

void gather_window(const Window& w, int horizon, std::span<const float> data, std::size_t row_elements,
                   std::span<float> out) {
  const std::size_t rows = static_cast<std::size_t>(w.buffer_end - w.buffer_start);
  LOOM_CHECK(out.size() == static_cast<std::size_t>(horizon) * row_elements, "gather_window: out size");
  LOOM_CHECK(static_cast<std::size_t>(w.buffer_end) * row_elements <= data.size(), "gather_window: window past data");
  const float* src = data.data() + static_cast<std::size_t>(w.buffer_start) * row_elements;
  float*       dst = out.data();
  const std::size_t rb = row_elements * sizeof(float);
  std::memcpy(dst + static_cast<std::size_t>(w.sample_start) * row_elements, src, rows * rb);
  for (int i = 0; i < w.sample_start; ++i) std::memcpy(dst + static_cast<std::size_t>(i) * row_elements, src, rb);
  const float* last = src + (rows - 1) * row_elements;
  for (int i = w.sample_end; i < horizon; ++i) std::memcpy(dst + static_cast<std::size_t>(i) * row_elements, last, rb);
}

}  // namespace loom::runtime
