#include "runtime/train/trainer.h"

#include <spdlog/spdlog.h>

#include <chrono>
#include <fstream>
#include <numeric>
#include <sstream>

#include "common/atomic_file.h"
#include "common/error.h"
#include "graph/checkpoint.h"
#include "graph/program.h"
#include "graph/rng.h"
#include "ops/ops.h"
#include "runtime/tbb_parallel.h"
#include "runtime/threads.h"
#include "runtime/windows.h"

namespace loom::runtime {

namespace fs = std::filesystem;

TrainingData pusht_training_data(const envs::Dataset& ds, bool images) {
  TrainingData d;
  d.obs_dim      = 20;
  d.action_dim   = 2;
  d.episode_ends = ds.episode_ends();
  const auto kp  = ds.concat("obs/keypoint");
  const auto st  = ds.concat("obs/state");
  const auto act = ds.concat("actions");
  kp.expect(envs::DType::f32, {9, 2}, "obs/keypoint");
  st.expect(envs::DType::f32, {5}, "obs/state");
  act.expect(envs::DType::f32, {2}, "actions");
  const auto rows = static_cast<std::size_t>(d.rows());
  d.obs.resize(rows * 20);
  d.agent_pos.resize(rows * 2);
  for (std::size_t r = 0; r < rows; ++r) {
    for (int k = 0; k < 18; ++k) d.obs[r * 20 + static_cast<std::size_t>(k)] = kp.f32()[r * 18 + static_cast<std::size_t>(k)];
    d.obs[r * 20 + 18] = d.agent_pos[r * 2 + 0] = st.f32()[r * 5 + 0];
    d.obs[r * 20 + 19] = d.agent_pos[r * 2 + 1] = st.f32()[r * 5 + 1];
  }
  d.actions.assign(act.f32().begin(), act.f32().end());
  if (images) {
    const auto img = ds.concat("obs/img");
    img.expect(envs::DType::u8, {96, 96, 3}, "obs/img");
    d.image_size = 96;
    d.images.assign(img.u8().begin(), img.u8().end());
  }
  return d;
}

PolicyNormalizers fit_normalizers(const TrainingData& data) {
  PolicyNormalizers n{models::FieldNormalizer::fit_limits(data.obs, data.obs_dim),
                      models::FieldNormalizer::fit_limits(data.actions, data.action_dim), std::nullopt};
  if (!data.agent_pos.empty()) n.agent_pos = models::FieldNormalizer::fit_limits(data.agent_pos, 2);
  return n;
}

nlohmann::json PolicyNormalizers::to_json() const {
  nlohmann::json j = {{"obs", obs.to_json()}, {"action", action.to_json()}};
  if (agent_pos) j["agent_pos"] = agent_pos->to_json();
  return j;
}

PolicyNormalizers PolicyNormalizers::from_json(const nlohmann::json& j, const std::string& what) {
  if (!j.contains("obs") || !j.contains("action")) fail("{}: normalizer needs 'obs' and 'action'", what);
  PolicyNormalizers n{models::FieldNormalizer::from_json(j["obs"], what + ".obs"),
                      models::FieldNormalizer::from_json(j["action"], what + ".action"), std::nullopt};
  if (j.contains("agent_pos")) n.agent_pos = models::FieldNormalizer::from_json(j["agent_pos"], what + ".agent_pos");
  return n;
}

FieldNormalizers PolicyNormalizers::fields() const {
  FieldNormalizers f{{"state", obs}};
  if (agent_pos) f.emplace("agent_pos", *agent_pos);
  return f;
}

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

// The permutation of window indices for one epoch (Fisher-Yates on a seeded stream).
std::vector<std::uint32_t> epoch_order(std::size_t n, std::uint64_t seed, std::int64_t epoch) {
  std::vector<std::uint32_t> order(n);
  std::iota(order.begin(), order.end(), 0u);
  graph::Rng rng = graph::Rng(seed).split("shuffle").split(static_cast<std::uint64_t>(epoch));
  for (std::size_t i = n; i > 1; --i) std::swap(order[i - 1], order[rng.below(static_cast<std::uint32_t>(i))]);
  return order;
}

// Drops metrics lines past `step` (a resumed run rewrites them identically).
void truncate_metrics(const fs::path& path, std::int64_t step) {
  if (!fs::exists(path)) return;
  std::ifstream     in(path);
  std::stringstream kept;
  std::string       line;
  while (std::getline(in, line)) {
    try {
      if (nlohmann::json::parse(line).at("step").get<std::int64_t>() <= step) kept << line << "\n";
    } catch (const std::exception&) {
      // a line cut by a kill: dropped
    }
  }
  write_file_atomically(path, kept.str());
}

}  // namespace

