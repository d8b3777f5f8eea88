// The one contract every loom env meets, so PushT, ClothFold, the rollout evaluator, the
// training-data generators and RL loops share a single batched interface (EnvPool's declare-once
// idea, MuJoCo's const-config / mutable-state split, Box2D's "kernels step a range"). The concept
// BatchEnv below checks it at compile time.
//
// An env type E provides:
//   using Config = ...;                           // def struct with defaults and units
//   using State  = ...;                           // everything that determines the next steps
//   static EnvSpec spec(const Config&);           // action size, time limit, seed range, fields
//   explicit E(const Config&);                    // builds one instance (no seed yet)
//   void        reset(std::uint64_t seed, const Slot& out);   // new episode, writes fields
//   StepOutcome step(std::span<const float> action, const Slot& out);
//   State       save() const;                     // the env's full state, mid-episode
//   void        restore(const State&, const Slot& out);       // back to it, writes fields
// reset() and step() write the env's row of every enabled field through `out`; nothing is
// returned by value and nothing is allocated per step. An env knows nothing of threads: Batch<E>
// steps a range of env indices and runtime::EnvPool runs ranges in parallel. Each env draws only
// from its own seed, so results are identical at any thread count.
//
// A step ends the episode when it reports terminated (the task's own end), truncated (the
// episode reached spec.max_steps without terminating) or failed (numerical failure, reported with
// truncated: the episode was cut short, not ended by the task; the env's fields keep its last
// good state). An env never starts another episode by itself: the caller
// resets it, or Batch<E> does under AutoReset::on_episode_end, with the seed episode_seed() gives.
// restore() followed by the same actions reproduces the uninterrupted run bit for bit, in a fresh
// env or in one that has stepped elsewhere since.
#pragma once

#include <concepts>
#include <cstddef>
#include <cstdint>
#include <span>
#include <string>
#include <vector>

#include "common/error.h"
#include "common/rng.h"
#include "envs/dtype.h"

namespace loom::envs {

// One named per-env array in the batch, e.g. "state" [5] f32 or "image" [96, 96, 3] u8.
struct FieldSpec {
  std::string      name;
  std::vector<int> shape;           // per env (the batch adds a leading N)
  DType            dtype = DType::f32;
  std::size_t elements() const {
    std::size_t n = 1;
    for (int d : shape) n *= static_cast<std::size_t>(d);
    return n;
  }
  std::size_t bytes() const { return elements() * dtype_size(dtype); }
};

struct EnvSpec {
  std::string            task;             // "pusht", "clothfold"
  int                    action_dim = 0;
  int                    max_steps  = 0;   // episode limit in control steps (truncated when reached)
  int                    seed_bits  = 64;  // reset() takes seeds below 2^seed_bits (PushT: 32, numpy's RandomState)
  std::vector<FieldSpec> fields;           // observations and per-step info (coverage, ...)

  int field_index(const std::string& name) const {
    for (std::size_t i = 0; i < fields.size(); ++i)
      if (fields[i].name == name) return static_cast<int>(i);
    return -1;
  }
};

struct StepOutcome {
  float reward     = 0.0f;
  bool  terminated = false;  // task success / terminal state: the episode ended on its own
  bool  truncated  = false;  // cut short without terminating: the time limit (EnvSpec::max_steps), or a failure
  bool  failed     = false;  // numerical failure (NaN, solver error): the episode cannot go on (truncated too)
  bool  episode_ended() const { return terminated || truncated || failed; }
};

// The seed of episode `episode` of an env whose first episode was reset with `env_seed`. Episode 0
// is env_seed itself (so an explicit reset and the first episode agree); later ones are
// SplitMix64 of the env seed and the index, reduced to the env's seed range (EnvSpec::seed_bits).
// A pure function: an env's episode sequence depends on nothing but its seed.
constexpr std::uint64_t episode_seed(std::uint64_t env_seed, std::uint64_t episode, int seed_bits = 64) {
  if (episode == 0) return env_seed;
  const std::uint64_t h = splitmix64(env_seed ^ splitmix64(episode));
  return seed_bits >= 64 ? h : h >> (64 - seed_bits);
}

// Where one env writes its row of each field. ptr[k] is null when field k is disabled.
struct Slot {
  std::vector<std::byte*> ptr;
  float*        f32(int k) const { return reinterpret_cast<float*>(ptr[static_cast<std::size_t>(k)]); }
  std::uint8_t* u8(int k) const { return reinterpret_cast<std::uint8_t*>(ptr[static_cast<std::size_t>(k)]); }
};

// Preallocated batch storage: one contiguous [N, shape...] array per field.
class BatchBuffers {
 public:
  BatchBuffers(const EnvSpec& spec, int num_envs) : spec_(spec), num_envs_(num_envs) {
    LOOM_CHECK(num_envs > 0, "num_envs must be positive, got {}", num_envs);
    for (const auto& f : spec_.fields) data_.emplace_back(f.bytes() * static_cast<std::size_t>(num_envs));
  }
  const EnvSpec& spec() const { return spec_; }
  int            num_envs() const { return num_envs_; }

