// Position-based cloth: the design, and why it sits beside the SUNDIALS integrator.
//
// Why. CVODE integrates loom's force-based cloth accurately, but at SoftGym's resolution (up to
// 14,161 particles, 1000 N/m springs on 7.8e-6 kg particles) its implicit steps cost ~4 s of CPU per
// env step (docs/results.md). FleX, which SoftGym runs on, never solves a linear system: each frame
// is a few fixed substeps, and each substep a fixed number of sweeps that move particles to satisfy
// constraints one at a time. The cost is fixed and known in advance (substeps x sweeps x
// constraints), there is no Newton failure, and stiffness costs nothing. This file is that method
// family on loom's cloth, selected by IntegratorConfig::method = xpbd; CVODE stays the reference.
//
// One substep of length h (Macklin et al. 2014, section 4; XPBD, Macklin et al. 2016):
//   1. free particles: v *= max(0, 1 - air_drag h), v.y -= g h, predicted p = x + h v;
//      held particles (w = 0) move at the velocity the env prescribed (the picker's).
//   2. `iterations` Gauss-Seidel sweeps, each in a fixed order:
//        springs       - ClothModel's connectivity (stretch, shear, bend) as distance constraints
//                        C = |p_i - p_j| - rest; Dlambda = (-C - a~ lambda) / (w_i + w_j + a~),
//                        a~ = compliance / h^2, applied times FleX's per-kind stiffness;
//        self-contact  - the model's per-frame candidate pairs: pushed apart to self_distance,
//                        Coulomb friction on their relative tangential displacement (self_friction);
//        picker spheres - pushed out to radius + picker_contact, friction against the sphere's motion;
//        ground        - p.y >= ground_offset (FleX collisionDistance), friction ground_friction.
//      Friction is FleX's position-level dynamic friction: a contact that corrects a penetration d
//      removes min(mu d, |dt|) of the tangential displacement dt over the substep.
//   3. v = (p - x) / h, then FleX's sleep: a particle slower than sleep_threshold keeps its old
//      position and rests (v = 0); x = p.
//
// Why Gauss-Seidel and serial. Gauss-Seidel converges several times faster per sweep than FleX's
// Jacobi with local relaxation (the GPU's choice), and a serial sweep in a fixed order gives the
// same bits at any thread count. The sweep order groups the springs so that each run of them is
// independent and vectorizes (build_runs says why).
//
// Why float inside a substep. The positions being projected (and the inverse masses and
// multipliers) are float, 16 lanes per AVX-512 vector and half the cache traffic: the spring sweeps
// took half the time of double's on a 114 x 100 cloth (docs/journal/clothfold_simulator.md). The
// state stays double; float rounds a position to ~3e-8 m, well inside the 1e-4 m the CVODE reference
// is accurate to. Contacts and friction are computed in double from the float positions; held
// particles move in double, exactly by the picker's displacement.
//
// Where it differs from FleX: Gauss-Seidel, not Jacobi averaging, so FleX's stiffness numbers give
// a stiffer cloth at the same iteration count; held particles and pickers move continuously
// through a frame (as in loom's CVODE env) rather than at the frame's start; no maxAcceleration
// clamp and no particle-shape collision margin; self-contact candidates are the model's
// per-frame pairs (excluding rest-pose neighbours within 1.5 self_distance, FleX's filter).
// Where it differs from the reference: no dashpots, penalty contacts or regularized friction;
// constraints are (nearly) inextensible rather than 1000 N/m springs; bend constraints are rigid
// distance constraints two cells apart rather than 0.1 N/m springs.
#include "envs/cloth/cloth_xpbd.h"

#include <algorithm>
#include <array>
#include <chrono>
#include <cmath>
#include <span>

#include <fmt/format.h>

#include "common/error.h"

