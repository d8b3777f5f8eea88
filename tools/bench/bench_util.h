// What the training-step benchmarks share: the timed loop (2 warm-ups, then `steps` timed runs of
// program + optimizer), the per-op profile on stderr, and the JSON fields every one of them prints.
#pragma once

#include <fmt/format.h>

#include <algorithm>
#include <chrono>
#include <functional>
#include <span>
#include <string>
#include <vector>

#include "graph/optim.h"
#include "graph/parallel.h"
#include "graph/program.h"
#include "graph/rng.h"
#include "runtime/train/train_step.h"

namespace loom::bench {

struct StepTimes {
  double median_ms = 0, min_ms = 0, max_ms = 0;
};

// Times program.run + opt.step; `before_step` (may be empty) runs untimed before each step, e.g.
// to draw a fresh dropout seed.
inline StepTimes time_training_steps(runtime::TrainStep& step, const graph::Parallel& par, int steps,
                                     const std::function<void()>& before_step = {}) {
  std::vector<double> ms;
  for (int s = 0; s < steps + 2; ++s) {
    if (before_step) before_step();
    const auto t0 = std::chrono::steady_clock::now();
    step.forward_backward(par);
    step.apply(par, -1.0);
    const auto t1 = std::chrono::steady_clock::now();
    if (s >= 2) ms.push_back(std::chrono::duration<double, std::milli>(t1 - t0).count());
  }
  std::sort(ms.begin(), ms.end());
  return {ms[ms.size() / 2], ms.front(), ms.back()};
}

// A denoiser training step's fixed random inputs, as the PyTorch peer draws them: noisy actions
// and target noise N(0, 1), the condition U(-1, 1), timesteps in [0, 100).
inline void fill_denoiser_inputs(graph::Program& p, graph::Tensor x, graph::Tensor noise, graph::Tensor cond,
                                 graph::Tensor t, graph::Rng& rng) {
  for (float& v : p.input(x)) v = rng.normal();
  for (float& v : p.input(noise)) v = rng.normal();
  for (float& v : p.input(cond)) v = rng.uniform(-1, 1);
  for (float& v : p.input(t)) v = static_cast<float>(rng.below(100));
}

// Profiles `runs` more runs of the program and prints each op's ms/run and share on stderr.
inline void print_op_profile(graph::Program& p, const graph::Parallel& par, int runs = 3) {
  p.set_profiling(true);
  for (int s = 0; s < runs; ++s) p.run(par);
  p.set_profiling(false);
  double total = 0;
  for (const auto& t : p.op_times()) total += t.seconds;
  for (const auto& t : p.op_times())
    fmt::print(stderr, "{:>22} {:8.2f} ms/run {:5.1f}%\n", t.op, 1000.0 * t.seconds / runs, 100.0 * t.seconds / total);
}

// The JSON fields after the model's own: timings, samples/s, memory plan and the last loss.
inline std::string step_json_fields(const StepTimes& t, int batch, int threads, std::int64_t params,
                                    const graph::Program& p, float loss) {
  return fmt::format("\"batch\": {}, \"threads\": {}, \"params\": {}, \"ms_median\": {:.2f}, \"ms_min\": {:.2f}, "
                     "\"ms_max\": {:.2f}, \"samples_per_s\": {:.1f}, \"arena_bytes\": {}, \"naive_bytes\": {}, "
                     "\"loss\": {:.4f}",
                     batch, threads, params, t.median_ms, t.min_ms, t.max_ms, 1000.0 * batch / t.median_ms,
                     p.plan().arena_bytes(), p.plan().naive_bytes(), loss);
}

}  // namespace loom::bench
