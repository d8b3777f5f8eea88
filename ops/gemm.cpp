#include "ops/gemm.h"

#include <Eigen/Core>
#include <cblas.h>
#include <libxsmm.h>
#if defined(__x86_64__)
#include <immintrin.h>
#endif

#include <algorithm>
#include <cstdlib>
#include <cstring>
#include <memory>
#include <mutex>
#include <stdexcept>

#include "common/error.h"

extern "C" void openblas_set_num_threads(int);

namespace loom::ops {

namespace {

using Index = Eigen::Index;

// A per-thread packing buffer, 64-byte aligned, only ever grown.
struct PackBuffer {
  struct Free {
    void operator()(float* p) const { std::free(p); }
  };
  std::unique_ptr<float, Free> data;
  std::int64_t                 floats = 0;

  float* get(std::int64_t need) {
    if (need > floats) {
      const std::int64_t n = std::max<std::int64_t>(need, std::int64_t{1} << 18);  // >= 1 MiB
      data.reset(static_cast<float*>(std::aligned_alloc(64, static_cast<std::size_t>((n * 4 + 63) / 64 * 64))));
      LOOM_CHECK(data != nullptr, "sgemm: cannot allocate a {}-float packing buffer", n);
      floats = n;
    }
    return data.get();
  }
};

thread_local PackBuffer t_pack;

// Eigen's level-3 blocking with the packing buffers supplied by us instead of malloc'd per call.
class Blocking : public Eigen::internal::level3_blocking<float, float> {
 public:
  Blocking(Index rows, Index cols, Index depth) {
    m_mc = rows, m_nc = cols, m_kc = depth;
    Eigen::internal::computeProductBlockingSizes<float, float, 1, Index>(m_kc, m_mc, m_nc, Index{1});
    float* p  = t_pack.get(m_kc * m_mc + m_kc * m_nc + 32);
    m_blockA  = p;
    m_blockB  = p + (m_kc * m_mc + 15) / 16 * 16;
  }
};

// Column-major view of the row-major product: C^T [n, m] = op(B)^T [n, k] op(A)^T [k, m], so
// Eigen's column-major GEMM runs with lhs = B and rhs = A and no copies.
template <int LhsOrder, int RhsOrder>
void eigen_run(std::int64_t m, std::int64_t n, std::int64_t k, float alpha, const float* a, std::int64_t lda,
               const float* b, std::int64_t ldb, float* c, std::int64_t ldc) {
  Blocking blocking(n, m, k);
  Eigen::internal::general_matrix_matrix_product<Index, float, LhsOrder, false, float, RhsOrder, false, Eigen::ColMajor,
                                                 1>::run(n, m, k, b, ldb, a, lda, c, 1, ldc, alpha, blocking, nullptr);
}

void scale_c(std::int64_t m, std::int64_t n, float beta, float* c, std::int64_t ldc) {
  if (beta == 1.0f) return;
  for (std::int64_t i = 0; i < m; ++i) {
    float* row = c + i * ldc;
    if (beta == 0.0f) std::memset(row, 0, static_cast<std::size_t>(n) * 4);
    else
      for (std::int64_t j = 0; j < n; ++j) row[j] *= beta;
  }
}

void sgemm_eigen(bool ta, bool tb, std::int64_t m, std::int64_t n, std::int64_t k, float alpha, const float* a,
                 std::int64_t lda, const float* b, std::int64_t ldb, float beta, float* c, std::int64_t ldc) {
  scale_c(m, n, beta, c, ldc);
  if (k == 0) return;
  // B row-major [k, n] is column-major [n, k]: ColMajor lhs; stored [n, k] (tb): RowMajor.
  constexpr int C = Eigen::ColMajor, R = Eigen::RowMajor;
  if (!tb && !ta) eigen_run<C, C>(m, n, k, alpha, a, lda, b, ldb, c, ldc);
  else if (!tb)   eigen_run<C, R>(m, n, k, alpha, a, lda, b, ldb, c, ldc);
  else if (!ta)   eigen_run<R, C>(m, n, k, alpha, a, lda, b, ldb, c, ldc);
  else            eigen_run<R, R>(m, n, k, alpha, a, lda, b, ldb, c, ldc);
}

void sgemm_openblas(bool ta, bool tb, std::int64_t m, std::int64_t n, std::int64_t k, float alpha, const float* a,
                    std::int64_t lda, const float* b, std::int64_t ldb, float beta, float* c, std::int64_t ldc) {
  static std::once_flag once;
  std::call_once(once, [] { openblas_set_num_threads(1); });  // loom's work items are the parallelism
  cblas_sgemm(CblasRowMajor, ta ? CblasTrans : CblasNoTrans, tb ? CblasTrans : CblasNoTrans, static_cast<int>(m),
              static_cast<int>(n), static_cast<int>(k), alpha, a, static_cast<int>(lda), b, static_cast<int>(ldb), beta,
              c, static_cast<int>(ldc));
}

// libxsmm's JIT covers the column-major NN and NT cases, i.e. row-major NN and TN (op(B) = B),
// alpha = 1 and beta 0 or 1. Kernels are generated once per (shape, strides) and cached by libxsmm;
// after that a call is a registry lookup and the kernel, with no allocation.
bool xsmm_supports(bool tb, float alpha, float beta) { return !tb && alpha == 1.0f && (beta == 0.0f || beta == 1.0f); }

bool sgemm_xsmm(bool ta, std::int64_t m, std::int64_t n, std::int64_t k, const float* a, std::int64_t lda,
                const float* b, std::int64_t ldb, float beta, float* c, std::int64_t ldc) {
  static std::once_flag once;
  std::call_once(once, [] { libxsmm_init(); });
  const float           one = 1.0f;
  const int             flags = ta ? LIBXSMM_GEMM_FLAG_TRANS_B : 0;
  const libxsmm_blasint xm = static_cast<libxsmm_blasint>(n), xn = static_cast<libxsmm_blasint>(m),
                        xk = static_cast<libxsmm_blasint>(k), xlda = static_cast<libxsmm_blasint>(ldb),
                        xldb = static_cast<libxsmm_blasint>(lda), xldc = static_cast<libxsmm_blasint>(ldc);
  const libxsmm_smmfunction f = libxsmm_smmdispatch(xm, xn, xk, &xlda, &xldb, &xldc, &one, &beta, &flags, nullptr);
  if (f == nullptr) return false;
  f(b, a, c);  // column-major C^T [n, m] (+)= B^T [n, k] op(A)^T [k, m]
  return true;
}

// ---- dots_nt: an MI x NJ tile of dot products ----------------------------------------------

constexpr int kDotLanes    = 16;  // AVX-512 and portable sums (the AVX2 tile sums 8 lanes)
constexpr int kDotPrefetch = 64;  // floats (4 cache lines); 128 as good, 256+ worse (results.md)

using DotTile = void (*)(std::int64_t k, const float* a, std::int64_t lda, const float* b, std::int64_t ldb, float* c,
                         std::int64_t rs, std::int64_t cs);

#if defined(__x86_64__) && defined(__GNUC__)
#define LOOM_HAVE_X86_TILES 1
// Compiled for AVX-512 whatever the build's -march (debug builds and tests run it too) and chosen
// at run time. GCC 12 warns falsely about the undefined vectors inside its own intrinsics.
#pragma GCC diagnostic push
#pragma GCC diagnostic ignored "-Wuninitialized"
#if !defined(__clang__)  // a GCC-only warning (clang warns about the unknown name)
#pragma GCC diagnostic ignored "-Wmaybe-uninitialized"
#endif
template <int MI, int NJ>
__attribute__((target("avx512f"))) void dot_tile_avx512(std::int64_t k, const float* a, std::int64_t lda,
                                                         const float* b, std::int64_t ldb, float* c, std::int64_t rs,
                                                         std::int64_t cs) {
  __m512 acc[MI][NJ];
  for (int i = 0; i < MI; ++i)
    for (int j = 0; j < NJ; ++j) acc[i][j] = _mm512_setzero_ps();
  // (no lambda for the step: GCC then keeps the accumulators in memory)
  for (std::int64_t p = 0; p < k; p += kDotLanes) {
    const __mmask16 mask = k - p >= kDotLanes ? static_cast<__mmask16>(0xFFFF) : static_cast<__mmask16>((1u << (k - p)) - 1u);
    __m512          bv[NJ];
    // one operand is a weight matrix read once from memory: both are prefetched kDotPrefetch
    // floats ahead (16 instead of 5 GB/s per core, measured in docs/results.md)
#pragma GCC unroll 4
    for (int j = 0; j < NJ; ++j) {
      _mm_prefetch(reinterpret_cast<const char*>(b + j * ldb + p + kDotPrefetch), _MM_HINT_T0);
      bv[j] = _mm512_maskz_loadu_ps(mask, b + j * ldb + p);
    }
#pragma GCC unroll 4
    for (int i = 0; i < MI; ++i) _mm_prefetch(reinterpret_cast<const char*>(a + i * lda + p + kDotPrefetch), _MM_HINT_T0);
#pragma GCC unroll 4
    for (int i = 0; i < MI; ++i) {
      const __m512 av = _mm512_maskz_loadu_ps(mask, a + i * lda + p);
#pragma GCC unroll 4
      for (int j = 0; j < NJ; ++j) acc[i][j] = _mm512_fmadd_ps(av, bv[j], acc[i][j]);
    }
  }
  for (int i = 0; i < MI; ++i)
    for (int j = 0; j < NJ; ++j) c[i * rs + j * cs] = _mm512_reduce_add_ps(acc[i][j]);  // the tree 8, 4, 2, 1
}

// AVX2 + FMA: 8-lane accumulators (AVX-512's 16 do not fit 16 ymm registers in tiles large
// enough to keep the loads below the FMAs), so its sums are its own, not AVX-512's bits. A 3 x 4
// tile holds 12 accumulators + 3 rows of a + 1 of b: 7 loads per 12 FMAs. Full 8-float chunks load
// unmasked; only the k % 8 tail is masked. Each element is the lane-wise sum over the chunks, then
// the tree 4, 2, 1: its value depends on its two rows only, never on the tile it is computed in.
template <int MI, int NJ>
__attribute__((target("avx2,fma"))) void dot_tile_avx2(std::int64_t k, const float* a, std::int64_t lda,
                                                       const float* b, std::int64_t ldb, float* c, std::int64_t rs,
                                                       std::int64_t cs) {
  static_assert(MI * NJ + MI + 1 <= 16, "accumulators beyond 16 ymm registers spill");
  __m256 acc[MI][NJ];
  for (int i = 0; i < MI; ++i)
    for (int j = 0; j < NJ; ++j) acc[i][j] = _mm256_setzero_ps();
  const std::int64_t k16 = k / 16 * 16, k8 = k / 8 * 8;
  std::int64_t       p   = 0;
  for (; p < k16; p += 16) {
    // one prefetch per cache line and row: whichever operand is the weights streams from memory
#pragma GCC unroll 4
    for (int j = 0; j < NJ; ++j) _mm_prefetch(reinterpret_cast<const char*>(b + j * ldb + p + kDotPrefetch), _MM_HINT_T0);
#pragma GCC unroll 4
    for (int i = 0; i < MI; ++i) _mm_prefetch(reinterpret_cast<const char*>(a + i * lda + p + kDotPrefetch), _MM_HINT_T0);
#pragma GCC unroll 2
    for (int h = 0; h < 16; h += 8) {
      __m256 av[MI];
#pragma GCC unroll 4
      for (int i = 0; i < MI; ++i) av[i] = _mm256_loadu_ps(a + i * lda + p + h);
#pragma GCC unroll 4
      for (int j = 0; j < NJ; ++j) {
        const __m256 bv = _mm256_loadu_ps(b + j * ldb + p + h);
#pragma GCC unroll 4
        for (int i = 0; i < MI; ++i) acc[i][j] = _mm256_fmadd_ps(av[i], bv, acc[i][j]);
      }
    }
  }
  for (; p < k; p += 8) {
    const __m256i mask = _mm256_cmpgt_epi32(_mm256_set1_epi32(static_cast<int>(std::min<std::int64_t>(k - p, 8))),
                                            _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7));
    const bool full = p < k8;
    __m256     av[MI];
#pragma GCC unroll 4
    for (int i = 0; i < MI; ++i) av[i] = full ? _mm256_loadu_ps(a + i * lda + p) : _mm256_maskload_ps(a + i * lda + p, mask);
#pragma GCC unroll 4
    for (int j = 0; j < NJ; ++j) {
      const __m256 bv = full ? _mm256_loadu_ps(b + j * ldb + p) : _mm256_maskload_ps(b + j * ldb + p, mask);
#pragma GCC unroll 4
      for (int i = 0; i < MI; ++i) acc[i][j] = _mm256_fmadd_ps(av[i], bv, acc[i][j]);
    }
  }
  for (int i = 0; i < MI; ++i)
    for (int j = 0; j < NJ; ++j) {
      const __m128 s4 = _mm_add_ps(_mm256_castps256_ps128(acc[i][j]), _mm256_extractf128_ps(acc[i][j], 1));
      const __m128 s2 = _mm_add_ps(s4, _mm_movehl_ps(s4, s4));
      const __m128 s1 = _mm_add_ss(s2, _mm_shuffle_ps(s2, s2, 1));
      c[i * rs + j * cs] = _mm_cvtss_f32(s1);
    }
}
#pragma GCC diagnostic pop
#endif

// Portable version of the same sums (lane-wise accumulation, then the tree 8, 4, 2, 1).
template <int MI, int NJ>
void dot_tile_portable(std::int64_t k, const float* a, std::int64_t lda, const float* b, std::int64_t ldb, float* c,
                       std::int64_t rs, std::int64_t cs) {
  float acc[MI][NJ][kDotLanes] = {};
  for (std::int64_t p = 0; p < k; ++p)
    for (int i = 0; i < MI; ++i)
      for (int j = 0; j < NJ; ++j) acc[i][j][p % kDotLanes] += a[i * lda + p] * b[j * ldb + p];
  for (int i = 0; i < MI; ++i)
    for (int j = 0; j < NJ; ++j) {
      float* v = acc[i][j];
      for (int w = kDotLanes / 2; w >= 1; w /= 2)
        for (int l = 0; l < w; ++l) v[l] += v[l + w];
      c[i * rs + j * cs] = v[0];
    }
}

#define LOOM_DOT_TILES(F)                                                                   \
  {                                                                                         \
    {F<1, 1>, F<1, 2>, F<1, 3>, F<1, 4>}, {F<2, 1>, F<2, 2>, F<2, 3>, F<2, 4>},             \
        {F<3, 1>, F<3, 2>, F<3, 3>, F<3, 4>}, {F<4, 1>, F<4, 2>, F<4, 3>, F<4, 4>}          \
  }
const DotTile kPortableTiles[4][4] = LOOM_DOT_TILES(dot_tile_portable);
#if LOOM_HAVE_X86_TILES
const DotTile kAvx512Tiles[4][4] = LOOM_DOT_TILES(dot_tile_avx512);
const DotTile kAvx2Tiles[3][4]   = {{dot_tile_avx2<1, 1>, dot_tile_avx2<1, 2>, dot_tile_avx2<1, 3>, dot_tile_avx2<1, 4>},
                                     {dot_tile_avx2<2, 1>, dot_tile_avx2<2, 2>, dot_tile_avx2<2, 3>, dot_tile_avx2<2, 4>},
                                     {dot_tile_avx2<3, 1>, dot_tile_avx2<3, 2>, dot_tile_avx2<3, 3>, dot_tile_avx2<3, 4>}};
#endif
#undef LOOM_DOT_TILES

void dots_with(const DotTile (&tiles)[4][4], std::int64_t m, std::int64_t n, std::int64_t k, const float* a,
               std::int64_t lda, const float* b, std::int64_t ldb, float* c, std::int64_t rs, std::int64_t cs) {
  for (std::int64_t i = 0; i < m; i += 4)
    for (std::int64_t j = 0; j < n; j += 4)
      tiles[std::min<std::int64_t>(4, m - i) - 1][std::min<std::int64_t>(4, n - j) - 1](
          k, a + i * lda, lda, b + j * ldb, ldb, c + i * rs + j * cs, rs, cs);
}

#if LOOM_HAVE_X86_TILES
// 3 x 4 tiles, smaller at the edges
void dots_avx2(std::int64_t m, std::int64_t n, std::int64_t k, const float* a, std::int64_t lda, const float* b,
               std::int64_t ldb, float* c, std::int64_t rs, std::int64_t cs) {
  for (std::int64_t i = 0; i < m; i += 3)
    for (std::int64_t j = 0; j < n; j += 4)
      kAvx2Tiles[std::min<std::int64_t>(3, m - i) - 1][std::min<std::int64_t>(4, n - j) - 1](
          k, a + i * lda, lda, b + j * ldb, ldb, c + i * rs + j * cs, rs, cs);
}
#endif

}  // namespace

