// Benchmark (not a test): SGEMM GFLOP/s of the candidate backends on this machine, one call on one
// thread (how loom's kernels use them: fixed work items, no BLAS threads), for a large square
// product and for the shapes of ConditionalUnet1D's convolutions (im2col GEMMs of 16 batch rows):
//   eigen_expr  Eigen 3.4's own GEMM through an expression (mallocs its packing buffers per call)
//   eigen       loom's sgemm Eigen backend: the same kernels, packing buffers allocated once
//   openblas    cblas_sgemm from OpenBLAS (openmp build, 1 thread; kernels per OPENBLAS_CORETYPE)
//   dnnl        oneDNN 2.6's dnnl_sgemm (OpenMP set to 1 thread)
//   xsmm        libxsmm 1.17 JIT kernels (smmdispatch, tiled 64x64 when the shape is too big)
// plus loom's matmul op on 1 and 2 threads for the square case.
//   loom_bench_gemm [--reps 20] [--square 1024]
// Prints one JSON line per (shape, backend): median and best GFLOP/s, max |error| vs a double
// reference (relative to the largest |C|).
#include <Eigen/Core>
#include <cblas.h>
#include <dnnl.h>
#include <fmt/format.h>
#include <libxsmm.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <string>
#include <vector>

#include "graph/program.h"
#include "common/rng.h"
#include "ops/gemm.h"
#include "ops/ops.h"
#include "runtime/tbb_parallel.h"

extern "C" void openblas_set_num_threads(int);
extern "C" void omp_set_num_threads(int);
extern "C" char* openblas_get_corename();

using namespace loom;

namespace {

struct Case {
  const char*  name;
  bool         ta, tb;
  std::int64_t m, n, k;
};

template <typename F>
std::pair<double, double> time_gflops(double flops, int reps, F&& f) {
  std::vector<double> g;
  f();  // warm-up
  // repeat small products so one sample lasts >= ~2 ms
  int inner = std::max(1, static_cast<int>(2e-3 / (flops / 50e9)));
  for (int r = 0; r < reps; ++r) {
    const auto t0 = std::chrono::steady_clock::now();
    for (int i = 0; i < inner; ++i) f();
    const double s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    g.push_back(flops * inner / s * 1e-9);
  }
  std::sort(g.begin(), g.end());
  return {g[g.size() / 2], g.back()};
}

using MatR = Eigen::Matrix<float, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;
using CMap = Eigen::Map<const MatR>;

}  // namespace

