// Benchmark (not a test): forward + backward of the ResNet-18-GN image encoder on a batch of
// images (the image policy's encoder share of a training step: all parameter gradients, no
// input gradient, MSE against a fixed target), plus conv2d's achieved GFLOP/s.
//   loom_bench_resnet [--images 128] [--size 84] [--width 64] [--pool softmax|avg]
//                     [--threads 2] [--steps 5] [--forward-only 0|1]
// Prints a per-op profile on stderr and one JSON line: ms per run (median, min, max), images/s,
// conv FLOPs per run (2 x MACs of forward, dx and dw convs), their rate over the conv ops' time, and
// the process CPU time per run.
#include <fmt/format.h>
#include <sys/resource.h>

#include <algorithm>
#include <chrono>
#include <string>
#include <vector>

#include "graph/program.h"
#include "common/rng.h"
#include "models/vision/resnet18_gn.h"
#include "ops/ops.h"
#include "runtime/tbb_parallel.h"

using namespace loom;

namespace {

// 2 x MACs of one conv2d-family node: output elements x (Ci x KH x KW) for conv2d, and the same
// count for its adjoints (each is the same product reordered)
double conv_flops(const graph::Graph& g, const graph::Node& n) {
  const std::string op = n.op_name();
  if (op == "conv2d") {
    const graph::Shape& w = g.node(n.inputs[1]).shape;
    return 2.0 * static_cast<double>(n.shape.numel()) * static_cast<double>(w[1] * w[2] * w[3]);
  }
  if (op == "conv2d_dx") {
    const graph::Shape &dy = g.node(n.inputs[0]).shape, &w = g.node(n.inputs[1]).shape;
    return 2.0 * static_cast<double>(dy.numel()) * static_cast<double>(w[1] * w[2] * w[3]);
  }
  if (op == "conv2d_dw") {
    const graph::Shape& dy = g.node(n.inputs[0]).shape;
    return 2.0 * static_cast<double>(dy.numel()) * static_cast<double>(n.shape[1] * n.shape[2] * n.shape[3]);
  }
  return 0.0;
}

// CPU seconds this process has used (user + system): on a shared machine, CPU time per run is a
// steadier measure than wall time (it excludes time other processes held the cores)
double cpu_seconds() {
  rusage u{};
  getrusage(RUSAGE_SELF, &u);
  return static_cast<double>(u.ru_utime.tv_sec + u.ru_stime.tv_sec) + 1e-6 * static_cast<double>(u.ru_utime.tv_usec + u.ru_stime.tv_usec);
}

}  // namespace

int main(int argc, char** argv) {
  models::ResNet18GnConfig cfg = models::resnet18_gn_pusht();
  int  images = 128, threads = 2, steps = 5;
  bool forward_only = false;
  for (int i = 1; i + 1 < argc; i += 2) {
    const std::string k = argv[i], v = argv[i + 1];
    if (k == "--images") images = std::stoi(v);
    else if (k == "--size") cfg.image_h = cfg.image_w = std::stoi(v);
    else if (k == "--width") cfg.width = std::stoi(v);
    else if (k == "--pool" && v == "avg") cfg = [&] { auto c = models::resnet18_gn_peer(); c.width = cfg.width, c.image_h = cfg.image_h, c.image_w = cfg.image_w; return c; }();
    else if (k == "--pool" && v == "softmax") {}
    else if (k == "--threads") threads = std::stoi(v);
    else if (k == "--steps") steps = std::stoi(v);
    else if (k == "--forward-only") forward_only = v == "1";
    else { fmt::print(stderr, "unknown flag {} {}\n", k, v); return 2; }
  }

  graph::Graph        g;
  const graph::Tensor image = g.input("image", {images, 3, cfg.image_h, cfg.image_w});
  const graph::Tensor y     = models::resnet18_gn(graph::Scope(g) / "obs_nets" / "image", image, cfg);
  const graph::Tensor target = g.input("target", y.shape());
  const graph::Tensor loss   = ops::mse_loss(y, target);
  std::vector<graph::Tensor> outs{loss};
  if (!forward_only) {
    const auto grads = ops::gradients(loss, g.params());
    outs.insert(outs.end(), grads.begin(), grads.end());
  }
  graph::ParamStore ps;
  ps.init_from(g, 1);
  runtime::TbbParallel par(threads);
  graph::Program       p(g, outs, ps, {.workers = threads});
  Rng                  rng(2);
  for (float& v : p.input(image)) v = rng.uniform(-1, 1);
  for (float& v : p.input(target)) v = rng.normal();

  double flops = 0.0;
  for (int id = 0; id < g.size(); ++id) flops += conv_flops(g, g.node(id));

  std::vector<double> ms;
  double              cpu = 0.0;
  for (int s = 0; s < steps + 1; ++s) {
    const double c0 = cpu_seconds();
    const auto   t0 = std::chrono::steady_clock::now();
    p.run(par);
    const auto t1 = std::chrono::steady_clock::now();
    if (s >= 1) {
      ms.push_back(std::chrono::duration<double, std::milli>(t1 - t0).count());
      cpu += cpu_seconds() - c0;
    }
  }
  p.set_profiling(true);
  const int prof_runs = 2;
  for (int s = 0; s < prof_runs; ++s) p.run(par);
  double total = 0, conv_s = 0;
  for (const auto& t : p.op_times()) {
    total += t.seconds;
    if (t.op.rfind("conv2d", 0) == 0) conv_s += t.seconds;
  }
  for (const auto& t : p.op_times())
    fmt::print(stderr, "{:>26} {:9.2f} ms/run {:5.1f}%\n", t.op, 1000.0 * t.seconds / prof_runs, 100.0 * t.seconds / total);
  std::sort(ms.begin(), ms.end());
  const double med = ms[ms.size() / 2];
  fmt::print("{{\"images\": {}, \"size\": {}, \"width\": {}, \"threads\": {}, \"forward_only\": {}, \"params\": {}, "
             "\"ms_median\": {:.1f}, \"ms_min\": {:.1f}, \"ms_max\": {:.1f}, \"images_per_s\": {:.1f}, \"conv_gflop\": {:.2f}, "
             "\"conv_gflops_per_s\": {:.1f}, \"conv_share\": {:.3f}, \"cpu_ms_per_run\": {:.1f}, \"arena_bytes\": {}}}\n",
             images, cfg.image_h, cfg.width, threads, forward_only, g.param_count(), med, ms.front(), ms.back(),
             1000.0 * images / med, flops / 1e9, flops / 1e9 / (conv_s / prof_runs), conv_s / total, 1000.0 * cpu / steps, p.plan().arena_bytes());
  return 0;
}
