// One SGEMM entry point for every fast kernel that multiplies matrices (matmul, conv1d and its
// gradients, conv2d and its gradients): row-major operands, optional transposes, alpha/beta and
// leading dimensions, like cblas_sgemm(CblasRowMajor, ...).
//
//   C [m, n] = alpha * op(A) [m, k] * op(B) [k, n] + beta * C
//   op(A) = ta ? A^T : A, with A stored row-major as ta ? [k, m] : [m, k] with row stride lda
//   (same for B with tb and ldb; C has row stride ldc)
//
// Contract for callers (determinism): one call runs on the calling thread only -- no BLAS threads,
// ever -- and its result depends only on the operands and the shape, never on which worker calls
// it. Kernels get parallelism by splitting their output into fixed-size blocks and calling sgemm
// once per block (ops/kernel.h, graph/parallel.h).
//
// Allocation: after the first call on a thread, sgemm allocates nothing. Packing buffers are one
// per-thread buffer, grown to the largest block size seen and then kept (warm-up sizes it).
//
// Backends. The default is chosen per shape from measurements on this machine (docs/results.md,
// "GEMM backends"; tools/bench/bench_gemm.cpp reproduces them); sgemm_with() forces one, for
// benchmarks and tests. Every backend gives the same result to rounding, not bit for bit, so the
// choice must depend on the shape alone (it does) for runs to stay reproducible.
#pragma once

#include <cstdint>
#include <span>

namespace loom::ops {

enum class GemmBackend {
  eigen,     // Eigen 3.4's packed GEBP kernels (AVX-512 with -march=native), our packing buffers
  openblas,  // OpenBLAS cblas_sgemm, its threading switched off (kernels per OPENBLAS_CORETYPE)
  xsmm,      // libxsmm 1.17 JIT kernels: op(A) B with alpha 1, beta 0 or 1 (else falls back to eigen)
  automatic, // per shape, see gemm.cpp
};

void sgemm(bool ta, bool tb, std::int64_t m, std::int64_t n, std::int64_t k, float alpha, const float* a,
           std::int64_t lda, const float* b, std::int64_t ldb, float beta, float* c, std::int64_t ldc);

void sgemm_with(GemmBackend backend, bool ta, bool tb, std::int64_t m, std::int64_t n, std::int64_t k, float alpha,
                const float* a, std::int64_t lda, const float* b, std::int64_t ldb, float beta, float* c,
                std::int64_t ldc);

// C = A B^T for operands that are both contiguous along k, where m or n is small:
//   c[i * rs_c + j * cs_c] = sum_p a[i * lda + p] * b[j * ldb + p],   i < m, j < n, p < k.
// No packing, no allocation. Each element is one dot product accumulated lane-wise over chunks of
// p (8 floats with AVX2, 16 with AVX-512; the tail in the first lanes) and then reduced in a fixed
// tree, so its value depends only on its two rows -- never on m, n, the tiling or the calling
// thread. For the batch-1 products of sampling (a convolution with 4..16 output positions, a
// linear layer on one row), where a packed GEMM spends more time packing the weights than
// multiplying with them.
void dots_nt(std::int64_t m, std::int64_t n, std::int64_t k, const float* a, std::int64_t lda, const float* b,
             std::int64_t ldb, float* c, std::int64_t rs_c, std::int64_t cs_c);

// dots_nt's kernels: AVX-512 tiles (up to 4 x 4, 16 lanes), AVX2 + FMA tiles (up to 3 x 4, 8
// lanes: within rounding of AVX-512's, not its bits) or plain C++ (portable; its products and sums
// may round separately). `best` is the fastest this CPU runs, chosen once at run time, whatever
// -march the build used, so one machine always gets the same bits. dots_nt_with throws
// std::invalid_argument for a kernel this CPU cannot run.
enum class DotKernel { best, avx512, avx2, portable };
bool dot_kernel_available(DotKernel kernel);
void dots_nt_with(DotKernel kernel, std::int64_t m, std::int64_t n, std::int64_t k, const float* a, std::int64_t lda,
                  const float* b, std::int64_t ldb, float* c, std::int64_t rs_c, std::int64_t cs_c);

// Reference for dots_nt (tests): the same sums in double.
void dots_nt_ref(std::int64_t m, std::int64_t n, std::int64_t k, const float* a, std::int64_t lda, const float* b,
                 std::int64_t ldb, float* c, std::int64_t rs_c, std::int64_t cs_c);

// Which backend sgemm() uses for this shape.
GemmBackend gemm_backend_for(bool ta, bool tb, std::int64_t m, std::int64_t n, std::int64_t k);
const char* gemm_backend_name(GemmBackend b);

}  // namespace loom::ops
