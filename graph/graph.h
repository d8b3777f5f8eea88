// The static computation graph. Building a graph records nodes and checks shapes; nothing is
// computed and no tensor memory is allocated (a 250 M-parameter model can be built just to count
// its parameters). graph::Program (program.h) compiles a graph: it plans memory and runs it.
//
//   Graph g;
//   Tensor x = g.input("x", {B, 2, 16});               // [B, 2, 16]
//   Tensor y = ops::mish(x);                            // records a node, returns its handle
//   g.mark_output(y);
//
// A Tensor is a handle (graph, node index), copied by value. Every node produces one tensor. Which
// op a node runs is an OpDef pointer supplied by ops/ (op_table.h): this file knows no op.
#pragma once

#include <fmt/format.h>

#include <any>
#include <deque>
#include <cstdint>
#include <string>
#include <utility>
#include <vector>

#include "common/error.h"
#include "graph/parallel.h"
#include "graph/shape.h"

namespace loom::graph {

class Graph;
struct Node;
struct BackwardCtx;

// What a kernel sees when its node runs: raw pointers into the arena (or parameter storage).
struct KernelCtx {
  const Node&         node;
  const float* const* in;        // in[i] points at input i's data, shape in_shape[i]
  const Shape* const* in_shape;
  float*              out;       // output, shape node.shape
  float*              scratch;   // per-worker scratch: scratch + worker * scratch_floats
  std::int64_t        scratch_floats;
  float*              shared;    // scratch shared by all workers of this node (OpDef::shared_scratch)
  const Parallel&     par;
  // Programs compiled with frozen parameters (CompileOptions::frozen_params): the node's cache
  // (OpDef::cache floats; nullptr otherwise), kept across runs, and whether an earlier run of
  // this program filled it. What a kernel keeps there may depend on parameters only.
  float*              cache       = nullptr;
  bool                cache_valid = false;
};

using KernelFn   = void (*)(const KernelCtx&);
using BackwardFn = void (*)(BackwardCtx&);
using ScratchFn  = std::int64_t (*)(const Graph&, const Node&);  // floats per worker

// One op: its kernels and backward rule. Instances live in ops/ and are listed in ops/op_table.h.
struct OpDef {
  const char* name;
  KernelFn    forward_ref;         // plain loops, single thread: the oracle
  KernelFn    forward;             // fast kernel (Eigen inside, parallel over ranges)
  BackwardFn  backward = nullptr;  // emits gradient nodes; nullptr = not differentiable
  ScratchFn   scratch  = nullptr;  // per-worker scratch floats the fast kernel needs
  bool        view     = false;    // output aliases input 0's memory (reshape): no kernel runs
  ScratchFn   shared_scratch = nullptr;  // floats of scratch shared by the node's workers
  ScratchFn   cache = nullptr;  // floats of data derived from parameter inputs alone (e.g. transformed
                                // weights) that a frozen-parameter program keeps across runs; 0: none
};

// How a parameter is filled when a ParamStore is initialised (PyTorch's default inits).
struct ParamInit {
  enum class Kind { constant, uniform, normal };
  Kind  kind  = Kind::constant;
  float a     = 0.0f;  // constant: the value; uniform: bound (U(-a, a)); normal: std
  static ParamInit constant_(float v) { return {Kind::constant, v}; }
  static ParamInit uniform(float bound) { return {Kind::uniform, bound}; }
  static ParamInit normal(float std) { return {Kind::normal, std}; }
};

enum NodeFlag : std::uint8_t {
  kParam  = 1,  // trainable weight, stored in a ParamStore under `name`
  kInput  = 2,  // fed by the caller before each run
  kOutput = 4,  // kept alive to the end of a run and readable afterwards
};

struct Node {
  const OpDef*     op = nullptr;  // nullptr for leaves (params and inputs)
  std::vector<int> inputs;        // node indices, all smaller than this node's index
  Shape            shape;
  std::any         attrs;         // the op's attribute struct (e.g. ops::Conv1dAttrs)
  std::string      scope;         // block that recorded it, e.g. "down_modules.1.0.blocks.0"
  std::string      name;          // params and inputs: their full name
  std::uint8_t     flags = 0;
  ParamInit        init;          // params only

