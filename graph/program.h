// The executor: a graph compiled once and run many times with new inputs.
//
// Compiling keeps the nodes the requested outputs depend on (dead nodes are dropped), plans their
// memory (planner.h), allocates the one arena, binds parameters to a ParamStore by name and
// precomputes every kernel's argument pointers. run() then walks the nodes in order, calling each
// op's fast kernel (or, with reference = true, its single-threaded _ref kernel): no allocation,
// no shape logic, no lookups.
//
//   Program p(g, {loss, grads...}, params, {.workers = 2});
//   copy(batch, p.input(x));  p.run(par);  float l = p.value(loss)[0];
#pragma once

#include <chrono>
#include <cstdint>
#include <span>
#include <string>
#include <vector>

#include "graph/graph.h"
#include "graph/param_store.h"
#include "graph/planner.h"

namespace loom::graph {

struct CompileOptions {
  int  workers       = 1;      // the largest Parallel::workers() the program will be run with
  bool frozen_params = false;  // parameters do not change between runs (sampling): ops may keep
                               // data derived from them (OpDef::cache) from the first run on;
                               // after changing parameters, call invalidate_caches()
};

class Program {
 public:
  // Outputs are `outputs` plus nodes marked with Graph::mark_output.
  // Missing parameters are an error (call ParamStore::init_from first or load a checkpoint).
  Program(Graph& g, const std::vector<Tensor>& outputs, ParamStore& params, const CompileOptions& opt = {});

  std::span<float>       input(Tensor t);                // write before run()
  std::span<float>       input(const std::string& name);
  std::span<const float> value(Tensor t) const;          // an output or input, valid after run()
  // An output to change in place before it is read (a gradient all-reduced across processes).
  std::span<float>       output(Tensor t);

  void run(const Parallel& par, bool reference = false);
  // Frozen-parameter programs: the next run recomputes what ops keep from the parameters.
  void invalidate_caches() { std::fill(cache_valid_.begin(), cache_valid_.end(), false); }

  // Per-op wall time of the runs made while profiling is on (the profiler's raw data).
  struct OpTime {
    std::string op;
    double      seconds = 0;
    std::int64_t calls  = 0;
  };
  void                set_profiling(bool on) { profiling_ = on; }
  std::vector<OpTime> op_times() const;  // summed by op name, largest first

  const MemoryPlan& plan() const { return plan_; }
  std::vector<int>  step_nodes() const;  // the nodes run() computes, in order
  int               steps() const { return static_cast<int>(steps_.size()); }
  const Graph&      graph() const { return g_; }

 private:
  struct Step {
    int          node;
    std::int64_t in_begin;  // into in_ptr_ / in_shape_
    float*       out;
    float*       scratch;
    std::int64_t scratch_floats;
    float*       shared;
    float*       cache;  // frozen-parameter programs: OpDef::cache's buffer, else nullptr
  };
  float* data_of(int node) const;

  Graph&                    g_;
  MemoryPlan                plan_;
  AlignedBuffer             arena_;
  AlignedBuffer             cache_;        // frozen_params: every node's OpDef::cache, back to back
  std::vector<bool>         cache_valid_;  // per step
  std::vector<bool>         output_;   // per node: kept to the end of a run
  std::vector<float*>       data_;      // per node: where its values live (nullptr if not compiled)
  std::vector<Step>         steps_;
  std::vector<const float*> in_ptr_;
  std::vector<const Shape*> in_shape_;
  int                       workers_;
  bool                      profiling_ = false;
  std::vector<double>       step_seconds_;  // per step, accumulated while profiling
  std::int64_t              profiled_runs_ = 0;
};

}  // namespace loom::graph
