// `loom profile model --model unet-small|unet-paper|unet-image-small|image-small|image-paper --batch B`:
// where a model's CPU time goes and how fast it runs, as Markdown tables on stdout.
//
// - training step (forward, MSE on the noise, backward, AdamW; inputs already in memory, as the
//   PyTorch peer times it): ms/step median over --steps, samples/s, achieved GFLOP/s;
// - per op: time per step and share (the executor's profiler, op_table.h names), FLOPs per step
//   counted from shapes (2 x MACs of matmul and the conv1d / conv2d families; like the peer, norms and
//   elementwise ops are not counted) and GFLOP/s;
// - SGEMM peak of this machine as loom calls it (the matmul op, 1024^3, on T threads, best run),
//   and the training step's GFLOP/s as a share of it;
// - memory: the training program's planned arena against the naive sum of its buffers, and the
//   process's peak RSS after training;
// - sampling latency: DDPM (--ddpm-steps, 100) and DDIM (--ddim-steps, 10) full denoising loops
//   for each --sample-batches (1, 56): ms per call and per sample.
// Models (the peer's configurations, ../shared/peers/torch/dp_bench.py): step embedding 128,
// kernel 5, GroupNorm 8, FiLM scale+bias, horizon 16, action dim 2; unet-small 64/128/256 and
// unet-paper 256/512/1024 with the 10-d state condition; unet-image-small the small U-Net with the
// image model's 1028-d condition (the encoder itself is not part of this profile); image-small /
// image-paper the whole image model as the peer trains it: ResNet-18-GN (width 64, global average
// pooling to 512, no Linear) on the 2 observation steps' 3x84x84 crops, each step's features with
// the 2-d agent position -> the 1028-d condition of the small / paper U-Net. Sampling runs the
// encoder once per call, then the denoising loop, as the peer does; loom's loop is the one
// runtime::PolicyRunner runs, with the FiLM terms split off the trunk (profile_sampling).
#include <spdlog/spdlog.h>
#include <sys/resource.h>

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <memory>
#include <string>
#include <vector>

#include "common/error.h"
#include "graph/optim.h"
#include "graph/program.h"
#include "graph/rng.h"
#include "models/diffusion/noise_scheduler.h"
#include "models/vision/resnet18_gn.h"
#include "models/zoo.h"
#include "ops/ops.h"
#include "runtime/tbb_parallel.h"
#include "runtime/train/train_step.h"
#include "runtime/threads.h"
#include "tools/command.h"

