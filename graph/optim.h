// Training utilities on a ParamStore: AdamW (PyTorch semantics), gradient clipping, the cosine
// learning-rate schedule with linear warm-up (diffusers' get_scheduler("cosine")) and the EMA of
// Diffusion Policy (pusht.md 3.7). All elementwise with fixed blocks: same bits at any thread count.
#pragma once

#include <cstdint>
#include <span>
#include <string>
#include <vector>

#include "graph/param_store.h"
#include "graph/parallel.h"

namespace loom::graph {

struct AdamWConfig {
  double lr           = 1e-4;  // base learning rate (the schedule multiplies it)
  double beta1        = 0.95;
  double beta2        = 0.999;
  double eps          = 1e-8;
  double weight_decay = 1e-6;  // decoupled: p *= 1 - lr * wd before the Adam update
};

// torch.optim.AdamW (1.13, single-tensor path, amsgrad off): per step t = 1, 2, ...
//   p *= 1 - lr wd;  m = b1 m + (1 - b1) g;  v = b2 v + (1 - b2) g^2
//   p -= lr / (1 - b1^t) * m / (sqrt(v) / sqrt(1 - b2^t) + eps)
// Scalars are formed in double and rounded to float once, as PyTorch passes Python floats.
class AdamW {
 public:
  AdamW(ParamStore& params, const AdamWConfig& cfg);
  // Updates only the named entries of `params` (in this order), so several optimizers (an actor's,
  // a critic's) can share one store with parameters that no optimizer steps (target networks).
  AdamW(ParamStore& params, const AdamWConfig& cfg, const std::vector<std::string>& names);

  // grads[i] is the gradient of the i-th updated entry (store order, or the names' order); lr
  // overrides cfg.lr if >= 0.
  void step(std::span<const std::span<const float>> grads, const Parallel& par, double lr = -1.0);
  // Per-parameter weight decay (PyTorch's param groups): every parameter starts at
  // cfg.weight_decay; set_weight_decay gives one its own rate, exclude_from_weight_decay sets 0
  // (the transformer's biases and norms). Errors name an unknown parameter.
  void   set_weight_decay(const std::string& name, double weight_decay);
  void   exclude_from_weight_decay(const std::string& name) { set_weight_decay(name, 0.0); }
  double weight_decay(const std::string& name) const;

  std::int64_t       steps() const { return step_; }
  void               set_steps(std::int64_t s) { step_ = s; }
  ParamStore&        exp_avg() { return m_; }     // same names and shapes as the parameters
  ParamStore&        exp_avg_sq() { return v_; }
  const AdamWConfig& config() const { return cfg_; }

 private:
  ParamStore&       params_;
  std::vector<ParamStore::Entry*> entries_;  // the updated parameters
  AdamWConfig       cfg_;
  ParamStore        m_, v_;
  std::vector<double> wd_;  // weight decay per parameter (store order)
  std::int64_t      step_ = 0;
};

// torch.nn.utils.clip_grad_norm_(max_norm, norm_type 2): scales every gradient by
// max_norm / (total + 1e-6) when that is < 1. Returns the total norm (accumulated in double).
double clip_grad_norm(std::span<const std::span<float>> grads, double max_norm);

// diffusers get_cosine_schedule_with_warmup (num_cycles 0.5): the multiplier of the base rate at
// optimizer step `step` (0-based): step / warmup while warming up, then 0.5 (1 + cos(pi p)),
// p = (step - warmup) / (total - warmup), floored at 0.
double cosine_lr_factor(std::int64_t step, std::int64_t warmup, std::int64_t total);

// DP EMAModel decay at optimization step n (0-based count of previous updates):
// 0 if n - 1 <= 0, else clamp(1 - (1 + (n - 1) / inv_gamma)^-power, min, max).
struct EmaConfig {
  double inv_gamma = 1.0;
  double power     = 0.75;
  double min_value = 0.0;
  double max_value = 0.9999;
};
double ema_decay(std::int64_t n, const EmaConfig& cfg = {});

// ema = decay * ema + (1 - decay) * param for every entry (the EMA store is created on first use).
class Ema {
 public:
  Ema(const ParamStore& params, const EmaConfig& cfg = {});
  void         update(const ParamStore& params, const Parallel& par);
  ParamStore&  weights() { return ema_; }
  std::int64_t updates() const { return n_; }
  void         set_updates(std::int64_t n) { n_ = n; }

 private:
  EmaConfig    cfg_;
  ParamStore   ema_;
  std::int64_t n_ = 0;
};

}  // namespace loom::graph
