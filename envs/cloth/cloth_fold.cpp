#include "envs/cloth/cloth_fold.h"

#include <algorithm>
#include <cmath>
#include <limits>

#include "common/error.h"
#include "common/rng.h"
#include "envs/cloth/cloth_config.h"
#include "envs/cloth/cloth_variations.h"

namespace loom::envs::cloth {

namespace {

using Vec3 = Eigen::Vector3d;

// Field indices, in spec() order.
enum FieldId { kKeyPoint, kPerf, kNormPerf, kReward, kFailure, kVariation, kParticles, kDims };

}  // namespace

const char* failure_name(Failure f) {
  switch (f) {
    case Failure::none: return "none";
    case Failure::integrator: return "integrator";
    case Failure::non_finite: return "non_finite";
    case Failure::runaway: return "runaway";
  }
  return "?";
}

ClothFoldConfig ClothFoldConfig::cpu() { return named("cpu"); }

ClothFoldConfig ClothFoldConfig::softgym() { return named("softgym"); }

ClothFoldConfig ClothFoldConfig::named(const std::string& name) {
  if (name != "cpu" && name != "softgym") fail("unknown ClothFold resolution '{}': expected 'cpu' or 'softgym'", name);
  return load_cloth_config("clothfold/" + name).env;  // configs/clothfold/<name>.json
}

int ClothFoldConfig::side_count(int n_sg) const {
  return static_cast<int>(std::lround((n_sg - 1) * sg_spacing / spacing)) + 1;
}

std::vector<std::int64_t> particle_grid_indices(int dimx, int dimy, int k) {
  LOOM_CHECK(k >= 2 && dimx >= 1 && dimy >= 1, "particle_grid_indices: a {}x{} grid over a {}x{} cloth", k, k, dimx, dimy);
  // integer rounding (2 a + b) / 2 b: exact, the same on every machine
  const auto at = [k](int i, int side) {
    return (2 * static_cast<std::int64_t>(i) * (side - 1) + (k - 1)) / (2 * static_cast<std::int64_t>(k - 1));
  };
  std::vector<std::int64_t> idx;
  idx.reserve(static_cast<std::size_t>(k) * static_cast<std::size_t>(k));
  for (int i = 0; i < k; ++i)
    for (int j = 0; j < k; ++j) idx.push_back(at(i, dimy) * dimx + at(j, dimx));
  return idx;
}

EnvSpec ClothFold::spec(const Config& cfg) {
  EnvSpec s{.task = "clothfold", .action_dim = kActionDim, .max_steps = cfg.horizon, .fields = {}};
  s.fields = {{.name = "key_point", .shape = {kKeyPointDim}},
              {.name = "performance", .shape = {1}},
              {.name = "normalized_performance", .shape = {1}},
              {.name = "reward", .shape = {1}},
              {.name = "failure", .shape = {1}},
              {.name = "variation", .shape = {1}}};
  if (cfg.privileged) {
    s.fields.push_back({.name = "particles", .shape = {cfg.max_particles(), 3}});
    s.fields.push_back({.name = "cloth_dims", .shape = {2}});
  }
  if (cfg.particle_grid > 0) s.fields.push_back({.name = "particle_grid", .shape = {3 * cfg.particle_grid * cfg.particle_grid}});
  if (cfg.image_size > 0)
    s.fields.push_back({.name = "image", .shape = {cfg.image_size, cfg.image_size, 3}, .dtype = DType::u8});
  return s;
}

ClothFold::ClothFold(const Config& cfg) : cfg_(cfg) {
  LOOM_CHECK(cfg.spacing > 0.0 && cfg.frame_dt > 0.0 && cfg.action_repeat > 0 && cfg.horizon > 0,
             "invalid ClothFold config (spacing {}, frame_dt {}, action_repeat {}, horizon {})",
             cfg.spacing, cfg.frame_dt, cfg.action_repeat, cfg.horizon);
  if (cfg.variations) {
    LOOM_CHECK(!cfg.variations->items.empty(), "ClothFold variation set is empty");
    if (cfg.variations->resolution != cfg.resolution || cfg.variations->spacing != cfg.spacing)
      fail("ClothFold variations were made for resolution '{}' (spacing {} m), the env is '{}' ({} m)",
           cfg.variations->resolution, cfg.variations->spacing, cfg.resolution, cfg.spacing);
    const int v = static_cast<int>(cfg.variations->items.size()), tr = cfg.variations->train_count();
    LOOM_CHECK(cfg.eval ? v > tr : tr > 0, "variation set of {} has no {} ids", v, cfg.eval ? "eval" : "train");
  }
  LOOM_CHECK(!(cfg.variations && cfg.variation_ids[1] > 0), "ClothFold: a variation set and variation_ids exclude each other");
  LOOM_CHECK(cfg.image_size >= 0 && cfg.image_size <= 1024, "ClothFold image_size must be in [0, 1024], got {}",
             cfg.image_size);
  if (cfg.particle_grid != 0) {
    if (cfg.particle_grid < 2 || cfg.particle_grid > cfg.max_grid_side())
      fail("ClothFold particle_grid must be 0 or in [2, {}] (the smallest cloth's side at resolution '{}'), got {}",
           cfg.max_grid_side(), cfg.resolution, cfg.particle_grid);
    grid_field_ = spec(cfg).field_index("particle_grid");
  }
  if (cfg.image_size > 0) {
    renderer_    = std::make_unique<ClothRenderer>(cfg.render);
    image_field_ = spec(cfg).field_index("image");
  }
  build_sim(2, 2);
}

ClothFold::ClothFold(ClothFold&&) noexcept = default;
ClothFold::~ClothFold() = default;

void ClothFold::build_sim(int dimx, int dimy) {
  if (model_ && model_->dimx() == dimx && model_->dimy() == dimy) return;
  integ_.reset();
  model_  = std::make_unique<ClothModel>(dimx, dimy, cfg_.spacing, cfg_.physics);
  integ_  = make_cloth_solver(*model_, cfg_.integrator);
  projector_ = std::make_unique<ContactProjector>(dimx, dimy, model_->self_distance(), cfg_.spacing, cfg_.projection);
  if (cfg_.projection.enabled && projects_inside())
    integ_->set_projection([this](Eigen::Ref<Eigen::VectorXd> y) { return project_state(y); });
  groups_ = fold_groups(dimx, dimy);
}

Eigen::VectorXd ClothFold::positions() const { return integ_->state().head(3 * model_->num_particles()); }

double ClothFold::performance() const { return fold_performance(groups_, positions(), init_pos_); }
FoldDistances ClothFold::distances() const { return fold_distances(groups_, positions(), init_pos_); }

void ClothFold::reset(std::uint64_t seed, const Slot& out) {
  episode_seed_ = seed;
  if (cfg_.variations) {
    const auto& set   = *cfg_.variations;
    const int   tr    = set.train_count();
    const int   lo    = cfg_.eval ? tr : 0;
    const int   count = cfg_.eval ? static_cast<int>(set.items.size()) - tr : tr;
    if (cfg_.variation_by_index) {
      if (seed >= static_cast<std::uint64_t>(count))
        fail("ClothFold reset: variation index {} is outside the {} {} ids of the variation set", seed, count,
             cfg_.eval ? "evaluation" : "training");
      variation_id_ = lo + static_cast<int>(seed);
    } else {
      variation_id_ = lo + static_cast<int>(splitmix64(seed) % static_cast<std::uint64_t>(count));
    }
    const ClothVariation& v = set.items[static_cast<std::size_t>(variation_id_)];
    reset_to(v.dimx, v.dimy, v.positions, out);
  } else if (cfg_.variation_ids[1] > 0) {
    const auto [lo, hi] = cfg_.variation_ids;
    const auto count    = static_cast<std::uint64_t>(hi - lo);
    if (cfg_.variation_by_index && seed >= count)
      fail("ClothFold reset: variation index {} is outside the {} ids [{}, {})", seed, count, lo, hi);
    const int id = lo + static_cast<int>(cfg_.variation_by_index ? seed : splitmix64(seed) % count);
    const ClothVariation v = generate_variation(cfg_, variation_seed(cfg_.variation_seed, id));
    reset_to(v.dimx, v.dimy, v.positions, out);
    variation_id_ = id;
  } else {
    const ClothVariation v = generate_variation(cfg_, seed);
    reset_to(v.dimx, v.dimy, v.positions, out);
    variation_id_ = -1;
  }
  write_fields(out, Failure::none);
}

void ClothFold::reset_to(int dimx, int dimy, const Eigen::VectorXd& x0, const Slot& out) {
  LOOM_CHECK(x0.size() == 3 * dimx * dimy, "initial state has {} values, a {}x{} cloth needs {}",
             x0.size(), dimx, dimy, 3 * dimx * dimy);
  build_sim(dimx, dimy);
  const std::int64_t n = model_->num_particles();
  auto               y = integ_->state();
  y.head(3 * n)        = x0;
  y.tail(3 * n).setZero();
  model_->set_kinematic({});
  model_->clear_friction_anchors();
  held_ = {-1, -1};
  start_ = x0;
  actions_.clear();
  actions_.reserve(static_cast<std::size_t>(cfg_.horizon) * kActionDim);  // no allocation per step
  episode_failure_ = Failure::none;

  // Picker reset centre: midpoint of particles 0 and dimx*(dimy-1) (the column-0 edge), y = 0.1;
  // workspace x/z ranges re-centred on it (SoftGym Picker.reset).
  const Vec3 p0 = x0.segment<3>(0), p1 = x0.segment<3>(3 * dimx * (dimy - 1));
  Vec3       centre = 0.5 * (p0 + p1);
  centre.y()        = cfg_.picker_start_y;
  for (int k = 0; k < 3; ++k) {
    low_[k]  = cfg_.bounds_low[static_cast<std::size_t>(k)];
    high_[k] = cfg_.bounds_high[static_cast<std::size_t>(k)];
    if (k == 1) continue;
    const double shift = centre[k] - 0.5 * (low_[k] + high_[k]);
    low_[k] += shift;
    high_[k] += shift;
  }
  picker_[0]  = centre + Vec3(0, 0, cfg_.picker_offset);
  picker_[1]  = centre - Vec3(0, 0, cfg_.picker_offset);
  picker_vel_ = {Vec3::Zero(), Vec3::Zero()};
  for (int i = 0; i < 2; ++i) {
    auto& s  = model_->spheres()[static_cast<std::size_t>(i)];
    s.active = true;
    s.c0     = picker_[static_cast<std::size_t>(i)];
    s.vel.setZero();
  }
  integ_->restart(0.0);
  step_ = 0;

  // One frame with the pickers in place, then record the initial state (SoftGym _reset).
  Failure why = Failure::none;
  held_clamped_ = false;
  stage_contacts();
  if (stage_solve(why, integ_->time() + cfg_.frame_dt) && stage_check(why)) {
    stage_project();
  } else {
    // a settled variation cannot fail here unless the config is broken: start from it unmoved
    y.head(3 * n) = x0;
    y.tail(3 * n).setZero();
    integ_->restart(0.0);
  }
  init_pos_  = positions();
  perf_init_ = fold_performance(groups_, init_pos_, init_pos_);
  write_fields(out, Failure::none);
}

std::array<Vec3, 2> ClothFold::clamp_to_workspace(std::array<Vec3, 2> p) const {
  const double r = cfg_.physics.picker_radius;
  for (Vec3& q : p)
    for (int k = 0; k < 3; ++k) q[k] = std::clamp(q[k], low_[k] + r, high_[k] - r);
  return p;
}

std::array<Vec3, 2> ClothFold::picker_targets(const std::array<Vec3, 2>& delta, double ahead) const {
  std::array<Vec3, 2> target = clamp_to_workspace({picker_[0] + delta[0], picker_[1] + delta[1]});
  if (cfg_.max_hold_stretch <= 0.0 || held_[0] < 0 || held_[1] < 0) return target;
  // Held particles move exactly with their pickers: their separation after the move is the
  // separation now (the state's, advanced by the `ahead` s the pickers are ahead of it) plus the
  // pickers' relative motion.
  const int    dx   = model_->dimx();
  const auto   grid = [&](std::int32_t p) -> Eigen::Vector2d { return Eigen::Vector2d(static_cast<double>(p % dx), static_cast<double>(p / dx)) * cfg_.spacing; };
  const double limit = cfg_.max_hold_stretch * (grid(held_[0]) - grid(held_[1])).norm();
  const auto&  y     = integ_->state();
  const Vec3   sep   = y.segment<3>(3 * held_[0]) - y.segment<3>(3 * held_[1]) + ahead * (picker_vel_[0] - picker_vel_[1]);
  const Vec3   dsep  = (target[0] - picker_[0]) - (target[1] - picker_[1]);
  const double after = (sep + dsep).norm();
  if (after <= limit || after <= sep.norm()) return target;
  // the largest s in [0, 1] with |sep + s dsep| <= max(limit, |sep|): both pickers stop there
  const double L = std::max(limit, sep.norm()), a = dsep.squaredNorm(), b = sep.dot(dsep), c = sep.squaredNorm() - L * L;
  const double s = std::clamp((-b + std::sqrt(std::max(b * b - a * c, 0.0))) / a, 0.0, 1.0);
  for (std::size_t u = 0; u < 2; ++u) target[u] = picker_[u] + s * (target[u] - picker_[u]);
  return target;
}

// Stage 1 (per frame): release, move (clamped), pick the single nearest free particle within
// pick_radius of the old picker centre. Returns true if the dynamics changed discontinuously.
bool ClothFold::stage_pickers(const std::array<Vec3, 2>& delta, const std::array<bool, 2>& pick) {
  const std::array<std::int32_t, 2> held_before = held_;
  const std::array<Vec3, 2>         vel_before  = picker_vel_;
  for (int i = 0; i < 2; ++i)
    if (!pick[static_cast<std::size_t>(i)]) held_[static_cast<std::size_t>(i)] = -1;

  const Eigen::VectorXd     x      = positions();
  const std::int64_t        n      = model_->num_particles();
  for (int i = 0; i < 2; ++i) {
    const auto u = static_cast<std::size_t>(i);
    if (pick[u] && held_[u] < 0) {
      std::int32_t best = -1;
      double       best_d = std::numeric_limits<double>::infinity();
      for (std::int64_t p = 0; p < n; ++p) {
        const double d = (x.segment<3>(3 * p) - picker_[u]).norm();
        if (d <= cfg_.pick_radius && d < best_d && p != held_[1 - u]) {
          best   = static_cast<std::int32_t>(p);
          best_d = d;
        }
      }
      held_[u] = best;
    }
  }
  const std::array<Vec3, 2> target = picker_targets(delta, 0.0);  // after picking: it limits what is held
  for (std::size_t u = 0; u < 2; ++u) picker_vel_[u] = (target[u] - picker_[u]) / cfg_.frame_dt;

  // The held particle moves with its picker (kinematic at the picker's velocity, so exactly the
  // picker's displacement). A released one keeps the velocity it was moved with: a state change,
  // effective because the held set changed and CVODE restarts.
  std::array<std::int32_t, 2>   kin{};
  std::array<Eigen::Vector3d, 2> kin_vel;
  std::size_t                   nk = 0;
  bool                          clamped = false;
  auto                          v  = integ_->state().tail(3 * n);
  for (int i = 0; i < 2; ++i) {
    const auto u = static_cast<std::size_t>(i);
    if (held_before[u] >= 0 && held_before[u] != held_[u]) v.segment<3>(3 * held_before[u]) = vel_before[u];
    if (held_[u] < 0) continue;
    kin[nk]     = held_[u];
    kin_vel[nk] = picker_vel_[u];
    // the floor holds for held particles too: one picked from below the picker's centre would
    // otherwise be pressed into the ground when the picker descends (it slides up the picker)
    const double y_held = integ_->state()[3 * held_[u] + 1];
    if (cfg_.projection.enabled && y_held + kin_vel[nk].y() * cfg_.frame_dt < cfg_.projection.floor_min) {
      kin_vel[nk].y() = (cfg_.projection.floor_min - y_held) / cfg_.frame_dt;
      clamped         = true;
    }
    v.segment<3>(3 * held_[u]) = kin_vel[nk];
    ++nk;
  }
  model_->set_kinematic({kin.data(), nk}, {kin_vel.data(), nk});
  for (int i = 0; i < 2; ++i) {
    auto& s = model_->spheres()[static_cast<std::size_t>(i)];
    s.c0    = picker_[static_cast<std::size_t>(i)];
    s.vel   = picker_vel_[static_cast<std::size_t>(i)];
  }
  model_->frame_t0 = integ_->time();
  picker_          = target;
  // A state discontinuity (restart CVODE) only if the held set changes; a new picker velocity only
  // kinks the prescribed motions in time (no step straddles it: see step()).
  // A clamped held velocity differs from the picker's, so it may change at any frame: restart at
  // the frames where a clamp starts, goes on or ends.
  bool changed = held_ != held_before || clamped || held_clamped_;
  if (clamped) ++projection_totals_.held_floor_clamps;
  held_clamped_ = clamped;
  if (cfg_.frame_stops)
    for (std::size_t u = 0; u < 2; ++u) changed = changed || (held_[u] >= 0 && picker_vel_[u] != vel_before[u]);
  return changed;
}

// Stage 2: self-collision candidates (margin: half the contact distance) and ground friction
// anchors for this frame.
void ClothFold::stage_contacts() {
  frame_start_x_ = positions();
  if (!cfg_.projection.enabled) {
    model_->begin_frame(frame_start_x_);
    return;
  }
  // with the projection, its pairs' margin covers two particles approaching each other at twice
  // the fastest speed now for the frame (the default half self distance misses fast layers);
  // the penalty keeps the default margin
  const std::int64_t n = model_->num_particles();
  const auto   v    = integ_->state().tail(3 * n);
  const double vmax = std::sqrt(3.0) * max_abs(v);
  model_->begin_frame(frame_start_x_, 0.0, 4.0 * vmax * cfg_.frame_dt);
  projector_->begin_frame(frame_start_x_, v, cfg_.frame_dt, model_->wide_pairs());
  // the held set is fixed within a frame (a pick or release happens in stage_pickers)
  fixed_.assign(static_cast<std::size_t>(n), 0);
  for (std::int32_t p : model_->kinematic()) fixed_[static_cast<std::size_t>(p)] = 1;
}

// Stage 3: one frame of implicit integration.
bool ClothFold::stage_solve(Failure& why, double t_stop) {
  bool ok = false;
  try {
    ok = integ_->advance(integ_->time() + cfg_.frame_dt, t_stop);
  } catch (const Error& e) {
    last_failure_ = e.what();
    ok            = false;
  }
  if (!ok) {
    why = Failure::integrator;
    if (last_failure_.empty() || !integ_->last_error().empty()) last_failure_ = integ_->last_error();
  }
  return ok;
}

// Stage 4: the state must be finite and no particle may run away.
bool ClothFold::stage_check(Failure& why) {
  const auto y = integ_->state();
  if (!y.allFinite()) {
    why           = Failure::non_finite;
    last_failure_ = "non-finite particle state";
    return false;
  }
  const std::int64_t n   = model_->num_particles();
  double             vmx = 0.0;
  for (std::int64_t p = 0; p < n; ++p) vmx = std::max(vmx, y.segment<3>(3 * (n + p)).squaredNorm());
  if (std::sqrt(vmx) > cfg_.max_speed) {
    why           = Failure::runaway;
    last_failure_ = fmt::format("particle speed {:.1f} m/s above max_speed {} m/s", std::sqrt(vmx), cfg_.max_speed);
    return false;
  }
  return true;
}

// The floor and pass-through repair (cloth_projection.h) of a state y [6n] against the positions
// at the current frame's start (the last state known to be repaired). CVODE calls it after every
// internal step; the sides of the pairs come from the frame's start, so a rejected and retried
// step sees the same reference.
bool ClothFold::project_state(Eigen::Ref<Eigen::VectorXd> y) {
  ++projection_totals_.calls;
  const ProjectionStats st = projector_->project(y, fixed_);
  if (!st.changed()) return false;
  ++projection_totals_.corrected;
  projection_totals_.crossings += st.crossings;
  projection_totals_.proximity += st.proximity;
  projection_totals_.crease += st.crease;
  projection_totals_.floor += st.floor;
  return true;
}

// Stage 5, for a solver without an internal projection hook (arkode_euler), or with
// projection.inside off: repair the frame's end state and restart (a one-step method loses no
// history; CVODE restarts at order 1).
void ClothFold::stage_project() {
  if (!cfg_.projection.enabled || projects_inside()) return;
  if (project_state(integ_->state())) integ_->restart(integ_->time());
}

StepOutcome ClothFold::step(std::span<const float> action, const Slot& out) {
  LOOM_CHECK(action.size() == kActionDim, "ClothFold action must have {} values, got {}", kActionDim, action.size());
  // Normalized [-1, 1] -> raw (SoftGym NormalizedEnv): clip; NaN counts as 0 (never poisons the sim).
  auto clip = [](float a) { return std::isfinite(a) ? std::clamp(static_cast<double>(a), -1.0, 1.0) : 0.0; };
  std::array<Vec3, 2> delta;
  std::array<bool, 2> pick{};
  for (int i = 0; i < 2; ++i) {
    const auto u = static_cast<std::size_t>(i);
    delta[u]     = cfg_.max_delta * Vec3(clip(action[4 * u]), clip(action[4 * u + 1]), clip(action[4 * u + 2]));
    pick[u]      = clip(action[4 * u + 3]) > 0.0;  // raw (a+1)/2 > 0.5
  }

  if (episode_failure_ != Failure::none) {  // the episode is over: nothing moves
    write_fields(out, episode_failure_);
    return {.reward = 0.0f, .terminated = false, .truncated = true, .failed = true};
  }
  good_y_          = integ_->state();
  good_picker_     = picker_;
  good_picker_vel_ = picker_vel_;
  good_held_       = held_;
  good_time_       = integ_->time();

  Failure      why      = Failure::none;
  const double step_end = integ_->time() + cfg_.action_repeat * cfg_.frame_dt;  // s
  for (int r = 0; r < cfg_.action_repeat; ++r) {
    if (stage_pickers(delta, pick)) integ_->restart(integ_->time());
    stage_contacts();
    // CVODE may step on to the next moment a picker's velocity can change: the env-step end, or
    // the next frame if the workspace clamp changes it there
    double t_stop = cfg_.frame_stops ? 0.0 : step_end;
    const std::array<Vec3, 2> next = picker_targets(delta, cfg_.frame_dt);  // the pickers are a frame ahead
    for (std::size_t u = 0; u < 2; ++u)
      if (((next[u] - picker_[u]) / cfg_.frame_dt - picker_vel_[u]).norm() > 1e-9) t_stop = 0.0;  // = this frame's end
    if (!stage_solve(why, t_stop) || !stage_check(why)) {
      end_episode_failed(why, out);
      return {.reward = 0.0f, .terminated = false, .truncated = true, .failed = true};
    }
    stage_project();
  }
  ++step_;
  if (step_ <= cfg_.horizon) actions_.insert(actions_.end(), action.begin(), action.end());  // reserved: no allocation
  const double perf = performance();
  write_fields(out, Failure::none);
  return {.reward = static_cast<float>(perf), .terminated = false, .truncated = step_ >= cfg_.horizon, .failed = false};
}

// The episode cannot go on: count the reason and go back to the state before the step, so the
// fields (and positions(), render()) show the last good cloth, never a broken one. Starting
// another episode is the caller's (or Batch's AutoReset) decision.
void ClothFold::end_episode_failed(Failure why, const Slot& out) {
  ++failure_counts_[static_cast<std::size_t>(why)];
  episode_failure_ = why;
  integ_->state()  = good_y_;
  picker_          = good_picker_;
  picker_vel_      = good_picker_vel_;
  held_            = good_held_;
  const std::string msg = last_failure_;
  integ_->restart(good_time_);  // the clock back too (the integrator is not stepped again)
  last_failure_ = msg;
  write_fields(out, why);
}

std::string ClothFold::config_key() const {
  return fmt::format("resolution '{}', spacing {} m, frame_dt {} s, action_repeat {}, max_delta {} m, integrator {}",
                     cfg_.resolution, cfg_.spacing, cfg_.frame_dt, cfg_.action_repeat, cfg_.max_delta,
                     static_cast<int>(cfg_.integrator.method));
}

ClothFoldState ClothFold::save() const {
  ClothFoldState s;
  if (start_.size() == 0) return s;  // never reset: dimx = 0
  LOOM_CHECK(step_ <= cfg_.horizon, "ClothFold::save: step {} is past the horizon {}, where its replay log ends", step_,
             cfg_.horizon);
  const std::int64_t n = model_->num_particles();
  const auto         y = integ_->state();
  s.dimx         = model_->dimx();
  s.dimy         = model_->dimy();
  s.start        = start_;
  s.variation_id = variation_id_;
  s.episode_seed = episode_seed_;
  s.actions      = actions_;
  s.failure      = episode_failure_;
  s.config       = config_key();
  s.x            = y.head(3 * n);
  s.v            = y.tail(3 * n);
  s.pickers      = picker_;
  s.held         = held_;
  s.step         = step_;
  s.time         = integ_->time();
  return s;
}

void ClothFold::restore(const State& s, const Slot& out) {
  LOOM_CHECK(s.dimx > 0 && s.dimy > 0, "ClothFold::restore: the state was saved by an env that was never reset");
  if (s.config != config_key())
    fail("ClothFold::restore: the state was saved by an env with {}; this env has {}", s.config, config_key());
  LOOM_CHECK(s.actions.size() % kActionDim == 0, "ClothFold::restore: {} action values is not a whole number of steps of {}",
             s.actions.size(), kActionDim);
  const Slot none{std::vector<std::byte*>(spec(cfg_).fields.size(), nullptr)};  // replayed steps write nothing
  reset_to(s.dimx, s.dimy, s.start, none);
  variation_id_ = s.variation_id;
  episode_seed_ = s.episode_seed;
  const std::span<const float> actions(s.actions);
  for (std::size_t k = 0; k * kActionDim < actions.size(); ++k)
    if (step(actions.subspan(k * kActionDim, kActionDim), none).failed)
      fail("ClothFold::restore: replaying step {} of the saved episode failed ({})", k + 1, last_failure_);
  episode_failure_ = s.failure;
  const std::int64_t n = model_->num_particles();
  const auto         y = integ_->state();
  const char*        differs = y.head(3 * n) != s.x ? "positions"
                               : y.tail(3 * n) != s.v ? "velocities"
                               : picker_ != s.pickers ? "pickers"
                               : held_ != s.held      ? "held particles"
                               : step_ != s.step      ? "step count"
                               : integ_->time() != s.time ? "clock" : nullptr;
  if (differs) fail("ClothFold::restore: replaying the saved actions did not reproduce the saved {} (other physics settings?)", differs);
  write_fields(out, episode_failure_);
}

void ClothFold::render(int size, std::span<std::uint8_t> rgb) const {
  if (!renderer_) renderer_ = std::make_unique<ClothRenderer>(cfg_.render);
  const Eigen::VectorXd x = positions();
  renderer_->render(model_->dimx(), model_->dimy(), {x.data(), static_cast<std::size_t>(x.size())}, picker_,
                    cfg_.physics.picker_radius, size, rgb);
}

void ClothFold::write_fields(const Slot& out, Failure failure) const {
  const Eigen::VectorXd x  = positions();
  const int             dx = model_->dimx(), dy = model_->dimy();
  if (float* kp = out.f32(kKeyPoint)) {
    const std::array<std::int64_t, 4> corners{0, dx * (dy - 1), dx - 1, dx * dy - 1};
    for (int c = 0; c < 4; ++c)
      for (int k = 0; k < 3; ++k) kp[3 * c + k] = static_cast<float>(x[3 * corners[static_cast<std::size_t>(c)] + k]);
    for (int i = 0; i < 2; ++i)
      for (int k = 0; k < 3; ++k) kp[12 + 3 * i + k] = static_cast<float>(picker_[static_cast<std::size_t>(i)][k]);
  }
  const double perf = fold_performance(groups_, x, init_pos_);
  if (float* p = out.f32(kPerf)) p[0] = static_cast<float>(perf);
  if (float* p = out.f32(kNormPerf)) p[0] = static_cast<float>(normalized_performance(perf, perf_init_));
  if (float* p = out.f32(kReward)) p[0] = static_cast<float>(perf);
  if (float* p = out.f32(kFailure)) p[0] = static_cast<float>(failure);
  if (float* p = out.f32(kVariation)) p[0] = static_cast<float>(variation_id_);
  if (cfg_.privileged && out.ptr.size() > kDims) {
    if (float* p = out.f32(kParticles)) {
      const std::int64_t n = model_->num_particles();
      for (std::int64_t i = 0; i < 3 * n; ++i) p[i] = static_cast<float>(x[i]);
      std::fill(p + 3 * n, p + 3 * static_cast<std::int64_t>(cfg_.max_particles()), 0.0f);
    }
    if (float* p = out.f32(kDims)) {
      p[0] = static_cast<float>(dx);
      p[1] = static_cast<float>(dy);
    }
  }
  if (grid_field_ >= 0 && static_cast<std::size_t>(grid_field_) < out.ptr.size()) {
    if (float* p = out.f32(grid_field_)) {
      const auto idx = particle_grid_indices(dx, dy, cfg_.particle_grid);
      for (std::size_t g = 0; g < idx.size(); ++g)
        for (int k = 0; k < 3; ++k) p[3 * g + static_cast<std::size_t>(k)] = static_cast<float>(x[3 * idx[g] + k]);
    }
  }
  if (image_field_ >= 0 && static_cast<std::size_t>(image_field_) < out.ptr.size()) {
    if (std::uint8_t* img = out.u8(image_field_))
      render(cfg_.image_size, {img, static_cast<std::size_t>(cfg_.image_size) * cfg_.image_size * 3});
  }
}

}  // namespace loom::envs::cloth
