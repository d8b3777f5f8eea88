#include "envs/pusht/pusht.h"
#include "envs/pusht/pusht_render.h"

#include <chipmunk/chipmunk.h>
#include <fcntl.h>
#include <malloc.h>
#include <unistd.h>

#include <cmath>
#include <cstdio>
#include <mutex>

#include "envs/pusht/numpy_random.h"
#include "envs/pusht/pusht_reward.h"

namespace loom::envs::pusht {

namespace {

// Once per process, before the first space:
// - Debian's Chipmunk is a debug build: the first cpSpaceNew() prints a two-line banner on stdout.
//   That first space is made with stdout pointed at /dev/null so tools writing data there stay clean.
// - A reset rebuilds the space (~0.25 MB of Chipmunk pools). With glibc's default 128 kB trim
//   threshold each rebuild handed that memory back to the kernel and faulted it in again (most of
//   a reset's time, by perf); a larger threshold keeps it in the heap for the next space. Setting
//   it switches off glibc's dynamic mmap threshold, so that is pinned at the ceiling the dynamic
//   rule would reach (32 MB, trim at twice that) and large buffers elsewhere are not penalised.
void chipmunk_process_setup() {
  static std::once_flag once;
  std::call_once(once, [] {
    mallopt(M_MMAP_THRESHOLD, 32 << 20);
    mallopt(M_TRIM_THRESHOLD, 64 << 20);
    std::fflush(stdout);
    const int saved = dup(STDOUT_FILENO);
    const int null  = open("/dev/null", O_WRONLY);
    if (saved >= 0 && null >= 0) dup2(null, STDOUT_FILENO);
    cpSpaceFree(cpSpaceNew());
    std::fflush(stdout);
    if (saved >= 0 && null >= 0) dup2(saved, STDOUT_FILENO);
    if (null >= 0) close(null);
    if (saved >= 0) close(saved);
  });
}

cpVect to_cp(Vec2 v) { return cpv(v.x, v.y); }

}  // namespace

double python_fmod(double x, double m) {
  double r = std::fmod(x, m);
  if (r != 0.0) {
    if ((m < 0.0) != (r < 0.0)) r += m;
  } else {
    r = std::copysign(0.0, m);
  }
  return r;
}

PushTState reference_reset_draw(std::uint64_t seed) {
  NumpyRandomState rs(seed);
  PushTState       s;
  // The reference's order: four randint draws, then one randn; angle = randn * 2 * pi - pi.
  s.agent_x     = static_cast<double>(rs.randint(50, 450));
  s.agent_y     = static_cast<double>(rs.randint(50, 450));
  s.block_x     = static_cast<double>(rs.randint(100, 400));
  s.block_y     = static_cast<double>(rs.randint(100, 400));
  s.block_angle = rs.randn() * 2.0 * M_PI - M_PI;
  return s;
}

// The Chipmunk objects of one episode. Owned by the env; rebuilt on every reset.
struct PushT::Sim {
  cpSpace* space       = nullptr;
  cpBody*  static_body = nullptr;
  cpBody*  agent       = nullptr;
  cpBody*  block       = nullptr;
  cpShape* walls[4]    = {};
  cpShape* agent_shape = nullptr;
  cpShape* block_shapes[2] = {};
  long     contact_points  = 0;  // summed by the post-solve handler over a control step