  // Row of env i in field k.
  std::byte* row(int k, int i) {
    return data_[static_cast<std::size_t>(k)].data() + spec_.fields[static_cast<std::size_t>(k)].bytes() * static_cast<std::size_t>(i);
  }
  template <typename T>
  std::span<T> field(int k) {
    auto& d = data_[static_cast<std::size_t>(k)];
    return {reinterpret_cast<T*>(d.data()), d.size() / sizeof(T)};
  }
  template <typename T>
  std::span<T> field(const std::string& name) {
    const int k = spec_.field_index(name);
    LOOM_CHECK(k >= 0, "env '{}' has no field '{}'", spec_.task, name);
    return field<T>(k);
  }
  Slot slot(int i) {
    Slot s;
    for (std::size_t k = 0; k < spec_.fields.size(); ++k) s.ptr.push_back(row(static_cast<int>(k), i));
    return s;
  }

 private:
  EnvSpec                              spec_;
  int                                  num_envs_;
  std::vector<std::vector<std::byte>>  data_;
};

// The contract above, checked at compile time (Batch<E> requires it; each env static_asserts it).
template <typename E>
concept BatchEnv =
    std::constructible_from<E, const typename E::Config&> && std::move_constructible<E> &&
    requires(E& e, const E& ce, const typename E::Config& cfg, std::uint64_t seed, std::span<const float> action,
             const Slot& out, const typename E::State& state) {
      { E::spec(cfg) } -> std::same_as<EnvSpec>;
      { e.reset(seed, out) } -> std::same_as<void>;
      { e.step(action, out) } -> std::same_as<StepOutcome>;
      { ce.save() } -> std::same_as<typename E::State>;
      { e.restore(state, out) } -> std::same_as<void>;
    };

// What a batch does with an env whose episode ended (terminated, truncated or failed).
//   off:            nothing; the caller resets it (or, where the env allows, keeps stepping it,
//                   as the PushT evaluator holds finished envs still).
//   on_episode_end: the env's next step_range resets it instead of stepping it (its action is
//                   ignored, restarted() is 1, reward and flags are 0), with the seed
//                   episode_seed(env seed, episode index). The step that ended the episode keeps
//                   its final observation in the buffers, as Gymnasium's and EnvPool's next-step
//                   auto-reset: a learner can still bootstrap from a truncated episode's last state.
enum class AutoReset : std::uint8_t { off, on_episode_end };

// N instances of E with their batch buffers and per-env outcome arrays. Stepping is over index
// ranges [begin, end) so a scheduler can split the work; each index is touched by one caller.
template <BatchEnv E>
class Batch {
 public:
  using Config = typename E::Config;
  using State  = typename E::State;

  Batch(const Config& cfg, int num_envs, AutoReset auto_reset = AutoReset::off)
      : spec_(E::spec(cfg)), buffers_(spec_, num_envs), auto_reset_(auto_reset) {
    const auto n = static_cast<std::size_t>(num_envs);
    for (auto* v : {&terminated_, &truncated_, &failed_, &restarted_, &ended_, &failed_episode_}) v->assign(n, 0);
    reward_.assign(n, 0.0f);
    failures_.assign(n, 0);
    seed_.assign(n, 0);
    episode_.assign(n, 0);
    envs_.reserve(n);
    for (int i = 0; i < num_envs; ++i) {
      envs_.emplace_back(cfg);
      slots_.push_back(buffers_.slot(i));
    }
  }

