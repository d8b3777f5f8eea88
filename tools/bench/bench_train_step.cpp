// Benchmark (not a test): one training step of ConditionalUnet1D -- forward, MSE on the noise,
// backward, AdamW -- as the PyTorch peer (../shared/peers/torch/dp_bench.py) times it, minus the
// noise sampling (inputs are fixed random tensors already in memory, like the peer's).
//   loom_bench_train_step [--dims 64,128,256] [--embed 128] [--cond 10] [--batch 64]
//                         [--threads 2] [--steps 10]
// Prints one JSON line: ms per step (median, min, max), samples/s, arena and naive bytes.
#include <fmt/format.h>

#include <cstdlib>
#include <cstring>
#include <string>
#include <vector>

#include "graph/optim.h"
#include "graph/program.h"
#include "graph/rng.h"
#include "tools/bench/bench_util.h"
#include "models/cond_unet1d.h"
#include "ops/ops.h"
#include "runtime/tbb_parallel.h"

using namespace loom;

int main(int argc, char** argv) {
  models::CondUnet1dConfig cfg;
  cfg.down_dims       = {64, 128, 256};
  cfg.step_embed_dim  = 128;
  cfg.global_cond_dim = 10;
  int b = 64, threads = 2, steps = 10;
  for (int i = 1; i + 1 < argc; i += 2) {
    const std::string k = argv[i], v = argv[i + 1];
    if (k == "--dims") {
      cfg.down_dims.clear();
      for (std::size_t p = 0; p < v.size();) {
        const std::size_t q = v.find(',', p);
        cfg.down_dims.push_back(std::stoi(v.substr(p, q - p)));
        p = q == std::string::npos ? v.size() : q + 1;
      }
    } else if (k == "--embed") cfg.step_embed_dim = std::stoi(v);
    else if (k == "--cond") cfg.global_cond_dim = std::stoi(v);
    else if (k == "--batch") b = std::stoi(v);
    else if (k == "--threads") threads = std::stoi(v);
    else if (k == "--steps") steps = std::stoi(v);
    else { fmt::print(stderr, "unknown flag {}\n", k); return 2; }
  }

  graph::Graph        g;
  graph::Tensor       x     = g.input("noisy_action", {b, 16, cfg.input_dim});
  graph::Tensor       t     = g.input("timestep", {b});
  graph::Tensor       cond  = g.input("global_cond", {b, cfg.global_cond_dim});
  graph::Tensor       noise = g.input("noise", {b, 16, cfg.input_dim});
  graph::Tensor       loss  = ops::mse_loss(models::cond_unet1d(graph::Scope(g), x, t, cond, cfg), noise);
  graph::ParamStore       ps;
  runtime::TrainStepConfig sc;
  sc.workers = threads;
  runtime::TrainStep   step(g, loss, ps, sc, 1);
  runtime::TbbParallel par(threads);
  graph::Program&      p = step.program();
  graph::Rng           rng(2);
  bench::fill_denoiser_inputs(p, x, noise, cond, t, rng);

  const bench::StepTimes st = bench::time_training_steps(step, par, steps);
  bench::print_op_profile(p, par);
  fmt::print("{{{}}}\n", bench::step_json_fields(st, b, threads, g.param_count(), p, p.value(loss)[0]));
  return 0;
}