bool dot_kernel_available(DotKernel kernel) {
  switch (kernel) {
    case DotKernel::best:
    case DotKernel::portable: return true;
#if LOOM_HAVE_X86_TILES
    case DotKernel::avx512: return __builtin_cpu_supports("avx512f");
    case DotKernel::avx2: return __builtin_cpu_supports("avx2") && __builtin_cpu_supports("fma");
#else
    case DotKernel::avx512:
    case DotKernel::avx2: return false;
#endif
  }
  return false;
}

// Measured (docs/results.md, "GEMM backends"): on the U-Net's shapes libxsmm's JIT kernels are the
// fastest allocation-free choice (about 1.6x Eigen's, 2.2x OpenBLAS's AVX2 kernels that
// OPENBLAS_CORETYPE=Haswell selects); oneDNN's dnnl_sgemm is as fast but mallocs its packing
// buffer on every call. Eigen takes what libxsmm cannot do (op(B) = B^T, alpha != 1), except
// op(A) = A^T with a long inner dimension (the Winograd weight gradients of the ResNet's first
// layers, k = 2,304-7,744 at batch 64), where OpenBLAS runs 1.5x Eigen (tools/bench/bench_gemm.cpp,
// "wino2d_dw"); with shorter k, two threads calling OpenBLAS at once ran the U-Net's weight
// gradients 2x slower (docs/results.md, "Tenth session").
GemmBackend gemm_backend_for(bool ta, bool tb, std::int64_t /*m*/, std::int64_t /*n*/, std::int64_t k) {
  if (ta && !tb && k >= 2048) return GemmBackend::openblas;
  return !tb && k <= 8192 ? GemmBackend::xsmm : GemmBackend::eigen;
}

