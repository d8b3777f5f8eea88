// Tensor shapes: a small fixed-capacity list of dimensions (row-major, last dimension contiguous).
// Shapes are values; they are computed and checked when a graph is built, never while it runs.
#pragma once

#include <array>
#include <cstdint>
#include <initializer_list>
#include <string>

#include "common/error.h"

namespace loom::graph {

class Shape {
 public:
  static constexpr int kMaxRank = 6;
  // Element counts stay within 2^48 (far beyond any memory), so numel(), byte sizes and offsets
  // computed from them never overflow int64; a file or config asking for more is an error.
  static constexpr std::int64_t kMaxNumel = std::int64_t{1} << 48;

  Shape() = default;  // rank 0: a scalar with one element
  Shape(std::initializer_list<std::int64_t> dims) {
    LOOM_CHECK(dims.size() <= kMaxRank, "rank {} exceeds the maximum {}", dims.size(), kMaxRank);
    for (std::int64_t d : dims) push_back(d);
  }

  int          rank() const { return rank_; }
  std::int64_t operator[](int i) const { return d_[static_cast<std::size_t>(i)]; }
  std::int64_t& operator[](int i) { return d_[static_cast<std::size_t>(i)]; }
  // dim(-1) is the last dimension, as in PyTorch.
  std::int64_t dim(int i) const { return (*this)[axis(i)]; }
  int          axis(int i) const {
    const int a = i < 0 ? i + rank_ : i;
    LOOM_CHECK(a >= 0 && a < rank_, "axis {} out of range for rank {}", i, rank_);
    return a;
  }

  // Whether dimension d may be appended: d >= 0 and the product of the non-zero dimensions
  // (every stride, even behind a zero) stays within kMaxNumel.
  bool can_push_back(std::uint64_t d) const {
    if (d > static_cast<std::uint64_t>(kMaxNumel)) return false;
    std::int64_t n = d == 0 ? 1 : static_cast<std::int64_t>(d);
    for (int i = 0; i < rank_; ++i)
      if (const std::int64_t x = d_[static_cast<std::size_t>(i)];
          x != 0 && (__builtin_mul_overflow(n, x, &n) || n > kMaxNumel))
        return false;
    return true;
  }
  void push_back(std::int64_t d) {
    LOOM_CHECK(rank_ < kMaxRank, "rank exceeds the maximum {}", kMaxRank);
    LOOM_CHECK(d >= 0, "negative dimension {}", d);
    LOOM_CHECK(can_push_back(static_cast<std::uint64_t>(d)), "shape {} + [{}] has more than 2^48 elements", str(), d);
    d_[static_cast<std::size_t>(rank_++)] = d;
  }

  std::int64_t numel() const { return numel_from(0); }
  // Elements in dimensions [from, rank): the stride of dimension from-1. Checked, because
  // operator[] can change a dimension after push_back's check.
  std::int64_t numel_from(int from) const {
    std::int64_t n = 1;
    for (int i = from; i < rank_; ++i)
      LOOM_CHECK(!__builtin_mul_overflow(n, d_[static_cast<std::size_t>(i)], &n), "shape {} overflows int64", str());
    return n;
  }

  friend bool operator==(const Shape& a, const Shape& b) {
    if (a.rank_ != b.rank_) return false;
    for (int i = 0; i < a.rank_; ++i)
      if (a[i] != b[i]) return false;
    return true;
  }

  std::string str() const {  // "[64, 256, 16]"
    std::string s = "[";
    for (int i = 0; i < rank_; ++i) s += (i ? ", " : "") + std::to_string(d_[static_cast<std::size_t>(i)]);
    return s + "]";
  }

 private:
  std::array<std::int64_t, kMaxRank> d_{};
  int                                rank_ = 0;
};

}  // namespace loom::graph