  bool        is_param() const { return flags & kParam; }
  bool        is_input() const { return flags & kInput; }
  bool        is_leaf() const { return op == nullptr; }
  const char* op_name() const { return op ? op->name : (is_param() ? "param" : "input"); }
  template <typename A>
  const A& attr() const { return std::any_cast<const A&>(attrs); }
};

class Tensor {
 public:
  Tensor() = default;
  Tensor(Graph* g, int id) : g_(g), id_(id) {}

  bool         valid() const { return g_ != nullptr; }
  Graph&       graph() const { return *g_; }
  int          id() const { return id_; }
  const Node&  node() const;
  const Shape& shape() const { return node().shape; }
  int          rank() const { return shape().rank(); }
  std::int64_t dim(int i) const { return shape().dim(i); }
  std::int64_t numel() const { return shape().numel(); }

  friend bool operator==(const Tensor& a, const Tensor& b) { return a.g_ == b.g_ && a.id_ == b.id_; }

 private:
  Graph* g_  = nullptr;
  int    id_ = -1;
};

class Graph {
 public:
  Graph() = default;
  Graph(const Graph&)            = delete;  // tensors point at their graph
  Graph& operator=(const Graph&) = delete;

  // A caller-fed tensor; names are unique among inputs and params.
  Tensor input(const std::string& name, const Shape& shape);
  // A trainable parameter (normally created through Scope::param).
  Tensor param(const std::string& name, const Shape& shape, ParamInit init);
  // Records an op node; the op's builder has already inferred and checked `shape`.
  Tensor add_node(const OpDef* op, std::vector<Tensor> inputs, const Shape& shape, std::any attrs = {});
  void   mark_output(Tensor t);

  int         size() const { return static_cast<int>(nodes_.size()); }
  const Node& node(int id) const { return nodes_[static_cast<std::size_t>(id)]; }
  Node&       node_mut(int id) { return nodes_[static_cast<std::size_t>(id)]; }
  Tensor      tensor(int id) { return {this, id}; }

  std::vector<Tensor> params();                 // in creation order
  Tensor              find(const std::string& name);  // a param or input by name (invalid if none)
  std::int64_t        param_count() const;      // total parameter elements

  // The scope recorded on new nodes; set by ScopeGuard (Scope::enter()).
  const std::string& current_scope() const { return scope_; }

  // Throws loom::Error: "graph error in <op> at <scope>: <message>".
  template <typename... Args>
  [[noreturn]] void fail(const char* op, fmt::format_string<Args...> f, Args&&... args) const {
    loom::fail("graph error in {} at {}: {}", op, scope_.empty() ? "<root>" : scope_,
               fmt::format(f, std::forward<Args>(args)...));
  }

 private:
  friend class ScopeGuard;
  Tensor add_leaf(const std::string& name, const Shape& shape, std::uint8_t flags, ParamInit init);

  std::deque<Node> nodes_;  // a deque: references to nodes stay valid while rules append nodes
  std::string       scope_;
};

// Graph-build check naming the op and the scope: GRAPH_CHECK(g, "conv1d", c % g == 0, "...", ...).
#define GRAPH_CHECK(graph, op, cond, ...)        \
  do {                                           \
    if (!(cond)) [[unlikely]]                    \
      (graph).fail(op, __VA_ARGS__);             \
  } while (0)

// Asserts a block's output shape when the graph is built (style.md habit 3).
void check_shape(Tensor t, const Shape& expected, const char* what = "block output");

inline const Node& Tensor::node() const {
  LOOM_CHECK(g_ != nullptr, "use of an empty Tensor handle");
  return g_->node(id_);
}

}  // namespace loom::graph
