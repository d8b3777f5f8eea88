// ClothFold benchmark and stress program (not a test): env steps/s on one core, the share of
// wall time inside SUNDIALS' CVode(), solver work per step, failures by reason.
//   loom_cloth_bench [--config FILE|PRESET] [--set key.path=value ...]   (the ClothFold config loom env clothfold
//                    and loom demos take, envs/cloth/cloth_config.h; the flags below override it)
//                    [--resolution cpu|softgym] [--episodes E] [--steps S] [--policy random|extreme|still|expert]
//                    [--expert gentle|dmfd]   (the scripted expert's named config, cloth_expert.h)
//                    [--lift-speed V] [--carry-speed V] [--stale-targets 0|1]   (override its fields)
//                    [--seed N] [--first E] [--precond line|ldlt|jacobi] [--method euler|bdf|xpbd] [--substeps K]
//                    [--lsetup L] [--dgmax G] [--rtol R] [--atolx A] [--atolv A] [--maxord Q]
//                    [--smooth DELTA_m] [--feps EPS_m/s] [--stick K_t] [--friction MU] [--self-friction MU] [--self-feps EPS_m/s] [--stretch K_N/m] [--shear K_N/m] [--reuse 0|1] [--frame-stops 0|1] [--krylov 0|1]
//                    [--fast-vectors 0|1] [--line-max-side N] [--images PX]   (PX > 0: also render the env's image each step)
//                    [--trace 1]   (per env step: solver work, last step, worst local-error component)
//                    [--check 0|1]   (default 1: after every env step, count the mesh's self-intersections
//                                     and the lowest particle; their CPU time is not counted in the speed)
// Solver counters are summed over all episodes' steps; CPU time is the process's (std::clock). With the
// position-based solver (--method xpbd, or a config with env.integrator.method xpbd) "CVODE steps" are its
// substeps, "Newton" its sweeps, and a last line splits its time into springs, self-contacts and the rest.
// Each episode E draws its actions from its own stream (seed, E), so `--first E --episodes 1` replays it;
// the summary ends with the median and the five slowest episodes' CPU-s.
#include <algorithm>
#include <chrono>
#include <functional>
#include <cmath>
#include <ctime>
#include <limits>
#include <memory>
#include <cstdio>
#include <cstdlib>
#include <random>
#include <string>
#include <vector>

#include "common/error.h"
#include "envs/cloth/cloth_config.h"
#include "envs/cloth/cloth_expert.h"
#include "envs/cloth/cloth_fold.h"
#include "envs/cloth/cloth_mesh.h"

using namespace loom::envs;
using namespace loom::envs::cloth;