  int            size() const { return static_cast<int>(envs_.size()); }
  const EnvSpec& spec() const { return spec_; }
  AutoReset      auto_reset() const { return auto_reset_; }
  BatchBuffers&  buffers() { return buffers_; }
  E&             env(int i) { return envs_[static_cast<std::size_t>(i)]; }

  // Resets envs [begin, end) with seeds[i] (absolute env index i): episode 0 of env seed seeds[i].
  void reset_range(int begin, int end, std::span<const std::uint64_t> seeds) {
    for (int i = begin; i < end; ++i) {
      const auto u = static_cast<std::size_t>(i);
      seed_[u]     = seeds[u];
      episode_[u]  = 0;
      start_episode(u, seeds[u]);
      restarted_[u] = 0;
    }
  }

  // Steps envs [begin, end); actions is [N, action_dim]. A failed env is reported (failed=1; its
  // episode counted once in failures()); what happens next is the AutoReset policy's.
  void step_range(int begin, int end, std::span<const float> actions) {
    const auto a = static_cast<std::size_t>(spec_.action_dim);
    for (int i = begin; i < end; ++i) {
      const auto u = static_cast<std::size_t>(i);
      if (auto_reset_ == AutoReset::on_episode_end && ended_[u]) {
        start_episode(u, episode_seed(seed_[u], ++episode_[u], spec_.seed_bits));
        restarted_[u] = 1;
        continue;
      }
      const StepOutcome out = envs_[u].step(actions.subspan(u * a, a), slots_[u]);
      reward_[u]     = out.reward;
      terminated_[u] = out.terminated ? 1 : 0;
      truncated_[u]  = out.truncated ? 1 : 0;
      failed_[u]     = out.failed ? 1 : 0;
      restarted_[u]  = 0;
      ended_[u]      = out.episode_ended() ? 1 : 0;
      if (out.failed && !failed_episode_[u]) ++failures_[u];
      failed_episode_[u] |= failed_[u];
    }
  }

  // Env i's full state, and back to it (writes its row; flags cleared; its episode index and
  // seed stay the batch's).
  State save(int i) const { return envs_[static_cast<std::size_t>(i)].save(); }
  void  restore(int i, const State& s) {
    const auto u = static_cast<std::size_t>(i);
    envs_[u].restore(s, slots_[u]);
    reward_[u] = 0.0f;
    terminated_[u] = truncated_[u] = failed_[u] = restarted_[u] = ended_[u] = failed_episode_[u] = 0;
  }

  std::span<const float>         reward() const { return reward_; }
  std::span<const std::uint8_t>  terminated() const { return terminated_; }
  std::span<const std::uint8_t>  truncated() const { return truncated_; }
  std::span<const std::uint8_t>  failed() const { return failed_; }
  std::span<const std::uint8_t>  restarted() const { return restarted_; }  // this step auto-reset the env
  std::span<const std::uint32_t> failures() const { return failures_; }    // failed episodes since construction
  std::span<const std::uint64_t> episode() const { return episode_; }      // index since reset_range
  std::uint64_t current_seed(int i) const {  // the seed env i's current episode was reset with
    const auto u = static_cast<std::size_t>(i);
    return episode_seed(seed_[u], episode_[u], spec_.seed_bits);
  }

 private:
  void start_episode(std::size_t u, std::uint64_t seed) {
    envs_[u].reset(seed, slots_[u]);
    reward_[u] = 0.0f;
    terminated_[u] = truncated_[u] = failed_[u] = ended_[u] = failed_episode_[u] = 0;
  }

  EnvSpec                    spec_;
  BatchBuffers               buffers_;
  AutoReset                  auto_reset_;
  std::vector<E>             envs_;
  std::vector<Slot>          slots_;
  std::vector<float>         reward_;
  std::vector<std::uint8_t>  terminated_, truncated_, failed_, restarted_;
  std::vector<std::uint8_t>  ended_, failed_episode_;  // per env: the episode is over / has failed
  std::vector<std::uint32_t> failures_;
  std::vector<std::uint64_t> seed_, episode_;  // per env: seed of episode 0, current episode index
};

}  // namespace loom::envs
