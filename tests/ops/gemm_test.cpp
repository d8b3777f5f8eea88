// ops/gemm.h: every backend against a double-precision reference, for all four transpose cases,
// leading dimensions wider than the matrices and alpha/beta; the automatic choice is bit-identical
// whichever thread calls it.
#include "ops/gemm.h"

#include <gtest/gtest.h>

#include <array>
#include <cmath>
#include <stdexcept>
#include <thread>
#include <vector>

#include "common/rng.h"

namespace loom::ops {
namespace {

struct Problem {
  bool               ta, tb;
  std::int64_t       m, n, k, lda, ldb, ldc;
  std::vector<float> a, b, c0;
};

Problem make(bool ta, bool tb, std::int64_t m, std::int64_t n, std::int64_t k, std::uint64_t seed) {
  Problem p{ta, tb, m, n, k, (ta ? m : k) + 3, (tb ? k : n) + 5, n + 7, {}, {}, {}};
  Rng rng(seed);
  p.a.resize(static_cast<std::size_t>((ta ? k : m) * p.lda));
  p.b.resize(static_cast<std::size_t>((tb ? n : k) * p.ldb));
  p.c0.resize(static_cast<std::size_t>(m * p.ldc));
  for (float& v : p.a) v = rng.uniform(-1, 1);
  for (float& v : p.b) v = rng.uniform(-1, 1);
  for (float& v : p.c0) v = rng.uniform(-1, 1);
  return p;
}

// C = alpha op(A) op(B) + beta C in double, written independently of gemm.cpp
std::vector<double> reference(const Problem& p, float alpha, float beta) {
  std::vector<double> c(p.c0.begin(), p.c0.end());
  for (std::int64_t i = 0; i < p.m; ++i)
    for (std::int64_t j = 0; j < p.n; ++j) {
      double s = 0;
      for (std::int64_t q = 0; q < p.k; ++q) {
        const double av = p.ta ? p.a[static_cast<std::size_t>(q * p.lda + i)] : p.a[static_cast<std::size_t>(i * p.lda + q)];
        const double bv = p.tb ? p.b[static_cast<std::size_t>(j * p.ldb + q)] : p.b[static_cast<std::size_t>(q * p.ldb + j)];
        s += av * bv;
      }
      double& cv = c[static_cast<std::size_t>(i * p.ldc + j)];
      cv = alpha * s + beta * cv;
    }
  return c;
}

std::vector<float> run(GemmBackend be, const Problem& p, float alpha, float beta) {
  std::vector<float> c = p.c0;
  sgemm_with(be, p.ta, p.tb, p.m, p.n, p.k, alpha, p.a.data(), p.lda, p.b.data(), p.ldb, beta, c.data(), p.ldc);
  return c;
}

TEST(Gemm, EveryBackendMatchesDoubleReference) {
  for (GemmBackend be : {GemmBackend::eigen, GemmBackend::openblas, GemmBackend::xsmm, GemmBackend::automatic})
    for (int t = 0; t < 4; ++t)
      for (auto [m, n, k] : {std::array<std::int64_t, 3>{1, 1, 1}, {7, 13, 5}, {64, 256, 320}, {130, 67, 301}})
        for (auto [alpha, beta] : {std::pair{1.0f, 0.0f}, {1.0f, 1.0f}, {0.5f, -2.0f}}) {
          const Problem p   = make(t & 1, t & 2, m, n, k, static_cast<std::uint64_t>(m * 31 + n + k));
          const auto    ref = reference(p, alpha, beta);
          const auto    got = run(be, p, alpha, beta);
          double        err = 0;
          for (std::size_t i = 0; i < got.size(); ++i) err = std::max(err, std::abs(got[i] - ref[i]));
          // the padding columns of C (j >= n) must be untouched: ref keeps c0 there
          EXPECT_LT(err, 2e-6 * std::sqrt(static_cast<double>(k)) + 1e-6)
              << gemm_backend_name(be) << " ta " << (t & 1) << " tb " << (t & 2) << " " << m << "x" << n << "x" << k
              << " alpha " << alpha << " beta " << beta;
        }
}

TEST(Gemm, SameBitsOnAnyThread) {
  const Problem      p    = make(false, false, 64, 256, 320, 9);
  const auto         mine = run(GemmBackend::automatic, p, 1.0f, 0.0f);
  std::vector<float> other;
  std::thread([&] { other = run(GemmBackend::automatic, p, 1.0f, 0.0f); }).join();
  EXPECT_EQ(mine, other);
}

// dots_nt: against the double reference with tails in every dimension (m, n not multiples of the
// 3x4 / 4x4 tiles, k not a multiple of 8 or 16 lanes), written through row and column strides; and every
// element is the same bits as when computed alone (its value depends on its two rows only).
TEST(DotsNt, MatchesDoubleReferenceAndDependsOnlyOnItsRows) {
  for (auto [m, n, k] : {std::array<std::int64_t, 3>{1, 1, 1}, {1, 150, 37}, {3, 70, 16}, {37, 5, 300}, {9, 6, 17}, {7, 9, 1283}, {2, 3, 24}}) {
    Rng                rng(static_cast<std::uint64_t>(m * 7 + n * 3 + k));
    const std::int64_t lda = k + 3, ldb = k + 1;
    std::vector<float> a(static_cast<std::size_t>(m * lda)), b(static_cast<std::size_t>(n * ldb));
    for (float& v : a) v = rng.uniform(-1, 1);
    for (float& v : b) v = rng.uniform(-1, 1);
    std::vector<float> c(static_cast<std::size_t>(m * n)), ct(c.size()), ref(c.size());
    dots_nt(m, n, k, a.data(), lda, b.data(), ldb, c.data(), n, 1);
    dots_nt(m, n, k, a.data(), lda, b.data(), ldb, ct.data(), 1, m);  // C^T through the strides
    dots_nt_ref(m, n, k, a.data(), lda, b.data(), ldb, ref.data(), n, 1);
    for (std::int64_t i = 0; i < m; ++i)
      for (std::int64_t j = 0; j < n; ++j) {
        const float got = c[static_cast<std::size_t>(i * n + j)];
        EXPECT_NEAR(got, ref[static_cast<std::size_t>(i * n + j)], 2e-6 * std::sqrt(static_cast<double>(k)) + 1e-6)
            << m << "x" << n << "x" << k << " at " << i << "," << j;
        EXPECT_EQ(got, ct[static_cast<std::size_t>(j * m + i)]);
        float alone = 0;
        dots_nt(1, 1, k, a.data() + i * lda, lda, b.data() + j * ldb, ldb, &alone, 1, 1);
        EXPECT_EQ(got, alone) << m << "x" << n << "x" << k << " at " << i << "," << j;
      }
    // every kernel this CPU runs, each within rounding of the double reference and, like the
    // best one, the same bits for an element whether computed in a tile or alone (AVX-512 sums 16
    // lanes, AVX2 8: their bits may differ from each other)
    for (DotKernel kernel : {DotKernel::avx512, DotKernel::avx2, DotKernel::portable}) {
      if (!dot_kernel_available(kernel)) continue;
      std::vector<float> other(c.size());
      dots_nt_with(kernel, m, n, k, a.data(), lda, b.data(), ldb, other.data(), n, 1);
      for (std::int64_t i = 0; i < m; ++i)
        for (std::int64_t j = 0; j < n; ++j) {
          const float got = other[static_cast<std::size_t>(i * n + j)];
          EXPECT_NEAR(got, ref[static_cast<std::size_t>(i * n + j)], 2e-6 * std::sqrt(static_cast<double>(k)) + 1e-6)
              << "kernel " << static_cast<int>(kernel) << ", " << m << "x" << n << "x" << k;
          if (kernel == DotKernel::portable) continue;  // its products and sums may round separately
          float alone = 0;
          dots_nt_with(kernel, 1, 1, k, a.data() + i * lda, lda, b.data() + j * ldb, ldb, &alone, 1, 1);
          EXPECT_EQ(got, alone) << "kernel " << static_cast<int>(kernel) << ", " << m << "x" << n << "x" << k;
        }
    }
  }
}

TEST(DotsNt, RefusesAKernelThisCpuCannotRun) {
  float a = 1, b = 2, c = 0;
  for (DotKernel kernel : {DotKernel::avx512, DotKernel::avx2}) {
    if (!dot_kernel_available(kernel)) {
      EXPECT_THROW(dots_nt_with(kernel, 1, 1, 1, &a, 1, &b, 1, &c, 1, 1), std::invalid_argument);
    }
  }
  dots_nt_with(DotKernel::portable, 1, 1, 1, &a, 1, &b, 1, &c, 1, 1);
  EXPECT_EQ(c, 2.0f);
}

}  // namespace
}  // namespace loom::ops