int main(int argc, char** argv) {
  std::string resolution = "cpu", policy = "random", precond, expert_name = "gentle", config;
  std::vector<std::string> sets;  // --set, repeatable
  bool        expert_given = false;
  int         episodes = 2, steps = 100;
  std::uint64_t seed = 1;
  double rtol = -1, atolx = -1, atolv = -1;
  int    maxord = -1, substeps = -1, lsetup = -1;
  std::string method;  // empty: the config's
  double friction = -1, self_friction = -1, self_feps = -1, nlcoef = -1, smooth = -1, feps = -1;
  double dgmax = -1;
  int    reuse = -1, first = 0;
  double stick = -1, stretch = -1, shear = -1;
  int    frame_stops = -1, krylov = -1, fast_vectors = -1, line_max_side = -1, images = 0;
  int newton = -1, linearized = -1, trace = 0, check = 1;
  double lift_speed = -1, carry_speed = -1, lift_inward = -1;  // override the named expert's
  int    stale_targets = -1;
  for (int i = 1; i + 1 < argc; i += 2) {
    const std::string k = argv[i], v = argv[i + 1];
    if (k == "--resolution") resolution = v;
    else if (k == "--episodes") episodes = std::atoi(v.c_str());
    else if (k == "--steps") steps = std::atoi(v.c_str());
    else if (k == "--policy") policy = v;
    else if (k == "--expert") expert_name = v, expert_given = true;
    else if (k == "--config") config = v;
    else if (k == "--set") sets.push_back(v);
    else if (k == "--lift-speed") lift_speed = std::atof(v.c_str());
    else if (k == "--carry-speed") carry_speed = std::atof(v.c_str());
    else if (k == "--lift-inward") lift_inward = std::atof(v.c_str());
    else if (k == "--stale-targets") stale_targets = std::atoi(v.c_str());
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
    else if (k == "--trace") trace = std::atoi(v.c_str());
    else if (k == "--check") check = std::atoi(v.c_str());
    else if (k == "--smooth") smooth = std::atof(v.c_str());
    else if (k == "--feps") feps = std::atof(v.c_str());
    else if (k == "--dgmax") dgmax = std::atof(v.c_str());
    else if (k == "--reuse") reuse = std::atoi(v.c_str());
    else if (k == "--first") first = std::atoi(v.c_str());
    else if (k == "--stick") stick = std::atof(v.c_str());
    else if (k == "--stretch") stretch = std::atof(v.c_str());
    else if (k == "--self-friction") self_friction = std::atof(v.c_str());
    else if (k == "--self-feps") self_feps = std::atof(v.c_str());
    else if (k == "--shear") shear = std::atof(v.c_str());
    else if (k == "--frame-stops") frame_stops = std::atoi(v.c_str());
    else if (k == "--krylov") krylov = std::atoi(v.c_str());
    else if (k == "--fast-vectors") fast_vectors = std::atoi(v.c_str());
    else if (k == "--line-max-side") line_max_side = std::atoi(v.c_str());
    else if (k == "--images") images = std::atoi(v.c_str());
    else {
      std::fprintf(stderr, "unknown flag %s\n", k.c_str());
      return 2;
    }
  }
  if (episodes < 1 || steps < 1) {
    std::fprintf(stderr, "--episodes and --steps must be at least 1 (got %d and %d)\n", episodes, steps);
    return 2;
  }
  try {
    const ClothRunConfig run = resolve_cloth_config(config, resolution, expert_given ? expert_name : "", sets);
    ClothFoldConfig      cfg = run.env;
    if (!precond.empty())
      cfg.integrator.precond = precond == "jacobi" ? Preconditioner::block_jacobi
                               : precond == "ldlt" ? Preconditioner::sparse_ldlt
                                                   : Preconditioner::line_cholesky;
    if (rtol > 0) cfg.integrator.rtol = rtol;
    if (atolx > 0) cfg.integrator.atol_x = atolx;
    if (atolv > 0) cfg.integrator.atol_v = atolv;
    if (maxord > 0) cfg.integrator.max_order = maxord;
    if (!method.empty())
      cfg.integrator.method = method == "bdf" ? Method::cvode_bdf : method == "xpbd" ? Method::xpbd : Method::arkode_euler;
    if (substeps > 0) cfg.integrator.substeps = substeps;
    if (lsetup > 0) cfg.integrator.lsetup_every = lsetup;
    if (friction >= 0) cfg.physics.ground_friction = cfg.physics.self_friction = friction;
    if (newton > 0) cfg.integrator.max_newton = newton;
    if (smooth >= 0) cfg.physics.contact_smooth = smooth;
    if (feps > 0) cfg.physics.friction_vel_eps = cfg.physics.self_friction_vel_eps = feps;
    if (dgmax > 0) cfg.integrator.dgamma_max = dgmax;
    if (reuse >= 0) cfg.integrator.reuse_step = reuse != 0;
    if (stick >= 0) cfg.physics.ground_stick_k = stick;
    if (stretch > 0) cfg.physics.stretch_k = stretch;
    if (self_friction >= 0) cfg.physics.self_friction = self_friction;
    if (self_feps > 0) cfg.physics.self_friction_vel_eps = self_feps;
    if (shear > 0) cfg.physics.shear_k = shear;
    if (frame_stops >= 0) cfg.frame_stops = frame_stops != 0;
    if (krylov >= 0) cfg.integrator.krylov = krylov != 0;
    if (fast_vectors >= 0) cfg.integrator.fast_vectors = fast_vectors != 0;
    if (line_max_side > 0) cfg.integrator.line_max_side = line_max_side;
    if (images > 0) cfg.image_size = images;
    if (linearized >= 0) cfg.integrator.linearized = linearized != 0;
    if (nlcoef > 0) cfg.integrator.nl_coef = nlcoef;
    Batch<ClothFold> batch(cfg, 1);
    ClothFold&       env  = batch.env(0);
    const Slot       slot = batch.buffers().slot(0);
    std::mt19937_64  rng(seed);
    std::uniform_real_distribution<float> u(-1.0f, 1.0f);
    std::vector<float> a(8);
    ClothExpertConfig ecfg = run.expert;
    if (lift_speed > 0) ecfg.lift_speed = lift_speed;
    if (carry_speed > 0) ecfg.carry_speed = carry_speed;
    if (lift_inward >= 0) ecfg.lift_inward = lift_inward;
    if (stale_targets >= 0) ecfg.stale_targets = stale_targets != 0;
    ClothFoldExpert    expert(ecfg);
    double             final_group = 0.0, final_fixation = 0.0;  // m, summed over episodes
    long   total_steps = 0, failed = 0, particles = 0, non_finite_outputs = 0;
    double step_cpu = 0.0, step_seconds = 0.0, reset_seconds = 0.0, final_perf = 0.0;
    IntegratorStats sum;  // solver work of the steps (not the resets), summed over episodes
    std::vector<std::pair<double, int>> episode_cpus;  // (CPU-s of its steps, episode)
    // --check: the mesh's self-intersections and the lowest particle after every step
    long   crossing_steps = 0, crossing_episodes = 0, max_crossings = 0, below_steps = 0, layer_steps = 0, layer_episodes = 0;
    double lowest = std::numeric_limits<double>::infinity(), check_cpu = 0.0;
    int    lowest_episode = -1;
    std::unique_ptr<ClothMesh> mesh;
    for (int e = first; e < first + episodes; ++e) {
      auto t0 = std::chrono::steady_clock::now();
      env.reset(seed * 1000003ull + static_cast<std::uint64_t>(e), slot);
      rng.seed(seed * 1000003ull + static_cast<std::uint64_t>(e) + 0x9e3779b97f4a7c15ull);  // per episode: --first E replays episode E
      const IntegratorStats ep0 = env.integrator_stats();
      reset_seconds += std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
      particles += env.dimx() * env.dimy();
      expert.reset(env);
      t0 = std::chrono::steady_clock::now();
      const std::clock_t c0 = std::clock();
      const double       check_cpu0 = check_cpu;
      bool               episode_crossed = false, episode_layer = false;
      long               episode_crossing_steps = 0;
      double             episode_lowest = std::numeric_limits<double>::infinity();
      for (int t = 0; t < steps; ++t) {
        if (policy == "expert") expert.act(env, a);
        else for (float& x : a) {
          if (policy == "random") x = u(rng);
          else if (policy == "extreme") x = (rng() & 1) ? 1.0f : -1.0f;
          else x = 0.0f;
        }
        if (policy == "extreme" && (rng() % 50) == 0) a[rng() % 8] = std::numeric_limits<float>::quiet_NaN();
        const IntegratorStats before = env.integrator_stats();
        const StepOutcome out = env.step(a, slot);
        if (check) {
          const std::clock_t k0 = std::clock();
          if (!mesh || mesh->dimx() != env.dimx() || mesh->dimy() != env.dimy())
            mesh = std::make_unique<ClothMesh>(env.dimx(), env.dimy());
          const Eigen::VectorXd x = env.positions();
          // a crossing between parts of the cloth at least 3 cells apart in the rest grid is one layer
          // through another ("layer"); nearer, a crease sharper than a cell folds a cell over its
          // neighbour ("crease")
          const auto hits = self_intersections(*mesh, x);
          const int  c    = static_cast<int>(hits.size());
          int        layer = 0;
          for (const auto& [ek, tk] : hits) {
            int d = 1 << 20;
            for (std::int32_t u : mesh->edges()[static_cast<std::size_t>(ek)])
              for (std::int32_t w : mesh->triangles()[static_cast<std::size_t>(tk)]) d = std::min(d, mesh->grid_distance(u, w));
            layer += d >= 3 ? 1 : 0;
          }
          layer_steps += layer > 0 ? 1 : 0;
          if (layer > 0 && !episode_layer) ++layer_episodes, episode_layer = true;
          double                low = std::numeric_limits<double>::infinity();
          for (Eigen::Index p = 1; p < x.size(); p += 3) low = std::min(low, x[p]);
          crossing_steps += c > 0 ? 1 : 0;
          episode_crossing_steps += c > 0 ? 1 : 0;
          episode_lowest = std::min(episode_lowest, low);
          if (c > 0 && !episode_crossed) ++crossing_episodes, episode_crossed = true;
          max_crossings = std::max<long>(max_crossings, c);
          below_steps += low < -1e-3 ? 1 : 0;
          if (low < lowest) lowest = low, lowest_episode = e;
          if (c > 0 && trace) {
            std::printf("step %d: %d self-intersections:", t, c);
            const int dx = env.dimx();
            for (const auto& [ek, tk] : self_intersections(*mesh, x)) {
              const auto& ed = mesh->edges()[static_cast<std::size_t>(ek)];
              const auto& tr = mesh->triangles()[static_cast<std::size_t>(tk)];
              std::printf(" edge (%d,%d)-(%d,%d) tri (%d,%d)(%d,%d)(%d,%d);", ed[0] % dx, ed[0] / dx, ed[1] % dx, ed[1] / dx,
                          tr[0] % dx, tr[0] / dx, tr[1] % dx, tr[1] / dx, tr[2] % dx, tr[2] / dx);
            }
            std::printf("\n");
          }
          check_cpu += static_cast<double>(std::clock() - k0) / CLOCKS_PER_SEC;
        }
        if (trace) {
          const IntegratorStats& af = env.integrator_stats();
          const FoldDistances    d  = env.distances();
          std::printf("group %.4f fix %.4f ", d.group, d.fixation);
          std::printf("t %d perf %.3f pk %.3f,%.3f,%.3f %.3f,%.3f,%.3f held %d %d phase %d steps %ld newton %ld krylov %ld cfail %ld efail %ld reinit %ld psetup %ld | %s\n", t,
                      batch.buffers().field<float>("normalized_performance")[0], env.pickers()[0].x(), env.pickers()[0].y(),
                      env.pickers()[0].z(), env.pickers()[1].x(), env.pickers()[1].y(), env.pickers()[1].z(), env.held()[0],
                      env.held()[1], expert.phase(), af.steps - before.steps, af.newton_iters - before.newton_iters,
                      af.krylov_iters - before.krylov_iters, af.conv_fails - before.conv_fails,
                      af.err_fails - before.err_fails, af.reinits - before.reinits, af.prec_setups - before.prec_setups,
                      env.integrator_diag().c_str());
        }
        failed += out.failed ? 1 : 0;
        for (const char* f : {"key_point", "normalized_performance", "reward"})
          for (float x : batch.buffers().field<float>(f)) non_finite_outputs += std::isfinite(x) ? 0 : 1;
        if (out.failed) std::fprintf(stderr, "episode %d step %d failed: %s\n", e, t, env.last_failure().c_str());
        ++total_steps;
        if (out.failed) break;  // the episode ends (the env does not start another cloth)
      }
      step_seconds += std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
      {  // the integrator is rebuilt only by a reset to another cloth size: then count from zero
        const IntegratorStats& ep1 = env.integrator_stats();
        const bool same = ep1.steps >= ep0.steps;
        sum.steps += ep1.steps - (same ? ep0.steps : 0);
        sum.newton_iters += ep1.newton_iters - (same ? ep0.newton_iters : 0);
        sum.krylov_iters += ep1.krylov_iters - (same ? ep0.krylov_iters : 0);
        sum.prec_setups += ep1.prec_setups - (same ? ep0.prec_setups : 0);
        sum.conv_fails += ep1.conv_fails - (same ? ep0.conv_fails : 0);
        sum.err_fails += ep1.err_fails - (same ? ep0.err_fails : 0);
        sum.reinits += ep1.reinits - (same ? ep0.reinits : 0);
        sum.cvode_seconds += ep1.cvode_seconds - (same ? ep0.cvode_seconds : 0);
        sum.rhs_seconds += ep1.rhs_seconds - (same ? ep0.rhs_seconds : 0);
        sum.psetup_seconds += ep1.psetup_seconds - (same ? ep0.psetup_seconds : 0);
        sum.psolve_seconds += ep1.psolve_seconds - (same ? ep0.psolve_seconds : 0);
        sum.spring_seconds += ep1.spring_seconds - (same ? ep0.spring_seconds : 0);
        sum.self_contact_seconds += ep1.self_contact_seconds - (same ? ep0.self_contact_seconds : 0);
        sum.shape_contact_seconds += ep1.shape_contact_seconds - (same ? ep0.shape_contact_seconds : 0);
      }
      const double episode_cpu = static_cast<double>(std::clock() - c0) / CLOCKS_PER_SEC - (check_cpu - check_cpu0);
      step_cpu += episode_cpu;
      episode_cpus.push_back({episode_cpu, e});
      const float fp = batch.buffers().field<float>("normalized_performance")[0];
      final_perf += fp;
      const FoldDistances fd = env.distances();
      final_group += fd.group;
      final_fixation += fd.fixation;
      std::uint64_t fails = 0;
      for (auto c : env.failure_counts()) fails += c;
      std::printf("episode %d: %dx%d final normalized performance %.4f  (failures so far %llu, %.1f CPU-s so far)"
                  "  group %.4f m, fixation %.4f m, %.1f CPU-s",
                  e, env.dimx(), env.dimy(), fp, static_cast<unsigned long long>(fails), step_cpu, fd.group, fd.fixation,
                  episode_cpu);
      if (check) std::printf("  self-intersecting steps %ld, lowest particle %.5f m", episode_crossing_steps, episode_lowest);
      std::printf("\n");
      std::fflush(stdout);
    }
    const IntegratorStats& st = sum;
    std::printf("resolution %s  policy %s  episodes %d x %d steps  mean particles %.0f  images %d px\n", resolution.c_str(),
                policy.c_str(), episodes, steps, static_cast<double>(particles) / episodes, images);
    std::printf("env steps/s (one core): %.2f per CPU-second, %.2f per wall-second (reset %.3f s/episode)\n",
                total_steps / step_cpu, total_steps / step_seconds, reset_seconds / episodes);
    std::printf("non-finite output values %ld\n", non_finite_outputs);
    std::printf("failed steps %ld  by reason: integrator %llu non_finite %llu runaway %llu\n", failed,
                (unsigned long long)env.failure_counts()[1], (unsigned long long)env.failure_counts()[2],
                (unsigned long long)env.failure_counts()[3]);
    std::printf("solver work of all steps: CVODE steps %ld (%.2f per frame), Newton %ld, Krylov %ld, "
                "prec setups %ld, reinits %ld, conv fails %ld, err fails %ld, retries %ld; solver %.2f s (rhs %.2f, psetup %.2f, psolve %.2f)\n",
                st.steps, static_cast<double>(st.steps) / (static_cast<double>(total_steps) * cfg.action_repeat), st.newton_iters, st.krylov_iters, st.prec_setups, st.reinits, st.conv_fails, st.err_fails, st.retries, st.cvode_seconds,
                st.rhs_seconds, st.psetup_seconds, st.psolve_seconds);
    std::printf("share of step wall time inside CVode(): %.1f%%\n", 100.0 * st.cvode_seconds / step_seconds);
    if (cfg.integrator.method == Method::xpbd)  // where the position-based solver's time went
      std::printf("xpbd (%d substeps x %d sweeps per frame): spring constraints %.2f s, self-contacts %.2f s, "
                  "ground and pickers %.2f s\n", cfg.integrator.xpbd.substeps, cfg.integrator.xpbd.iterations,
                  st.spring_seconds, st.self_contact_seconds, st.shape_contact_seconds);
    const ProjectionTotals& pt = env.projection_totals();
    std::printf("contact projection (%s): %ld of %ld projected states corrected; corrections: crossings %ld, proximity %ld, floor %ld, crease %ld; "
                "held particles kept above the floor in %ld frames\n",
                cfg.projection.enabled ? "on" : "off", pt.corrected, pt.calls, pt.crossings, pt.proximity, pt.floor, pt.crease,
                pt.held_floor_clamps);
    if (check)
      std::printf("geometry after every step: self-intersecting steps %ld in %ld of %d episodes (most in one step %ld), "
                  "of them through another layer (>= 3 cells apart) %ld steps in %ld episodes; "
                  "lowest particle %.5f m (episode %d), steps with a particle below -1 mm %ld; check %.1f CPU-s (not in the speed)\n",
                  crossing_steps, crossing_episodes, episodes, max_crossings, layer_steps, layer_episodes, lowest, lowest_episode,
                  below_steps, check_cpu);
    // one line for scripts (tools/cloth_contact_bench.sh sums these over chunks of episodes)
    std::printf("summary: episodes %d steps %ld cpu_s %.3f failed %ld crossing_steps %ld crossing_episodes %ld layer_steps %ld "
                "layer_episodes %ld below_steps %ld lowest %.6f perf_sum %.6f\n",
                episodes, total_steps, step_cpu, failed, crossing_steps, crossing_episodes, layer_steps, layer_episodes,
                below_steps, check ? lowest : std::numeric_limits<double>::quiet_NaN(), final_perf);
    std::printf("mean final normalized performance %.4f", final_perf / episodes);
    if (policy == "expert")
      std::printf("  (expert %s: lift speed %.2f, lift inward %.2f, carry speed %.2f, stale targets %d)",
                  expert.config().name.c_str(), expert.config().lift_speed, expert.config().lift_inward,
                  expert.config().carry_speed, expert.config().stale_targets ? 1 : 0);
    std::printf("; mean final group distance %.4f m, fixation %.4f m\n", final_group / episodes, final_fixation / episodes);
    if (!episode_cpus.empty()) {  // random actions' cost is heavy-tailed: the median and the slowest episodes
      std::sort(episode_cpus.begin(), episode_cpus.end(), std::greater<>());
      std::printf("CPU-s per episode: median %.2f; slowest", episode_cpus[episode_cpus.size() / 2].first);
      for (std::size_t i = 0; i < std::min<std::size_t>(5, episode_cpus.size()); ++i)
        std::printf(" %.2f (episode %d)", episode_cpus[i].first, episode_cpus[i].second);
      std::printf("\n");
    }
    if (images > 0) {  // the renderer alone, on the last state: loom's and the reference's
      std::vector<std::uint8_t> rgb(static_cast<std::size_t>(images) * images * 3);
      const Eigen::VectorXd     x = env.positions();
      const std::span<const double> xs(x.data(), static_cast<std::size_t>(x.size()));
      auto time_ms = [&](int reps, auto&& fn) {
        const auto t0 = std::chrono::steady_clock::now();
        for (int i = 0; i < reps; ++i) fn();
        return 1e3 * std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count() / reps;
      };
      env.render(images, rgb);  // caches built
      const double fast = time_ms(200, [&] { env.render(images, rgb); });
      const double ref  = time_ms(10, [&] {
        loom::envs::cloth::render_reference(cfg.render, env.dimx(), env.dimy(), xs, env.pickers(),
                                            cfg.physics.picker_radius, images, rgb);
      });
      std::printf("render %d px (last state, %dx supersampled): %.3f ms per image; the plain reference renderer (ground plane recomputed per call) %.3f ms (%.1fx)\n",
                  images, cfg.render.supersample, fast, ref, ref / fast);
    }
  } catch (const loom::Error& e) {
    std::fprintf(stderr, "error: %s\n", e.what());
    return 1;
  }
  return 0;
}
