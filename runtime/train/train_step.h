// One compiled optimizer step, the unit every training method is built from: a loss program
// (forward + reverse-mode gradients of the trainable parameters, compiled once), the AdamW that
// steps those parameters, and the point between the two where gradients may be changed in place
// (clipping, or summing them across processes for data-parallel training).
//
// Parameters live in a ParamStore shared by reference, so several steps can read and train one
// store: an actor step trains "actor.*" while reading the critics, a critic step trains
// "critic*.*" while reading "target*.*", which no step trains (Polyak-averaged by the caller).
//
//   TrainStep step(g, loss, store, {.adamw = {...}, .trainable = prefix("actor.")});
//   fill(step.program());  float l = step.forward_backward(par);
//   allreduce(step.gradients());  step.apply(par, lr);
#pragma once

#include <cstdint>
#include <functional>
#include <memory>
#include <span>
#include <string>
#include <utility>
#include <vector>

#include "graph/graph.h"
#include "graph/optim.h"
#include "graph/parallel.h"
#include "graph/program.h"

namespace loom::runtime {

struct TrainStepConfig {
  graph::AdamWConfig adamw;
  // Per-parameter weight decay (DP's AdamW parameter groups); unnamed parameters keep adamw.weight_decay.
  std::vector<std::pair<std::string, double>> weight_decay;
  // Which of the graph's parameters get gradients and optimizer updates (default: all of them).
  std::function<bool(const std::string& name)> trainable;
  int workers = 1;  // the largest thread count the step runs with
  std::vector<graph::Tensor> extra_outputs;  // kept after a run besides the loss and gradients
};

class TrainStep {
 public:
  // Initializes missing parameters of `g` in `store` from init_seed (ParamStore::init_from), then
  // compiles the loss and its gradients.
  TrainStep(graph::Graph& g, graph::Tensor loss, graph::ParamStore& store, const TrainStepConfig& cfg,
            std::uint64_t init_seed);

  graph::Program&  program() { return *prog_; }
  graph::AdamW&    optimizer() { return opt_; }
  graph::ParamStore& store() { return store_; }
  const std::vector<std::string>& trainable() const { return names_; }

  // Runs forward and backward on the inputs set in program(); returns the loss. reference runs
  // every op's single-threaded reference kernel (for checking the fast ones).
  float forward_backward(const graph::Parallel& par, bool reference = false);
  // The trainable parameters' gradients of the last run, in trainable() order, writable in place.
  std::span<const std::span<float>> gradients() { return grads_; }
  // AdamW on the (possibly changed) gradients at learning rate lr.
  void apply(const graph::Parallel& par, double lr);

 private:
  TrainStep(graph::Graph& g, graph::Tensor loss, graph::ParamStore& store, const TrainStepConfig& cfg,
            std::vector<graph::Tensor> params);

  graph::ParamStore&             store_;
  graph::Tensor                  loss_;
  std::vector<std::string>       names_;
  std::vector<graph::Tensor>     grad_tensors_;
  std::unique_ptr<graph::Program> prog_;
  graph::AdamW                   opt_;
  std::vector<std::span<float>>  grads_;
  std::vector<std::span<const float>> const_grads_;
};

// Parameter names starting with `prefix` (a TrainStepConfig::trainable filter).
std::function<bool(const std::string&)> name_prefix(std::string prefix);

}  // namespace loom::runtime