namespace loom::tools {

namespace {

struct ProfileModelOptions {
  std::string      model = "unet-small";
  int              batch = 64;
  int              steps = 5;  // timed training steps (after 2 warm-ups)
  std::vector<int> sample_batches{1, 56};
  int              ddpm_steps = 100;
  int              ddim_steps = 10;
  std::vector<int> down_dims;  // overrides the model's (tests use tiny ones)
};

constexpr int kObsSteps = 2;  // the peer's observation steps (images per sample)

bool has_encoder(const ProfileModelOptions& o) { return o.model == "image-small" || o.model == "image-paper"; }

models::CondUnet1dConfig model_config(const ProfileModelOptions& o) {
  models::CondUnet1dConfig c;
  c.step_embed_dim  = 128;
  c.global_cond_dim = o.model == "unet-image-small" || has_encoder(o) ? kObsSteps * (512 + 2) : kObsSteps * 5;
  c.down_dims       = o.model == "unet-paper" || o.model == "image-paper" ? std::vector<int>{256, 512, 1024}
                                                                          : std::vector<int>{64, 128, 256};
  if (!o.down_dims.empty()) c.down_dims = o.down_dims;
  return c;
}

// The profiled model in one graph: the U-Net's noisy sample x, timestep t and output eps, and the
// inputs filled with U(-1, 1) (the condition, or the images and agent positions of the encoder).
struct ModelGraph {
  graph::Tensor              x, t, eps;
  std::vector<graph::Tensor> uniform_inputs;
};

// images [B*To, 3, 84, 84] -> ResNet-18-GN -> [B, To, 512] ++ agent_pos [B, To, 2] -> cond [B, To*514]
graph::Tensor image_condition(graph::Graph& g, std::int64_t batch, std::vector<graph::Tensor>& inputs) {
  const models::ResNet18GnConfig enc = models::resnet18_gn_peer();
  const graph::Tensor images = g.input("images", {batch * kObsSteps, 3, enc.image_h, enc.image_w});
  const graph::Tensor agent  = g.input("agent_pos", {batch, kObsSteps, 2});
  inputs.push_back(images);
  inputs.push_back(agent);
  const graph::Tensor feat = models::resnet18_gn(graph::Scope(g, "obs_encoder"), images, enc);  // [B*To, 512]
  const std::int64_t  f    = models::resnet18_gn_out_dim(enc);
  const graph::Tensor per_step = ops::concat({ops::reshape(feat, {batch, kObsSteps, f}), agent}, 2);
  return ops::reshape(per_step, {batch, kObsSteps * (f + 2)});
}

// the training graph: images -> cond inside the graph for the image models, else cond is an input
ModelGraph build_model(graph::Graph& g, const ProfileModelOptions& o, const models::CondUnet1dConfig& cfg,
                       std::int64_t batch) {
  ModelGraph mg;
  mg.x = g.input("sample", {batch, 16, cfg.input_dim});  // horizon 16
  mg.t = g.input("timestep", {batch});
  graph::Tensor cond;
  if (has_encoder(o)) cond = image_condition(g, batch, mg.uniform_inputs);
  else mg.uniform_inputs.push_back(cond = g.input("global_cond", {batch, cfg.global_cond_dim}));
  mg.eps = models::cond_unet1d(graph::Scope(g), mg.x, mg.t, cond, cfg);
  return mg;
}

using Clock = std::chrono::steady_clock;
double seconds_since(Clock::time_point t0) { return std::chrono::duration<double>(Clock::now() - t0).count(); }

double median(std::vector<double> v) {
  std::sort(v.begin(), v.end());
  return v[v.size() / 2];
}

// 2 x multiply-adds of one node, from its shapes; 0 for ops that are not GEMM-like
double node_flops(const graph::Graph& g, int id) {
  const graph::Node& n  = g.node(id);
  const std::string  op = n.op_name();
  auto               in = [&](int i) -> const graph::Shape& { return g.node(n.inputs[static_cast<std::size_t>(i)]).shape; };
  if (op == "matmul") {  // out [m, n], k from op(a)
    const double k = n.attr<ops::MatmulAttrs>().ta ? in(0)[0] : in(0)[1];
    return 2.0 * static_cast<double>(n.shape.numel()) * k;
  }
  if (op == "conv1d") return 2.0 * static_cast<double>(n.shape.numel()) * in(1)[1] * in(1)[2];      // [B,Co,To] x Ci*K
  if (op == "conv1d_dx") return 2.0 * static_cast<double>(in(0).numel()) * in(1)[1] * in(1)[2];     // dy [B,Co,To] x Ci*K
  if (op == "conv1d_dw") return 2.0 * static_cast<double>(in(0).numel()) * n.shape[1] * n.shape[2];  // dy x Ci*K
  if (op == "conv2d") return 2.0 * static_cast<double>(n.shape.numel()) * in(1)[1] * in(1)[2] * in(1)[3];  // y x Ci*KH*KW
  if (op == "conv2d_dx") return 2.0 * static_cast<double>(in(0).numel()) * in(1)[1] * in(1)[2] * in(1)[3];
  if (op == "conv2d_dw") return 2.0 * static_cast<double>(in(0).numel()) * n.shape[1] * n.shape[2] * n.shape[3];
  return 0.0;
}

double sgemm_peak_gflops(const graph::Parallel& par) {
  constexpr std::int64_t n = 1024;
  graph::Graph           g;
  const graph::Tensor    a = g.input("a", {n, n}), b = g.input("b", {n, n}), c = ops::matmul(a, b);
  graph::ParamStore      ps;
  graph::Program         p(g, {c}, ps, {.workers = par.workers()});
  graph::Rng             rng(5);
  for (float& v : p.input(a)) v = rng.uniform(-1, 1);
  for (float& v : p.input(b)) v = rng.uniform(-1, 1);
  double best = 0;
  for (int r = 0; r < 6; ++r) {
    const auto t0 = Clock::now();
    p.run(par);
    if (r > 0) best = std::max(best, 2.0 * n * n * n / seconds_since(t0) * 1e-9);
  }
  return best;
}

double peak_rss_mib() {
  rusage u{};
  getrusage(RUSAGE_SELF, &u);
  return static_cast<double>(u.ru_maxrss) / 1024.0;  // ru_maxrss is in KiB on Linux
}

void profile_training(const ProfileModelOptions& o, const models::CondUnet1dConfig& cfg, const graph::Parallel& par,
                      double peak) {
  graph::Graph        g;
  const ModelGraph    m     = build_model(g, o, cfg, o.batch);
  const graph::Tensor noise = g.input("noise", m.eps.shape());
  const graph::Tensor loss  = ops::mse_loss(m.eps, noise);
  graph::ParamStore        ps;
  runtime::TrainStepConfig sc;
  sc.workers = par.workers();
  runtime::TrainStep step(g, loss, ps, sc, 1);
  graph::Program&    p = step.program();
  graph::Rng         rng(2);
  for (float& v : p.input(m.x)) v = rng.normal();
  for (float& v : p.input(noise)) v = rng.normal();
  for (const graph::Tensor& in : m.uniform_inputs)
    for (float& v : p.input(in)) v = rng.uniform(-1, 1);
  for (float& v : p.input(m.t)) v = static_cast<float>(rng.below(100));

  std::vector<double> step_s, opt_s;
  for (int s = 0; s < o.steps + 2; ++s) {
    const auto t0 = Clock::now();
    step.forward_backward(par);
    const auto t1 = Clock::now();
    step.apply(par, -1.0);
    if (s >= 2) step_s.push_back(seconds_since(t0)), opt_s.push_back(seconds_since(t1));
  }
  const double med = median(step_s), opt_med = median(opt_s);
  p.set_profiling(true);
  const int prof_runs = std::max(2, std::min(o.steps, 5));
  for (int s = 0; s < prof_runs; ++s) p.run(par);

  double              total_flops = 0;
  std::vector<double> flops_by_op;
  const auto          times = p.op_times();
  flops_by_op.assign(times.size(), 0.0);
  for (int id : p.step_nodes()) {
    const double f = node_flops(g, id);
    total_flops += f;
    for (std::size_t i = 0; i < times.size(); ++i)
      if (times[i].op == g.node(id).op_name()) flops_by_op[i] += f;
  }
  double op_total = 0;
  for (const auto& t : times) op_total += t.seconds / prof_runs;
  const double graph_s = op_total + opt_med;  // profiled ops + optimizer, per step

  std::printf("## Training step: %s, batch %d, %d threads\n\n", o.model.c_str(), o.batch, par.workers());
  std::printf("| model | params | batch | threads | ms/step (median of %d) | samples/s | GFLOP/step | GFLOP/s | "
              "SGEMM peak GFLOP/s | share of peak |\n|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|\n", o.steps);
  const double gflops = total_flops * 1e-9 / med;
  std::printf("| %s | %lld | %d | %d | %.2f | %.1f | %.3f | %.1f | %.1f | %.1f%% |\n\n", o.model.c_str(),
              static_cast<long long>(g.param_count()), o.batch, par.workers(), 1e3 * med, o.batch / med,
              total_flops * 1e-9, gflops, peak, 100.0 * gflops / peak);
  std::printf("### Per op (profiled over %d steps)\n\n| op | ms/step | share | GFLOP/step | GFLOP/s |\n"
              "|---|---:|---:|---:|---:|\n", prof_runs);
  for (std::size_t i = 0; i < times.size(); ++i) {
    const double s = times[i].seconds / prof_runs;
    std::printf("| %s | %.3f | %.1f%% | %.3f | %s |\n", times[i].op.c_str(), 1e3 * s, 100.0 * s / graph_s,
                flops_by_op[i] * 1e-9, flops_by_op[i] > 0 ? fmt::format("{:.1f}", flops_by_op[i] * 1e-9 / s).c_str() : "-");
  }
  std::printf("| adamw (optimizer step) | %.3f | %.1f%% | - | - |\n\n", 1e3 * opt_med, 100.0 * opt_med / graph_s);
  std::printf("### Memory\n\n| planned arena MiB | naive sum MiB | reuse | parameters MiB | peak RSS MiB (after training) |\n"
              "|---:|---:|---:|---:|---:|\n| %.1f | %.1f | %.1fx | %.1f | %.1f |\n\n",
              p.plan().arena_bytes() / 1048576.0, p.plan().naive_bytes() / 1048576.0,
              static_cast<double>(p.plan().naive_bytes()) / static_cast<double>(p.plan().arena_bytes()),
              4.0 * static_cast<double>(g.param_count()) / 1048576.0, peak_rss_mib());
  std::fflush(stdout);
}

// The sampling loop as runtime::PolicyRunner runs it (models/cond_unet1d.h, "split for sampling"):
// the FiLM step terms of every timestep once, before timing (the runner does it once per policy);
// per call the observation program (the image encoder, or the state condition) with the FiLM
// observation terms on top; per denoising step the trunk on their sum.
void profile_sampling(const ProfileModelOptions& o, const models::CondUnet1dConfig& cfg, const graph::Parallel& par) {
  const models::NoiseScheduler sched;
  const std::int64_t           fw = models::film_width(cfg);
  std::printf("## Sampling latency: %s, %d threads\n\n| sampler | steps | batch | ms/call | ms/sample |\n"
              "|---|---:|---:|---:|---:|\n", o.model.c_str(), par.workers());
  std::string sampling_ops;
  // step terms [num_train_timesteps, W]: the same for every batch size
  std::vector<float> step_film;
  double             step_film_ms = 0;
  {
    const auto t0 = Clock::now();
    step_film = models::step_film_table(
        cfg, sched.num_train_timesteps(), [](graph::ParamStore& ps, graph::Graph& g) { ps.init_from(g, 1); }, par);
    step_film_ms = 1e3 * seconds_since(t0);
  }
  for (int b : o.sample_batches) {
    graph::Graph        g;
    const graph::Tensor x = g.input("sample", {b, 16, cfg.input_dim}), film = g.input("film", {b, fw});  // horizon 16
    const graph::Tensor eps = models::cond_unet1d_trunk(graph::Scope(g), x, film, cfg);
    graph::ParamStore   ps;
    ps.init_from(g, 1);
    graph::Program      p(g, {eps}, ps, {.workers = par.workers(), .frozen_params = true});
    graph::Rng          rng(4);
    // per call: images -> the encoder -> cond (image models), or cond as an input; -> observation terms
    graph::Graph               og;
    std::vector<graph::Tensor> obs_inputs;
    graph::Tensor              cond;
    if (has_encoder(o)) cond = image_condition(og, b, obs_inputs);
    else obs_inputs.push_back(cond = og.input("global_cond", {b, cfg.global_cond_dim}));
    const graph::Tensor obs_film = models::cond_unet1d_obs_film(graph::Scope(og), cond, cfg);
    graph::ParamStore   ops_store;
    ops_store.init_from(og, 1);
    graph::Program obs(og, {obs_film}, ops_store, {.workers = par.workers(), .frozen_params = true});
    for (const graph::Tensor& in : obs_inputs)
      for (float& v : obs.input(in)) v = rng.uniform(-1, 1);
    const std::size_t  n = static_cast<std::size_t>(x.numel());
    std::vector<float> cur(n), next(n), noise(n), call_film(static_cast<std::size_t>(b * fw));
    for (const auto& [name, steps] : {std::pair<std::string, int>{"DDPM", o.ddpm_steps}, {"DDIM", o.ddim_steps}}) {
      const std::vector<int> ts = sched.inference_timesteps(steps);
      auto                   once = [&] {
        obs.run(par);
        std::copy(obs.value(obs_film).begin(), obs.value(obs_film).end(), call_film.begin());
        for (float& v : cur) v = rng.normal();
        for (int ti : ts) {
          std::copy(cur.begin(), cur.end(), p.input(x).begin());
          models::sum_film(step_film, fw, ti, call_film, p.input(film));
          p.run(par);
          if (name == "DDPM") {
            for (float& v : noise) v = rng.normal();
            sched.ddpm_step(p.value(eps), ti, cur, noise, next, steps);
          } else {
            sched.ddim_step(p.value(eps), ti, cur, next, steps);
          }
          std::swap(cur, next);
        }
      };
      once();  // warm-up
      const auto t0 = Clock::now();
      once();
      const double s = seconds_since(t0);
      std::printf("| %s | %d | %d | %.2f | %.3f |\n", name.c_str(), steps, b, 1e3 * s, 1e3 * s / b);
      std::fflush(stdout);
    }
    if (b == o.sample_batches.back()) {  // where one call's time goes, at the largest batch
      auto table = [&](graph::Program& prog, const std::string& title, const char* per) {
        prog.set_profiling(true);
        constexpr int runs = 5;
        for (int r = 0; r < runs; ++r) prog.run(par);
        prog.set_profiling(false);
        double total = 0;
        for (const auto& t : prog.op_times()) total += t.seconds;
        std::string out = fmt::format("### Per op, {} at batch {} (profiled over {} runs)\n\n| op | ms/{} | share |\n|---|---:|---:|\n",
                                      title, b, runs, per);
        for (const auto& t : prog.op_times())
          out += fmt::format("| {} | {:.3f} | {:.1f}% |\n", t.op, 1e3 * t.seconds / runs, 100.0 * t.seconds / total);
        return out;
      };
      sampling_ops = table(p, "one denoising step (the U-Net's trunk)", "step");
      if (has_encoder(o)) sampling_ops += "\n" + table(obs, "the observation program (encoder and FiLM terms, once per call)", "call");
    }
  }
  std::printf("\nThe FiLM step terms of all %d timesteps, computed once per policy before sampling (graph, compile and run): %.2f ms.\n",
              sched.num_train_timesteps(), step_film_ms);
  std::printf("\n%s\n", sampling_ops.c_str());
}

void run_profile_model(const ProfileModelOptions& o) {
  const models::CondUnet1dConfig cfg = model_config(o);
  runtime::TbbParallel           par(runtime::max_threads());
  const double                   peak = sgemm_peak_gflops(par);
  spdlog::info("profile model {}: SGEMM peak {:.1f} GFLOP/s on {} threads", o.model, peak, par.workers());
  profile_training(o, cfg, par, peak);
  profile_sampling(o, cfg, par);
}

}  // namespace

std::pair<CLI::App*, RunFn> add_profile_model(CLI::App& profile) {
  CLI::App* sub = profile.add_subcommand("model", "Model throughput: training step, per-op profile, sampling latency");
  auto      o   = std::make_shared<ProfileModelOptions>();
  sub->add_option("--model", o->model, "Model (the PyTorch peer's configurations)")
      ->check(CLI::IsMember({"unet-small", "unet-paper", "unet-image-small", "image-small", "image-paper"}))
      ->capture_default_str();
  sub->add_option("--batch", o->batch, "Training batch size")->check(CLI::Range(1, 100000))->capture_default_str();
  sub->add_option("--steps", o->steps, "Timed training steps (after 2 warm-ups)")->check(CLI::Range(1, 100000))->capture_default_str();
  sub->add_option("--sample-batches", o->sample_batches, "Sampling batch sizes, comma-separated")
      ->delimiter(',')
      ->check(CLI::Range(1, 100000))
      ->capture_default_str();
  sub->add_option("--ddpm-steps", o->ddpm_steps, "DDPM denoising steps")->check(CLI::Range(1, 100))->capture_default_str();
  sub->add_option("--ddim-steps", o->ddim_steps, "DDIM denoising steps")->check(CLI::Range(1, 100))->capture_default_str();
  sub->add_option("--down-dims", o->down_dims, "Override the U-Net's channels per level, comma-separated (multiples of 8)")
      ->delimiter(',')
      ->check(CLI::Range(8, 65536));
  return {sub, [o] { run_profile_model(*o); }};
}

}  // namespace loom::tools
