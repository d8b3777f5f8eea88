// DMfD's scripted ClothFold expert (reference section 2.4): a five-phase corner-folding state
// machine over both pickers. At reset the four corners are the particles of minimum/maximum x and
// z; those in G_a are pick corners, each paired with its nearest drop corner. Phases: 0 move
// horizontally at y = 0.1 over the pick corners, 1 descend, 2 pick and lift to 0.2 m above the
// corner, 3 carry at half speed over the (current) drop corners, 4 release. Both pickers advance
// when either meets its condition; phase 4 is forced after step horizon - 10. As in DMfD's code,
// each call aims at the target of the phase it starts in, so the first step of phase 2 picks
// without lifting and the first step of phase 3 still aims at the lifted pick corner.
// As DMfD computes them, the actions are 3-D unit vectors toward the target (half length while
// carrying) with some components then zeroed, so the horizontal speed falls as the picker closes
// in over a target below it (that is how the 0.01 m tests are met with 0.08 m steps), and the
// lift ends at the first step within kPickDist of 0.2 m (y 0.05 -> 0.13 -> 0.21). Nothing depends
// on the cloth's size: the lift height and the waypoints are fixed.
//
// One named deviation (ClothExpertConfig): the lift speed. DMfD lifts at full picker speed, so by
// its switch rule the lift ends at 0.21 m (0.05 -> 0.13 -> 0.21). On loom's cloth (stiff, as real
// cloth: 0.6 % stretch hung by two corners) lifting the edge that high drags the fixed half G_b by
// 7-10 cm before the carry starts; FleX's position-based cloth evidently does not (its expert
// scores ~0.71). `gentle` (the default) lifts at half speed, and the same rule ends its lift at
// 0.17 m (0.05 -> 0.09 -> 0.13 -> 0.17): G_b moves 4.2 cm, what a catenary model of an
// inextensible cloth on a Coulomb ground predicts for that height (4.1 cm). `dmfd` is the exact
// reference. Measurements: envs/cloth/README.md, "The expert's lift" and "Why the fixed half moves".
#pragma once

#include <array>
#include <cstdint>
#include <string>
#include <vector>

#include "envs/cloth/cloth_fold.h"

namespace loom::envs::cloth {

struct ClothExpertConfig {
  std::string name        = "gentle";
  double      lift_speed  = 0.5;   // phase 2's upward action (normalized: 1 = 0.01 m per frame = 1 m/s)
  double      carry_speed = 0.5;   // phase 3's action length (DMfD: half a unit vector)
  bool        stale_targets = true;  // DMfD: each step aims at the target of the phase it starts in
  // Phase 2 also moves the picker toward its drop corner by this fraction of the lift's height
  // (the lift then aims there, in 3-D); 0 = DMfD's straight-up lift.
  double      lift_inward = 0.0;

  // The presets configs/clothfold/expert/<name>.json: "gentle" (the defaults) or "dmfd" (the
  // reference expert, lift_speed 1); loom::Error for another name.
  static ClothExpertConfig named(const std::string& name);
  static ClothExpertConfig gentle() { return named("gentle"); }
  static ClothExpertConfig dmfd() { return named("dmfd"); }
};

class ClothFoldExpert {
 public:
  explicit ClothFoldExpert(ClothExpertConfig cfg = {});
  void reset(const ClothFold& env);                      // after env.reset()
  void act(const ClothFold& env, std::span<float> out);  // out: [8] normalized action
  int  phase() const { return phase_; }
  const ClothExpertConfig& config() const { return cfg_; }

 private:
  static constexpr double kLiftY    = 0.2;      // m, lift target above the pick corner
  static constexpr double kPickDist = 0.06125;  // m, picker radius + particle radius + threshold

  ClothExpertConfig              cfg_;
  std::array<std::int32_t, 2>    pick_{}, drop_{};  // per picker
  std::array<Eigen::Vector3d, 2> pick_pos_;         // pick corners at reset
  std::array<Eigen::Vector3d, 2> lift_pos_;         // phase 2's targets
  int                            phase_ = 0;
};

}  // namespace loom::envs::cloth
