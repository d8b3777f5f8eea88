// The fixed model whose checkpoints the checkpoint target loads and fuzz_seeds writes: two
// parameters, AdamW moments and EMA weights, as a training run saves them.
#pragma once

#include "graph/checkpoint.h"
#include "graph/optim.h"
#include "graph/param_store.h"

namespace loom::fuzz {

struct CheckpointModel {
  graph::ParamStore params;
  graph::AdamW      opt;
  graph::Ema        ema;

  CheckpointModel() : params(make_params()), opt(params, graph::AdamWConfig{}), ema(params) {}
  graph::Checkpoint checkpoint() { return {.params = &params, .opt = &opt, .ema = &ema}; }

 private:
  static graph::ParamStore make_params() {
    graph::ParamStore ps;
    ps.add("w", graph::Shape({2, 3}));
    ps.add("b", graph::Shape({3}));
    return ps;
  }
};

}  // namespace loom::fuzz
