#include "graph/optim.h"

#include <algorithm>
#include <cmath>
#include <cstring>

namespace loom::graph {

namespace {
constexpr std::int64_t kBlock = 16384;

template <typename F>
void blocks(const Parallel& par, std::int64_t n, F&& fn) {
  par.for_range((n + kBlock - 1) / kBlock, 1, [&](std::int64_t b0, std::int64_t b1, int) {
    for (std::int64_t b = b0; b < b1; ++b) fn(b * kBlock, std::min(n, (b + 1) * kBlock));
  });
}
// One block of AdamW, PyTorch's arithmetic order. Distinct buffers (restrict) and this file's
// -fno-math-errno (graph/CMakeLists.txt) let the compiler vectorize the loop; sqrt is correctly
// rounded either way, so the bits do not change.
void adamw_block(float* __restrict p, float* __restrict m, float* __restrict v, const float* __restrict g,
                 std::int64_t n, float decay, float b1, float one_m_b1, float b2, float one_m_b2, float step_size,
                 float bc2s, float eps) {
  for (std::int64_t k = 0; k < n; ++k) {
    p[k] *= decay;
    m[k] = m[k] * b1 + one_m_b1 * g[k];
    v[k] = v[k] * b2 + one_m_b2 * g[k] * g[k];
    p[k] -= step_size * (m[k] / (std::sqrt(v[k]) / bc2s + eps));
  }
}

void ema_block(float* __restrict w, const float* __restrict p, std::int64_t n, float d, float one_m_d) {
  for (std::int64_t k = 0; k < n; ++k) w[k] = w[k] * d + one_m_d * p[k];
}
}  // namespace

AdamW::AdamW(ParamStore& params, const AdamWConfig& cfg) : params_(params), cfg_(cfg) {
  for (ParamStore::Entry& e : params_) entries_.push_back(&e);
  for (const ParamStore::Entry* e : entries_) {
    m_.add(e->name, e->shape);
    v_.add(e->name, e->shape);
  }
  wd_.assign(entries_.size(), cfg_.weight_decay);
}

AdamW::AdamW(ParamStore& params, const AdamWConfig& cfg, const std::vector<std::string>& names)
    : params_(params), cfg_(cfg) {
  for (const std::string& n : names) {
    if (!params_.contains(n)) fail("AdamW: no parameter named '{}' in the store", n);
    if (m_.contains(n)) fail("AdamW: parameter '{}' named twice", n);
    entries_.push_back(&params_.at(n));
    m_.add(n, entries_.back()->shape);
    v_.add(n, entries_.back()->shape);
  }
  wd_.assign(entries_.size(), cfg_.weight_decay);
}

void AdamW::set_weight_decay(const std::string& name, double weight_decay) {
  for (std::size_t i = 0; i < entries_.size(); ++i) {
    if (entries_[i]->name == name) {
      wd_[i] = weight_decay;
      return;
    }
  }
  fail("AdamW: no parameter named '{}' to set the weight decay of", name);
}

double AdamW::weight_decay(const std::string& name) const {
  for (std::size_t i = 0; i < entries_.size(); ++i)
    if (entries_[i]->name == name) return wd_[i];
  fail("AdamW: no parameter named '{}'", name);
}

void AdamW::step(std::span<const std::span<const float>> grads, const Parallel& par, double lr) {
  if (grads.size() != entries_.size()) fail("AdamW::step: {} gradients for {} parameters", grads.size(), entries_.size());
  if (lr < 0) lr = cfg_.lr;
  ++step_;
  const double bc1       = 1.0 - std::pow(cfg_.beta1, static_cast<double>(step_));
  const double bc2_sqrt  = std::sqrt(1.0 - std::pow(cfg_.beta2, static_cast<double>(step_)));
  const float  step_size = static_cast<float>(lr / bc1);
  const float  b1 = static_cast<float>(cfg_.beta1), b2 = static_cast<float>(cfg_.beta2);
  const float  one_m_b1 = static_cast<float>(1.0 - cfg_.beta1), one_m_b2 = static_cast<float>(1.0 - cfg_.beta2);
  const float  eps = static_cast<float>(cfg_.eps), bc2s = static_cast<float>(bc2_sqrt);

  for (std::size_t i = 0; i < entries_.size(); ++i) {
    ParamStore::Entry&           e = *entries_[i];
    const std::span<const float> g = grads[i];
    if (static_cast<std::int64_t>(g.size()) != e.value.size())
      fail("AdamW::step: gradient of '{}' has {} values, the parameter {}", e.name, g.size(), e.value.size());
    const float decay = static_cast<float>(1.0 - lr * wd_[i]);  // 1 exactly when wd is 0
    float*      p     = e.value.data();
    float*      m     = m_.at(e.name).value.data();
    float*      v     = v_.at(e.name).value.data();
    const float* gp    = g.data();
    blocks(par, e.value.size(), [&](std::int64_t lo, std::int64_t hi) {
      adamw_block(p + lo, m + lo, v + lo, gp + lo, hi - lo, decay, b1, one_m_b1, b2, one_m_b2, step_size, bc2s, eps);
    });
  }
}

double clip_grad_norm(std::span<const std::span<float>> grads, double max_norm) {
  double total = 0.0;
  for (const auto& g : grads)
    for (float x : g) total += static_cast<double>(x) * x;
  total            = std::sqrt(total);
  const double coef = max_norm / (total + 1e-6);
  if (coef < 1.0)
    for (const auto& g : grads)
      for (float& x : g) x *= static_cast<float>(coef);
  return total;
}

double cosine_lr_factor(std::int64_t step, std::int64_t warmup, std::int64_t total) {
  if (step < warmup) return static_cast<double>(step) / static_cast<double>(std::max<std::int64_t>(1, warmup));
  const double progress = static_cast<double>(step - warmup) / static_cast<double>(std::max<std::int64_t>(1, total - warmup));
  return std::max(0.0, 0.5 * (1.0 + std::cos(M_PI * 0.5 * 2.0 * progress)));
}

double ema_decay(std::int64_t n, const EmaConfig& cfg) {
  const double step = std::max<std::int64_t>(0, n - 1);
  if (step <= 0) return 0.0;
  const double value = 1.0 - std::pow(1.0 + step / cfg.inv_gamma, -cfg.power);
  return std::max(cfg.min_value, std::min(value, cfg.max_value));
}

Ema::Ema(const ParamStore& params, const EmaConfig& cfg) : cfg_(cfg) {
  for (const ParamStore::Entry& e : params) {
    ParamStore::Entry& w = ema_.add(e.name, e.shape);
    std::memcpy(w.value.data(), e.value.data(), static_cast<std::size_t>(e.value.size()) * 4);
  }
}

void Ema::update(const ParamStore& params, const Parallel& par) {
  const double decay = ema_decay(n_, cfg_);
  const float  d = static_cast<float>(decay), one_m_d = static_cast<float>(1.0 - decay);
  for (const ParamStore::Entry& e : params) {
    float*       w = ema_.at(e.name).value.data();
    const float* p = e.value.data();
    blocks(par, e.value.size(), [&](std::int64_t lo, std::int64_t hi) {
      ema_block(w + lo, p + lo, hi - lo, d, one_m_d);
    });
  }
  ++n_;
}

}  // namespace loom::graph
