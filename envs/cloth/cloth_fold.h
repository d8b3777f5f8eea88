// ClothFold (SoftGym): fold a square-ish cloth in half with two pickers. The task, its
// randomization and its metric follow ../shared/reference/clothfold_dmfd.md sections 1.2-1.5;
// the physics is loom's own implicit cloth (cloth_model.h, cloth_sundials.cpp) instead of FleX.
// Meets envs/batch_env.h.
#pragma once

#include <array>
#include <cstdint>
#include <memory>
#include <random>
#include <span>
#include <string>
#include <vector>

#include "envs/batch_env.h"
#include "envs/cloth/cloth_metric.h"
#include "envs/cloth/cloth_model.h"
#include "envs/cloth/cloth_projection.h"
#include "envs/cloth/cloth_render.h"
#include "envs/cloth/cloth_sundials.h"

namespace loom::envs::cloth {

struct VariationSet;

// What the post-frame contact projection has done since construction (ClothFold::projection_totals()).
struct ProjectionTotals {
  long calls = 0, corrected = 0;            // states projected (CVODE steps); those that needed a correction
  long crossings = 0, proximity = 0, floor = 0, crease = 0;  // corrections by kind (ProjectionStats), summed
  long held_floor_clamps = 0;               // frames in which a held particle was kept above the floor
};

// Why a step failed (the "failure" field, and ClothFold::failure_counts()).
enum class Failure : std::uint8_t { none = 0, integrator = 1, non_finite = 2, runaway = 3 };
inline constexpr int kNumFailureKinds = 4;
const char* failure_name(Failure f);

struct ClothFoldConfig {
  std::string      resolution  = "cpu";   // name of the preset ("cpu", "softgym")
  double           spacing     = 0.025;   // m between grid neighbours (SoftGym: 0.00625)
  ClothPhysics     physics;
  IntegratorConfig integrator;
  ProjectionConfig projection;  // the post-frame floor and pass-through repair (cloth_projection.h)
  // task (reference section 1.2-1.3)
  int    horizon        = 100;      // env steps per episode
  int    action_repeat  = 8;        // frames per env step, same delta each frame
  double frame_dt       = 0.01;     // s per frame (FleX g_dt)
  double max_delta      = 0.01;     // m of picker motion per frame for a normalized action of 1
  double pick_radius    = 0.06125;  // m: threshold 0.005 + picker 0.05 + particle 0.00625
  double max_hold_stretch = 0.0;    // x rest distance: with both pickers holding, a move that would
                                    // take the two held particles farther apart than this is cut
                                    // short (0: off, SoftGym's rule for cloth; it has one for ropes)
  double picker_start_y = 0.1;      // m, reset height of the pickers
  double picker_offset  = 0.1;      // m, pickers at reset centre +-(0, 0, offset)
  std::array<double, 3> bounds_low  = {-0.4, 0.0, -0.4};  // m, picker workspace before re-centring
  std::array<double, 3> bounds_high = {1.0, 0.5, 0.4};    // m
  int    min_side_sg = 60, max_side_sg = 119;  // particles per side at SoftGym's spacing (randint(60,120))
  double sg_spacing  = 0.00625;                // m: physical size = (n_sg - 1) * sg_spacing
  // integration: CVODE steps on to the env-step end (picker velocities are constant within an env
  // step); frame_stops = true is the old way, kept to measure against: a stop at every frame end
  // and a restart whenever a held particle's velocity changes
  bool frame_stops = false;
  // robustness
  double max_speed    = 20.0;   // m/s: any particle faster than this is a runaway
  int    settle_frames = 1000;  // variation generation: frames until every |v_i| < settle_speed
  double settle_speed  = 0.2;   // m/s
  // observations
  bool privileged = false;  // also write "particles" [max_particles, 3] and "cloth_dims" [2]
  // K >= 2: also write "particle_grid" [K * K * 3], m: a K x K subsample of the cloth (rows and
  // columns evenly spaced over the cloth's own dimy x dimx, corners = the cloth's corners;
  // particle_grid_indices), a fixed-width privileged state for any cloth size. 0: off. At most
  // the smallest cloth's side (max_grid_side(): 16 at cpu), so each point is its own particle.
  int  particle_grid = 0;
  int  image_size = 0;      // px; > 0: also write "image" [size, size, 3] u8 (DMfD 32, SoftGym 128)
  ClothRenderConfig render;  // camera and colours of the image (cloth_render.h)
  // Cached initial states; null: each reset generates its variation from the reset seed.
  std::shared_ptr<const VariationSet> variations;
  bool eval = false;  // draw from the evaluation ids (last 20%) instead of the training ids
  // How reset(seed) picks from its split: false, a hashed draw; true, the seed-th id of the split
  // (seed < the split's size), so a caller chooses the variation (`loom demos`: demo i, id i / 8).
  bool variation_by_index = false;
  // Ids of a variation set without its cache (`loom eval`: a dataset's evaluation block): with
  // variation_ids = [begin, end), reset(seed) starts id begin + hash(seed) % (end - begin) (begin +
  // seed with variation_by_index), generated at the reset from variation_seed(variation_seed, id):
  // the cloth `loom demos` makes for that id of the set with this seed. [0, 0): off.
  std::uint64_t      variation_seed = 0;
  std::array<int, 2> variation_ids  = {0, 0};

