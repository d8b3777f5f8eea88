// Benchmark (not a test): the cloth preconditioner's factorization by loom's line Cholesky (float,
// dense block-tridiagonal, line_cholesky.h) against CHOLMOD's supernodal sparse Cholesky (double,
// fill-reducing AMD or METIS ordering, BLAS-3 on supernodes), on the same matrix.
//
//   loom_cloth_cholmod_bench [--dimx 102] [--dimy 103] [--gamma 1e-3] [--reps 5]
//
// Why. At the reference resolution a CVODE setup (one factorization of P = I + gC + g^2 K at
// 5-11k particles) costs 30-140 ms and is most of the solver's time. The line factor does ~27 w^3
// multiply-adds per grid line (w the shorter side); a nested-dissection order needs several times
// fewer flops on a 2-D grid, so a general sparse Cholesky could be cheaper at these sizes.
//
// The matrix: the env's spring graph for a dimx x dimy cloth at SoftGym's spacing (stretch and
// shear springs; bend springs are lumped on the diagonal, as in the env), each spring's block
// (g^2 + g c) (k/m) n n^T with n the spring's direction in a randomly crumpled copy of the rest
// grid (so every block is full), ground contact terms on every particle's y, and I. Times are CPU
// time of this process, on one thread: OpenBLAS's threads are switched off, and Debian's CHOLMOD
// runs some loops on CHOLMOD_OMP_NUM_THREADS = 4 OpenMP threads (compiled in), which only the
// OMP_THREAD_LIMIT environment variable caps, so the program re-executes itself with it set to 1
// (with 4 threads on this 2-core machine its setups took twice as long).
#include "envs/cloth/cloth_model.h"
#include "envs/cloth/line_cholesky.h"

#include <cholmod.h>
#include <dlfcn.h>

#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <ctime>
#include <map>
#include <unistd.h>
#include <random>
#include <string>
#include <vector>

namespace {

double cpu_seconds() {
  timespec t{};
  clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &t);
  return static_cast<double>(t.tv_sec) + 1e-9 * static_cast<double>(t.tv_nsec);
}

struct Block {
  std::int32_t    i, j;
  Eigen::Matrix3d b;
};

}  // namespace