const char* gemm_backend_name(GemmBackend b) {
  switch (b) {
    case GemmBackend::eigen: return "eigen";
    case GemmBackend::openblas: return "openblas";
    case GemmBackend::xsmm: return "xsmm";
    case GemmBackend::automatic: return "automatic";
  }
  return "?";
}

void sgemm_with(GemmBackend backend, bool ta, bool tb, std::int64_t m, std::int64_t n, std::int64_t k, float alpha,
                const float* a, std::int64_t lda, const float* b, std::int64_t ldb, float beta, float* c,
                std::int64_t ldc) {
  if (m <= 0 || n <= 0) return;
  if (backend == GemmBackend::automatic) backend = gemm_backend_for(ta, tb, m, n, k);
  if (backend == GemmBackend::xsmm && xsmm_supports(tb, alpha, beta) &&
      sgemm_xsmm(ta, m, n, k, a, lda, b, ldb, beta, c, ldc))
    return;
  if (backend == GemmBackend::openblas) sgemm_openblas(ta, tb, m, n, k, alpha, a, lda, b, ldb, beta, c, ldc);
  else sgemm_eigen(ta, tb, m, n, k, alpha, a, lda, b, ldb, beta, c, ldc);
}

void sgemm(bool ta, bool tb, std::int64_t m, std::int64_t n, std::int64_t k, float alpha, const float* a,
           std::int64_t lda, const float* b, std::int64_t ldb, float beta, float* c, std::int64_t ldc) {
  sgemm_with(GemmBackend::automatic, ta, tb, m, n, k, alpha, a, lda, b, ldb, beta, c, ldc);
}