namespace loom::envs::cloth {

namespace {

using Vec3 = Eigen::Vector3d;
using Clock = std::chrono::steady_clock;

double seconds_since(Clock::time_point t0) { return std::chrono::duration<double>(Clock::now() - t0).count(); }

// Contact candidates are gathered once per substep within (1 + kSubstepMargin) times the contact
// distance of the predicted positions: the sweeps' corrections move a particle far less than that
// (a quarter of the self-contact distance is 2.8 mm, 1.1 m/s over a 2.5 ms substep).
constexpr double kSubstepMargin = 0.25;

}  // namespace

ClothXpbd::ClothXpbd(ClothModel& model, const XpbdConfig& cfg) : model_(model), cfg_(cfg) {
  LOOM_CHECK(cfg.substeps >= 1 && cfg.iterations >= 1, "xpbd needs substeps and iterations >= 1, got {} and {}",
             cfg.substeps, cfg.iterations);
  for (double s : {cfg.stretch_stiffness, cfg.bend_stiffness, cfg.shear_stiffness})
    LOOM_CHECK(s >= 0.0 && s <= 1.0, "xpbd stiffness must be in [0, 1], got {}", s);
  LOOM_CHECK(cfg.compliance >= 0.0 && cfg.sleep_threshold >= 0.0, "xpbd compliance and sleep_threshold must be >= 0");
  const std::int64_t n = model.num_particles();
  y_.setZero(6 * n);
  y_.head(3 * n) = model.flat_positions(model.physics().ground_offset);
  px_.assign(static_cast<std::size_t>(n), 0.0f);
  py_ = pz_ = px_;
  w_.assign(static_cast<std::size_t>(n), 1.0f);
  build_runs();
}

// The sweep order: the springs of each of the 6 directions (stretch left and up, both shear
// diagonals, bend two along the row and the column) split into 2 parities along the direction, so
// that within a group no two springs share a particle; a group is a run per grid row. In the
// model's order (grouped by particle) each spring waited for the previous one's update of their
// shared particle (36 ns per spring, latency-bound); independent lanes overlap and vectorize.
// Every run is checked against the model's spring list, so the two cannot disagree.
void ClothXpbd::build_runs() {
  const int    dx = model_.dimx(), dy = model_.dimy();
  const double h  = model_.spacing();
  struct Direction {
    int    dr, dc;  // j = (r - dr, c - dc)
    double stiffness;
  };
  const std::array<Direction, 6> dirs{{{0, 1, cfg_.stretch_stiffness},
                                       {1, 0, cfg_.stretch_stiffness},
                                       {1, 1, cfg_.shear_stiffness},
                                       {1, -1, cfg_.shear_stiffness},
                                       {0, 2, cfg_.bend_stiffness},
                                       {2, 0, cfg_.bend_stiffness}}};
  runs_.clear();
  std::int32_t num = 0;
  auto add = [&](const Direction& d, int r, int c0, int c1, int stride) {  // row r, columns c0, c0 + stride, ... < c1
    if (c0 >= c1) return;
    ClothXpbdRun run;
    run.first     = r * dx + c0;
    run.count     = (c1 - 1 - c0) / stride + 1;
    run.stride    = stride;
    run.offset    = d.dr * dx + d.dc;
    run.lambda0   = num;
    run.rest      = static_cast<float>(h * std::sqrt(static_cast<double>(d.dr * d.dr + d.dc * d.dc)));  // as ClothModel
    run.stiffness = static_cast<float>(d.stiffness);
    runs_.push_back(run);
    num += run.count;
  };
  for (int q = 0; q < 2; ++q)  // stretch along the row: columns of parity q
    for (int r = 0; r < dy; ++r) add(dirs[0], r, q == 1 ? 1 : 2, dx, 2);
  for (int q = 0; q < 2; ++q)  // stretch along the column: rows of parity q
    for (int r = 1; r < dy; ++r)
      if (r % 2 == q) add(dirs[1], r, 0, dx, 1);
  for (int q = 0; q < 2; ++q)  // shear to (r-1, c-1)
    for (int r = 1; r < dy; ++r)
      if (r % 2 == q) add(dirs[2], r, 1, dx, 1);
  for (int q = 0; q < 2; ++q)  // shear to (r-1, c+1)
    for (int r = 1; r < dy; ++r)
      if (r % 2 == q) add(dirs[3], r, 0, dx - 1, 1);
  for (int q = 0; q < 2; ++q)  // bend along the row: columns with (c / 2) % 2 == q, as two stride-4 runs
    for (int r = 0; r < dy; ++r) {
      add(dirs[4], r, q == 0 ? 4 : 2, dx, 4);
      add(dirs[4], r, q == 0 ? 5 : 3, dx, 4);
    }
  for (int q = 0; q < 2; ++q)  // bend along the column: rows with (r / 2) % 2 == q
    for (int r = 2; r < dy; ++r)
      if ((r / 2) % 2 == q) add(dirs[5], r, 0, dx, 1);
  lambda_.assign(static_cast<std::size_t>(num), 0.0f);

  // the runs are exactly the model's springs, with the same rest lengths
  const auto&                        springs = model_.springs();
  std::vector<std::pair<std::int64_t, double>> keys;  // (i n + j, rest)
  const std::int64_t                 n = model_.num_particles();
  for (const Spring& s : springs) keys.push_back({s.i * n + s.j, s.rest});
  std::sort(keys.begin(), keys.end());
  LOOM_CHECK(static_cast<std::size_t>(num) == springs.size(), "xpbd: {} springs in runs, the model has {}", num,
             springs.size());
  for (const ClothXpbdRun& run : runs_)
    for (std::int32_t k = 0; k < run.count; ++k) {
      const std::int64_t i  = run.first + k * run.stride, j = i - run.offset;
      const auto         it = std::lower_bound(keys.begin(), keys.end(), std::pair<std::int64_t, double>{i * n + j, -1.0});
      LOOM_CHECK(it != keys.end() && it->first == i * n + j && static_cast<float>(it->second) == run.rest,
                 "xpbd: spring ({}, {}) of a run is not the model's", i, j);
    }
}

void ClothXpbd::restart(double t) {
  t_ = t;  // one-step method: no history to forget
  last_error_.clear();
  ++stats_.reinits;
}

bool ClothXpbd::advance(double t_end, double t_stop) {
  (void)t_stop;
  const auto   t0 = Clock::now();
  const double h  = (t_end - t_) / cfg_.substeps;
  LOOM_CHECK(h > 0.0, "xpbd advance to {} s from {} s", t_end, t_);
  const std::int64_t n = model_.num_particles();
  std::fill(w_.begin(), w_.end(), 1.0f);
  for (std::int32_t p : model_.kinematic()) w_[static_cast<std::size_t>(p)] = 0.0f;
  for (int s = 0; s < cfg_.substeps; ++s) substep(h);
  t_ = t_end;
  stats_.steps += cfg_.substeps;
  stats_.newton_iters += static_cast<long>(cfg_.substeps) * cfg_.iterations;
  stats_.cvode_seconds += seconds_since(t0);
  if (!y_.head(3 * n).allFinite()) {
    last_error_ = "xpbd: non-finite particle positions";
    return false;
  }
  return true;
}

void ClothXpbd::substep(double h) {
  const std::int64_t  n    = model_.num_particles();
  const ClothPhysics& ph   = model_.physics();
  double*             x    = y_.data();
  double*             v    = y_.data() + 3 * n;
  const double        damp = std::max(0.0, 1.0 - ph.air_drag * h);
  for (std::int64_t i = 0; i < n; ++i) {
    const auto u = static_cast<std::size_t>(i);
    if (w_[u] > 0.0f) {
      for (int k = 0; k < 3; ++k) v[3 * i + k] *= damp;
      v[3 * i + 1] -= ph.gravity * h;
    }
    px_[u] = static_cast<float>(x[3 * i] + h * v[3 * i]);
    py_[u] = static_cast<float>(x[3 * i + 1] + h * v[3 * i + 1]);
    pz_[u] = static_cast<float>(x[3 * i + 2] + h * v[3 * i + 2]);
  }
  // picker spheres at the substep's start and end (they move linearly through the frame), and the
  // contact candidates near the predicted positions
  std::array<Vec3, 2> c0, c1;
  int                 num_spheres = 0;
  const double        reach = ph.picker_radius + ph.picker_contact, near_sphere = (1.0 + kSubstepMargin) * reach;
  for (const Sphere& sp : model_.spheres()) {
    if (!sp.active) continue;
    const auto s = static_cast<std::size_t>(num_spheres++);
    c0[s]        = sp.c0 + sp.vel * (t_ - model_.frame_t0);
    c1[s]        = sp.c0 + sp.vel * (t_ + h - model_.frame_t0);
    near_sphere_[s].clear();
    for (std::int64_t i = 0; i < n; ++i) {
      const auto u = static_cast<std::size_t>(i);
      if (w_[u] > 0.0f && (Vec3(px_[u], py_[u], pz_[u]) - c1[s]).squaredNorm() < near_sphere * near_sphere)
        near_sphere_[s].push_back(static_cast<std::int32_t>(i));
    }
  }
  const double near_self = (1.0 + kSubstepMargin) * model_.self_distance();
  near_pairs_.clear();
  for (const auto& pair : model_.self_pairs()) {
    const auto a = static_cast<std::size_t>(pair[0]), b = static_cast<std::size_t>(pair[1]);
    const Vec3 d(px_[a] - px_[b], py_[a] - py_[b], pz_[a] - pz_[b]);
    if (d.squaredNorm() < near_self * near_self && w_[a] + w_[b] > 0.0f) near_pairs_.push_back(pair);
  }
  std::fill(lambda_.begin(), lambda_.end(), 0.0f);
  const double alpha_tilde = cfg_.compliance / (model_.mass() * h * h);  // in units of the particle mass
  for (int it = 0; it < cfg_.iterations; ++it) {
    const auto t0 = Clock::now();
    sweep_springs(alpha_tilde);
    const auto t1 = Clock::now();
    sweep_self_contacts();
    const auto t2 = Clock::now();
    sweep_shape_contacts(c0.data(), c1.data(), num_spheres);
    stats_.spring_seconds += std::chrono::duration<double>(t1 - t0).count();
    stats_.self_contact_seconds += std::chrono::duration<double>(t2 - t1).count();
    stats_.shape_contact_seconds += seconds_since(t2);
  }
  const double sleep2 = cfg_.sleep_threshold * cfg_.sleep_threshold;
  for (std::int64_t i = 0; i < n; ++i) {
    const auto u  = static_cast<std::size_t>(i);
    const Vec3 pi(px_[u], py_[u], pz_[u]);
    if (w_[u] == 0.0f) {  // held: exactly at the prescribed velocity, in double (p is rounded to float)
      for (int k = 0; k < 3; ++k) x[3 * i + k] += h * v[3 * i + k];
      continue;
    }
    Vec3 vi;
    for (int k = 0; k < 3; ++k) vi[k] = (pi[k] - x[3 * i + k]) / h;
    if (vi.squaredNorm() < sleep2) {
      for (int k = 0; k < 3; ++k) v[3 * i + k] = 0.0;
      continue;
    }
    for (int k = 0; k < 3; ++k) {
      v[3 * i + k] = vi[k];
      x[3 * i + k] = pi[k];
    }
  }
  t_ += h;
}

namespace {

// One run of independent distance constraints (XPBD with FleX's stiffness factor), branch-free so
// it vectorizes. Inverse masses are 1 (free) or 0 (held) in units of the particle mass, so
// 1 / (w_i + w_j + alpha~) is one of three constants (1 for two held particles, which move by 0);
// with zero compliance the multipliers are not needed (Compliant = false).
template <int Stride, bool Compliant>
void project_run(std::int32_t first, std::int32_t count, std::int32_t offset, float rest, float stiffness,
                 float alpha_tilde, float* __restrict__ px, float* __restrict__ py, float* __restrict__ pz,
                 const float* __restrict__ w, float* __restrict__ lambda) {
  const float inv_one = 1.0f / (1.0f + alpha_tilde), inv_two = 1.0f / (2.0f + alpha_tilde);
#if !defined(__clang__)  // GCC's hint; clang takes the __restrict__ pointers alone (and knows no ivdep)
#pragma GCC ivdep
#endif
  for (std::int32_t k = 0; k < count; ++k) {
    const std::int32_t i = first + Stride * k, j = i - offset;
    const float       dx = px[i] - px[j], dy = py[i] - py[j], dz = pz[i] - pz[j];
    const float       l2    = std::max(dx * dx + dy * dy + dz * dz, 1e-24f);
    const float       inv_l = 1.0f / std::sqrt(l2), l = l2 * inv_l;
    const float       wi = w[i], wj = w[j], wsum = wi + wj;
    const float       inv_denom = wsum == 2.0f ? inv_two : wsum == 1.0f ? inv_one : 1.0f;
    float             dl;
    if constexpr (Compliant) {
      dl = (rest - l - alpha_tilde * lambda[k]) * inv_denom;
      lambda[k] += dl;
    } else {
      dl = (rest - l) * inv_denom;
    }
    const float s = stiffness * dl * inv_l, si = s * wi, sj = s * wj;
    px[i] += si * dx, py[i] += si * dy, pz[i] += si * dz;
    px[j] -= sj * dx, py[j] -= sj * dy, pz[j] -= sj * dz;
  }
}

template <bool Compliant>
void project_runs(std::span<const ClothXpbdRun> runs, float alpha_tilde, float* px, float* py, float* pz,
                  const float* w, float* lambda) {
  for (const ClothXpbdRun& r : runs) {
    float* lam = lambda + r.lambda0;
    switch (r.stride) {
      case 1: project_run<1, Compliant>(r.first, r.count, r.offset, r.rest, r.stiffness, alpha_tilde, px, py, pz, w, lam); break;
      case 2: project_run<2, Compliant>(r.first, r.count, r.offset, r.rest, r.stiffness, alpha_tilde, px, py, pz, w, lam); break;
      default: project_run<4, Compliant>(r.first, r.count, r.offset, r.rest, r.stiffness, alpha_tilde, px, py, pz, w, lam);
    }
  }
}

}  // namespace

void ClothXpbd::sweep_springs(double alpha_tilde_d) {
  const float alpha_tilde = static_cast<float>(alpha_tilde_d);
  if (alpha_tilde > 0.0f) project_runs<true>(runs_, alpha_tilde, px_.data(), py_.data(), pz_.data(), w_.data(), lambda_.data());
  else project_runs<false>(runs_, 0.0f, px_.data(), py_.data(), pz_.data(), w_.data(), lambda_.data());
}

void ClothXpbd::sweep_self_contacts() {
  const double  ds = model_.self_distance(), mu = model_.physics().self_friction;
  const double* x  = y_.data();
  for (const auto& [a, b] : near_pairs_) {
    const auto   ua = static_cast<std::size_t>(a), ub = static_cast<std::size_t>(b);
    const double wa = w_[ua], wb = w_[ub], wsum = wa + wb;  // float -> double: the contact math in double
    const Vec3   pa(px_[ua], py_[ua], pz_[ua]), pb(px_[ub], py_[ub], pz_[ub]);
    const Vec3   d  = pa - pb;
    const double r2 = d.squaredNorm();
    if (r2 >= ds * ds || r2 < 1e-24) continue;
    const double r   = std::sqrt(r2);
    const Vec3   nr  = d / r;
    const double pen = ds - r;
    // relative tangential displacement over the substep
    const Vec3   rel  = (pa - Vec3(x[3 * a], x[3 * a + 1], x[3 * a + 2])) - (pb - Vec3(x[3 * b], x[3 * b + 1], x[3 * b + 2]));
    const Vec3   tan  = rel - rel.dot(nr) * nr;
    const double tl   = tan.norm();
    Vec3         corr = (pen / wsum) * nr;
    if (tl > 1e-12) corr -= std::min(mu * pen / tl, 1.0) / wsum * tan;
    px_[ua] = static_cast<float>(pa.x() + wa * corr.x()), py_[ua] = static_cast<float>(pa.y() + wa * corr.y());
    pz_[ua] = static_cast<float>(pa.z() + wa * corr.z());
    px_[ub] = static_cast<float>(pb.x() - wb * corr.x()), py_[ub] = static_cast<float>(pb.y() - wb * corr.y());
    pz_[ub] = static_cast<float>(pb.z() - wb * corr.z());
  }
}

void ClothXpbd::sweep_shape_contacts(const Vec3* c0, const Vec3* c1, int num_spheres) {
  const ClothPhysics& ph = model_.physics();
  const std::int64_t  n  = model_.num_particles();
  const double*       x  = y_.data();
  const double        ground = ph.ground_offset, mu = ph.ground_friction;
  const double        reach  = ph.picker_radius + ph.picker_contact;
  for (int s = 0; s < num_spheres; ++s) {
    const Vec3 motion = c1[s] - c0[s];
    for (const std::int32_t i : near_sphere_[static_cast<std::size_t>(s)]) {
      const auto   u  = static_cast<std::size_t>(i);
      const Vec3   d  = Vec3(px_[u], py_[u], pz_[u]) - c1[s];
      const double r2 = d.squaredNorm();
      if (r2 >= reach * reach || r2 < 1e-24) continue;
      const double r   = std::sqrt(r2);
      const Vec3   nr  = d / r;
      const double pen = reach - r;
      Vec3         q   = c1[s] + reach * nr;
      const Vec3   rel = (q - Vec3(x[3 * i], x[3 * i + 1], x[3 * i + 2])) - motion;
      const Vec3   tan = rel - rel.dot(nr) * nr;
      const double tl  = tan.norm();
      if (tl > 1e-12) q -= std::min(mu * pen / tl, 1.0) * tan;
      px_[u] = static_cast<float>(q.x()), py_[u] = static_cast<float>(q.y()), pz_[u] = static_cast<float>(q.z());
    }
  }
  // the ground, branch-free so it vectorizes (pen = 0 above the ground and for held particles)
  float* __restrict__       px = px_.data();
  float* __restrict__       py = py_.data();
  float* __restrict__       pz = pz_.data();
  const float* __restrict__ w  = w_.data();
  const float               groundf = static_cast<float>(ground);
  for (std::int64_t i = 0; i < n; ++i) {
    const float pen = std::max(0.0f, groundf - py[i]) * static_cast<float>(w[i] > 0.0f);
    py[i] += pen;
    const double tx = px[i] - x[3 * i], tz = pz[i] - x[3 * i + 2];
    const double f  = std::min(mu * pen / std::max(std::sqrt(tx * tx + tz * tz), 1e-12), 1.0);
    px[i] = static_cast<float>(px[i] - f * tx);
    pz[i] = static_cast<float>(pz[i] - f * tz);
  }
}

std::string ClothXpbd::diagnose() {
  return fmt::format("xpbd {} substeps x {} sweeps, {} self-contact candidates", cfg_.substeps, cfg_.iterations,
                     model_.num_self_pairs());
}

}  // namespace loom::envs::cloth
