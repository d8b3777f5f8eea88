#include "envs/cloth/cloth_model.h"

#include <algorithm>
#include <cmath>
#include <limits>

#include "common/error.h"

namespace loom::envs::cloth {

namespace {

using Vec3 = Eigen::Vector3d;

Vec3 at(Eigen::Ref<const Eigen::VectorXd> v, std::int64_t p) { return v.segment<3>(3 * p); }

}  // namespace

ContactForce contact_force(const ClothPhysics& ph, double pen, double vsep) {
  if (pen <= 0.0) return {};
  const double dl = ph.contact_smooth;
  double       phi, dphi, s, ds;
  if (pen < dl) {
    const double u = pen / dl;
    phi  = ph.contact_kappa * pen * u * 0.5;
    dphi = ph.contact_kappa * u;
    s    = u * u * (3.0 - 2.0 * u);
    ds   = 6.0 * u * (1.0 - u) / dl;
  } else {
    phi  = ph.contact_kappa * (pen - 0.5 * dl);
    dphi = ph.contact_kappa;
    s    = 1.0;
    ds   = 0.0;
  }
  const double f = phi - ph.contact_damping * s * vsep;
  if (f <= 0.0) return {};
  return {.f = f, .df_dpen = dphi - ph.contact_damping * ds * vsep, .df_dvsep = -ph.contact_damping * s};
}

double max_abs(Eigen::Ref<const Eigen::VectorXd> v) {
  double m = 0.0;
  for (Eigen::Index i = 0; i < v.size(); ++i) m = std::max(m, std::abs(v[i]));
  return m;
}

ClothModel::ClothModel(int dimx, int dimy, double spacing, const ClothPhysics& phys)
    : dimx_(dimx), dimy_(dimy), spacing_(spacing), phys_(phys) {
  LOOM_CHECK(dimx >= 2 && dimy >= 2, "cloth grid must be at least 2x2, got {}x{}", dimx, dimy);
  LOOM_CHECK(spacing > 0.0, "cloth spacing must be positive, got {}", spacing);
  mass_          = phys.areal_density * spacing * spacing;
  // A particle must not slip through a cell of the other layer: the cell centre is spacing/sqrt(2)
  // from its corners, so the contact distance must exceed that.
  self_distance_ = std::max(phys.self_distance, 0.8 * spacing);
  is_kin_.assign(static_cast<std::size_t>(num_particles()), 0);
  anchor_.assign(static_cast<std::size_t>(num_particles()), Eigen::Vector2d::Zero());
  anchored_.assign(static_cast<std::size_t>(num_particles()), 0);
  grid_rc_.resize(static_cast<std::size_t>(num_particles()));
  for (int p = 0; p < num_particles(); ++p) grid_rc_[static_cast<std::size_t>(p)] = {p / dimx_, p % dimx_};

  // SoftGym's CreateSpringGrid connectivity; rest length = initial distance on the flat grid.
  auto add = [&](int r0, int c0, int r1, int c1, SpringKind kind) {
    if (r1 < 0 || c1 < 0 || c1 >= dimx_) return;
    const double dr = r0 - r1, dc = c0 - c1;
    const double k  = kind == SpringKind::stretch ? phys.stretch_k : kind == SpringKind::shear ? phys.shear_k : phys.bend_k;
    springs_.push_back({r0 * dimx_ + c0, r1 * dimx_ + c1, spacing * std::sqrt(dr * dr + dc * dc), k, kind});
  };
  for (int r = 0; r < dimy_; ++r)
    for (int c = 0; c < dimx_; ++c) {
      add(r, c, r, c - 1, SpringKind::stretch);  // stretch: left
      add(r, c, r - 1, c, SpringKind::stretch);  // stretch: up
      add(r, c, r - 1, c - 1, SpringKind::shear);  // shear: both diagonals of the previous row
      add(r, c, r - 1, c + 1, SpringKind::shear);
      add(r, c, r, c - 2, SpringKind::bend);     // bend: two steps along the row and the column
      add(r, c, r - 2, c, SpringKind::bend);
    }
  // rhs() keeps each particle's spring sum in registers: springs grouped by i, with j < i
  for (std::size_t k = 0; k < springs_.size(); ++k)
    LOOM_CHECK(springs_[k].j < springs_[k].i && (k == 0 || springs_[k - 1].i <= springs_[k].i),
               "cloth springs must be grouped by i with j < i (spring {})", k);
}

Eigen::VectorXd ClothModel::flat_positions(double y) const {
  Eigen::VectorXd x(3 * num_particles());
  const double    cx = 0.5 * (dimx_ - 1) * spacing_, cz = 0.5 * (dimy_ - 1) * spacing_;
  for (int r = 0; r < dimy_; ++r)
    for (int c = 0; c < dimx_; ++c)
      x.segment<3>(3 * (r * dimx_ + c)) = Vec3(c * spacing_ - cx, y, r * spacing_ - cz);
  return x;
}

bool ClothModel::is_kinematic(std::int32_t p) const { return is_kin_[static_cast<std::size_t>(p)] != 0; }

void ClothModel::set_kinematic(std::span<const std::int32_t> ids, std::span<const Eigen::Vector3d> vels) {
  LOOM_CHECK(vels.empty() || vels.size() == ids.size(), "set_kinematic: {} particles but {} velocities", ids.size(),
             vels.size());
  for (std::int32_t p : kinematic_) is_kin_[static_cast<std::size_t>(p)] = 0;
  kinematic_.assign(ids.begin(), ids.end());
  kin_vel_.assign(ids.size(), Eigen::Vector3d::Zero());
  for (std::size_t i = 0; i < vels.size(); ++i) kin_vel_[i] = vels[i];
  for (std::int32_t p : kinematic_) is_kin_[static_cast<std::size_t>(p)] = 1;
}

// A dense grid of cells at least `reach` wide over the cloth's bounding box (coarsened if the box
// would need more than max(4096, 16 n) cells, e.g. after a runaway particle), particles counting-
// sorted into cells; each particle p then looks at the later particles q > p in the 27 cells around
// its own. Pairs come out ordered by p, then by cell, then by q (the order of the spatial hash this
// grid replaced, whenever the hash had no collisions). Rest-pose neighbours (FleX's filter) are
// compared on grid coordinates.
void ClothModel::build_self_pairs(Eigen::Ref<const Eigen::VectorXd> x, double margin) {
  const int    n      = num_particles();
  const double reach  = self_distance_ + margin, reach2 = reach * reach;
  self_pairs_.clear();
  Vec3 lo = Vec3::Constant(std::numeric_limits<double>::infinity()), hi = -lo;
  for (int p = 0; p < n; ++p) {
    const Vec3 xp = at(x, p);
    if (!xp.allFinite()) continue;
    lo = lo.cwiseMin(xp), hi = hi.cwiseMax(xp);
  }
  if (!(lo.x() <= hi.x())) return;  // no finite particle
  // Cells are aligned at multiples of their width (as the spatial hash this grid replaced), so the
  // pairs' order does not depend on where the bounding box starts.
  double             cell      = reach;
  const double       max_cells = std::max(4096.0, 16.0 * n);
  std::array<double, 3> base{};
  std::array<int, 3>    dim{};
  for (;;) {
    double cells = 1.0;
    for (int k = 0; k < 3; ++k) cells *= std::floor(hi[k] / cell) - std::floor(lo[k] / cell) + 1.0;
    if (cells <= max_cells) break;
    cell *= 1.01 * std::cbrt(cells / max_cells);
  }
  for (int k = 0; k < 3; ++k) {
    const auto u = static_cast<std::size_t>(k);
    base[u]      = std::floor(lo[k] / cell);
    dim[u]       = static_cast<int>(std::floor(hi[k] / cell) - base[u]) + 1;
  }
  const int  ny = dim[1], nz = dim[2];
  const auto cells = static_cast<std::size_t>(dim[0]) * ny * nz;
  auto coord = [&](double v, int k) {  // non-finite: cell 0 (such a particle is compared with nothing near)
    const auto   u = static_cast<std::size_t>(k);
    const double c = std::floor(v / cell) - base[u];
    return std::isfinite(c) ? std::clamp(static_cast<int>(c), 0, dim[u] - 1) : 0;
  };

  // counting sort of particles into cells (ascending particle id within a cell)
  cell_start_.assign(cells + 1, 0);
  cell_of_.resize(static_cast<std::size_t>(n));
  cell_items_.resize(static_cast<std::size_t>(n));
  for (int p = 0; p < n; ++p) {
    const Vec3 xp = at(x, p);
    const int  c  = (coord(xp.x(), 0) * ny + coord(xp.y(), 1)) * nz + coord(xp.z(), 2);
    cell_of_[static_cast<std::size_t>(p)] = c;
    ++cell_start_[static_cast<std::size_t>(c) + 1];
  }
  for (std::size_t c = 0; c < cells; ++c) cell_start_[c + 1] += cell_start_[c];
  cell_cursor_.assign(cell_start_.begin(), cell_start_.end() - 1);
  for (int p = 0; p < n; ++p)
    cell_items_[static_cast<std::size_t>(cell_cursor_[static_cast<std::size_t>(cell_of_[static_cast<std::size_t>(p)])]++)] = p;

  const double lim = 1.5 * self_distance_ / spacing_, lim2 = lim * lim;
  auto test = [&](std::int32_t p, std::int32_t q) {
    if ((at(x, q) - at(x, p)).squaredNorm() >= reach2) return;
    const auto [rp, cp] = grid_rc_[static_cast<std::size_t>(p)];
    const auto [rq, cq] = grid_rc_[static_cast<std::size_t>(q)];
    const int  dr = rq - rp, dc = cq - cp;
    if (static_cast<double>(dr * dr + dc * dc) < lim2) return;  // rest-pose neighbours
    self_pairs_.push_back({p, q});
  };
  for (int p = 0; p < n; ++p) {
    const int cx = coord(x[3 * p], 0), cy = coord(x[3 * p + 1], 1), cz = coord(x[3 * p + 2], 2);
    for (int jx = std::max(cx - 1, 0); jx <= std::min(cx + 1, dim[0] - 1); ++jx)
      for (int jy = std::max(cy - 1, 0); jy <= std::min(cy + 1, ny - 1); ++jy)
        for (int jz = std::max(cz - 1, 0); jz <= std::min(cz + 1, nz - 1); ++jz) {
          const auto c = static_cast<std::size_t>((jx * ny + jy) * nz + jz);
          for (std::int32_t u = cell_start_[c]; u < cell_start_[c + 1]; ++u) {
            const std::int32_t q = cell_items_[static_cast<std::size_t>(u)];
            if (q > p) test(p, q);
          }
        }
  }
}

void ClothModel::begin_frame(Eigen::Ref<const Eigen::VectorXd> x, double margin, double wide_margin) {
  const double narrow = std::max(margin, 0.5 * self_distance_);
  wide_               = wide_margin > narrow;
  build_self_pairs(x, wide_ ? wide_margin : narrow);
  if (wide_) {
    wide_pairs_.swap(self_pairs_);
    const double reach2 = (self_distance_ + narrow) * (self_distance_ + narrow);
    self_pairs_.clear();
    for (const auto& pq : wide_pairs_)
      if ((at(x, pq[1]) - at(x, pq[0])).squaredNorm() < reach2) self_pairs_.push_back(pq);
  }
  update_friction_anchors(x);
}

void ClothModel::clear_friction_anchors() { std::fill(anchored_.begin(), anchored_.end(), 0); }

void ClothModel::update_friction_anchors(Eigen::Ref<const Eigen::VectorXd> x) {
  const ClothPhysics& ph = phys_;
  if (ph.ground_stick_k <= 0.0) return;
  for (int p = 0; p < num_particles(); ++p) {
    const auto   u   = static_cast<std::size_t>(p);
    const double pen = ph.ground_offset - x[3 * p + 1];
    if (pen <= 0.0) {
      anchored_[u] = 0;
      continue;
    }
    const Eigen::Vector2d xz(x[3 * p], x[3 * p + 2]);
    if (!anchored_[u]) {
      anchor_[u]   = xz;
      anchored_[u] = 1;
      continue;
    }
    const Eigen::Vector2d d   = xz - anchor_[u];
    const double          lim = ph.ground_friction * contact_force(ph, pen, 0.0).f / ph.ground_stick_k;
    const double          dn  = d.norm();
    if (dn > lim) anchor_[u] = xz - d * (lim / dn);
  }
}

namespace {

// Ground friction of an anchored particle (per unit mass, xz): the trial force of the anchor spring
// and its critical dashpot, saturated smoothly at mu fn: F = T mu fn / (|T|^4 + (mu fn)^4)^(1/4).
// Returns F and the secant factor F / T (in (0, 1]) the preconditioner scales k_t and c_t by.
struct StickForce {
  Eigen::Vector2d f;
  double          sat;
};
StickForce stick_force(const ClothPhysics& ph, const Eigen::Vector2d& d, const Eigen::Vector2d& vt, double fn) {
  const double          ct    = 2.0 * std::sqrt(ph.ground_stick_k);
  const Eigen::Vector2d trial = -(ph.ground_stick_k * d + ct * vt);
  const double          m     = ph.ground_friction * fn, t2 = trial.squaredNorm();
  if (m <= 0.0) return {Eigen::Vector2d::Zero(), 0.0};
  const double sat = m / std::sqrt(std::sqrt(t2 * t2 + m * m * m * m));
  return {sat * trial, sat};
}

}  // namespace

void ClothModel::rhs(double t, Eigen::Ref<const Eigen::VectorXd> y, Eigen::Ref<Eigen::VectorXd> ydot) const {
  const std::int64_t n  = num_particles();
  const auto         x  = y.head(3 * n);
  v_eff_             = y.tail(3 * n);
  for (std::size_t i = 0; i < kinematic_.size(); ++i) v_eff_.segment<3>(3 * kinematic_[i]) = kin_vel_[i];
  const auto&        v  = v_eff_;
  auto               xd = ydot.head(3 * n);
  auto               a  = ydot.tail(3 * n);  // acceleration (force per unit mass)
  const ClothPhysics& ph = phys_;
  const double       inv_m = 1.0 / mass_;

  xd = v;
  a  = -ph.air_drag * v;
  for (std::int64_t p = 0; p < n; ++p) a[3 * p + 1] -= ph.gravity;

  // Springs come grouped by i with j < i (constructor): particle i's sum stays in registers while
  // its group runs, in the same order of additions as one update per spring.
  std::int32_t group = -1;
  Vec3         acc   = Vec3::Zero();
  for (const Spring& s : springs_) {
    if (s.i != group) {
      if (group >= 0) a.segment<3>(3 * group) = acc;
      group = s.i;
      acc   = a.segment<3>(3 * group);
    }
    const Vec3   d = at(x, s.i) - at(x, s.j);
    const double l = d.norm();
    if (l < 1e-12) continue;
    const Vec3   nrm = d / l;
    const double vn  = (at(v, s.i) - at(v, s.j)).dot(nrm);
    const double f   = -s.k * inv_m * ((l - s.rest) + ph.spring_damping * vn);
    acc += f * nrm;
    a.segment<3>(3 * s.j) -= f * nrm;
  }
  if (group >= 0) a.segment<3>(3 * group) = acc;

  for (std::int64_t p = 0; p < n; ++p) {  // ground
    const double pen = ph.ground_offset - x[3 * p + 1];
    if (pen <= 0.0) continue;
    const double fn = contact_force(ph, pen, v[3 * p + 1]).f;
    const double vx = v[3 * p], vz = v[3 * p + 2];
    a[3 * p + 1] += fn;
    if (anchored_[static_cast<std::size_t>(p)] && ph.ground_stick_k > 0.0) {
      const Eigen::Vector2d d = Eigen::Vector2d(x[3 * p], x[3 * p + 2]) - anchor_[static_cast<std::size_t>(p)];
      const StickForce      sf = stick_force(ph, d, Eigen::Vector2d(vx, vz), fn);
      a[3 * p] += sf.f.x();
      a[3 * p + 2] += sf.f.y();
      continue;
    }
    const double s = std::sqrt(vx * vx + vz * vz + ph.friction_vel_eps * ph.friction_vel_eps);
    a[3 * p] -= ph.ground_friction * fn * vx / s;
    a[3 * p + 2] -= ph.ground_friction * fn * vz / s;
  }

  const double reach = ph.picker_radius + ph.picker_contact;
  for (const Sphere& sp : spheres_) {
    if (!sp.active) continue;
    const SphereContact sc = sphere_contact(sp, t, frame_t0, ph.picker_contact_min_y);
    for (std::int64_t p = 0; p < n; ++p) {
      const Vec3   d  = at(x, p) - sc.c;
      const double r2 = d.squaredNorm();
      if (r2 >= reach * reach || r2 < 1e-24) continue;
      const double r  = std::sqrt(r2);
      const Vec3   nr = d / r;
      const double fn = contact_force(ph, reach - r, (at(v, p) - sc.vel).dot(nr)).f;
      a.segment<3>(3 * p) += fn * nr;
    }
  }

  const double ds = self_distance_, eps2 = ph.self_friction_vel_eps * ph.self_friction_vel_eps;
  for (const auto& [p, q] : self_pairs_) {
    const Vec3   d  = at(x, p) - at(x, q);
    const double r2 = d.squaredNorm();
    if (r2 >= ds * ds || r2 < 1e-24) continue;
    const double r    = std::sqrt(r2);
    const Vec3   nr   = d / r;
    const Vec3   vrel = at(v, p) - at(v, q);
    const double vn   = vrel.dot(nr);
    const double fn   = contact_force(ph, ds - r, vn).f;
    const Vec3   vt   = vrel - vn * nr;
    const Vec3   f    = fn * nr - ph.self_friction * fn / std::sqrt(vt.squaredNorm() + eps2) * vt;
    a.segment<3>(3 * p) += f;
    a.segment<3>(3 * q) -= f;
  }

  for (std::int32_t p : kinematic_) a.segment<3>(3 * p).setZero();
}

void ClothModel::jacobian_pieces(double t, Eigen::Ref<const Eigen::VectorXd> y, JacobianPieces& out) const {
  const std::int64_t  n = num_particles();
  const auto          x = y.head(3 * n);
  v_eff_              = y.tail(3 * n);
  for (std::size_t i = 0; i < kinematic_.size(); ++i) v_eff_.segment<3>(3 * kinematic_[i]) = kin_vel_[i];
  const auto&         v = v_eff_;
  const ClothPhysics& ph = phys_;
  const double        inv_m = 1.0 / mass_;
  const std::size_t   ns = springs_.size();
  out.n.resize(ns);
  out.a_minus_b.resize(ns);
  out.b.resize(ns);
  out.c.resize(ns);
  for (std::size_t k = 0; k < ns; ++k) {
    const Spring& s = springs_[k];
    const Vec3    d = at(x, s.i) - at(x, s.j);
    const double  l = std::max(d.norm(), 1e-12);
    const double  km = s.k * inv_m;
    // -dF/dx of a spring: k [n n^T + (1 - L/l)(I - n n^T)], exact (negative transverse stiffness
    // in compression is kept: LDLT needs no definiteness, and clamping measurably did not help)
    const double  b = km * (1.0 - s.rest / l);
    out.n[k] = d / l;
    out.a_minus_b[k] = km - b;
    out.b[k] = b;
    out.c[k] = km * ph.spring_damping;
  }
  out.kd.assign(static_cast<std::size_t>(n), Eigen::Matrix3d::Zero());
  out.cd.assign(static_cast<std::size_t>(n), ph.air_drag * Eigen::Matrix3d::Identity());

  for (std::int64_t p = 0; p < n; ++p) {
    const double pen = ph.ground_offset - x[3 * p + 1];
    if (pen <= 0.0) continue;
    const auto   u  = static_cast<std::size_t>(p);
    const ContactForce cf = contact_force(ph, pen, v[3 * p + 1]);
    const double       fn = cf.f;
    const double s  = std::sqrt(v[3 * p] * v[3 * p] + v[3 * p + 2] * v[3 * p + 2] +
                                ph.friction_vel_eps * ph.friction_vel_eps);
    out.kd[u](1, 1) += std::max(0.0, cf.df_dpen);
    out.cd[u](1, 1) -= cf.df_dvsep;
    if (anchored_[u] && ph.ground_stick_k > 0.0) {
      const Eigen::Vector2d d  = Eigen::Vector2d(x[3 * p], x[3 * p + 2]) - anchor_[u];
      const StickForce      sf = stick_force(ph, d, Eigen::Vector2d(v[3 * p], v[3 * p + 2]), fn);
      const double          kt = sf.sat * ph.ground_stick_k, ct = sf.sat * 2.0 * std::sqrt(ph.ground_stick_k);
      out.kd[u](0, 0) += kt;
      out.kd[u](2, 2) += kt;
      out.cd[u](0, 0) += ct;
      out.cd[u](2, 2) += ct;
      continue;
    }
    out.cd[u](0, 0) += ph.ground_friction * fn / s;
    out.cd[u](2, 2) += ph.ground_friction * fn / s;
  }
  const double reach = ph.picker_radius + ph.picker_contact;
  for (const Sphere& sp : spheres_) {
    if (!sp.active) continue;
    const SphereContact sc = sphere_contact(sp, t, frame_t0, ph.picker_contact_min_y);
    for (std::int64_t p = 0; p < n; ++p) {
      const Vec3   d  = at(x, p) - sc.c;
      const double r2 = d.squaredNorm();
      if (r2 >= reach * reach || r2 < 1e-24) continue;
      const double r   = std::sqrt(r2);
      const Vec3   nr  = d / r;
      const auto   u   = static_cast<std::size_t>(p);
      const ContactForce    cf = contact_force(ph, reach - r, (at(v, p) - sc.vel).dot(nr));
      const Eigen::Matrix3d nn = nr * nr.transpose();
      out.kd[u] += std::max(0.0, cf.df_dpen) * nn;
      out.cd[u] -= cf.df_dvsep * nn;
    }
  }
  const double ds = self_distance_, eps2 = ph.self_friction_vel_eps * ph.self_friction_vel_eps;
  for (const auto& [p, q] : self_pairs_) {
    const Vec3   d  = at(x, p) - at(x, q);
    const double r2 = d.squaredNorm();
    if (r2 >= ds * ds || r2 < 1e-24) continue;
    const double r    = std::sqrt(r2);
    const Vec3   nr   = d / r;
    const Vec3   vrel = at(v, p) - at(v, q);
    const double vn   = vrel.dot(nr);
    const ContactForce cf = contact_force(ph, ds - r, vn);
    const double fr   = ph.self_friction * cf.f / std::sqrt((vrel - vn * nr).squaredNorm() + eps2);
    const Eigen::Matrix3d nn = nr * nr.transpose();
    const Eigen::Matrix3d kb = std::max(0.0, cf.df_dpen) * nn;
    const Eigen::Matrix3d cb = -cf.df_dvsep * nn + fr * (Eigen::Matrix3d::Identity() - nn);
    // lumped: each side sees the pair as a spring to a fixed point (the preconditioner's pattern
    // stays that of the spring grid)
    for (std::int32_t i : {p, q}) {
      out.kd[static_cast<std::size_t>(i)] += kb;
      out.cd[static_cast<std::size_t>(i)] += cb;
    }
  }
}

}  // namespace loom::envs::cloth