void dots_nt_with(DotKernel kernel, std::int64_t m, std::int64_t n, std::int64_t k, const float* a, std::int64_t lda,
                  const float* b, std::int64_t ldb, float* c, std::int64_t rs_c, std::int64_t cs_c) {
  if (kernel == DotKernel::best) {  // resolved once; an explicit choice is checked on every call
    static const DotKernel fastest = dot_kernel_available(DotKernel::avx512) ? DotKernel::avx512
                                     : dot_kernel_available(DotKernel::avx2) ? DotKernel::avx2
                                                                             : DotKernel::portable;
    kernel = fastest;
  } else if (!dot_kernel_available(kernel)) {
    throw std::invalid_argument("dots_nt_with: this CPU cannot run the kernel asked for");
  }
  switch (kernel) {
#if LOOM_HAVE_X86_TILES
    case DotKernel::avx512: return dots_with(kAvx512Tiles, m, n, k, a, lda, b, ldb, c, rs_c, cs_c);
    case DotKernel::avx2: return dots_avx2(m, n, k, a, lda, b, ldb, c, rs_c, cs_c);
#endif
    default: return dots_with(kPortableTiles, m, n, k, a, lda, b, ldb, c, rs_c, cs_c);
  }
}

void dots_nt(std::int64_t m, std::int64_t n, std::int64_t k, const float* a, std::int64_t lda, const float* b,
             std::int64_t ldb, float* c, std::int64_t rs_c, std::int64_t cs_c) {
  dots_nt_with(DotKernel::best, m, n, k, a, lda, b, ldb, c, rs_c, cs_c);
}

void dots_nt_ref(std::int64_t m, std::int64_t n, std::int64_t k, const float* a, std::int64_t lda, const float* b,
                 std::int64_t ldb, float* c, std::int64_t rs_c, std::int64_t cs_c) {
  for (std::int64_t i = 0; i < m; ++i)
    for (std::int64_t j = 0; j < n; ++j) {
      double acc = 0.0;
      for (std::int64_t p = 0; p < k; ++p) acc += static_cast<double>(a[i * lda + p]) * b[j * ldb + p];
      c[i * rs_c + j * cs_c] = static_cast<float>(acc);
    }
}

}  // namespace loom::ops
