// Seeded, splittable random streams and the SplitMix64 functions they are built on. Below both
// graph/ (parameter init, noise, batches) and envs/ (episode seeds, variation choice) so every
// seed derivation in the tree uses the same arithmetic.
//
// A stream is a counter-based generator (SplitMix64 over a 64-bit key and a counter), so a child
// stream for one purpose ("init/down_modules.0.0...", "noise", "timesteps") is derived from its
// parent's key and a name, independent of how many numbers any other stream has drawn. Same seed,
// same numbers, on any thread count.
#pragma once

#include <cmath>
#include <cstdint>
#include <string_view>

namespace loom {

inline constexpr std::uint64_t kGoldenGamma = 0x9e3779b97f4a7c15ull;  // 2^64 / phi, SplitMix64's increment

// SplitMix64's finaliser (Stafford's Mix13): a bijective 64-bit hash.
constexpr std::uint64_t mix64(std::uint64_t z) {
  z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9ull;
  z = (z ^ (z >> 27)) * 0x94d049bb133111ebull;
  return z ^ (z >> 31);
}

// One SplitMix64 step from state x: mix64(x + golden gamma). splitmix64(0) is the first output of
// Vigna's splitmix64.c seeded with 0.
constexpr std::uint64_t splitmix64(std::uint64_t x) { return mix64(x + kGoldenGamma); }

class Rng {
 public:
  explicit Rng(std::uint64_t seed) : key_(mix64(seed ^ kGoldenGamma)) {}

  // An independent stream for `purpose` (hash of the name mixed into the key).
  Rng split(std::string_view purpose) const {
    std::uint64_t h = 0xcbf29ce484222325ull;
    for (char c : purpose) h = (h ^ static_cast<unsigned char>(c)) * 0x100000001b3ull;
    return Rng(key_, mix64(key_ ^ h));
  }
  Rng split(std::uint64_t index) const { return Rng(key_, mix64(key_ + mix64(index + 0x632be59bd9b4e019ull))); }

  std::uint64_t next_u64() { return mix64(key_ + kGoldenGamma * ++counter_); }
  // Uniform in [0, 1) with 24 random bits (exactly representable in float).
  float uniform() { return static_cast<float>(next_u64() >> 40) * 0x1.0p-24f; }
  float uniform(float lo, float hi) { return lo + (hi - lo) * uniform(); }
  // Integer uniform in [0, n), n > 0 (multiply-shift; bias below 2^-32 for n < 2^32).
  std::uint32_t below(std::uint32_t n) {
    return static_cast<std::uint32_t>(((next_u64() >> 32) * static_cast<std::uint64_t>(n)) >> 32);
  }
  // Standard normal (Box-Muller, both draws from this stream, computed in double).
  float normal() {
    const double u1 = (static_cast<double>(next_u64() >> 11) + 1.0) * 0x1.0p-53;  // (0, 1]
    const double u2 = static_cast<double>(next_u64() >> 11) * 0x1.0p-53;
    return static_cast<float>(std::sqrt(-2.0 * std::log(u1)) * std::cos(6.283185307179586 * u2));
  }

 private:
  Rng(std::uint64_t /*parent*/, std::uint64_t key) : key_(key) {}

  std::uint64_t key_;
  std::uint64_t counter_ = 0;
};

}  // namespace loom