int main(int argc, char** argv) {
  using namespace loom::envs::cloth;
  if (std::getenv("OMP_THREAD_LIMIT") == nullptr) {  // read once when libgomp loads: set it and start again
    setenv("OMP_THREAD_LIMIT", "1", 1);
    execv("/proc/self/exe", argv);
    std::perror("execv /proc/self/exe (run with OMP_THREAD_LIMIT=1 instead)");
    return 1;
  }
  int    dimx = 102, dimy = 103, reps = 5;
  double gamma = 1e-3;  // s: CVODE's h * beta at the reference resolution's typical step (~1-2 ms)
  for (int a = 1; a + 1 < argc; a += 2) {
    const std::string k = argv[a], v = argv[a + 1];
    if (k == "--dimx") dimx = std::atoi(v.c_str());
    else if (k == "--dimy") dimy = std::atoi(v.c_str());
    else if (k == "--gamma") gamma = std::atof(v.c_str());
    else if (k == "--reps") reps = std::atoi(v.c_str());
    else {
      std::fprintf(stderr, "unknown flag %s (expected --dimx, --dimy, --gamma, --reps)\n", k.c_str());
      return 2;
    }
  }
  if (dimx < 2 || dimy < 2 || reps < 1 || !(gamma > 0.0)) {
    std::fprintf(stderr, "--dimx and --dimy must be >= 2, --reps >= 1, --gamma > 0\n");
    return 2;
  }
  if (auto* set_threads = reinterpret_cast<void (*)(int)>(dlsym(RTLD_DEFAULT, "openblas_set_num_threads")))
    set_threads(1);

  const ClothPhysics phys;
  const ClothModel   model(dimx, dimy, 0.00625, phys);
  const int          n = model.num_particles();
  std::mt19937       rng(1);
  std::normal_distribution<double> jitter(0.0, 0.3 * model.spacing());
  Eigen::VectorXd x = model.flat_positions(0.005);
  for (int d = 0; d < 3 * n; ++d) x[d] += jitter(rng);

  const double   scale = gamma * gamma + gamma * phys.spring_damping;  // of k/m n n^T
  std::vector<Block>           pairs;
  std::vector<Eigen::Matrix3d> diag(n, Eigen::Matrix3d::Identity());
  for (const Spring& s : model.springs()) {
    if (s.kind == SpringKind::bend) {  // lumped: its axial stiffness on both diagonals
      const double c = scale * s.k / model.mass();
      diag[s.i] += c * Eigen::Matrix3d::Identity();
      diag[s.j] += c * Eigen::Matrix3d::Identity();
      continue;
    }
    const Eigen::Vector3d   dir = (x.segment<3>(3 * s.j) - x.segment<3>(3 * s.i)).normalized();
    const Eigen::Matrix3d   b   = scale * s.k / model.mass() * dir * dir.transpose();
    pairs.push_back({s.i, s.j, b});
    diag[s.i] += b;
    diag[s.j] += b;
  }
  for (auto& d : diag) d(1, 1) += gamma * gamma * phys.contact_kappa + gamma * phys.contact_damping;
  const Eigen::VectorXd rhs = Eigen::VectorXd::Random(3 * n);

  // loom's line Cholesky, as the env uses it (float)
  LineCholesky line;
  line.init(dimx, dimy);
  double t0 = cpu_seconds();
  for (int r = 0; r < reps; ++r) {
    line.set_zero();
    for (int p = 0; p < n; ++p) line.set_diag(p, diag[p]);
    for (const Block& b : pairs) line.set_pair(b.i, b.j, -b.b);
    if (!line.factorize()) {
      std::fprintf(stderr, "line Cholesky: not positive definite\n");
      return 1;
    }
  }
  const double    line_setup = (cpu_seconds() - t0) / reps;
  Eigen::VectorXd x_line(3 * n);
  t0 = cpu_seconds();
  for (int r = 0; r < reps; ++r) line.solve(rhs, x_line);
  const double line_solve = (cpu_seconds() - t0) / reps;
  const double w = std::min(dimx, dimy), lines = std::max(dimx, dimy);
  std::printf("%dx%d cloth, %d unknowns, gamma %.1e s, OMP_THREAD_LIMIT=%s\n", dimx, dimy, 3 * n, gamma,
              std::getenv("OMP_THREAD_LIMIT"));
  std::printf("line Cholesky (float):       setup %7.1f ms  solve %6.2f ms  (~%.2e multiply-adds per setup: 27 w^3 per line)\n",
              1e3 * line_setup, 1e3 * line_solve, 27.0 * w * w * w * lines);

  // CHOLMOD: the lower triangle in compressed columns, then analyse once and refactor per setup
  std::vector<std::map<int, double>> cols(3 * n);
  auto put = [&](std::int32_t p, std::int32_t q, const Eigen::Matrix3d& b) {  // block (p, q), rows >= columns
    for (int a = 0; a < 3; ++a)
      for (int c = 0; c < 3; ++c)
        if (3 * p + a >= 3 * q + c) cols[3 * q + c][3 * p + a] += b(a, c);
  };
  for (int p = 0; p < n; ++p) put(p, p, diag[p]);
  for (const Block& b : pairs) b.i > b.j ? put(b.i, b.j, -b.b) : put(b.j, b.i, -b.b.transpose());
  std::size_t nnz = 0;
  for (const auto& c : cols) nnz += c.size();

  for (const int ordering : {CHOLMOD_AMD, CHOLMOD_METIS}) {
    cholmod_common cm;
    cholmod_start(&cm);
    cm.supernodal      = CHOLMOD_SUPERNODAL;
    cm.nmethods        = 1;
    cm.method[0].ordering = ordering;
    cholmod_sparse* A  = cholmod_allocate_sparse(3 * n, 3 * n, nnz, 1, 1, -1, CHOLMOD_REAL, &cm);
    auto*           Ap = static_cast<int*>(A->p);
    auto*           Ai = static_cast<int*>(A->i);
    auto*           Ax = static_cast<double*>(A->x);
    std::size_t     k  = 0;
    for (int c = 0; c < 3 * n; ++c) {
      Ap[c] = static_cast<int>(k);
      for (const auto& [row, v] : cols[c]) {
        Ai[k] = row;
        Ax[k] = v;
        ++k;
      }
    }
    Ap[3 * n] = static_cast<int>(k);
    t0 = cpu_seconds();
    cholmod_factor* L = cholmod_analyze(A, &cm);
    const double    analyse = cpu_seconds() - t0;
    t0 = cpu_seconds();
    for (int r = 0; r < reps; ++r) cholmod_factorize(A, L, &cm);
    const double setup = (cpu_seconds() - t0) / reps;
    if (cm.status != CHOLMOD_OK) {
      std::fprintf(stderr, "CHOLMOD: factorization failed (status %d)\n", cm.status);
      return 1;
    }
    cholmod_dense* B = cholmod_allocate_dense(3 * n, 1, 3 * n, CHOLMOD_REAL, &cm);
    for (int d = 0; d < 3 * n; ++d) static_cast<double*>(B->x)[d] = rhs[d];
    cholmod_dense* X = nullptr;
    t0 = cpu_seconds();
    for (int r = 0; r < reps; ++r) {
      if (X) cholmod_free_dense(&X, &cm);
      X = cholmod_solve(CHOLMOD_A, L, B, &cm);
    }
    const double solve = (cpu_seconds() - t0) / reps;
    double       diff = 0.0, scale_x = 0.0;
    for (int d = 0; d < 3 * n; ++d) {
      diff    = std::max(diff, std::abs(static_cast<double*>(X->x)[d] - x_line[d]));
      scale_x = std::max(scale_x, std::abs(x_line[d]));
    }
    std::printf("CHOLMOD supernodal (%s): setup %7.1f ms  solve %6.2f ms  (analysis once %.1f ms; %.2e flops per setup, "
                "nnz(L) %.2e; max |x - x_line| / max |x_line| %.1e)\n",
                ordering == CHOLMOD_AMD ? "AMD  " : "METIS", 1e3 * setup, 1e3 * solve, 1e3 * analyse, cm.fl, cm.lnz,
                diff / scale_x);
    cholmod_free_dense(&X, &cm);
    cholmod_free_dense(&B, &cm);
    cholmod_free_factor(&L, &cm);
    cholmod_free_sparse(&A, &cm);
    cholmod_finish(&cm);
  }
  return 0;
}
