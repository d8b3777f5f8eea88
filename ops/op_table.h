// The single source of truth for the op set (mjxmacro.h style). One line per op; the enum, the
// name strings, the OpDef registry, the profiler labels and the "every op has a backward and a
// test" checks are all generated from it. Adding an op: ops/<op>.{h,cpp} defining `<name>_op`,
// tests/ops/<op>_test.cpp, and one line here.
//
// differentiable: whether the op has a backward rule (checked against the OpDef in a test).
#pragma once

#include <span>

#include "graph/graph.h"

//  name                    differentiable
#define LOOM_OPS(X)                        \
  X(add,                    true)          \
  X(sub,                    true)          \
  X(mul,                    true)          \
  X(scale,                  true)          \
  X(expand,                 true)          \
  X(sum_to,                 true)          \
  X(full,                   false)         \
  X(matmul,                 true)          \
  X(conv1d,                 true)          \
  X(conv1d_dx,              true)          \
  X(conv1d_dw,              true)          \
  X(group_norm,             true)          \
  X(group_norm_backward,    false)         \
  X(group_norm_param_grads, false)         \
  X(mish,                   true)          \
  X(mish_backward,          false)         \
  X(relu,                   true)          \
  X(relu_backward,          false)         \
  X(leaky_relu,             true)          \
  X(leaky_relu_backward,    false)         \
  X(gelu,                   true)          \
  X(gelu_backward,          false)         \
  X(tanh,                   true)          \
  X(tanh_backward,          false)         \
  X(reshape,                true)          \
  X(transpose,              true)          \
  X(concat,                 true)          \
  X(slice,                  true)          \
  X(slice_backward,         true)          \
  X(sinusoidal_embedding,   false)         \
  X(conv2d,                 true)          \
  X(conv2d_dx,              true)          \
  X(conv2d_dw,              true)          \
  X(max_pool2d,             true)          \
  X(max_pool2d_backward,    false)         \
  X(spatial_softmax,        true)          \
  X(spatial_softmax_backward, false)         \
  X(layer_norm,             true)          \
  X(layer_norm_backward,    false)         \
  X(softmax,                true)          \
  X(softmax_backward,       false)         \
  X(dropout,                true)          \
  X(attention,              true)          \
  X(attention_backward,     false)         \
  X(mask_constant,          false)

namespace loom::ops {

enum class OpKind {
#define LOOM_OP_ENUM(name, diff) name,
  LOOM_OPS(LOOM_OP_ENUM)
#undef LOOM_OP_ENUM
};

#define LOOM_OP_DECL(name, diff) extern const graph::OpDef name##_op;
LOOM_OPS(LOOM_OP_DECL)
#undef LOOM_OP_DECL

struct OpEntry {
  OpKind             kind;
  const graph::OpDef* def;
  bool               differentiable;
};

// Every op, in table order.
std::span<const OpEntry> all_ops();

}  // namespace loom::ops
