// Batch-1 products with the weights streamed from memory, as in sampling (each weight matrix is
// read once per denoising step): ops::dots_nt against ops::sgemm (the backend sgemm picks) for
// the U-Net's linear layers on one row (x [m, k] W[n, k]^T) and its batch-1 convolutions
// (W [co, ci*k] times the windows of 4..16 output positions). One thread; GB/s of weights read.
//
//   loom_bench_dots [copies=40] [reps=50]
//
// `copies` distinct weight matrices are cycled so that none stays in cache (copies x the matrix
// size should exceed the last-level cache share). Results: docs/results.md, "Batch-1 products".
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <utility>
#include <vector>

#include "common/rng.h"
#include "ops/gemm.h"

namespace {

struct Shape {
  const char* what;
  long        m, n, k;  // C [m, n] = A [m, k] B^T; linear: A = x (m rows), B = W; conv: A = W, B = windows
  bool        weights_are_b;
};

}  // namespace

int main(int argc, char** argv) {
  using namespace loom;
  const int copies = argc > 1 ? std::atoi(argv[1]) : 40, reps = argc > 2 ? std::atoi(argv[2]) : 50;
  const Shape shapes[] = {
      {"linear 1 x 296 -> 512 (FiLM, small U-Net)", 1, 512, 296, true},
      {"linear 1 x 296 -> 1024", 1, 1024, 296, true},
      {"linear 2 x 296 -> 512", 2, 512, 296, true},
      {"conv1d 256 <- 256x5, To 4", 256, 4, 1280, false},
      {"conv1d 128 <- 128x5, To 8", 128, 8, 640, false},
      {"conv1d 64 <- 64x5, To 16", 64, 16, 320, false},
  };
  // every dots_nt kernel this CPU runs, then sgemm
  std::vector<std::pair<const char*, ops::DotKernel>> kernels;
  for (auto [name, kernel] : {std::pair{"avx512", ops::DotKernel::avx512}, std::pair{"avx2", ops::DotKernel::avx2},
                              std::pair{"portable", ops::DotKernel::portable}})
    if (ops::dot_kernel_available(kernel)) kernels.emplace_back(name, kernel);
  std::printf("| product | weights MB |");
  for (auto& kn : kernels) std::printf(" dots_nt %s us (GB/s) |", kn.first);
  std::printf(" sgemm us (GB/s) |\n|---|---:|");
  for (std::size_t i = 0; i <= kernels.size(); ++i) std::printf("---:|");
  std::printf("\n");
  for (const Shape& s : shapes) {
    Rng                             rng(7);
    const long                      wsize = s.weights_are_b ? s.n * s.k : s.m * s.k;
    std::vector<std::vector<float>> w(static_cast<std::size_t>(copies), std::vector<float>(static_cast<std::size_t>(wsize)));
    for (auto& m : w)
      for (float& v : m) v = rng.uniform(-1, 1);
    const long         osize = s.weights_are_b ? s.m * s.k : s.n * s.k;  // the small operand, [rows, k]
    std::vector<float> other(static_cast<std::size_t>(osize)), other_t(static_cast<std::size_t>(osize)),
        c(static_cast<std::size_t>(s.m * s.n));
    for (float& v : other) v = rng.uniform(-1, 1);
    const long rows = s.weights_are_b ? s.m : s.n;  // the small operand transposed to [k, rows] for sgemm NN
    for (long r = 0; r < rows; ++r)
      for (long p = 0; p < s.k; ++p) other_t[static_cast<std::size_t>(p * rows + r)] = other[static_cast<std::size_t>(r * s.k + p)];
    auto time = [&](auto&& f) {
      for (int i = 0; i < copies; ++i) f(w[static_cast<std::size_t>(i)].data());
      const auto t0 = std::chrono::steady_clock::now();
      for (int r = 0; r < reps; ++r)
        for (int i = 0; i < copies; ++i) f(w[static_cast<std::size_t>(i)].data());
      return std::chrono::duration<double, std::micro>(std::chrono::steady_clock::now() - t0).count() / reps / copies;
    };
    const double mb = static_cast<double>(wsize) * 4e-6;
    std::printf("| %s | %.2f |", s.what, mb);
    auto print = [&](double us) { std::printf(" %.1f (%.1f) |", us, mb * 1e3 / us); };
    // linear: C [m, n] = x W^T (matmul's layout: B transposed); conv: C [co, To] = W [co, ci*k]
    // cols [ci*k, To] (conv1d's im2col layout)
    auto dots = [&](ops::DotKernel kernel, const float* wp) {
      const float *lhs = s.weights_are_b ? other.data() : wp, *rhs = s.weights_are_b ? wp : other.data();
      ops::dots_nt_with(kernel, s.m, s.n, s.k, lhs, s.k, rhs, s.k, c.data(), s.n, 1);
    };
    auto gemm = [&](const float* wp) {
      if (s.weights_are_b) ops::sgemm(false, true, s.m, s.n, s.k, 1.0f, other.data(), s.k, wp, s.k, 0.0f, c.data(), s.n);
      else ops::sgemm(false, false, s.m, s.n, s.k, 1.0f, wp, s.k, other_t.data(), s.n, 0.0f, c.data(), s.n);
    };
    for (auto& kn : kernels) print(time([&](const float* wp) { dots(kn.second, wp); }));
    print(time(gemm));
    std::printf("\n");
  }
}
