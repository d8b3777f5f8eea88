// Winograd (Toom-Cook) F(m, k) transforms as compile-time constants, and the vector loops that
// apply them, shared by the 1-D (conv1d_winograd) and 2-D (conv2d_winograd) kernels. Included by
// those two .cpp files only.
//
// A^T [m, n], G [n, k], B^T [n, n] (n = m + k - 1) of F(m, k) for correlation,
// y_i = sum_j w_j d_{i+j}: the transpose of Toom-Cook linear convolution
// c = V^-1 [(V_k w) (.) (V_m h)], so y = V_m^T [(V_k w) (.) (V^-T d)]: A^T = V_m^T, G = V_k,
// B^T = V^-T, where V_c [n, c] evaluates a polynomial of c coefficients at the points (the last
// row: at infinity, its leading coefficient). The finite points are the first n - 1 of 0, 1, -1,
// 2, -2, 1/2, -1/2: small and exact in binary. The matrices are constants, so the compiler folds
// their zeros and ones into the loops.
#pragma once

#include <algorithm>
#include <cstdint>
#include <cstring>
#include <type_traits>
#include <utility>

#include "graph/parallel.h"
#include "ops/gemm.h"

// The 32-byte vectors (v8, below) never cross a non-inlined call, so GCC's note on their ABI
// (debug builds without -mavx) does not apply.
#pragma GCC diagnostic ignored "-Wpsabi"

