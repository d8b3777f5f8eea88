#include "envs/cloth/cloth_expert.h"

#include <algorithm>
#include <cmath>
#include <utility>

#include "common/error.h"
#include "common/presets.h"
#include "envs/cloth/cloth_config.h"

namespace loom::envs::cloth {

namespace {

using Vec3 = Eigen::Vector3d;

double xz_dist(const Vec3& a, const Vec3& b) { return std::hypot(a.x() - b.x(), a.z() - b.z()); }

// DMfD's direction: the 3-D unit vector (the 1e-8 guards a zero vector), before components are zeroed.
Vec3 unit(const Vec3& d) { return d / (d.norm() + 1e-8); }

}  // namespace

ClothExpertConfig ClothExpertConfig::named(const std::string& name) {
  if (name != "gentle" && name != "dmfd") fail("unknown ClothFold expert '{}': expected 'gentle' or 'dmfd'", name);
  return config::load<ClothExpertConfig>("clothfold/expert/" + name, {});  // configs/clothfold/expert/<name>.json
}

ClothFoldExpert::ClothFoldExpert(ClothExpertConfig cfg) : cfg_(std::move(cfg)) {
  LOOM_CHECK(cfg_.lift_speed > 0.0 && cfg_.lift_speed <= 1.0, "expert '{}': lift_speed must be in (0, 1], got {}", cfg_.name,
             cfg_.lift_speed);
  LOOM_CHECK(cfg_.lift_inward >= 0.0 && cfg_.lift_inward <= 2.0, "expert '{}': lift_inward must be in [0, 2], got {}",
             cfg_.name, cfg_.lift_inward);
  LOOM_CHECK(cfg_.carry_speed > 0.0 && cfg_.carry_speed <= 1.0, "expert '{}': carry_speed must be in (0, 1], got {}", cfg_.name,
             cfg_.carry_speed);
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
  // each pick corner paired with its nearest drop corner (edge-to-edge fold); picker i takes pick
  // corner i in the order found (DMfD's: the pickers may cross on the way)
  if ((pos(pick[0]) - pos(drop[0])).norm() > (pos(pick[0]) - pos(drop[1])).norm()) std::swap(drop[0], drop[1]);
  pick_  = {pick[0], pick[1]};
  drop_  = {drop[0], drop[1]};
  pick_pos_ = {pos(pick[0]), pos(pick[1])};
  for (std::size_t i = 0; i < 2; ++i) {  // straight up to kLiftY; with lift_inward also toward the drop corner
    Vec3 toward = pos(drop_[i]) - pick_pos_[i];
    toward.y()  = 0.0;
    lift_pos_[i] = Vec3(pick_pos_[i].x(), kLiftY, pick_pos_[i].z()) +
                   cfg_.lift_inward * (kLiftY - pick_pos_[i].y()) * toward / (toward.norm() + 1e-8);
  }
  phase_ = 0;
}

void ClothFoldExpert::act(const ClothFold& env, std::span<float> out) {
  const Eigen::VectorXd x  = env.positions();
  const auto&           pk = env.pickers();
  auto pos = [&](std::int32_t p) { return Vec3(x.segment<3>(3 * p)); };

  // DMfD takes each call's target from the phase the call starts in, then switches (either picker,
  // at most one phase per call), then acts by the new phase toward that target. So the step that
  // starts phase 2 picks with the picker pressed down (clamped at y = 0.05: it stays), and the step
  // that starts phase 3 moves toward the lifted pick corner (a small xz move), not the drop corner.
  // Pick corners are where they were at reset, drop corners where they are now.
  std::array<Vec3, 2> target;
  auto aim = [&] {
    for (int i = 0; i < 2; ++i) {
      const auto u = static_cast<std::size_t>(i);
      target[u]    = phase_ <= 1 ? pick_pos_[u] : phase_ == 2 ? lift_pos_[u] : pos(drop_[u]);
    }
  };
  aim();
  bool advance = false;  // the switch tests are against the same targets
  for (int i = 0; i < 2; ++i) {
    const auto  u = static_cast<std::size_t>(i);
    const Vec3& p = pk[u], &t = target[u];
    if (phase_ == 0 || phase_ == 3) advance |= xz_dist(p, t) < 0.01;
    else if (phase_ <= 2) advance |= (p - t).norm() < kPickDist;
  }
  if (advance) ++phase_;
  if (env.step_count() > 90) phase_ = 4;
  if (!cfg_.stale_targets) aim();

  for (int i = 0; i < 2; ++i) {
    const auto u = static_cast<std::size_t>(i);
    const Vec3 d = target[u] - pk[u];
    Vec3       a;
    float      pick = -1.0f;
    switch (phase_) {
      case 0: a = unit(d), a.y() = 0.0; break;                                               // over the corner
      case 1: a = unit(d), a.x() = a.z() = 0.0; break;                                       // down to it
      case 2:                                                                                // pick, lift
        a = cfg_.lift_speed * unit(d), pick = 1.0f;
        if (cfg_.lift_inward == 0.0) a.x() = a.z() = 0.0;  // DMfD: straight up
        break;
      case 3: a = cfg_.carry_speed * unit(d), a.y() = 0.0, pick = 1.0f; break;               // carry (DMfD: half speed)
      default: a = d, a.y() = 0.0; break;                                                    // released: raw offset
    }
    for (int k = 0; k < 3; ++k) out[4 * u + static_cast<std::size_t>(k)] = static_cast<float>(a[k]);
    out[4 * u + 3] = pick;
  }
}

}  // namespace loom::envs::cloth