int main(int argc, char** argv) {
  std::int64_t sq = 1024;
  int          reps = 20;
  for (int i = 1; i + 1 < argc; i += 2) {
    const std::string k = argv[i];
    if (k == "--square") sq = std::stoll(argv[i + 1]);
    else if (k == "--reps") reps = std::stoi(argv[i + 1]);
  }
  openblas_set_num_threads(1);
  omp_set_num_threads(1);
  libxsmm_init();
  fmt::print(stderr, "openblas core: {}\n", openblas_get_corename());

  // conv1d forward: W [Co, Ci*5] x cols [Ci*5, 16*T]; dx: W^T dyg; dw: dyg [Co, B*T] x cols^T, or
  // (what conv1d_dw does now) its transpose cols [128, B*T] x dyt [B*T, Co] as a plain NN product
  const std::vector<Case> cases = {
      {"square", false, false, sq, sq, sq},
      {"small_fwd_l1 64x256x320", false, false, 64, 256, 320},
      {"small_fwd_l2 128x128x640", false, false, 128, 128, 640},
      {"small_fwd_l3 256x64x1280", false, false, 256, 64, 1280},
      {"small_dx_l1 320x256x64 (A^T)", true, false, 320, 256, 64},
      {"small_dw_l1 64x128x1024 (B^T)", false, true, 64, 128, 1024},
      {"small_dw_l1 as NN: cols dyt 128x64x1024", false, false, 128, 64, 1024},
      {"paper_fwd_l1 256x256x1280", false, false, 256, 256, 1280},
      // Winograd F(4, 5) point products (ops/conv1d_winograd.h), B = 64: forward Vt Ut
      // [cols, co] = [cols, ci] [ci, co]; weight gradient dMt^T Vt [co, ci] = [cols, co]^T [cols, ci]
      {"wino_fwd_l1 256x64x64", false, false, 256, 64, 64},
      {"wino_fwd_l2 128x128x128", false, false, 128, 128, 128},
      {"wino_fwd_l3 64x256x256", false, false, 64, 256, 256},
      {"wino_dw_l1 64x64x256 (A^T)", true, false, 64, 64, 256},
      {"wino_dw_l3 256x256x64 (A^T)", true, false, 256, 256, 64},
      {"wino_dw_l1 as NN 64x64x256", false, false, 64, 64, 256},
      // F(2x2, 3x3) weight gradients of the ResNet's layers at B = 64 (84x84 input)
      {"wino2d_dw_layer1 64x64x7744 (A^T)", true, false, 64, 64, 7744},
      {"wino2d_dw_layer3 256x256x576 (A^T)", true, false, 256, 256, 576},
      {"wino2d_dw_layer4 128x512x256 (A^T)", true, false, 128, 512, 256},
      {"wino2d_dw_layer4 as NN 128x512x256", false, false, 128, 512, 256},
      {"wino_dw_l3 as NN 256x256x64", false, false, 256, 256, 64},
      // batch 1 (sampling): one sample's time steps are the GEMM's columns
      {"b1_small_fwd_l1 64x16x320", false, false, 64, 16, 320},
      {"b1_small_fwd_l3 256x4x1280", false, false, 256, 4, 1280},
      {"b1_small_mid 256x4x1280", false, false, 256, 4, 1280},
      {"b1_paper_fwd_l3 1024x4x5120", false, false, 1024, 4, 5120},
      {"b1_paper_up 512x8x10240", false, false, 512, 8, 10240},
      {"paper_fwd_l3 1024x64x5120", false, false, 1024, 64, 5120},
      {"paper_dx_l3 5120x64x1024 (A^T)", true, false, 5120, 64, 1024},
      {"paper_dw_l3 1024x128x256 (B^T)", false, true, 1024, 128, 256},
      {"paper_dw_l3 as NN: cols dyt 128x1024x256", false, false, 128, 1024, 256},
  };
  Rng rng(3);
  for (const Case& cs : cases) {
    const std::int64_t ar = cs.ta ? cs.k : cs.m, ac = cs.ta ? cs.m : cs.k;
    const std::int64_t br = cs.tb ? cs.n : cs.k, bc = cs.tb ? cs.k : cs.n;
    std::vector<float> a(static_cast<std::size_t>(ar * ac)), b(static_cast<std::size_t>(br * bc)),
        c(static_cast<std::size_t>(cs.m * cs.n));
    for (float& v : a) v = rng.uniform(-1, 1);
    for (float& v : b) v = rng.uniform(-1, 1);
    // double reference on a sample of rows (all rows for small cases)
    const std::int64_t step = std::max<std::int64_t>(1, cs.m / 64);
    std::vector<double> ref(static_cast<std::size_t>(cs.m * cs.n), 0.0);
    double              cmax = 0;
    for (std::int64_t i = 0; i < cs.m; i += step)
      for (std::int64_t j = 0; j < cs.n; ++j) {
        double s = 0;
        for (std::int64_t p = 0; p < cs.k; ++p)
          s += double{cs.ta ? a[static_cast<std::size_t>(p * ac + i)] : a[static_cast<std::size_t>(i * ac + p)]} *
               (cs.tb ? b[static_cast<std::size_t>(j * bc + p)] : b[static_cast<std::size_t>(p * bc + j)]);
        ref[static_cast<std::size_t>(i * cs.n + j)] = s;
        cmax = std::max(cmax, std::abs(s));
      }
    auto err = [&] {
      double e = 0;
      for (std::int64_t i = 0; i < cs.m; i += step)
        for (std::int64_t j = 0; j < cs.n; ++j)
          e = std::max(e, std::abs(c[static_cast<std::size_t>(i * cs.n + j)] - ref[static_cast<std::size_t>(i * cs.n + j)]));
      return e / cmax;
    };
    const double flops = 2.0 * cs.m * cs.n * cs.k;
    auto report = [&](const char* backend, std::pair<double, double> r) {
      fmt::print("{{\"case\": \"{}\", \"m\": {}, \"n\": {}, \"k\": {}, \"backend\": \"{}\", \"threads\": 1, "
                 "\"gflops_median\": {:.1f}, \"gflops_best\": {:.1f}, \"rel_err\": {:.1e}}}\n",
                 cs.name, cs.m, cs.n, cs.k, backend, r.first, r.second, err());
      std::fflush(stdout);
    };
    {
      const CMap A(a.data(), ar, ac), B(b.data(), br, bc);
      Eigen::Map<MatR> C(c.data(), cs.m, cs.n);
      report("eigen_expr", time_gflops(flops, reps, [&] {
               if (!cs.ta && !cs.tb) C.noalias() = A * B;
               else if (cs.ta && !cs.tb) C.noalias() = A.transpose() * B;
               else if (!cs.ta) C.noalias() = A * B.transpose();
               else C.noalias() = A.transpose() * B.transpose();
             }));
    }
    for (auto be : {ops::GemmBackend::eigen, ops::GemmBackend::openblas})
      report(ops::gemm_backend_name(be), time_gflops(flops, reps, [&] {
               ops::sgemm_with(be, cs.ta, cs.tb, cs.m, cs.n, cs.k, 1.0f, a.data(), ac, b.data(), bc, 0.0f, c.data(), cs.n);
             }));
    report("dnnl", time_gflops(flops, reps, [&] {
             dnnl_sgemm(cs.ta ? 'T' : 'N', cs.tb ? 'T' : 'N', cs.m, cs.n, cs.k, 1.0f, a.data(), ac, b.data(), bc, 0.0f,
                        c.data(), cs.n);
           }));
    if (!cs.ta && !cs.tb) {
      // column-major view: C^T [n, m] = B^T [n, k] A^T [k, m]
      const float        one = 1, zero = 0;
      const libxsmm_blasint lda = static_cast<libxsmm_blasint>(cs.n), ldb = static_cast<libxsmm_blasint>(cs.k),
                            ldc = static_cast<libxsmm_blasint>(cs.n);
      std::int64_t       tm = cs.n, tn = cs.m;
      libxsmm_smmfunction f = libxsmm_smmdispatch(static_cast<libxsmm_blasint>(tm), static_cast<libxsmm_blasint>(tn),
                                                  static_cast<libxsmm_blasint>(cs.k), &lda, &ldb, &ldc, &one, &zero,
                                                  nullptr, nullptr);
      if (f == nullptr) {
        tm = tn = 64;
        f = libxsmm_smmdispatch(64, 64, static_cast<libxsmm_blasint>(cs.k), &lda, &ldb, &ldc, &one, &zero, nullptr,
                                nullptr);
      }
      if (f != nullptr)
        report(tm == cs.n ? "xsmm" : "xsmm_tiled64", time_gflops(flops, reps, [&] {
                 for (std::int64_t j = 0; j < cs.m; j += tn)
                   for (std::int64_t i = 0; i < cs.n; i += tm) f(b.data() + i, a.data() + j * cs.k, c.data() + j * cs.n + i);
               }));
      else fmt::print(stderr, "xsmm: no kernel for {}\n", cs.name);
    }
  }

  // the square case through loom's matmul op (per 64-row blocks over TbbParallel)
  graph::Graph        g;
  const graph::Tensor x = g.input("a", {sq, sq}), w = g.input("b", {sq, sq});
  const graph::Tensor y = ops::matmul(x, w);
  graph::ParamStore   ps;
  for (int threads : {1, 2}) {
    graph::Program p(g, {y}, ps, {.workers = threads});
    for (float& v : p.input(x)) v = rng.uniform(-1, 1);
    for (float& v : p.input(w)) v = rng.uniform(-1, 1);
    runtime::TbbParallel par(threads);
    auto [m2, b2] = time_gflops(2.0 * sq * sq * sq, reps, [&] { p.run(par); });
    fmt::print("{{\"case\": \"loom_matmul_op square\", \"m\": {}, \"threads\": {}, \"gflops_median\": {:.1f}, "
               "\"gflops_best\": {:.1f}}}\n", sq, threads, m2, b2);
  }
  return 0;
}
