// DMfD's scripted ClothFold expert (reference section 2.4): a five-phase corner-folding state
// machine over both pickers. At reset the four corners are the particles of minimum/maximum x and
// z; those in G_a are pick corners, each paired with its nearest drop corner. Phases: 0 move
// horizontally at y = 0.1 over the pick corners, 1 descend, 2 pick and lift to 0.2 m above the
// corner, 3 carry at half speed over the (current) drop corners, 4 release. Both pickers advance
// when either meets its condition; phase 4 is forced after step horizon - 10.
// As DMfD computes them, the actions are 3-D unit vectors toward the target (half length while
// carrying) with some components then zeroed, so the horizontal speed falls as the picker closes
// in over a target below it (that is how the 0.01 m tests are met with 0.08 m steps), and the
// lift ends at the first step within kPickDist of 0.2 m (y 0.05 -> 0.13 -> 0.21). Nothing depends
// on the cloth's size: the lift height and the waypoints are fixed.
#pragma once

#include <array>
#include <cstdint>
#include <vector>

#include "envs/cloth/cloth_fold.h"

namespace loom::envs::cloth {

class ClothFoldExpert {
 public:
  void reset(const ClothFold& env);                      // after env.reset()
  void act(const ClothFold& env, std::span<float> out);  // out: [8] normalized action
  int  phase() const { return phase_; }

 private:
  static constexpr double kLiftY    = 0.2;      // m, lift target above the pick corner
  static constexpr double kPickDist = 0.06125;  // m, picker radius + particle radius + threshold

  std::array<std::int32_t, 2>    pick_{}, drop_{};  // per picker
  std::array<Eigen::Vector3d, 2> pick_pos_;         // pick corners at reset
  int                            phase_ = 0;
};

}  // namespace loom::envs::cloth
