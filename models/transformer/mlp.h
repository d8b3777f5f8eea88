// A multi-layer perceptron: Linear + activation, repeated (PyTorch nn.Sequential(Linear, Act,
// Linear, ...), so parameter names are "0.weight", "0.bias", "2.weight", ...: the Linear layers sit
// at even indices). The state encoder of the state/privileged policies.
//   mlp(s, x, cfg): x [..., in_dim] -> [..., widths.back()]
#pragma once

#include <string>
#include <vector>

#include "graph/graph.h"
#include "graph/scope.h"

namespace loom::models {

enum class Activation { relu, mish, gelu, tanh, leaky_relu };

graph::Tensor activate(graph::Tensor x, Activation a);
// "relu" | "mish" | "gelu" | "tanh" | "leaky_relu" (a loom::Error naming the value otherwise)
Activation activation_from_name(const std::string& name);

struct MlpConfig {
  std::vector<int> widths     = {256, 256};       // output width of each Linear, in order
  Activation       activation = Activation::relu;
  bool             activate_last = false;         // activation after the last Linear too
};

graph::Tensor mlp(const graph::Scope& s, graph::Tensor x, const MlpConfig& cfg);

// nn.Linear on the last dimension of x [..., in] -> [..., out] (flattens the leading dimensions).
graph::Tensor linear_last(const graph::Scope& s, graph::Tensor x, int out, bool bias = true);

}  // namespace loom::models
