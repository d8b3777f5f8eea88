#include "envs/cloth/cloth_projection.h"

#include <Eigen/Geometry>

#include <algorithm>
#include <cmath>
#include <limits>

#include "common/error.h"

namespace loom::envs::cloth {

namespace {

using Vec3 = Eigen::Vector3d;

// Barycentric coordinates of the projection of point x onto the plane of triangle (a, b, c);
// false for a degenerate triangle.
bool barycentric(const Vec3& x, const Vec3& a, const Vec3& b, const Vec3& c, Vec3& w) {
  const Vec3   e0 = b - a, e1 = c - a, d = x - a;
  const double d00 = e0.dot(e0), d01 = e0.dot(e1), d11 = e1.dot(e1), d20 = d.dot(e0), d21 = d.dot(e1);
  const double den = d00 * d11 - d01 * d01;
  if (!(den > 1e-24)) return false;
  const double v = (d11 * d20 - d01 * d21) / den, u = (d00 * d21 - d01 * d20) / den;
  w = {1.0 - v - u, v, u};
  return true;
}

bool inside(const Vec3& w, double eps) { return w.minCoeff() >= -eps; }

// Unit normal of triangle (a, b, c); false if degenerate.
bool normal(const Vec3& a, const Vec3& b, const Vec3& c, Vec3& n) {
  n               = (b - a).cross(c - a);
  const double len = n.norm();
  if (!(len > 1e-14)) return false;
  n /= len;
  return true;
}

// Did particle p pass through triangle tr while every particle moved on a straight line from x0
// to x1 (the frame's start to the state projected)? The times p is in the triangle's plane are
// the roots of the triple product ((b - a) x (c - a)) . (p - a), a cubic in t (Bridson et al.
// 2002); at one of them p must be inside the triangle (5 % tolerance for rounding at its edges).
// The triple product is sampled at 8 points and each sign change bisected (two roots within one
// eighth of the motion leave p on its side there: no crossing either way).
// Why not the earlier shortcut (where the signed distance, interpolated linearly, was zero): a
// triangle turning fast moves its plane past a particle 5-10 cm away, the shortcut took that for
// a crossing, and the correction moved p and the triangle by up to 6 cm, into their stretch
// springs: the runaways and mxstep failures of random actions (journal, twentieth session).
template <class P0, class P1>
bool passed_through(std::int32_t p, const std::array<std::int32_t, 3>& tr, const P0& x0, const P1& x1) {
  const Vec3 p0 = x0(p), a0 = x0(tr[0]), b0 = x0(tr[1]), c0 = x0(tr[2]);
  const Vec3 dp = Vec3(x1(p)) - p0, da = Vec3(x1(tr[0])) - a0, db = Vec3(x1(tr[1])) - b0, dc = Vec3(x1(tr[2])) - c0;
  auto at = [&](double t, Vec3& xp, Vec3& xa, Vec3& xb, Vec3& xc) {
    xp = p0 + t * dp, xa = a0 + t * da, xb = b0 + t * db, xc = c0 + t * dc;
  };
  auto g = [&](double t) {
    Vec3 xp, xa, xb, xc;
    at(t, xp, xa, xb, xc);
    return (xb - xa).cross(xc - xa).dot(xp - xa);
  };
  constexpr int kSamples = 8;
  double        t_lo = 0.0, g_lo = g(0.0);
  for (int k = 1; k <= kSamples; ++k) {
    const double t_hi = static_cast<double>(k) / kSamples, g_hi = g(t_hi);
    if ((g_lo <= 0.0) != (g_hi <= 0.0) || g_hi == 0.0) {
      double lo = t_lo, hi = t_hi, glo = g_lo;
      for (int it = 0; it < 30; ++it) {
        const double mid = 0.5 * (lo + hi), gm = g(mid);
        if ((gm <= 0.0) == (glo <= 0.0)) lo = mid, glo = gm;
        else hi = mid;
      }
      Vec3 xp, xa, xb, xc, w;
      at(0.5 * (lo + hi), xp, xa, xb, xc);
      if (barycentric(xp, xa, xb, xc, w) && inside(w, 0.05)) return true;
    }
    t_lo = t_hi, g_lo = g_hi;
  }
  return false;
}

}  // namespace

ContactProjector::ContactProjector(int dimx, int dimy, double self_distance, double spacing, const ProjectionConfig& cfg)
    : cfg_(cfg),
      mesh_(dimx, dimy),
      h_(cfg.thickness * self_distance),
      // the particle pairs leave out rest neighbours nearer than 1.5 self distances (FleX's filter):
      // nearer than that the layers' sides are not defined by the penalty either (2 cells at the
      // `cpu` spacing, 3 at SoftGym's)
      exclude_(std::max(cfg.exclude, static_cast<int>(std::ceil(1.5 * self_distance / spacing - 1e-9)))) {
  crease_d_ = cfg.crease * self_distance;
  LOOM_CHECK(cfg.thickness >= 0.0 && cfg.iterations >= 1 && cfg.exclude >= 0 && cfg.crease >= 0.0,
             "invalid contact projection (thickness {}, iterations {}, exclude {})", cfg.thickness, cfg.iterations,
             cfg.exclude);
}

void ContactProjector::begin_frame(Eigen::Ref<const Eigen::VectorXd> x_start, Eigen::Ref<const Eigen::VectorXd> v_start,
                                   double frame_dt, std::span<const std::array<std::int32_t, 2>> particle_pairs) {
  x_start_ = x_start;
  pairs_.clear();
  crease_pairs_.clear();
  if (!cfg_.enabled || h_ <= 0.0) return;
  const auto&        tris = mesh_.triangles();
  const std::int64_t n    = x_start.size() / 3;
  speed_.resize(static_cast<std::size_t>(n));
  for (std::int64_t p = 0; p < n; ++p) {
    const double sp = v_start.segment<3>(3 * p).norm();
    speed_[static_cast<std::size_t>(p)] = std::isfinite(sp) ? sp : 0.0;
  }
  auto X0  = [&](std::int32_t p) -> Vec3 { return x_start_.segment<3>(3 * p); };
  // every triangle's normal at the frame's start, once: the pairs' sides and the sweeps use them
  normal0_.resize(tris.size());
  normal0_ok_.resize(tris.size());
  for (std::size_t t = 0; t < tris.size(); ++t)
    normal0_ok_[t] = normal(X0(tris[t][0]), X0(tris[t][1]), X0(tris[t][2]), normal0_[t]) ? 1 : 0;
  // every particle's partners (both directions of each pair), so that each of p's candidate
  // triangles is tested once, however many of its corners are p's partners
  partner_start_.assign(static_cast<std::size_t>(n) + 1, 0);
  for (const auto& [p, q] : particle_pairs) {
    ++partner_start_[static_cast<std::size_t>(p) + 1];
    ++partner_start_[static_cast<std::size_t>(q) + 1];
  }
  for (std::int64_t p = 0; p < n; ++p) partner_start_[static_cast<std::size_t>(p) + 1] += partner_start_[static_cast<std::size_t>(p)];
  partner_items_.resize(2 * particle_pairs.size());
  {
    std::vector<std::int32_t>& cursor = partner_cursor_;
    cursor.assign(partner_start_.begin(), partner_start_.end() - 1);
    for (const auto& [p, q] : particle_pairs) {
      partner_items_[static_cast<std::size_t>(cursor[static_cast<std::size_t>(p)]++)] = q;
      partner_items_[static_cast<std::size_t>(cursor[static_cast<std::size_t>(q)]++)] = p;
    }
  }
  // per particle q, bounds over q's triangles (the fastest corner's speed, the largest radius
  // around the centroid): p cannot reach any of q's triangles when it is farther from q than
  // 2 radius + reach (q is a corner, within one radius of the centroid)
  near_speed_.assign(static_cast<std::size_t>(n), 0.0);
  near_radius_.assign(static_cast<std::size_t>(n), 0.0);
  for (const auto& tr : tris) {
    const Vec3 c  = (X0(tr[0]) + X0(tr[1]) + X0(tr[2])) / 3.0;
    double     rc = 0.0, vt = 0.0;
    for (std::int32_t k : tr) {
      rc = std::max(rc, (X0(k) - c).norm());
      vt = std::max(vt, speed_[static_cast<std::size_t>(k)]);
    }
    for (std::int32_t k : tr) {
      auto& r = near_radius_[static_cast<std::size_t>(k)];
      auto& w = near_speed_[static_cast<std::size_t>(k)];
      r       = std::max(r, std::isfinite(rc) ? rc : std::numeric_limits<double>::infinity());
      w       = std::max(w, vt);
    }
  }
  stamp_.assign(tris.size(), -1);
  const int dimx = mesh_.dimx();
  if (crease_d_ > 0.0)
    for (const auto& pq : particle_pairs)
      if (mesh_.grid_distance(pq[0], pq[1]) <= exclude_) crease_pairs_.push_back(pq);
  for (std::int32_t p = 0; p < static_cast<std::int32_t>(n); ++p) {
    const auto first = pairs_.size();
    const Vec3 a     = X0(p);
    const int  pc = p % dimx, pr = p / dimx;
    for (std::int32_t u = partner_start_[static_cast<std::size_t>(p)]; u < partner_start_[static_cast<std::size_t>(p) + 1];
         ++u) {
      const std::int32_t q   = partner_items_[static_cast<std::size_t>(u)];
      const auto         uq  = static_cast<std::size_t>(q);
      const double       far = 2.0 * near_radius_[uq] + h_ + 1e-3 +
                         2.0 * frame_dt * (speed_[static_cast<std::size_t>(p)] + near_speed_[uq]);
      if ((a - X0(q)).norm() > far) continue;  // every triangle of q is out of reach
      for (std::int32_t t : mesh_.triangles_of(q)) {
        if (stamp_[static_cast<std::size_t>(t)] == p) continue;  // reached through another corner
        stamp_[static_cast<std::size_t>(t)] = p;
        const auto& tr  = tris[static_cast<std::size_t>(t)];
        bool        own = false;
        double      vt  = 0.0;
        for (std::int32_t c : tr) {
          own = own || std::max(std::abs(pc - c % dimx), std::abs(pr - c / dimx)) <= exclude_;
          vt  = std::max(vt, speed_[static_cast<std::size_t>(c)]);
        }
        if (own || !normal0_ok_[static_cast<std::size_t>(t)]) continue;
        const double s0    = normal0_[static_cast<std::size_t>(t)].dot(a - X0(tr[0]));
        const double reach = h_ + 1e-3 + 2.0 * frame_dt * (speed_[static_cast<std::size_t>(p)] + vt);
        if (s0 == 0.0 || !(std::abs(s0) <= reach)) continue;
        const Vec3 c  = (X0(tr[0]) + X0(tr[1]) + X0(tr[2])) / 3.0;
        double     rc = 0.0;
        for (std::int32_t k : tr) rc = std::max(rc, (X0(k) - c).norm());
        if ((a - c).norm() > rc + reach) continue;  // beside the triangle by more than the reach
        pairs_.push_back({p, t, s0 > 0.0 ? 1 : -1});
      }
    }
    // by particle, then triangle: the sweeps' order is fixed
    std::sort(pairs_.begin() + static_cast<std::ptrdiff_t>(first), pairs_.end());
  }
}

ProjectionStats ContactProjector::project(Eigen::Ref<Eigen::VectorXd> y, std::span<const std::uint8_t> fixed) const {
  ProjectionStats st;
  if (!cfg_.enabled) return st;
  const std::int64_t n = y.size() / 6;
  LOOM_CHECK(x_start_.size() == 3 * n && static_cast<std::int64_t>(fixed.size()) == n,
             "contact projection: {} start positions and {} flags for a state of {} particles", x_start_.size(),
             fixed.size(), n);
  auto x = y.head(3 * n);
  auto v = y.tail(3 * n);
  auto X = [&](std::int32_t p) { return x.segment<3>(3 * p); };
  auto V = [&](std::int32_t p) { return v.segment<3>(3 * p); };
  auto X0 = [&](std::int32_t p) -> Vec3 { return x_start_.segment<3>(3 * p); };
  const auto& tris  = mesh_.triangles();
  const auto& pairs = pairs_;

  for (int sweep = 0; sweep < cfg_.iterations; ++sweep) {
    int fixed_now = 0;
    for (const auto& [pp, pt, pside] : pairs) {
      const auto&  tr = tris[static_cast<std::size_t>(pt)];
      const Vec3   xa = X(tr[0]), xb = X(tr[1]), xc = X(tr[2]), xp = X(pp);
      const Vec3&  n0 = normal0_[static_cast<std::size_t>(pt)];  // defined: begin_frame kept only such pairs
      Vec3         nr, w;
      if (!normal(xa, xb, xc, nr)) continue;
      if (nr.dot(n0) < 0.0) nr = -nr;  // a triangle turned over in the frame keeps its sides
      const double s = nr.dot(xp - xa), side = pside;
      if (side * s >= (1.0 - 1e-6) * h_) continue;  // apart on its own side (rounding: not again)
      bool crossed = side * s < 0.0;
      if (crossed) {
        // passed through the triangle, or around it (or the triangle turned about it)? Only a
        // moment of the frame where p was in the triangle's plane and inside it is a crossing
        if (!passed_through(pp, tr, X0, X)) continue;
        if (!barycentric(xp, xa, xb, xc, w)) continue;
        w = w.cwiseMax(0.0);
        w /= w.sum();
      } else if (!barycentric(xp, xa, xb, xc, w) || !inside(w, 0.0)) {
        continue;  // beside the triangle: another triangle's (or an edge's) business
      }
      // held particles do not move, and neither does one on the floor that would be pushed into it
      // (the floor is never given up for the cloth: without this a layer on the ground and one
      // pressed onto it would trade the correction back and forth between the two projections)
      const double dir = side * h_ - s;  // the wanted change of s: p moves along +dir n, the triangle along -dir n
      auto weight = [&](std::int32_t q, double sign) {
        if (fixed[static_cast<std::size_t>(q)]) return 0.0;
        return x[3 * q + 1] <= cfg_.floor_min && sign * dir * nr.y() < 0.0 ? 0.0 : 1.0;
      };
      double wp = weight(pp, 1.0);
      Vec3   wt;
      for (int k = 0; k < 3; ++k) wt[k] = weight(tr[static_cast<std::size_t>(k)], -1.0);
      double den = wp + (wt.array() * w.array().square()).sum();
      if (!(den > 0.0)) continue;  // everything involved is held
      double lam = dir / den;
      // nor one the correction itself would push below the floor: with a held particle over a
      // layer on the ground, the one free corner took the whole correction (dir / w, 7 mm and
      // more), the floor lifted it back, and the two fought in every CVODE step (random episode
      // 44 of seed 8: mxstep). Such a correction is left to the others, or not made.
      for (int pass = 0; pass < 4; ++pass) {
        bool dropped = false;
        if (wp > 0.0 && lam * nr.y() < 0.0 && x[3 * pp + 1] + lam * nr.y() < cfg_.floor_min) wp = 0.0, dropped = true;
        for (int k = 0; k < 3; ++k) {
          const auto   q  = tr[static_cast<std::size_t>(k)];
          const double dy = -w[k] * lam * nr.y();
          if (wt[k] > 0.0 && dy < 0.0 && x[3 * q + 1] + dy < cfg_.floor_min) wt[k] = 0.0, dropped = true;
        }
        if (!dropped) break;
        den = wp + (wt.array() * w.array().square()).sum();
        if (!(den > 0.0)) break;
        lam = dir / den;
      }
      if (!(den > 0.0)) continue;  // only the held and the floor could make room: none is made
      X(pp) += wp * lam * nr;
      for (int k = 0; k < 3; ++k) X(tr[static_cast<std::size_t>(k)]) -= wt[k] * w[k] * lam * nr;
      const double vn = nr.dot(V(pp) - w[0] * V(tr[0]) - w[1] * V(tr[1]) - w[2] * V(tr[2]));
      if (side * vn < 0.0) {  // still approaching: remove the approaching normal velocity
        const double mu = -vn / den;
        V(pp) += wp * mu * nr;
        for (int k = 0; k < 3; ++k) V(tr[static_cast<std::size_t>(k)]) -= wt[k] * w[k] * mu * nr;
      }
      ++fixed_now;
      if (sweep == 0) ++(crossed ? st.crossings : st.proximity);
    }
    for (const auto& [p, q] : crease_pairs_) {  // a crease's two sides kept apart
      const Vec3   d  = X(p) - X(q);
      const double r2 = d.squaredNorm();
      if (r2 >= (1.0 - 1e-6) * crease_d_ * crease_d_) continue;
      const double wp = fixed[static_cast<std::size_t>(p)] ? 0.0 : 1.0, wq = fixed[static_cast<std::size_t>(q)] ? 0.0 : 1.0;
      if (!(wp + wq > 0.0) || !(r2 > 1e-24)) continue;
      const double r = std::sqrt(r2);
      const Vec3   nr = d / r;
      const double lam = (crease_d_ - r) / (wp + wq);
      X(p) += wp * lam * nr;
      X(q) -= wq * lam * nr;
      const double vn = nr.dot(V(p) - V(q));
      if (vn < 0.0) {
        const double mu = -vn / (wp + wq);
        V(p) += wp * mu * nr;
        V(q) -= wq * mu * nr;
      }
      ++fixed_now;
      if (sweep == 0) ++st.crease;
    }
    for (std::int64_t p = 0; p < n; ++p) {  // the floor last: it is never given up for the cloth
      if (fixed[static_cast<std::size_t>(p)] || !(x[3 * p + 1] < cfg_.floor_min)) continue;
      x[3 * p + 1] = cfg_.floor_min;
      v[3 * p + 1] = std::max(v[3 * p + 1], 0.0);
      ++fixed_now;
      if (sweep == 0) ++st.floor;
    }
    if (fixed_now == 0) break;
  }
  return st;
}

}  // namespace loom::envs::cloth
