// Benchmark (not a test): one training step of the PushT TransformerForDiffusion (pusht.md 3.5)
// -- forward with dropout (p_drop_attn 0.01, a fresh seed per step), MSE on the noise, backward,
// AdamW with DP's transformer settings -- on fixed random inputs.
//   loom_bench_transformer_step [--batch 256] [--threads 2] [--steps 10] [--emb 256] [--layers 8]
// Prints one JSON line (ms per step: median, min, max; samples/s; arena and naive bytes) and a
// per-op profile on stderr.
#include <fmt/format.h>

#include <string>
#include <vector>

#include "graph/optim.h"
#include "graph/program.h"
#include "graph/rng.h"
#include "tools/bench/bench_util.h"
#include "models/transformer/transformer_for_diffusion.h"
#include "ops/ops.h"
#include "runtime/tbb_parallel.h"

using namespace loom;

int main(int argc, char** argv) {
  models::TransformerForDiffusionConfig cfg = models::transformer_lowdim_pusht();
  int b = 256, threads = 2, steps = 10;
  for (int i = 1; i + 1 < argc; i += 2) {
    const std::string k = argv[i], v = argv[i + 1];
    if (k == "--batch") b = std::stoi(v);
    else if (k == "--threads") threads = std::stoi(v);
    else if (k == "--steps") steps = std::stoi(v);
    else if (k == "--emb") cfg.n_emb = std::stoi(v);
    else if (k == "--layers") cfg.n_layer = std::stoi(v);
    else { fmt::print(stderr, "unknown flag {}\n", k); return 2; }
  }

  graph::Graph  g;
  graph::Tensor x     = g.input("noisy_action", {b, cfg.horizon, cfg.input_dim});
  graph::Tensor t     = g.input("timestep", {b});
  graph::Tensor cond  = g.input("cond", {b, cfg.n_obs_steps, cfg.cond_dim});
  graph::Tensor noise = g.input("noise", {b, cfg.horizon, cfg.output_dim});
  graph::Tensor seed  = ops::dropout_seed(g);
  graph::Tensor loss  = ops::mse_loss(models::transformer_for_diffusion(graph::Scope(g), x, t, cond, cfg, {seed}), noise);
  models::apply_dp_transformer_init(g, cfg);
  graph::ParamStore        ps;
  runtime::TrainStepConfig sc;
  sc.adamw   = {.lr = 1e-4, .beta1 = 0.9, .beta2 = 0.95, .weight_decay = 0.1};
  for (const std::string& n : models::transformer_no_decay_params(g)) sc.weight_decay.emplace_back(n, 0.0);
  sc.workers = threads;
  runtime::TrainStep   step(g, loss, ps, sc, 1);
  runtime::TbbParallel par(threads);
  graph::Program&      p = step.program();
  graph::Rng           rng(2);
  bench::fill_denoiser_inputs(p, x, noise, cond, t, rng);

  const bench::StepTimes st =
      bench::time_training_steps(step, par, steps, [&] { ops::set_dropout_seed(p.input(seed), rng.next_u64()); });
  bench::print_op_profile(p, par);
  fmt::print("{{\"model\": \"transformer_for_diffusion\", {}}}\n",
             bench::step_json_fields(st, b, threads, g.param_count(), p, p.value(loss)[0]));
  return 0;
}