TrainResult train_policy(const models::PolicyConfig& policy, const TrainConfig& tc, const TrainingData& data,
                         const fs::path& run_dir, bool resume,
                         const std::function<void(const TrainProgress&)>& on_progress) {
  LOOM_CHECK(data.obs_dim == policy.obs_dim && data.action_dim == policy.action_dim,
             "training data has obs {} / action {} dims, policy wants {} / {}", data.obs_dim, data.action_dim,
             policy.obs_dim, policy.action_dim);
  if (policy.uses_images() && data.images.empty())
    fail("the {} regime trains on images, but the training data has none (load obs/img)", policy.regime);
  fs::create_directories(run_dir);
  const int threads = tc.threads > 0 ? tc.threads : max_threads();
  const TbbParallel par(threads);

  // Data: windows and normalizers (limits fitted on the training demonstrations).
  const WindowConfig wc{.horizon = policy.horizon, .pad_before = policy.n_obs_steps - 1,
                        .pad_after = policy.n_action_steps - 1};
  const auto windows = make_windows(data.episode_ends, wc);
  if (windows.size() < static_cast<std::size_t>(tc.batch_size))
    fail("only {} training windows for batch size {}: use fewer --batch or more demonstrations", windows.size(),
         tc.batch_size);
  const PolicyNormalizers norm = data.normalizers ? *data.normalizers : fit_normalizers(data);
  std::vector<float>      act_n(data.actions.size());
  norm.action.normalize(data.actions, act_n);

  // Graph: observation encoder + denoiser + MSE + gradients.
  const std::int64_t   b = tc.batch_size;
  graph::Graph         g;
  const auto           enc    = models::build_obs_encoder(g, policy, b);
  const auto           den    = models::build_denoiser(g, policy, b, enc.cond, /*training=*/true);
  const ObsFeeder      feeder(policy, enc, norm.fields());
  const ObsRows        obs_src = data.obs_rows();
  const graph::Tensor  target = g.input("target_noise", {b, policy.horizon, policy.action_dim});
  const graph::Tensor  loss   = ops::mse_loss(den.eps_hat, target);
  const auto           params = g.params();
  const auto           grads  = ops::gradients(loss, params);
  graph::ParamStore    ps;
  ps.init_from(g, graph::Rng(tc.seed).split("init").next_u64());
  std::vector<graph::Tensor> outs{loss};
  outs.insert(outs.end(), grads.begin(), grads.end());
  graph::Program prog(g, outs, ps, {.workers = threads});
  graph::AdamW   opt(ps, {.lr = tc.lr, .beta1 = tc.beta1, .beta2 = tc.beta2, .weight_decay = tc.weight_decay});
  for (const auto& [name, wd] : weight_decay_groups(g, policy, tc)) opt.set_weight_decay(name, wd);
  graph::Ema     ema(ps);

  const nlohmann::json run_config = {{"policy", policy.to_json()}, {"train", tc.to_json()},
                                     {"normalizer", norm.to_json()}, {"windows", windows.size()},
                                     {"episodes", data.episode_ends.size()}, {"parameters", ps.numel()}};
  const fs::path ckpt_path = run_dir / "checkpoint.safetensors";
  const fs::path metrics   = run_dir / "metrics.jsonl";
  std::int64_t   step      = 0;
  if (resume && fs::exists(ckpt_path)) {
    graph::Checkpoint ck{.params = &ps, .opt = &opt, .ema = tc.ema ? &ema : nullptr};
    load_checkpoint(ckpt_path, ck);
    const auto saved = nlohmann::json::parse(ck.config);
    // Compared after a parse, so a checkpoint written before a config field existed (its default) resumes.
    const auto what = ckpt_path.string();
    if (models::PolicyConfig::from_json(saved.at("policy"), what).to_json() != run_config.at("policy") ||
        TrainConfig::from_json(saved.at("train"), what).to_json() != run_config.at("train") ||
        saved.at("normalizer") != run_config.at("normalizer"))
      fail("{}: its policy/train config or normalizer differs from this run's; resume needs the same config and data",
           ckpt_path.string());
    step = ck.step;
    truncate_metrics(metrics, step);
    spdlog::info("resuming {} at step {}", run_dir.string(), step);
  } else {
    std::error_code ec;
    fs::remove(metrics, ec);
  }
  write_file_atomically(run_dir / "config.json", run_config.dump(2) + "\n");

  auto save = [&](std::int64_t s, const fs::path& path) {
    graph::Checkpoint ck{.params = &ps, .opt = &opt, .ema = tc.ema ? &ema : nullptr, .step = s,
                         .config = run_config.dump()};
    save_checkpoint(path, ck);
  };

  const models::NoiseScheduler sched(policy.scheduler);
  const std::size_t steps_per_epoch = windows.size() / static_cast<std::size_t>(b);  // drop_last
  const std::size_t act_row    = static_cast<std::size_t>(data.action_dim);
  const std::size_t sample_act = static_cast<std::size_t>(policy.horizon) * act_row;
  const std::size_t to         = static_cast<std::size_t>(policy.n_obs_steps);
  std::vector<float> x0(sample_act * static_cast<std::size_t>(b)), noise(x0.size());
  std::vector<std::int64_t> obs_rows(static_cast<std::size_t>(b) * to);  // [B, To] data rows
  std::vector<int>           t(static_cast<std::size_t>(b));
  std::vector<std::uint32_t> order;
  std::int64_t               order_epoch = -1;
  std::ofstream              log(metrics, std::ios::app);
  if (step > 0) log << nlohmann::json{{"step", step}, {"resumed_from", step}}.dump() << "\n" << std::flush;
  double best_score = best_eval_score(metrics);  // the kept evals' best (a resume dropped later ones)
  double                     loss_sum = 0.0;
  int                        loss_n   = 0;
  auto                       t0       = std::chrono::steady_clock::now();
  std::int64_t               t0_step  = step;
  TrainResult                result;

  for (; step < tc.steps; ++step) {
    const auto epoch = static_cast<std::int64_t>(static_cast<std::size_t>(step) / steps_per_epoch);
    if (epoch != order_epoch) {
      order       = epoch_order(windows.size(), tc.seed, epoch);
      order_epoch = epoch;
    }
    const std::size_t first = (static_cast<std::size_t>(step) % steps_per_epoch) * static_cast<std::size_t>(b);
    graph::Rng rng = graph::Rng(tc.seed).split("batch").split(static_cast<std::uint64_t>(step));
    for (std::size_t i = 0; i < static_cast<std::size_t>(b); ++i) {
      const Window& w = windows[order[first + i]];
      for (std::size_t k = 0; k < to; ++k) obs_rows[i * to + k] = window_row(w, static_cast<int>(k));
      gather_window(w, policy.horizon, act_n, act_row, std::span(x0).subspan(i * sample_act, sample_act));
      t[i] = static_cast<int>(rng.below(static_cast<std::uint32_t>(sched.num_train_timesteps())));
    }
    // Crops and modality dropout from their own stream, so adding a regime leaves the others' draws alone.
    graph::Rng obs_rng = graph::Rng(tc.seed).split("obs").split(static_cast<std::uint64_t>(step));
    feeder.fill(prog, obs_src, obs_rows, /*training=*/true, &obs_rng);
    if (den.dropout_seed.valid())  // the transformer's dropout masks, a stream of their own
      ops::set_dropout_seed(prog.input(den.dropout_seed),
                            graph::Rng(tc.seed).split("dropout").split(static_cast<std::uint64_t>(step)).next_u64());
    for (float& v : noise) v = rng.normal();
    sched.add_noise(x0, noise, t, prog.input(den.noisy));
    std::copy(noise.begin(), noise.end(), prog.input(target).begin());
    auto ts = prog.input(den.timestep);
    for (std::size_t i = 0; i < t.size(); ++i) ts[i] = static_cast<float>(t[i]);

    prog.run(par);
    const float l = prog.value(loss)[0];
    if (!std::isfinite(l)) fail("training diverged: loss is {} at step {}", l, step);
    std::vector<std::span<const float>> gs;
    for (const auto& gt : grads) gs.push_back(prog.value(gt));
    const double lr = tc.lr * graph::cosine_lr_factor(step, tc.warmup_steps, tc.steps);
    opt.step(gs, par, lr);
    if (tc.ema) ema.update(ps, par);
    loss_sum += l;
    ++loss_n;
    result.last_loss = l;

    const std::int64_t done = step + 1;
    if (done % tc.log_every == 0 || done == tc.steps) {
      const double secs = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
      const TrainProgress p{done, tc.steps, loss_sum / loss_n, lr, static_cast<double>(done - t0_step) / secs};
      log << nlohmann::json{{"step", done}, {"epoch", epoch}, {"loss", p.loss}, {"lr", lr}, {"steps_per_s", p.steps_per_s}}.dump()
          << "\n" << std::flush;
      if (on_progress) on_progress(p);
      loss_sum = 0.0;
      loss_n   = 0;
    }
    // Eval point before the regular checkpoint: a kill in between redoes the eval after resume.
    if (tc.eval.every > 0 && (done % tc.eval.every == 0 || done == tc.steps)) {
      const auto e0 = std::chrono::steady_clock::now();
      fs::create_directories(run_dir / "checkpoints");
      save(done, eval_checkpoint_path(run_dir, done));
      log << run_eval_point(run_dir, done, tc.eval, threads, best_score).dump() << "\n" << std::flush;
      t0 += std::chrono::steady_clock::now() - e0;  // steps/s counts training only
    }
    if (done % tc.checkpoint_every == 0 || done == tc.steps) save(done, ckpt_path);
  }
  result.steps      = step;
  result.checkpoint = ckpt_path;
  return result;
}

}  // namespace loom::runtime
