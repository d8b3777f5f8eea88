#include "runtime/train/trainer.h"

#include <spdlog/spdlog.h>

#include <chrono>
#include <cmath>

#include "common/config.h"
#include "common/error.h"
#include "common/hash.h"
#include "graph/checkpoint.h"
#include "graph/program.h"
#include "graph/rng.h"
#include "ops/ops.h"
#include "runtime/tbb_parallel.h"
#include "runtime/threads.h"
#include "runtime/train/batch_sampler.h"
#include "runtime/train/run_dir.h"
#include "runtime/train/train_step.h"
#include "runtime/data/windows.h"

namespace loom::runtime {

namespace fs = std::filesystem;

std::vector<std::pair<std::string, double>> weight_decay_groups(graph::Graph& g, const models::PolicyConfig& policy,
                                                                const TrainConfig& train) {
  std::vector<std::pair<std::string, double>> out;
  const std::string prefix = models::denoiser_prefix(policy) + ".";
  for (const graph::Tensor& p : g.params()) {
    const std::string& name = p.node().name;
    double             wd   = train.weight_decay;
    if (policy.backbone == "transformer")
      wd = name.rfind(prefix, 0) != 0 ? train.obs_encoder_weight_decay : p.rank() == 2 ? train.weight_decay : 0.0;
    out.emplace_back(name, wd);
  }
  return out;
}

namespace {

// The training data holds every field the regime reads, actions of the policy's width, and as many
// rows as its episodes end at.
void check_data(const models::PolicyConfig& policy, const TrainingData& data) {
  for (const auto& name : training_inputs(policy))
    if (!data.fields.has(name)) fail("the {} regime trains on field '{}', but the training data has none", policy.regime, name);
  const auto& act = data.fields.at("action");
  if (static_cast<int>(act.row_elements()) != policy.action_dim)
    fail("training data has {}-D actions, the policy wants {}", act.row_elements(), policy.action_dim);
  if (data.fields.rows() != data.rows())
    fail("training data has {} rows of fields but its episodes end at row {}", data.fields.rows(), data.rows());
}

// Every rank of a data-parallel run must start from the same step and parameters: a run directory
// that is not on a file system all ranks share shows here, the same on every rank (no rank waits).
void check_ranks_agree(const dist::Communicator& comm, std::int64_t step, const graph::ParamStore& ps,
                       const fs::path& dir) {
  if (!comm.distributed()) return;
  Hasher h;
  for (const auto& e : ps) h.add_bytes(e.value.data(), static_cast<std::size_t>(e.value.size()) * sizeof(float));
  const std::uint64_t mine[2] = {static_cast<std::uint64_t>(step), h.digest()};
  std::vector<std::uint64_t> all(2 * static_cast<std::size_t>(comm.size()));
  comm.all_gather(std::as_bytes(std::span(mine)), std::as_writable_bytes(std::span(all)));
  for (int r = 1; r < comm.size(); ++r)
    if (all[2 * static_cast<std::size_t>(r)] != all[0] || all[2 * static_cast<std::size_t>(r) + 1] != all[1])
      fail("{}: rank {} starts at step {} and rank 0 at step {}{}; every rank must read the same run directory (put "
           "--out on a file system all ranks share)", dir.string(), r, all[2 * static_cast<std::size_t>(r)], all[0],
           all[2 * static_cast<std::size_t>(r)] == all[0] ? " with other parameters" : "");
}

}  // namespace

TrainResult train_policy(const Task& task, const models::PolicyConfig& policy, const TrainConfig& tc,
                         const TrainingData& data, const fs::path& dir, bool resume, const TrainHooks& hooks,
                         const dist::Communicator& comm) {
  check_data(policy, data);
  // Shards: the batch is batch_shards parts of b windows; this rank computes parts [first, first + here).
  const int shards = tc.batch_shards, ranks = comm.size();
  if (shards < 1 || tc.batch_size % shards != 0)
    fail("train.batch_shards = {} does not divide train.batch_size = {}", shards, tc.batch_size);
  if (shards % ranks != 0)
    fail("train.batch_shards = {} does not split over the job's {} ranks: it must be a multiple of the rank count",
         shards, ranks);
  const int  here = shards / ranks, first_shard = comm.rank() * here;
  const bool lead = comm.rank() == 0;  // writes the run directory; every rank holds the same state
  std::optional<RunDir> run;
  if (lead) run.emplace(dir);
  comm.barrier();  // the lead has cleaned the directory before any rank reads it
  const fs::path    checkpoint_path = run_checkpoint_path(dir);
  const int         threads = tc.threads > 0 ? tc.threads : max_threads();
  const TbbParallel par(threads);

  // Data: windows, the batch sampler and normalizers (limits fitted on the training demonstrations).
  const WindowConfig wc{.horizon = policy.horizon, .pad_before = policy.n_obs_steps - 1,
                        .pad_after = policy.n_action_steps - 1};
  const auto              windows = make_windows(data.episode_ends, wc);
  BatchSampler            sampler(windows.size(), tc.batch_size, tc.seed);
  const PolicyNormalizers norm = data.normalizers ? *data.normalizers : fit_normalizers(data);
  const auto              act_raw = data.fields.f32("action");
  std::vector<float>      act_n(act_raw.size());
  norm.action.normalize(act_raw, act_n);

  // Graph: observation encoder + denoiser + MSE, compiled with its gradients into one step.
  const std::int64_t  b      = tc.batch_size / shards;  // windows per shard: the compiled step's batch
  graph::Graph        g;
  const auto          enc    = models::build_obs_encoder(g, policy, b);
  const auto          den    = models::build_denoiser(g, policy, b, enc.cond, /*training=*/true);
  const ObsFeeder     feeder(policy, enc, norm.inputs);
  const graph::Tensor target = g.input("target_noise", {b, policy.horizon, policy.action_dim});
  const graph::Tensor loss   = ops::mse_loss(den.eps_hat, target);
  graph::ParamStore   ps;
  TrainStepConfig     sc;
  sc.adamw        = {.lr = tc.lr, .beta1 = tc.beta1, .beta2 = tc.beta2, .weight_decay = tc.weight_decay};
  sc.weight_decay = weight_decay_groups(g, policy, tc);
  sc.workers      = threads;
  TrainStep       step(g, loss, ps, sc, graph::Rng(tc.seed).split("init").next_u64());
  graph::Program& prog = step.program();
  graph::Ema      ema(ps);

  nlohmann::json run_config = {{"task", task.name}, {"policy", policy.to_json()}, {"train", tc.to_json()},
                               {"normalizer", norm.to_json()}, {"windows", windows.size()},
                               {"episodes", data.episode_ends.size()}, {"parameters", ps.numel()}};
  if (!task.record.is_null()) run_config["task_record"] = task.record;  // rebuilds the task at evaluation
  graph::Checkpoint ck{.params = &ps, .opt = &step.optimizer(), .ema = tc.ema ? &ema : nullptr};
  std::int64_t      s = 0;
  if (resume && fs::exists(checkpoint_path)) {
    load_checkpoint(checkpoint_path, ck);
    const auto what  = checkpoint_path.string();
    const auto saved = config::parse(ck.config, what + ": config metadata");
    for (const char* key : {"policy", "train", "normalizer"})
      if (!saved.is_object() || !saved.contains(key))
        fail("{}: config metadata lacks '{}' (not a checkpoint of `loom train`?)", what, key);
    if (ck.step > tc.steps)
      fail("{}: checkpoint step {} is past train.steps = {}; resume needs a step in [0, train.steps]", what, ck.step,
           tc.steps);
    // Compared after a parse, so a checkpoint written before a config field existed (its default) resumes.
    if (models::PolicyConfig::from_json(saved.at("policy"), what).to_json() != run_config.at("policy") ||
        TrainConfig::from_json(saved.at("train"), what).to_json() != run_config.at("train") ||
        PolicyNormalizers::from_json(saved.at("normalizer"), what).to_json() != run_config.at("normalizer") ||
        saved.value("task", nlohmann::json("pusht")) != nlohmann::json(task.name) ||
        saved.value("task_record", nlohmann::json()) != task.record)
      fail("{}: its task, policy/train config or normalizer differs from this run's; resume needs the same config and data",
           what);
    s = ck.step;
    if (lead) spdlog::info("resuming {} at step {}", dir.string(), s);
  }
  check_ranks_agree(comm, s, ps, dir);
  if (lead) {
    run->open_metrics(s);
    run->write_config(run_config);
    if (ranks > 1) spdlog::info("data-parallel: {} ranks x {} shard(s) of {} windows", ranks, here, b);
  }
  auto save = [&](std::int64_t at, const fs::path& path) {
    ck.step   = at;
    ck.config = run_config.dump();
    save_checkpoint(path, ck);
  };

  const models::NoiseScheduler sched(policy.scheduler);
  const std::size_t act_row    = static_cast<std::size_t>(policy.action_dim);
  const std::size_t sample_act = static_cast<std::size_t>(policy.horizon) * act_row;
  const std::size_t to         = static_cast<std::size_t>(policy.n_obs_steps);
  // The whole batch's windows and draws (every rank draws them all and reads its shards' part).
  const auto         batch_n = static_cast<std::size_t>(tc.batch_size), shard_n = static_cast<std::size_t>(b);
  std::vector<float> x0(sample_act * batch_n), noise(x0.size());
  std::vector<std::int64_t> obs_rows(batch_n * to);  // [B, To] data rows
  std::vector<int>           t(batch_n);
  // Sharded steps: this rank's shards' gradients, flat in trainable order, then their ordered sum.
  const auto         grads = step.gradients();
  std::size_t        grad_n = 0;
  for (const auto& gr : grads) grad_n += gr.size();
  std::vector<float> shard_grads(shards > 1 ? static_cast<std::size_t>(here) * grad_n : 0), grad_sum(shards > 1 ? grad_n : 0);
  std::vector<float> shard_loss(static_cast<std::size_t>(here)), all_loss(static_cast<std::size_t>(shards));
  // the kept evals' best (a resume dropped later ones)
  double best_score = lead ? best_eval_score(run->metrics_path()) : 0.0;
  double                     loss_sum = 0.0;
  int                        loss_n   = 0;
  auto                       t0       = std::chrono::steady_clock::now();
  const std::int64_t         t0_step  = s;
  TrainResult                result;

  for (; s < tc.steps; ++s) {
    // The batch: windows from the sampler, their actions, diffusion timesteps and noise.
    const auto batch = sampler.batch_at(s);
    graph::Rng rng   = graph::Rng(tc.seed).split("batch").split(static_cast<std::uint64_t>(s));
    for (std::size_t i = 0; i < batch_n; ++i) {
      const Window& w = windows[batch[i]];
      for (std::size_t k = 0; k < to; ++k) obs_rows[i * to + k] = window_row(w, static_cast<int>(k));
      gather_window(w, policy.horizon, act_n, act_row, std::span(x0).subspan(i * sample_act, sample_act));
      t[i] = static_cast<int>(rng.below(static_cast<std::uint32_t>(sched.num_train_timesteps())));
    }
    for (float& v : noise) v = rng.normal();

    // Forward + backward per shard (one pass of the whole batch when unsharded).
    for (int j = 0; j < here; ++j) {
      const std::size_t c = static_cast<std::size_t>(first_shard + j), lo = c * shard_n;
      // Crops and modality dropout from their own stream, so adding a regime leaves the others' draws alone.
      graph::Rng obs_rng = graph::Rng(tc.seed).split("obs").split(static_cast<std::uint64_t>(s));
      feeder.fill(prog, data.fields, obs_rows, /*training=*/true, &obs_rng, {.first = lo, .count = shard_n});
      if (den.dropout_seed.valid())  // the transformer's dropout masks, a stream of their own: the batch's, for this shard
        ops::set_dropout_seed(prog.input(den.dropout_seed),
                              graph::Rng(tc.seed).split("dropout").split(static_cast<std::uint64_t>(s)).next_u64(),
                              static_cast<std::uint32_t>(lo), static_cast<std::uint32_t>(shard_n));
      const auto x0_part = std::span<const float>(x0).subspan(lo * sample_act, shard_n * sample_act);
      const auto noise_part = std::span<const float>(noise).subspan(lo * sample_act, shard_n * sample_act);
      sched.add_noise(x0_part, noise_part, std::span<const int>(t).subspan(lo, shard_n), prog.input(den.noisy));
      std::copy(noise_part.begin(), noise_part.end(), prog.input(target).begin());
      auto ts = prog.input(den.timestep);
      for (std::size_t i = 0; i < shard_n; ++i) ts[i] = static_cast<float>(t[lo + i]);
      shard_loss[static_cast<std::size_t>(j)] = step.forward_backward(par);
      if (shards > 1) {
        float* out = shard_grads.data() + static_cast<std::size_t>(j) * grad_n;
        for (const auto& gr : grads) out = std::copy(gr.begin(), gr.end(), out);
      }
    }
    float l = shard_loss[0];
    if (shards > 1) {  // the mean over shards of gradients and losses, summed in shard order
      comm.ordered_sum(shard_grads, here, grad_sum);
      const float* in = grad_sum.data();
      for (const auto& gr : grads)
        for (float& v : gr) v = *in++ / static_cast<float>(shards);
      comm.all_gather(std::as_bytes(std::span(shard_loss)), std::as_writable_bytes(std::span(all_loss)));
      float sum = 0.0f;
      for (float v : all_loss) sum += v;
      l = sum / static_cast<float>(shards);
    }
    if (!std::isfinite(l)) fail("training diverged: loss is {} at step {}", l, s);
    if (hooks.on_gradients) hooks.on_gradients(step.gradients());
    const double lr = tc.lr * graph::cosine_lr_factor(s, tc.warmup_steps, tc.steps);
    step.apply(par, lr);
    if (tc.ema) ema.update(ps, par);
    loss_sum += l;
    ++loss_n;
    result.last_loss = l;

    const std::int64_t done = s + 1;
    if (lead && (done % tc.log_every == 0 || done == tc.steps)) {
      const double secs = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
      const TrainProgress p{done, tc.steps, loss_sum / loss_n, lr, static_cast<double>(done - t0_step) / secs};
      run->log({{"step", done}, {"epoch", sampler.epoch_of(s)}, {"loss", p.loss}, {"lr", lr}, {"steps_per_s", p.steps_per_s}});
      if (hooks.on_progress) hooks.on_progress(p);
      loss_sum = 0.0;
      loss_n   = 0;
    }
    // Eval point before the regular checkpoint: a kill in between redoes the eval after resume.
    // The lead evaluates while the other ranks wait at the next step's gradient sum.
    if (lead && tc.eval.every > 0 && (done % tc.eval.every == 0 || done == tc.steps)) {
      const auto e0 = std::chrono::steady_clock::now();
      fs::create_directories(dir / "checkpoints");
      save(done, eval_checkpoint_path(dir, done));
      run->log(run_eval_point(task, dir, done, tc.eval, threads, best_score));
      t0 += std::chrono::steady_clock::now() - e0;  // steps/s counts training only
    }
    if (lead && (done % tc.checkpoint_every == 0 || done == tc.steps)) save(done, checkpoint_path);
  }
  comm.barrier();  // every rank returns after the lead's last checkpoint is written
  result.steps      = s;
  result.checkpoint = checkpoint_path;
  return result;
}

}  // namespace loom::runtime