  ~Sim() { destroy(); }
  void destroy() {
    if (!space) return;
    // Remove-then-free in reverse order of creation (cpSpaceFree does not free bodies or shapes).
    for (cpShape* s : {block_shapes[1], block_shapes[0], agent_shape, walls[3], walls[2], walls[1], walls[0]}) {
      cpSpaceRemoveShape(space, s);
      cpShapeFree(s);
    }
    for (cpBody* b : {block, agent, static_body}) {
      cpSpaceRemoveBody(space, b);
      cpBodyFree(b);
    }
    cpSpaceFree(space);
    space = nullptr;
  }
};

EnvSpec PushT::spec(const Config& cfg) {
  EnvSpec spec{.task       = "pusht",
               .action_dim = 2,
               .max_steps  = cfg.max_steps,
               .seed_bits  = 32,  // numpy's RandomState(seed)
               .fields     = {{.name = "state", .shape = {5}},
                              {.name = "keypoints", .shape = {20}},
                              {.name = "coverage", .shape = {1}},
                              {.name = "n_contacts", .shape = {1}}}};
  if (cfg.render_image)
    spec.fields.push_back({.name = "image", .shape = {kObsSize, kObsSize, 3}, .dtype = DType::u8});
  return spec;
}

PushT::PushT(const Config& cfg) : cfg_(cfg), sim_(std::make_unique<Sim>()) {
  LOOM_CHECK(cfg.max_steps > 0, "PushT max_steps must be positive, got {}", cfg.max_steps);
  chipmunk_process_setup();
  build_space();
}

PushT::~PushT()                           = default;
PushT::PushT(PushT&&) noexcept            = default;
PushT& PushT::operator=(PushT&&) noexcept = default;

// The reference's _setup(), call for call: space, walls on a separate static body (pymunk's
// space.static_body is its own body added to the space), the agent, the T, then the handler.
void PushT::build_space() {
  Sim& s = *sim_;
  s.destroy();
  s.space = cpSpaceNew();
  cpSpaceSetGravity(s.space, cpvzero);
  cpSpaceSetDamping(s.space, 0.0);

  s.static_body = cpSpaceAddBody(s.space, cpBodyNewStatic());
  for (std::size_t i = 0; i < 4; ++i)
    s.walls[i] = cpSegmentShapeNew(s.static_body, to_cp(kWalls[i][0]), to_cp(kWalls[i][1]), kWallRadius);
  for (cpShape* w : s.walls) cpSpaceAddShape(s.space, w);

  s.agent = cpBodyNewKinematic();
  cpBodySetPosition(s.agent, cpv(256, 400));
  s.agent_shape = cpCircleShapeNew(s.agent, kAgentRadius, cpvzero);
  cpSpaceAddBody(s.space, s.agent);
  cpSpaceAddShape(s.space, s.agent_shape);

  // Body(mass 1, moment 3000): the shapes carry no mass, so Chipmunk keeps exactly these values.
  s.block = cpBodyNew(kBlockMass, kBlockMoment);
  for (std::size_t b = 0; b < 2; ++b) {
    cpVect v[4];
    for (std::size_t k = 0; k < 4; ++k) v[k] = to_cp(kBlockBoxes[b][k]);
    s.block_shapes[b] = cpPolyShapeNew(s.block, 4, v, cpTransformIdentity, 0.0);
  }
  cpBodySetCenterOfGravity(s.block, to_cp(kBlockCog));
  cpBodySetPosition(s.block, cpv(256, 300));
  cpBodySetAngle(s.block, 0.0);
  cpSpaceAddBody(s.space, s.block);
  for (cpShape* sh : s.block_shapes) cpSpaceAddShape(s.space, sh);

  // Counts contact points of every solved arbiter (types 0, 0: all shapes), as the reference.
  cpCollisionHandler* h = cpSpaceAddCollisionHandler(s.space, 0, 0);
  h->userData           = &s;
  h->postSolveFunc      = [](cpArbiter* arb, cpSpace*, cpDataPointer data) {
    static_cast<Sim*>(data)->contact_points += cpArbiterGetCount(arb);
  };
}

void PushT::set_state(const PushTState& st) {
  Sim& s = *sim_;
  cpBodySetPosition(s.agent, cpv(st.agent_x, st.agent_y));
  // Chipmunk rotates about the CoG: the legacy order (position, then angle) moves the origin.
  if (cfg_.legacy_set_state) {
    cpBodySetPosition(s.block, cpv(st.block_x, st.block_y));
    cpBodySetAngle(s.block, st.block_angle);
  } else {
    cpBodySetAngle(s.block, st.block_angle);
    cpBodySetPosition(s.block, cpv(st.block_x, st.block_y));
  }
  s.contact_points = 0;
  cpSpaceStep(s.space, kDt);  // "run physics to take effect"
  n_contacts_ = static_cast<int>((s.contact_points + kSubsteps - 1) / kSubsteps);
  covered_pose_ = {NAN, NAN, NAN};  // a new episode: always recompute
  update_coverage();
}

void PushT::reset(std::uint64_t seed, const Slot& out) { reset_to_state(reference_reset_draw(seed), out); }

void PushT::reset_to_state(const PushTState& st, const Slot& out) {
  // Chipmunk's debug build aborts on a non-finite body state, so bad input stops here.
  const double v[5] = {st.agent_x, st.agent_y, st.block_x, st.block_y, st.block_angle};
  static constexpr const char* kNames[5] = {"agent_x", "agent_y", "block_x", "block_y", "block_angle"};
  for (int k = 0; k < 5; ++k)
    if (!std::isfinite(v[k]) || std::abs(v[k]) > kMaxAbsAction)
      fail("PushT state field {} = {} must be finite with magnitude <= {}", kNames[k], v[k], kMaxAbsAction);
  build_space();
  set_state(st);
  started_ = true;
  start_   = st;
  targets_.clear();
  targets_.reserve(2 * static_cast<std::size_t>(cfg_.max_steps));  // no allocation per step
  steps_ = 0;
  observe(out);
}

// Per substep: PD acceleration towards the target, velocity set on the kinematic agent, then one
// Chipmunk step (which moves the agent by v dt). Same operation order as the reference's numpy
// arithmetic; this file is compiled without FP contraction so no FMA changes the rounding.
void PushT::physics_step(double tx, double ty) {
  Sim& s           = *sim_;
  s.contact_points = 0;
  for (int i = 0; i < kSubsteps; ++i) {
    const cpVect p  = cpBodyGetPosition(s.agent);
    const cpVect v  = cpBodyGetVelocity(s.agent);
    const double ax = kKp * (tx - p.x) + kKv * (0.0 - v.x);
    const double ay = kKp * (ty - p.y) + kKv * (0.0 - v.y);
    cpBodySetVelocity(s.agent, cpv(v.x + ax * kDt, v.y + ay * kDt));
    cpSpaceStep(s.space, kDt);
  }
  n_contacts_ = static_cast<int>((s.contact_points + kSubsteps - 1) / kSubsteps);
}

StepOutcome PushT::step(std::span<const float> action, const Slot& out) {
  LOOM_CHECK(action.size() == 2, "PushT action must have 2 values, got {}", action.size());
  return step(static_cast<double>(action[0]), static_cast<double>(action[1]), out);
}

StepOutcome PushT::step(double tx, double ty, const Slot& out) {
  const bool ok = std::isfinite(tx) && std::isfinite(ty) && std::abs(tx) <= kMaxAbsAction &&
                  std::abs(ty) <= kMaxAbsAction;
  if (ok) {
    physics_step(tx, ty);
    update_coverage();
  }
  ++steps_;
  if (steps_ <= cfg_.max_steps) {  // the log is the episode's (reserved at reset): no allocation per step
    targets_.push_back(tx);
    targets_.push_back(ty);
  }
  observe(out);
  return outcome(!ok);
}

PushT::State PushT::snapshot_bodies() const {
  State        s;
  const cpVect va = cpBodyGetVelocity(sim_->agent), vb = cpBodyGetVelocity(sim_->block);
  s.now      = state();
  s.agent_vx = va.x;
  s.agent_vy = va.y;
  s.block_vx = vb.x;
  s.block_vy = vb.y;
  s.block_w  = cpBodyGetAngularVelocity(sim_->block);
  s.steps    = steps_;
  return s;
}

PushT::State PushT::save() const {
  LOOM_CHECK(steps_ <= cfg_.max_steps, "PushT::save: step {} is past the episode limit max_steps = {}, where its replay log ends",
             steps_, cfg_.max_steps);
  State s            = snapshot_bodies();
  s.legacy_set_state = cfg_.legacy_set_state;
  s.started          = started_;
  s.start            = start_;
  s.targets          = targets_;
  return s;
}

void PushT::restore(const State& s, const Slot& out) {
  LOOM_CHECK(s.started, "PushT::restore: the state was saved by an env that was never reset");
  LOOM_CHECK(s.legacy_set_state == cfg_.legacy_set_state,
             "PushT::restore: the state was saved with legacy_set_state = {}, this env has {}", s.legacy_set_state,
             cfg_.legacy_set_state);
  LOOM_CHECK(s.targets.size() == 2 * static_cast<std::size_t>(s.steps),
             "PushT::restore: {} target values for {} steps (expected 2 per step)", s.targets.size(), s.steps);
  reset_to_state(s.start, Slot{});
  for (std::size_t k = 0; k < s.targets.size(); k += 2) step(s.targets[k], s.targets[k + 1], Slot{});
  const State now = snapshot_bodies();
  const bool  same = now.now.agent_x == s.now.agent_x && now.now.agent_y == s.now.agent_y &&
                    now.now.block_x == s.now.block_x && now.now.block_y == s.now.block_y &&
                    now.now.block_angle == s.now.block_angle && now.agent_vx == s.agent_vx &&
                    now.agent_vy == s.agent_vy && now.block_vx == s.block_vx && now.block_vy == s.block_vy &&
                    now.block_w == s.block_w;
  LOOM_CHECK(same, "PushT::restore: replaying the saved targets did not reproduce the saved bodies' state");
  observe(out);
}

// The block only moves while pushed (damping 0), so about half of all steps leave its pose
// bit-identical: the coverage is then reused instead of recomputed.
void PushT::update_coverage() {
  const PushTState st = state();
  const Pose       now{st.block_x, st.block_y, st.block_angle};
  if (now.x == covered_pose_.x && now.y == covered_pose_.y && now.angle == covered_pose_.angle) return;
  coverage_     = pusht::coverage(now);
  covered_pose_ = now;
}

StepOutcome PushT::outcome(bool failed) const {
  if (failed) return {.reward = 0.0f, .terminated = false, .truncated = true, .failed = true};
  const bool success = success_from_coverage(coverage_);
  return {.reward     = static_cast<float>(reward_from_coverage(coverage_)),
          .terminated = success,
          .truncated  = !success && steps_ >= cfg_.max_steps,
          .failed     = false};
}

PushTState PushT::state() const {
  const cpVect a = cpBodyGetPosition(sim_->agent);
  const cpVect b = cpBodyGetPosition(sim_->block);
  return {a.x, a.y, b.x, b.y, cpBodyGetAngle(sim_->block)};
}

void PushT::observe(const Slot& out) {
  auto field = [&](int k) { return static_cast<std::size_t>(k) < out.ptr.size() ? out.f32(k) : nullptr; };
  const PushTState st = state();
  if (float* o = field(kFieldState)) {
    const double obs[5] = {st.agent_x, st.agent_y, st.block_x, st.block_y,
                           python_fmod(st.block_angle, 2.0 * M_PI)};
    for (int k = 0; k < 5; ++k) o[k] = static_cast<float>(obs[k]);
  }
  if (float* o = field(kFieldKeypoints)) {
    // Pose::apply with the rotation computed once.
    const double c = std::cos(st.block_angle), s = std::sin(st.block_angle);
    for (std::size_t k = 0; k < kKeypointsLocal.size(); ++k) {
      const Vec2& p = kKeypointsLocal[k];
      o[2 * k]      = static_cast<float>(st.block_x + c * p.x - s * p.y);
      o[2 * k + 1]  = static_cast<float>(st.block_y + s * p.x + c * p.y);
    }
    o[18] = static_cast<float>(st.agent_x);
    o[19] = static_cast<float>(st.agent_y);
  }
  if (float* o = field(kFieldCoverage)) o[0] = static_cast<float>(coverage_);
  if (float* o = field(kFieldContacts)) o[0] = static_cast<float>(n_contacts_);
  if (cfg_.render_image && static_cast<std::size_t>(kFieldImage) < out.ptr.size() && out.ptr[kFieldImage] != nullptr)
    obs_renderer().render({{st.agent_x, st.agent_y}, {st.block_x, st.block_y, st.block_angle}},
                          std::span<std::uint8_t>(out.u8(kFieldImage), kObsBytes));
}

}  // namespace loom::envs::pusht
