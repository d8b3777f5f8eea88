// The one contract every loom env meets, so PushT, ClothFold, the rollout evaluator and the
// training-data generators share a single batched interface (EnvPool's declare-once idea, MuJoCo's
// const-config / mutable-state split, Box2D's "kernels step a range").
//
// An env type E provides:
//   using Config = ...;                           // def struct with defaults and units
//   static EnvSpec spec(const Config&);           // action size and the fields it writes
//   explicit E(const Config&);                    // builds one instance (no seed yet)
//   void        reset(std::uint64_t seed, const Slot& out);   // new episode, writes fields
//   StepOutcome step(std::span<const float> action, const Slot& out);
// reset() and step() write the env's row of every enabled field through `out`; nothing is
// returned by value and nothing is allocated per step. An env knows nothing of threads: Batch<E>
// steps a range of env indices and runtime::EnvPool runs ranges in parallel. Each env draws only
// from its own seed, so results are identical at any thread count.
#pragma once

#include <cstddef>
#include <cstdint>
#include <span>
#include <string>
#include <vector>

#include "common/error.h"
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
  int                    max_steps  = 0;   // episode limit in control steps
  std::vector<FieldSpec> fields;           // observations and per-step info (coverage, ...)

  int field_index(const std::string& name) const {
    for (std::size_t i = 0; i < fields.size(); ++i)
      if (fields[i].name == name) return static_cast<int>(i);
    return -1;
  }
};

struct StepOutcome {
  float reward = 0.0f;
  bool  done   = false;   // task success / terminal state
  bool  failed = false;   // numerical failure (NaN, solver error): the episode cannot go on
};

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

// N instances of E with their batch buffers and per-env outcome arrays. Stepping is over index
// ranges [begin, end) so a scheduler can split the work; each index is touched by one caller.
template <typename E>
class Batch {
 public:
  using Config = typename E::Config;

  Batch(const Config& cfg, int num_envs)
      : spec_(E::spec(cfg)), buffers_(spec_, num_envs),
        reward_(static_cast<std::size_t>(num_envs)), done_(static_cast<std::size_t>(num_envs)),
        failed_(static_cast<std::size_t>(num_envs)), failures_(static_cast<std::size_t>(num_envs)) {
    envs_.reserve(static_cast<std::size_t>(num_envs));
    for (int i = 0; i < num_envs; ++i) {
      envs_.emplace_back(cfg);
      slots_.push_back(buffers_.slot(i));
    }
  }

  int            size() const { return static_cast<int>(envs_.size()); }
  const EnvSpec& spec() const { return spec_; }
  BatchBuffers&  buffers() { return buffers_; }
  E&             env(int i) { return envs_[static_cast<std::size_t>(i)]; }

  // Resets envs [begin, end) with seeds[i] (absolute env index i).
  void reset_range(int begin, int end, std::span<const std::uint64_t> seeds) {
    for (int i = begin; i < end; ++i) {
      const auto u = static_cast<std::size_t>(i);
      envs_[u].reset(seeds[u], slots_[u]);
      reward_[u] = 0.0f;
      done_[u] = failed_[u] = 0;
    }
  }

  // Steps envs [begin, end); actions is [N, action_dim]. A failed env is reported (failed=1,
  // failure count bumped); the caller decides whether to reset it.
  void step_range(int begin, int end, std::span<const float> actions) {
    const auto a = static_cast<std::size_t>(spec_.action_dim);
    for (int i = begin; i < end; ++i) {
      const auto        u   = static_cast<std::size_t>(i);
      const StepOutcome out = envs_[u].step(actions.subspan(u * a, a), slots_[u]);
      reward_[u] = out.reward;
      done_[u]   = out.done ? 1 : 0;
      failed_[u] = out.failed ? 1 : 0;
      failures_[u] += out.failed ? 1 : 0;
    }
  }

  std::span<const float>         reward() const { return reward_; }
  std::span<const std::uint8_t>  done() const { return done_; }
  std::span<const std::uint8_t>  failed() const { return failed_; }
  std::span<const std::uint32_t> failures() const { return failures_; }  // since construction

 private:
  EnvSpec                    spec_;
  BatchBuffers               buffers_;
  std::vector<E>             envs_;
  std::vector<Slot>          slots_;
  std::vector<float>         reward_;
  std::vector<std::uint8_t>  done_, failed_;
  std::vector<std::uint32_t> failures_;
};

}  // namespace loom::envs