  static ClothFoldConfig cpu();      // coarse default: same physical sizes, 16..31 per side
  static ClothFoldConfig softgym();  // SoftGym's spacing 0.00625 m, 60..119 per side
  static ClothFoldConfig named(const std::string& name);  // "cpu" or "softgym" (loom::Error otherwise)

  int side_count(int n_sg) const;   // particles per side at this spacing for a SoftGym count
  int max_particles() const { return side_count(max_side_sg) * side_count(max_side_sg); }
  int max_grid_side() const { return side_count(min_side_sg); }  // the largest particle_grid K
};

// The particles of a K x K grid over a dimx x dimy cloth (particle p = row * dimx + col), row-major:
// grid row i is cloth row round(i (dimy - 1) / (K - 1)), grid column j cloth column round(j (dimx -
// 1) / (K - 1)) (halves round up), so the grid's corners are the cloth's corners in the key points'
// order (0, dimx - 1, dimx (dimy - 1), dimx dimy - 1 at grid indices 0, K - 1, K (K - 1), K K - 1).
// Needs K >= 2 and dimx, dimy >= 1.
std::vector<std::int64_t> particle_grid_indices(int dimx, int dimy, int k);

// Everything that determines a ClothFold episode's next steps (ClothFold::save / restore). CVODE
// carries its history (Nordsieck array, step size and order, the preconditioner's age) from one
// env step into the next, and SUNDIALS offers no way to set that history: setting positions,
// velocities, pickers, held particles and clock with a CVODE restart already differs at the next
// step (measured with tests/envs/env_contract_test.cpp). restore() therefore restarts the episode
// from `start` and replays `actions`, which by determinism reproduces all of it (integrator
// history, contacts, friction anchors included); the physical state below is then checked against
// the replay. Cost: one env step per step saved. The log is reserved for the horizon at a reset (no
// allocation per step); an env stepped past the horizon cannot be saved.
struct ClothFoldState {
  // the episode: the cloth it started from and every action since
  int                dimx = 0, dimy = 0;       // 0: saved before any reset
  Eigen::VectorXd    start;                    // [3 dimx dimy] m, the positions reset_to() began from
  int                variation_id = -1;
  std::uint64_t      episode_seed = 0;
  std::vector<float> actions;                  // [steps, 8], normalized, as given to step()
  Failure            failure = Failure::none;  // why the episode ended, if it failed
  std::string        config;                   // the settings the replay depends on (checked)
  // what they reproduce: positions, velocities, pickers, held particles, clock
  Eigen::VectorXd                x, v;         // [3n] m, m/s
  std::array<Eigen::Vector3d, 2> pickers;      // m
  std::array<std::int32_t, 2>    held = {-1, -1};
  int                            step = 0;
  double                         time = 0.0;   // s, the integrator's clock
};

class ClothFold {
 public:
  using Config = ClothFoldConfig;
  using State  = ClothFoldState;
  static constexpr int kActionDim = 8;   // 2 pickers x [dx, dy, dz, pick], each in [-1, 1]
  static constexpr int kKeyPointDim = 18;

  // Fields: key_point [18], performance [1], normalized_performance [1], reward [1],
  // failure [1] (Failure code of this step, 0 = none), variation [1] (id, -1 if generated),
  // with privileged: particles [max_particles, 3], cloth_dims [2] (dimx, dimy); with
  // particle_grid K: particle_grid [3 K K]; with image_size: image [image_size, image_size, 3] u8
  // (last).
  static EnvSpec spec(const Config& cfg);

  explicit ClothFold(const Config& cfg);
  ClothFold(ClothFold&&) noexcept;
  ~ClothFold();

  void        reset(std::uint64_t seed, const Slot& out);
  // One env step. truncated at the horizon. A numerical failure ends the episode: failed is
  // reported, the env goes back to the state before the step (so every field stays finite) and
  // later steps do not simulate but report failed again until the next reset or restore.
  StepOutcome step(std::span<const float> action, const Slot& out);
  State       save() const;
  // Replays the state's episode (ClothFoldState); a state from an env with other settings is a
  // loom::Error naming them.
  void        restore(const State& s, const Slot& out);

