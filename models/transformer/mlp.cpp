#include "models/transformer/mlp.h"

#include "ops/ops.h"

namespace loom::models {

using graph::Tensor;

Tensor activate(Tensor x, Activation a) {
  switch (a) {
    case Activation::relu: return ops::relu(x);
    case Activation::mish: return ops::mish(x);
    case Activation::gelu: return ops::gelu(x);
    case Activation::tanh: return ops::tanh(x);
    case Activation::leaky_relu: return ops::leaky_relu(x);
  }
  return x;
}

Activation activation_from_name(const std::string& name) {
  if (name == "relu") return Activation::relu;
  if (name == "mish") return Activation::mish;
  if (name == "gelu") return Activation::gelu;
  if (name == "tanh") return Activation::tanh;
  if (name == "leaky_relu") return Activation::leaky_relu;
  fail("unknown activation '{}'; expected relu, mish, gelu, tanh or leaky_relu", name);
}

Tensor linear_last(const graph::Scope& s, Tensor x, int out, bool bias) {
  if (x.rank() == 2) return ops::linear(s, x, out, {.bias = bias});
  if (x.rank() < 2) x.graph().fail("linear", "input must be [..., in], got {}", x.shape().str());
  graph::Shape flat{x.numel() / x.dim(-1), x.dim(-1)}, shape = x.shape();
  shape[shape.rank() - 1] = out;
  return ops::reshape(ops::linear(s, ops::reshape(x, flat), out, {.bias = bias}), shape);  // [..., out]
}

Tensor mlp(const graph::Scope& s, Tensor x, const MlpConfig& cfg) {
  auto guard = s.enter();
  if (cfg.widths.empty()) x.graph().fail("mlp", "an MLP needs at least one Linear (widths is empty)");
  const int n = static_cast<int>(cfg.widths.size());
  for (int i = 0; i < n; ++i) {
    x = linear_last(s / (2 * i), x, cfg.widths[static_cast<std::size_t>(i)]);  // [..., widths[i]]
    if (i + 1 < n || cfg.activate_last) x = activate(x, cfg.activation);
  }
  return x;
}

}  // namespace loom::models