namespace loom::ops::winograd {

template <int M, int K>
struct Transforms {
  static constexpr int N = M + K - 1;
  double               at[M][N]{};
  double               g[N][K]{};
  double               bt[N][N]{};
};

constexpr double abs_c(double v) { return v < 0 ? -v : v; }

template <int M, int K>
constexpr Transforms<M, K> make_transforms() {
  constexpr int N = Transforms<M, K>::N;
  static_assert(N <= 8, "points for at most 8");
  const double pts[7]{0.0, 1.0, -1.0, 2.0, -2.0, 0.5, -0.5};
  auto         vandermonde = [&](int row, int col) {  // V[row][col], any number of columns
    if (row == N - 1) return 0.0;                       // infinity: set by the callers
    double v = 1.0;
    for (int e = 0; e < col; ++e) v *= pts[row];
    return v;
  };
  Transforms<M, K> t;
  for (int p = 0; p < N; ++p) {
    for (int i = 0; i < M; ++i) t.at[i][p] = p == N - 1 ? (i == M - 1 ? 1.0 : 0.0) : vandermonde(p, i);
    for (int j = 0; j < K; ++j) t.g[p][j] = p == N - 1 ? (j == K - 1 ? 1.0 : 0.0) : vandermonde(p, j);
  }
  // B^T = V^-T for the square V [N, N]: Gauss-Jordan with partial pivoting, in double
  double v[N][N]{}, inv[N][N]{};
  for (int r = 0; r < N; ++r)
    for (int c = 0; c < N; ++c) {
      v[r][c]   = r == N - 1 ? (c == N - 1 ? 1.0 : 0.0) : vandermonde(r, c);
      inv[r][c] = r == c ? 1.0 : 0.0;
    }
  for (int c = 0; c < N; ++c) {
    int piv = c;
    for (int r = c + 1; r < N; ++r)
      if (abs_c(v[r][c]) > abs_c(v[piv][c])) piv = r;
    for (int e = 0; e < N; ++e) {
      std::swap(v[c][e], v[piv][e]);
      std::swap(inv[c][e], inv[piv][e]);
    }
    const double d = v[c][c];
    for (int e = 0; e < N; ++e) v[c][e] /= d, inv[c][e] /= d;
    for (int r = 0; r < N; ++r) {
      if (r == c || v[r][c] == 0.0) continue;
      const double f = v[r][c];
      for (int e = 0; e < N; ++e) v[r][e] -= f * v[c][e], inv[r][e] -= f * inv[c][e];
    }
  }
  for (int p = 0; p < N; ++p)
    for (int j = 0; j < N; ++j) {
      const double x = inv[j][p];
      t.bt[p][j]     = abs_c(x) < 1e-12 ? 0.0 : x;  // exact zeros stay zeros
    }
  return t;
}

template <int M, int K>
inline constexpr Transforms<M, K> kTransforms = make_transforms<M, K>();

// the matrices' entries as float constants
template <int M, int K>
constexpr float at_(int i, int p) { return static_cast<float>(kTransforms<M, K>.at[i][p]); }
template <int M, int K>
constexpr float g_(int p, int j) { return static_cast<float>(kTransforms<M, K>.g[p][j]); }
template <int M, int K>
constexpr float bt_(int p, int j) { return static_cast<float>(kTransforms<M, K>.bt[p][j]); }

// Compile-time loops, so every coefficient is a constant and zero terms vanish.
template <int... I, typename F>
constexpr void unroll_seq(std::integer_sequence<int, I...>, F&& f) { (f(std::integral_constant<int, I>{}), ...); }
template <int Count, typename F>
constexpr void unroll(F&& f) { unroll_seq(std::make_integer_sequence<int, Count>{}, f); }

// acc = sum_j coef(Row, j) * x[j] over the nonzero coefficients, in order of j; T is float or v8
template <int Row, int J, typename T, typename Coef>
inline T dot_row(const T* x, Coef coef) {
  T    acc{};
  bool any = false;
  unroll<J>([&](auto j) {
    constexpr float c = coef(Row, decltype(j)::value);
    if constexpr (c != 0.0f) {
      if (!any) acc = c * x[j.value];
      else acc += c * x[j.value];
      any = true;
    }
  });
  return acc;
}

using v8 = float __attribute__((vector_size(32)));  // GCC vector extension: AVX where the build has it
inline v8   load8(const float* p) { v8 v; std::memcpy(&v, p, sizeof v); return v; }
inline void store8(float* p, const v8& v) { std::memcpy(p, &v, sizeof v); }

// out[r][e] = sum_j coef(r, j) in[j][e] for e < len: R rows from C rows by a constant matrix, 8
// elements at a time, then one at a time. Each element's bits depend only on its own inputs.
template <int R, int C, typename Coef>
void transform_rows(float* const* out, const float* const* in, std::int64_t len, Coef coef) {
  std::int64_t e = 0;
  for (; e + 8 <= len; e += 8) {
    v8 x[C];
    unroll<C>([&](auto j) { x[j.value] = load8(in[j.value] + e); });
    unroll<R>([&](auto r) { store8(out[r.value] + e, dot_row<decltype(r)::value, C>(x, coef)); });
  }
  for (; e < len; ++e) {
    float x[C];
    unroll<C>([&](auto j) { x[j.value] = in[j.value][e]; });
    unroll<R>([&](auto r) { out[r.value][e] = dot_row<decltype(r)::value, C>(x, coef); });
  }
}

// The weight gradients' point products: dU_p [co, ci] = dMt_p^T [co, cols] Vt_p [cols, ci] for
// every point p of dmt [points][cols][co] and vt [points][cols][ci], into du [points][co][ci];
// one work item per (point, block of 128 rows), each over all columns: one writer per element.
inline void point_weight_grads(int points, std::int64_t co, std::int64_t ci, std::int64_t cols, const float* dmt,
                               const float* vt, float* du, const graph::Parallel& par) {
  constexpr std::int64_t kRowBlock = 128;
  const std::int64_t     blocks    = (co + kRowBlock - 1) / kRowBlock;
  par.for_range(points * blocks, 1, [&](std::int64_t lo, std::int64_t hi, int) {
    for (std::int64_t item = lo; item < hi; ++item) {
      const std::int64_t p = item / blocks, r0 = item % blocks * kRowBlock, nr = std::min(kRowBlock, co - r0);
      sgemm(true, false, nr, ci, cols, 1.0f, dmt + p * cols * co + r0, co, vt + p * cols * ci, ci, 0.0f,
            du + (p * co + r0) * ci, ci);
    }
  });
}

}  // namespace loom::ops::winograd