  // introspection for tests, tools and benchmarks
  int                    dimx() const { return model_->dimx(); }
  int                    dimy() const { return model_->dimy(); }
  int                    variation_id() const { return variation_id_; }
  int                    step_count() const { return step_; }
  Eigen::VectorXd        positions() const;  // [3n]
  const Eigen::VectorXd& initial_positions() const { return init_pos_; }
  double                 initial_performance() const { return perf_init_; }
  const std::array<Eigen::Vector3d, 2>& pickers() const { return picker_; }
  std::array<std::int32_t, 2>           held() const { return held_; }
  std::span<const std::uint64_t>        failure_counts() const { return failure_counts_; }  // failed episodes, by reason
  const std::string&                    last_failure() const { return last_failure_; }
  const IntegratorStats&                integrator_stats() { return integ_->stats(); }
  const ProjectionTotals&               projection_totals() const { return projection_totals_; }
  std::string                           integrator_diag() { return integ_->diagnose(); }
  double                                performance() const;
  FoldDistances                         distances() const;  // equation 1's terms now (group, fixation), m
  // Renders the current cloth and pickers from the config's camera into rgb [size, size, 3].
  void render(int size, std::span<std::uint8_t> rgb) const;

  // Starts an episode from an explicit initial state (positions [3n] of a dimx x dimy grid), as
  // reset() does after choosing a variation. Tests use it for hand-built cloths.
  void reset_to(int dimx, int dimy, const Eigen::VectorXd& x0, const Slot& out);

 private:
  // the named stages of one env step (one frame each, repeated action_repeat times)
  bool stage_pickers(const std::array<Eigen::Vector3d, 2>& delta, const std::array<bool, 2>& pick);
  void stage_contacts();
  bool stage_solve(Failure& why, double t_stop);  // one frame; CVODE never steps past t_stop
  bool stage_check(Failure& why);
  void stage_project();
  bool project_state(Eigen::Ref<Eigen::VectorXd> y);
  // The repair runs inside the solver's own steps (CVODE's hook, projection.inside).
  bool projects_inside() const { return cfg_.projection.inside && integ_->projects_inside(); }
  void write_fields(const Slot& out, Failure failure) const;
  void build_sim(int dimx, int dimy);
  void end_episode_failed(Failure why, const Slot& out);
  std::string config_key() const;
  std::array<Eigen::Vector3d, 2> clamp_to_workspace(std::array<Eigen::Vector3d, 2> p) const;
  // Where the pickers go next for `delta`: clamped to the workspace, then cut short where they
  // would overstretch what they hold (max_hold_stretch). ahead (s): how far the pickers' positions
  // are ahead of the integrator's state (0 at a frame's start, frame_dt for the next frame's move).
  std::array<Eigen::Vector3d, 2> picker_targets(const std::array<Eigen::Vector3d, 2>& delta, double ahead) const;

  Config                           cfg_;
  std::unique_ptr<ClothModel>      model_;
  std::unique_ptr<ClothSolver>     integ_;  // CVODE (the reference) or XPBD, by cfg.integrator.method
  std::unique_ptr<ContactProjector> projector_;
  Eigen::VectorXd                  frame_start_x_;    // [3n] positions at the current frame's start
  std::vector<std::uint8_t>        fixed_;            // [n] held particles (the projection's infinite masses)
  ProjectionTotals                 projection_totals_;
  bool                             held_clamped_ = false;  // a held particle was kept above the floor last frame
  FoldGroups                       groups_;
  Eigen::VectorXd                  init_pos_;
  double                           perf_init_ = -1.0;
  std::array<Eigen::Vector3d, 2>   picker_;
  std::array<Eigen::Vector3d, 2>   picker_vel_;      // m/s during the current frame
  std::array<std::int32_t, 2>      held_ = {-1, -1};  // particle held by each picker
  Eigen::Vector3d                  low_, high_;      // re-centred workspace bounds
  int                              step_ = 0;
  int                              variation_id_ = -1;
  std::uint64_t                    episode_seed_ = 0;
  Eigen::VectorXd                  start_;            // the episode's reset_to() positions
  std::vector<float>               actions_;          // every step's action since then
  Failure                          episode_failure_ = Failure::none;  // not none: the episode is over
  // the state before the current step, returned to when the step fails
  Eigen::VectorXd                  good_y_;
  std::array<Eigen::Vector3d, 2>   good_picker_, good_picker_vel_;
  std::array<std::int32_t, 2>      good_held_ = {-1, -1};
  double                           good_time_ = 0.0;
  std::vector<std::uint64_t>       failure_counts_ = std::vector<std::uint64_t>(kNumFailureKinds, 0);
  std::string                      last_failure_;
  mutable std::unique_ptr<ClothRenderer> renderer_;  // rendering scratch (caches, z-buffer), not state
  int                              image_field_ = -1;
  int                              grid_field_  = -1;  // "particle_grid"'s index (-1: off)
};

static_assert(BatchEnv<ClothFold>);

}  // namespace loom::envs::cloth
