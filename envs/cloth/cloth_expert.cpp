#include "envs/cloth/cloth_expert.h"

#include <algorithm>
#include <cmath>
#include <utility>

#include "common/error.h"

namespace loom::envs::cloth {

namespace {

using Vec3 = Eigen::Vector3d;

double xz_dist(const Vec3& a, const Vec3& b) { return std::hypot(a.x() - b.x(), a.z() - b.z()); }

// DMfD's direction: the 3-D unit vector (the 1e-8 guards a zero vector), before components are zeroed.
Vec3 unit(const Vec3& d) { return d / (d.norm() + 1e-8); }

}  // namespace

ClothExpertConfig ClothExpertConfig::named(const std::string& name) {
  if (name == "gentle") return gentle();
  if (name == "dmfd") return dmfd();
  fail("unknown ClothFold expert '{}': expected 'gentle' or 'dmfd'", name);
}

ClothFoldExpert::ClothFoldExpert(ClothExpertConfig cfg) : cfg_(std::move(cfg)) {
  LOOM_CHECK(cfg_.lift_speed > 0.0 && cfg_.lift_speed <= 1.0, "expert '{}': lift_speed must be in (0, 1], got {}", cfg_.name,
             cfg_.lift_speed);
}

void ClothFoldExpert::reset(const ClothFold& env) {
  const Eigen::VectorXd x = env.positions();
  const int             n = env.dimx() * env.dimy();
  std::array<int, 4>    ext{0, 0, 0, 0};  // argmin x, argmax x, argmin z, argmax z
  for (int p = 0; p < n; ++p) {
    if (x[3 * p] < x[3 * ext[0]]) ext[0] = p;
    if (x[3 * p] > x[3 * ext[1]]) ext[1] = p;
    if (x[3 * p + 2] < x[3 * ext[2] + 2]) ext[2] = p;
    if (x[3 * p + 2] > x[3 * ext[3] + 2]) ext[3] = p;
  }
  std::vector<std::int32_t> pick, drop;
  const int                 x_split = env.dimx() / 2;
  for (int c : ext) {
    auto& dst = (c % env.dimx() < x_split) ? pick : drop;
    if (std::find(dst.begin(), dst.end(), c) == dst.end()) dst.push_back(c);
  }
  // degenerate (a rotation near +-45 deg can make one particle two extremes): fall back to the
  // grid corners, as DM-main does
  if (pick.size() != 2 || drop.size() != 2) {
    pick = {0, env.dimx() * (env.dimy() - 1)};
    drop = {env.dimx() - 1, n - 1};
  }
  auto pos = [&](std::int32_t p) { return Vec3(x.segment<3>(3 * p)); };
  // each pick corner paired with its nearest drop corner (edge-to-edge fold)
  if ((pos(pick[0]) - pos(drop[0])).norm() > (pos(pick[0]) - pos(drop[1])).norm()) std::swap(drop[0], drop[1]);
  // picker i takes the pick corner that keeps the pickers' paths short
  const auto& pk = env.pickers();
  const double keep = xz_dist(pk[0], pos(pick[0])) + xz_dist(pk[1], pos(pick[1]));
  const double swap = xz_dist(pk[0], pos(pick[1])) + xz_dist(pk[1], pos(pick[0]));
  if (swap < keep) {
    std::swap(pick[0], pick[1]);
    std::swap(drop[0], drop[1]);
  }
  pick_  = {pick[0], pick[1]};
  drop_  = {drop[0], drop[1]};
  pick_pos_ = {pos(pick[0]), pos(pick[1])};
  phase_ = 0;
}

void ClothFoldExpert::act(const ClothFold& env, std::span<float> out) {
  const Eigen::VectorXd x  = env.positions();
  const auto&           pk = env.pickers();
  auto pos = [&](std::int32_t p) { return Vec3(x.segment<3>(3 * p)); };
  auto lifted = [](const Vec3& c) { return Vec3(c.x(), kLiftY, c.z()); };

  // switch conditions (either picker), checked before acting as DMfD does, at most one phase per
  // call; the pick corners are where they were at reset, the drop corners where they are now
  bool advance = false;
  for (int i = 0; i < 2; ++i) {
    const auto u = static_cast<std::size_t>(i);
    const Vec3 c = pick_pos_[u], d = pos(drop_[u]), p = pk[u];
    switch (phase_) {
      case 0: advance |= xz_dist(p, c) < 0.01; break;
      case 1: advance |= (p - c).norm() < kPickDist; break;
      case 2: advance |= (p - lifted(c)).norm() < kPickDist; break;
      case 3: advance |= xz_dist(p, d) < 0.01; break;
      default: break;
    }
  }
  if (advance) ++phase_;
  if (env.step_count() > 90) phase_ = 4;

  for (int i = 0; i < 2; ++i) {
    const auto u = static_cast<std::size_t>(i);
    const Vec3 c = pick_pos_[u], d = pos(drop_[u]), p = pk[u];
    Vec3       a;
    float      pick = -1.0f;
    switch (phase_) {
      case 0: a = unit(c - p), a.y() = 0.0; break;                          // over the corner
      case 1: a = unit(c - p), a.x() = a.z() = 0.0; break;                  // down to it
      case 2: a = cfg_.lift_speed * unit(lifted(c) - p), a.x() = a.z() = 0.0, pick = 1.0f; break;  // pick, lift
      case 3: a = 0.5 * unit(d - p), a.y() = 0.0, pick = 1.0f; break;       // carry at half speed
      default: a = d - p, a.y() = 0.0; break;                                // released: raw offset
    }
    for (int k = 0; k < 3; ++k) out[4 * u + static_cast<std::size_t>(k)] = static_cast<float>(a[k]);
    out[4 * u + 3] = pick;
  }
}

}  // namespace loom::envs::cloth
