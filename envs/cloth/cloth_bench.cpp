// ClothFold benchmark and stress program (not a test): env steps/s on one core, the share of
// wall time inside SUNDIALS' CVode(), solver work per step, failures by reason.
//   loom_cloth_bench [--resolution cpu|softgym] [--episodes E] [--steps S] [--policy random|extreme|still|expert]
//                    [--seed N] [--precond ldlt|jacobi] [--method euler|bdf] [--substeps K] [--lsetup L]
#include <chrono>
#include <ctime>
#include <limits>
#include <cstdio>
#include <cstdlib>
#include <random>
#include <string>
#include <vector>

#include "common/error.h"
#include "envs/cloth/cloth_expert.h"
#include "envs/cloth/cloth_fold.h"

using namespace loom::envs;
using namespace loom::envs::cloth;

int main(int argc, char** argv) {
  std::string resolution = "cpu", policy = "random", precond = "ldlt";
  int         episodes = 2, steps = 100;
  std::uint64_t seed = 1;
  double rtol = -1, atolx = -1, atolv = -1;
  int    maxord = -1, substeps = -1, lsetup = -1;
  std::string method = "bdf";
  double friction = -1, nlcoef = -1;
  int newton = -1, linearized = -1;
  for (int i = 1; i + 1 < argc; i += 2) {
    const std::string k = argv[i], v = argv[i + 1];
    if (k == "--resolution") resolution = v;
    else if (k == "--episodes") episodes = std::atoi(v.c_str());
    else if (k == "--steps") steps = std::atoi(v.c_str());
    else if (k == "--policy") policy = v;
    else if (k == "--seed") seed = std::strtoull(v.c_str(), nullptr, 10);
    else if (k == "--precond") precond = v;
    else if (k == "--rtol") rtol = std::atof(v.c_str());
    else if (k == "--atolx") atolx = std::atof(v.c_str());
    else if (k == "--atolv") atolv = std::atof(v.c_str());
    else if (k == "--maxord") maxord = std::atoi(v.c_str());
    else if (k == "--method") method = v;
    else if (k == "--substeps") substeps = std::atoi(v.c_str());
    else if (k == "--lsetup") lsetup = std::atoi(v.c_str());
    else if (k == "--friction") friction = std::atof(v.c_str());
    else if (k == "--newton") newton = std::atoi(v.c_str());
    else if (k == "--linearized") linearized = std::atoi(v.c_str());
    else if (k == "--nlcoef") nlcoef = std::atof(v.c_str());
    else {
      std::fprintf(stderr, "unknown flag %s\n", k.c_str());
      return 2;
    }
  }
  try {
    ClothFoldConfig cfg = ClothFoldConfig::named(resolution);
    cfg.integrator.precond = precond == "jacobi" ? Preconditioner::block_jacobi : Preconditioner::sparse_ldlt;
    if (rtol > 0) cfg.integrator.rtol = rtol;
    if (atolx > 0) cfg.integrator.atol_x = atolx;
    if (atolv > 0) cfg.integrator.atol_v = atolv;
    if (maxord > 0) cfg.integrator.max_order = maxord;
    cfg.integrator.method = method == "bdf" ? Method::cvode_bdf : Method::arkode_euler;
    if (substeps > 0) cfg.integrator.substeps = substeps;
    if (lsetup > 0) cfg.integrator.lsetup_every = lsetup;
    if (friction >= 0) cfg.physics.ground_friction = cfg.physics.self_friction = friction;
    if (newton > 0) cfg.integrator.max_newton = newton;
    if (linearized >= 0) cfg.integrator.linearized = linearized != 0;
    if (nlcoef > 0) cfg.integrator.nl_coef = nlcoef;
    Batch<ClothFold> batch(cfg, 1);
    ClothFold&       env  = batch.env(0);
    const Slot       slot = batch.buffers().slot(0);
    std::mt19937_64  rng(seed);
    std::uniform_real_distribution<float> u(-1.0f, 1.0f);
    std::vector<float> a(8);
    ClothFoldExpert    expert;
    long   total_steps = 0, failed = 0, particles = 0;
    double step_cpu = 0.0, step_seconds = 0.0, reset_seconds = 0.0, final_perf = 0.0;
    for (int e = 0; e < episodes; ++e) {
      auto t0 = std::chrono::steady_clock::now();
      env.reset(seed * 1000003ull + static_cast<std::uint64_t>(e), slot);
      reset_seconds += std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
      particles += env.dimx() * env.dimy();
      expert.reset(env);
      t0 = std::chrono::steady_clock::now();
      const std::clock_t c0 = std::clock();
      for (int t = 0; t < steps; ++t) {
        if (policy == "expert") expert.act(env, a);
        else for (float& x : a) {
          if (policy == "random") x = u(rng);
          else if (policy == "extreme") x = (rng() & 1) ? 1.0f : -1.0f;
          else x = 0.0f;
        }
        if (policy == "extreme" && (rng() % 50) == 0) a[rng() % 8] = std::numeric_limits<float>::quiet_NaN();
        const StepOutcome out = env.step(a, slot);
        failed += out.failed ? 1 : 0;
        if (out.failed) std::fprintf(stderr, "episode %d step %d failed: %s\n", e, t, env.last_failure().c_str());
        if (out.failed && policy == "expert") expert.reset(env);
        ++total_steps;
      }
      step_seconds += std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
      step_cpu += static_cast<double>(std::clock() - c0) / CLOCKS_PER_SEC;
      const float fp = batch.buffers().field<float>("normalized_performance")[0];
      final_perf += fp;
      if (policy == "expert") std::printf("episode %d: %dx%d final normalized performance %.4f\n", e, env.dimx(), env.dimy(), fp);
    }
    const IntegratorStats& st = env.integrator_stats();
    std::printf("resolution %s  policy %s  episodes %d x %d steps  mean particles %.0f\n", resolution.c_str(),
                policy.c_str(), episodes, steps, static_cast<double>(particles) / episodes);
    std::printf("env steps/s (one core): %.2f per CPU-second, %.2f per wall-second (reset %.3f s/episode)\n",
                total_steps / step_cpu, total_steps / step_seconds, reset_seconds / episodes);
    std::printf("failed steps %ld  by reason: integrator %llu non_finite %llu runaway %llu\n", failed,
                (unsigned long long)env.failure_counts()[1], (unsigned long long)env.failure_counts()[2],
                (unsigned long long)env.failure_counts()[3]);
    std::printf("last env's solver (since its last rebuild): CVODE steps %ld, Newton %ld, Krylov %ld, "
                "prec setups %ld, reinits %ld, conv fails %ld, err fails %ld, retries %ld; solver %.2f s (rhs %.2f, psetup %.2f, psolve %.2f)\n",
                st.steps, st.newton_iters, st.krylov_iters, st.prec_setups, st.reinits, st.conv_fails, st.err_fails, st.retries, st.cvode_seconds,
                st.rhs_seconds, st.psetup_seconds, st.psolve_seconds);
    std::printf("mean final normalized performance %.4f\n", final_perf / episodes);
  } catch (const loom::Error& e) {
    std::fprintf(stderr, "error: %s\n", e.what());
    return 1;
  }
  return 0;
}
