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
// same bits at any thread count. The sweep order groups the springs so that consecutive ones are
// independent (the constructor says why).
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
#include <chrono>
#include <cmath>

#include <fmt/format.h>

#include "common/error.h"

namespace loom::envs::cloth {

namespace {

using Vec3 = Eigen::Vector3d;
using Clock = std::chrono::steady_clock;

double seconds_since(Clock::time_point t0) { return std::chrono::duration<double>(Clock::now() - t0).count(); }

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
  x_pred_.setZero(3 * n);
  w_.assign(static_cast<std::size_t>(n), 1.0 / model.mass());
  // Sweep order: the springs in 12 groups (6 directions x 2 parities along the direction) so that
  // no two springs of a group share a particle; within a group, the model's order. Consecutive
  // projections are then independent and the CPU overlaps them (in the model's order each spring
  // waited for the previous one's update of the shared particle: 36 ns per spring, latency-bound).
  const int dimx  = model.dimx();
  auto      group = [&](const Spring& s) {
    const int ri = s.i / dimx, ci = s.i % dimx, rj = s.j / dimx, cj = s.j % dimx;
    const int dr = ri - rj, dc = ci - cj;  // (0,1) (1,0) (1,1) (1,-1) (0,2) (2,0)
    const int dir = dr == 0 ? (dc == 1 ? 0 : 4) : dc == 0 ? (dr == 1 ? 1 : 5) : dc == 1 ? 2 : 3;
    const int parity = dir == 0 ? ci % 2 : dir == 4 ? (ci / 2) % 2 : dir == 5 ? (ri / 2) % 2 : ri % 2;
    return 2 * dir + parity;
  };
  std::vector<std::size_t> order(model.springs().size());
  for (std::size_t k = 0; k < order.size(); ++k) order[k] = k;
  std::stable_sort(order.begin(), order.end(), [&](std::size_t a, std::size_t b) {
    return group(model.springs()[a]) < group(model.springs()[b]);
  });
  for (std::size_t k : order) {
    const Spring& s = model.springs()[k];
    sp_i_.push_back(s.i);
    sp_j_.push_back(s.j);
    sp_rest_.push_back(s.rest);
    sp_stiff_.push_back(s.kind == SpringKind::stretch ? cfg.stretch_stiffness
                        : s.kind == SpringKind::shear ? cfg.shear_stiffness
                                                      : cfg.bend_stiffness);
  }
  sp_lambda_.assign(sp_i_.size(), 0.0);
}

void ClothXpbd::restart(double t) {
  t_ = t;  // one-step method: no history to forget
  last_error_.clear();
  ++stats_.reinits;
}

bool ClothXpbd::advance(double t_end, double t_stop) {
  (void)t_stop;
  const auto t0 = Clock::now();
  const double h = (t_end - t_) / cfg_.substeps;
  LOOM_CHECK(h > 0.0, "xpbd advance to {} s from {} s", t_end, t_);
  const std::int64_t n = model_.num_particles();
  std::fill(w_.begin(), w_.end(), 1.0 / model_.mass());
  for (std::int32_t p : model_.kinematic()) w_[static_cast<std::size_t>(p)] = 0.0;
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
  const std::int64_t  n  = model_.num_particles();
  const ClothPhysics& ph = model_.physics();
  double*             x  = y_.data();
  double*             v  = y_.data() + 3 * n;
  double*             p  = x_pred_.data();
  const double        damp = std::max(0.0, 1.0 - ph.air_drag * h);
  for (std::int64_t i = 0; i < n; ++i) {
    if (w_[static_cast<std::size_t>(i)] > 0.0) {
      for (int k = 0; k < 3; ++k) v[3 * i + k] *= damp;
      v[3 * i + 1] -= ph.gravity * h;
    }
    for (int k = 0; k < 3; ++k) p[3 * i + k] = x[3 * i + k] + h * v[3 * i + k];
  }
  // picker spheres at the substep's start and end (they move linearly through the frame)
  std::array<Vec3, 2> c0, c1;
  int                 num_spheres = 0;
  for (const Sphere& sp : model_.spheres()) {
    if (!sp.active) continue;
    c0[static_cast<std::size_t>(num_spheres)] = sp.c0 + sp.vel * (t_ - model_.frame_t0);
    c1[static_cast<std::size_t>(num_spheres)] = sp.c0 + sp.vel * (t_ + h - model_.frame_t0);
    ++num_spheres;
  }
  std::fill(sp_lambda_.begin(), sp_lambda_.end(), 0.0);
  const double alpha_tilde = cfg_.compliance / (h * h);
  for (int it = 0; it < cfg_.iterations; ++it) {
    auto t0 = Clock::now();
    sweep_springs(alpha_tilde);
    auto t1 = Clock::now();
    sweep_self_contacts();
    auto t2 = Clock::now();
    sweep_shape_contacts(c0.data(), c1.data(), num_spheres);
    stats_.spring_seconds += std::chrono::duration<double>(t1 - t0).count();
    stats_.self_contact_seconds += std::chrono::duration<double>(t2 - t1).count();
    stats_.shape_contact_seconds += seconds_since(t2);
  }
  const double sleep2 = cfg_.sleep_threshold * cfg_.sleep_threshold;
  for (std::int64_t i = 0; i < n; ++i) {
    if (w_[static_cast<std::size_t>(i)] == 0.0) {  // held: at the prescribed velocity
      for (int k = 0; k < 3; ++k) x[3 * i + k] = p[3 * i + k];
      continue;
    }
    Vec3 vi;
    for (int k = 0; k < 3; ++k) vi[k] = (p[3 * i + k] - x[3 * i + k]) / h;
    if (vi.squaredNorm() < sleep2) {
      for (int k = 0; k < 3; ++k) v[3 * i + k] = 0.0;
      continue;
    }
    for (int k = 0; k < 3; ++k) {
      v[3 * i + k] = vi[k];
      x[3 * i + k] = p[3 * i + k];
    }
  }
  t_ += h;
}

void ClothXpbd::sweep_springs(double alpha_tilde) {
  double* __restrict__       p      = x_pred_.data();
  const double* __restrict__ w      = w_.data();
  const std::size_t          ns     = sp_i_.size();
  const std::int32_t*        si     = sp_i_.data();
  const std::int32_t*        sj     = sp_j_.data();
  const double*              rest   = sp_rest_.data();
  const double*              stiff  = sp_stiff_.data();
  double*                    lambda = sp_lambda_.data();
  for (std::size_t k = 0; k < ns; ++k) {
    const std::int64_t i = si[k], j = sj[k];
    const double       wsum = w[i] + w[j];
    if (wsum == 0.0) continue;
    const double dx = p[3 * i] - p[3 * j], dy = p[3 * i + 1] - p[3 * j + 1], dz = p[3 * i + 2] - p[3 * j + 2];
    const double l2 = dx * dx + dy * dy + dz * dz;
    if (l2 < 1e-24) continue;
    const double l  = std::sqrt(l2);
    const double dl = (-(l - rest[k]) - alpha_tilde * lambda[k]) / (wsum + alpha_tilde);
    lambda[k] += dl;
    const double s  = stiff[k] * dl / l;
    const double si_ = s * w[i], sj_ = s * w[j];
    p[3 * i] += si_ * dx, p[3 * i + 1] += si_ * dy, p[3 * i + 2] += si_ * dz;
    p[3 * j] -= sj_ * dx, p[3 * j + 1] -= sj_ * dy, p[3 * j + 2] -= sj_ * dz;
  }
}

void ClothXpbd::sweep_self_contacts() {
  const double  ds = model_.self_distance(), mu = model_.physics().self_friction;
  const double* x  = y_.data();
  double*       p  = x_pred_.data();
  for (const auto& [a, b] : model_.self_pairs()) {
    const double wa = w_[static_cast<std::size_t>(a)], wb = w_[static_cast<std::size_t>(b)], wsum = wa + wb;
    if (wsum == 0.0) continue;
    const Vec3   d  = Vec3(p[3 * a], p[3 * a + 1], p[3 * a + 2]) - Vec3(p[3 * b], p[3 * b + 1], p[3 * b + 2]);
    const double r2 = d.squaredNorm();
    if (r2 >= ds * ds || r2 < 1e-24) continue;
    const double r   = std::sqrt(r2);
    const Vec3   nr  = d / r;
    const double pen = ds - r;
    // relative tangential displacement over the substep, after the normal correction
    const Vec3 rel = (Vec3(p[3 * a], p[3 * a + 1], p[3 * a + 2]) - Vec3(x[3 * a], x[3 * a + 1], x[3 * a + 2])) -
                     (Vec3(p[3 * b], p[3 * b + 1], p[3 * b + 2]) - Vec3(x[3 * b], x[3 * b + 1], x[3 * b + 2]));
    const Vec3   tan = rel - rel.dot(nr) * nr;
    const double tl  = tan.norm();
    Vec3         corr = (pen / wsum) * nr;
    if (tl > 1e-12) corr -= std::min(mu * pen / tl, 1.0) / wsum * tan;
    for (int k = 0; k < 3; ++k) {
      p[3 * a + k] += wa * corr[k];
      p[3 * b + k] -= wb * corr[k];
    }
  }
}

void ClothXpbd::sweep_shape_contacts(const Vec3* c0, const Vec3* c1, int num_spheres) {
  const ClothPhysics& ph = model_.physics();
  const std::int64_t  n  = model_.num_particles();
  const double*       x  = y_.data();
  double*             p  = x_pred_.data();
  const double        ground = ph.ground_offset, mu = ph.ground_friction;
  const double        reach = ph.picker_radius + ph.picker_contact;
  for (int s = 0; s < num_spheres; ++s) {
    const Vec3 motion = c1[s] - c0[s];
    for (std::int64_t i = 0; i < n; ++i) {
      if (w_[static_cast<std::size_t>(i)] == 0.0) continue;
      const Vec3   d  = Vec3(p[3 * i], p[3 * i + 1], p[3 * i + 2]) - c1[s];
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
      for (int k = 0; k < 3; ++k) p[3 * i + k] = q[k];
    }
  }
  for (std::int64_t i = 0; i < n; ++i) {
    if (p[3 * i + 1] >= ground || w_[static_cast<std::size_t>(i)] == 0.0) continue;
    const double pen = ground - p[3 * i + 1];
    p[3 * i + 1]     = ground;
    const double tx = p[3 * i] - x[3 * i], tz = p[3 * i + 2] - x[3 * i + 2];
    const double tl = std::sqrt(tx * tx + tz * tz);
    if (tl <= 1e-12) continue;
    const double f = std::min(mu * pen / tl, 1.0);
    p[3 * i] -= f * tx;
    p[3 * i + 2] -= f * tz;
  }
}

std::string ClothXpbd::diagnose() {
  return fmt::format("xpbd {} substeps x {} sweeps, {} self-contact candidates", cfg_.substeps, cfg_.iterations,
                     model_.num_self_pairs());
}

}  // namespace loom::envs::cloth
