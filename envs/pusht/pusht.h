// PushT on Chipmunk2D 7.0.3: a kinematic circle pushes a T-shaped block onto a goal pose. Built to
// replay the reference env (Diffusion Policy's pusht_env.py on pymunk) step for step, quirks
// included (reference pusht.md section 1): 100 Hz physics and 10 Hz control, space damping 0 (the
// block keeps no momentum), the PD-driven kinematic agent, the T's moment 3000 and centre of
// gravity (0, 45), frictionless shapes, the legacy set-state order and the physics step after a
// reset. Every reset rebuilds the Chipmunk space in the reference's construction order, as the
// reference does, so the contact cache and spatial index start the same way.
//
// Fields written (EnvSpec order):
//   state      [5]  agent x, y, block x, y (px, body origin), block angle mod 2 pi (rad)
//   keypoints  [20] the 9 block keypoints (x, y) in the reference's order, then agent x, y (px)
//   coverage   [1]  fraction of the goal T covered by the block
//   n_contacts [1]  ceil(contact points summed over the step's substeps / substeps), as the reference
//   image      [96, 96, 3] u8, only with Config::render_image: the observation image
#pragma once

#include <array>
#include <cstdint>
#include <memory>
#include <span>
#include <vector>

#include "envs/batch_env.h"
#include "envs/pusht/pusht_geometry.h"

namespace loom::envs::pusht {

struct PushTConfig {
  bool legacy_set_state = true;  // set block position, then angle (rotation about the CoG moves
                                 // the origin): the dataset's and the evaluation's order
  int  max_steps        = 300;   // control steps per episode (evaluation limit)
  bool render_image     = false; // also write "image" [96, 96, 3] u8 (pusht_render.h, the
                                 // reference's observation image, contact marks included)
};

// The physical state in double precision (what the float32 "state" field rounds).
struct PushTState {
  double agent_x = 0, agent_y = 0;  // px
  double block_x = 0, block_y = 0;  // px, body origin
  double block_angle = 0;           // rad, unwrapped (as Chipmunk holds it)
};

// Everything that determines a PushT episode's next steps (PushT::save / restore). Chipmunk's
// next step also depends on its contact cache (arbiters with the accumulated impulses it warm
// starts from) and on its spatial index's pair order, neither of which its API can set: setting
// the bodies' positions and velocities in a fresh space is not bit-exact once the block is being
// pushed (measured: saved then, the next step already differs; tests/envs/env_contract_test.cpp).
// restore() therefore rebuilds the episode from its start and replays its targets, as every reset
// rebuilds the space anyway; the bodies' state below is then checked against the replay. Cost: one
// control step (10 Chipmunk steps) per step saved. The log is reserved for max_steps at a reset, so
// stepping allocates nothing; an env stepped past max_steps cannot be saved.
struct PushTSavedState {
  bool                legacy_set_state = true;
  bool                started = false;  // false: saved before any reset
  PushTState          start;            // the episode's reset_to_state() state
  std::vector<double> targets;          // [steps, 2] px, every step's target as stepped
  // what they reproduce
  PushTState          now;
  double              agent_vx = 0, agent_vy = 0, block_vx = 0, block_vy = 0, block_w = 0;  // px/s, rad/s
  int                 steps = 0;
};

class PushT {
 public:
  using Config = PushTConfig;
  using State  = PushTSavedState;

  static constexpr int    kSimHz          = 100;  // physics rate, Hz
  static constexpr int    kControlHz      = 10;   // action rate, Hz
  static constexpr int    kSubsteps       = kSimHz / kControlHz;
  static constexpr double kDt             = 1.0 / kSimHz;  // s
  static constexpr double kKp             = 100.0;         // PD gains of the agent's target law
  static constexpr double kKv             = 20.0;
  // Actions are absolute targets in px; beyond this the PD velocities could overflow inside
  // Chipmunk (whose debug build aborts on non-finite state), so such steps fail instead.
  static constexpr double kMaxAbsAction   = 1e6;

  static EnvSpec spec(const Config& cfg);

  explicit PushT(const Config& cfg);
  ~PushT();
  PushT(PushT&&) noexcept;
  PushT& operator=(PushT&&) noexcept;

  // New episode from numpy RandomState(seed) draws, as the reference's reset (seed < 2^32).
  void reset(std::uint64_t seed, const Slot& out);
  // New episode from a given state (agent x, y, block x, y, angle), set in the configured order.
  // A non-finite or out-of-range (> kMaxAbsAction) value is a loom::Error naming the field.
  void reset_to_state(const PushTState& s, const Slot& out);
  // One control step towards target `action` (px, [2]). A non-finite or out-of-range action
  // reports failed and leaves the state untouched. A Slot with fewer entries than fields (e.g.
  // Slot{}) writes nothing for the missing ones.
  // terminated when the block covers the goal (success), truncated at max_steps.
  StepOutcome step(std::span<const float> action, const Slot& out);
  StepOutcome step(double target_x, double target_y, const Slot& out);
  State       save() const;
  // Replays the state's episode (PushTSavedState); a state from an env with the other
  // set-state order is a loom::Error.
  void        restore(const State& s, const Slot& out);
  int         step_count() const { return steps_; }

  PushTState state() const;
  double     coverage() const { return coverage_; }
  int        n_contacts() const { return n_contacts_; }

  // Field indices in spec().fields.
  static constexpr int kFieldState = 0, kFieldKeypoints = 1, kFieldCoverage = 2, kFieldContacts = 3,
                       kFieldImage = 4;

 private:
  struct Sim;  // the Chipmunk space and bodies (heap-held so the env can move)
  void        build_space();
  void        set_state(const PushTState& s);
  void        physics_step(double target_x, double target_y);
  void        observe(const Slot& out);
  void        update_coverage();
  StepOutcome outcome(bool failed) const;
  State       snapshot_bodies() const;

  Config               cfg_;
  std::unique_ptr<Sim> sim_;
  double               coverage_   = 0.0;
  Pose                 covered_pose_;  // block pose coverage_ belongs to
  int                  n_contacts_ = 0;
  bool                 started_    = false;
  PushTState           start_;          // this episode's initial state
  std::vector<double>  targets_;        // every step's target since then, [steps, 2]
  int                  steps_      = 0;
};

static_assert(BatchEnv<PushT>);

// Draws of the reference's reset for a seed: agent x, y, block x, y (randint), angle (randn).
PushTState reference_reset_draw(std::uint64_t seed);

// Python's float modulo (result has the divisor's sign), used for the angle mod 2 pi.
double python_fmod(double x, double m);

}  // namespace loom::envs::pusht
