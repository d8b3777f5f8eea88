#include "runtime/eval/policy_runner.h"

#include <algorithm>

#include "common/config.h"
#include "common/error.h"
#include "graph/checkpoint.h"
#include "graph/program.h"
#include "graph/rng.h"
#include "graph/safetensors.h"
#include "runtime/tbb_parallel.h"

namespace loom::runtime {

CheckpointPolicy read_checkpoint_policy(const std::filesystem::path& path, const graph::SafetensorsFile& file) {
  CheckpointPolicy out;
  const auto       md = file.metadata.find("config");
  if (md == file.metadata.end()) fail("{}: not a loom training checkpoint (no 'config' metadata)", path.string());
  const nlohmann::json config = config::parse(md->second, path.string() + ": checkpoint config");
  if (!config.is_object() || !config.contains("policy") || !config.contains("normalizer"))
    fail("{}: checkpoint config lacks 'policy' or 'normalizer'", path.string());
  out.cfg  = models::PolicyConfig::from_json(config["policy"], path.string() + ": policy");
  out.norm = PolicyNormalizers::from_json(config["normalizer"], path.string() + ": normalizer");
  // one entry per action dimension: 1 or 4 entries for 2-D actions would broadcast unseen
  if (out.norm.action.scale.size() != static_cast<std::size_t>(out.cfg.action_dim))
    fail("{}: normalizer 'action' has {} entries, the policy's action_dim is {}", path.string(),
         out.norm.action.scale.size(), out.cfg.action_dim);
  if (config.contains("task")) {
    if (!config["task"].is_string()) fail("{}: checkpoint config's 'task' is not a string", path.string());
    out.task = config["task"].get<std::string>();
  }
  if (config.contains("task_record")) out.task_record = config["task_record"];
  if (file.metadata.count("step")) out.step = graph::checkpoint_counter(path.string(), file.metadata, "step");
  // a run trained with EMA has "ema_updates" metadata and ema.* tensors; one without has neither
  out.has_ema = file.metadata.count("ema_updates") > 0 ||
                std::any_of(file.tensors.begin(), file.tensors.end(),
                            [](const graph::SafeTensor& t) { return t.name.rfind("ema.", 0) == 0; });
  return out;
}

struct PolicyRunner::Impl {
  models::PolicyConfig           cfg;
  PolicyNormalizers              norm;
  std::int64_t                   step = 0;
  std::string                    task;
  nlohmann::json                 task_record;
  int                            batch;
  TbbParallel                    par;
  graph::Graph                   g, g_enc;
  models::DenoiserGraph          den;    // the transformer backbone: the whole denoiser per step
  // The U-Net backbone (models::samples_with_film_split): the trunk per step on the FiLM terms,
  // the step terms of every timestep computed once here, the observation terms once per call
  // by the encoder's program.
  bool                           split_film = false;
  models::DenoiserTrunkGraph     trunk;
  graph::Tensor                  obs_film;    // in g_enc: [B, W]
  std::int64_t                   film_w = 0;  // W
  std::vector<float>             step_film;   // [num_train_timesteps, W]
  std::vector<float>             call_film;   // [B, W] this call's observation terms
  models::ObsEncoderGraph        enc;
  graph::ParamStore              ps, ps_enc;
  std::unique_ptr<graph::Program> prog, prog_enc;
  std::unique_ptr<ObsFeeder>     feeder;
  std::vector<std::int64_t>      rows;
  models::NoiseScheduler         sched;
  std::vector<float>             x, next, noise;

  Impl(const std::filesystem::path& path, int b, int threads, bool use_ema, bool split)
      : batch(b), par(threads), sched(models::NoiseSchedulerConfig{}) {
    LOOM_CHECK(b >= 1, "policy batch must be >= 1, got {}", b);
    const auto file = graph::read_safetensors(path);
    CheckpointPolicy meta = read_checkpoint_policy(path, file);
    cfg                   = std::move(meta.cfg);
    norm                  = std::move(meta.norm);
    step                  = meta.step;
    task                  = meta.task;
    task_record           = meta.task_record;
    sched                 = models::NoiseScheduler(cfg.scheduler);
    const bool with_ema   = use_ema && meta.has_ema;
    auto load = [&](graph::ParamStore& store, graph::Graph& graph) {
      store.init_from(graph, 0);
      for (auto& e : store) {
        // EMA weights for every parameter or for none: never a fallback from a missing EMA tensor to
        // the raw weight, which would mix the two sets unseen
        const std::string        name = with_ema ? "ema." + e.name : e.name;
        const graph::SafeTensor* t    = file.find(name);
        if (t == nullptr)
          fail("{}: missing tensor '{}'{}", path.string(), name,
               with_ema ? " (the checkpoint holds EMA weights, so every parameter needs one)" : "");
        if (t->shape != e.shape)
          fail("{}: tensor '{}' has shape {}, the policy expects {}", path.string(), name, t->shape.str(), e.shape.str());
        std::copy(t->data.begin(), t->data.end(), e.value.data());
      }
    };
    split_film = split && models::samples_with_film_split(cfg);
    enc        = models::build_obs_encoder(g_enc, cfg, b);
    graph::Tensor enc_out = enc.cond;
    if (split_film) enc_out = obs_film = models::cond_unet1d_obs_film(graph::Scope(g_enc), enc.cond, cfg.unet);
    g_enc.mark_output(enc_out);
    load(ps_enc, g_enc);
    // the weights are fixed from here on: kernels may keep what they derive from them
    prog_enc = std::make_unique<graph::Program>(g_enc, std::vector<graph::Tensor>{enc_out}, ps_enc,
                                                graph::CompileOptions{.workers = threads, .frozen_params = true});
    feeder = std::make_unique<ObsFeeder>(cfg, enc, norm.inputs);
    rows.resize(static_cast<std::size_t>(b) * static_cast<std::size_t>(cfg.n_obs_steps));
    for (std::size_t i = 0; i < rows.size(); ++i) rows[i] = static_cast<std::int64_t>(i);

    graph::Tensor eps_hat;
    if (split_film) {
      trunk   = models::build_denoiser_trunk(g, cfg, b);
      eps_hat = trunk.eps_hat;
      film_w  = models::film_width(cfg.unet);
      // the step terms of every training timestep (DDPM and DDIM sample a subset), one batched pass
      step_film = models::step_film_table(cfg.unet, sched.num_train_timesteps(), load, par);
    } else {
      den     = models::build_denoiser(g, cfg, b);
      eps_hat = den.eps_hat;
    }
    g.mark_output(eps_hat);
    load(ps, g);
    prog = std::make_unique<graph::Program>(g, std::vector<graph::Tensor>{eps_hat}, ps,
                                            graph::CompileOptions{.workers = threads, .frozen_params = true});
    const std::size_t n = static_cast<std::size_t>(b) * static_cast<std::size_t>(cfg.horizon * cfg.action_dim);
    x.resize(n);
    next.resize(n);
    noise.resize(n);
  }
};

PolicyRunner::PolicyRunner(const std::filesystem::path& checkpoint, int batch, int threads, bool use_ema, bool split_film)
    : impl_(std::make_unique<Impl>(checkpoint, batch, threads, use_ema, split_film)) {}
PolicyRunner::~PolicyRunner() = default;

const models::PolicyConfig& PolicyRunner::config() const { return impl_->cfg; }
int                         PolicyRunner::batch() const { return impl_->batch; }
std::int64_t                PolicyRunner::train_step() const { return impl_->step; }
const std::string&          PolicyRunner::task_name() const { return impl_->task; }
const nlohmann::json&       PolicyRunner::task_record() const { return impl_->task_record; }
const std::vector<std::string>& PolicyRunner::inputs() const { return impl_->feeder->inference_fields(); }

void PolicyRunner::set_sampler(const std::string& sampler, int steps) {
  auto c = impl_->cfg;
  c.sampler             = sampler;
  c.num_inference_steps = steps;
  impl_->cfg            = models::PolicyConfig::from_json(c.to_json(), "sampler override");
}

void PolicyRunner::act(std::span<const float> obs, std::span<float> actions, std::uint64_t seed, std::uint64_t call) {
  FieldBatch f;
  f.set("state", FieldView::of(obs, {impl_->cfg.obs_dim}));
  act(f, actions, seed, call);
}

void PolicyRunner::act(const FieldBatch& obs, std::span<float> actions, std::uint64_t seed, std::uint64_t call,
                       Part part) {
  Impl&             m  = *impl_;
  const auto&       c  = m.cfg;
  const std::size_t b  = static_cast<std::size_t>(m.batch);
  const std::size_t ad = static_cast<std::size_t>(c.action_dim);
  const std::size_t to = static_cast<std::size_t>(c.n_obs_steps), ta = static_cast<std::size_t>(c.n_action_steps);
  const std::size_t rows = b * to;
  for (const auto& name : m.feeder->inference_fields()) {
    if (!obs.has(name)) fail("act: the policy reads observation field '{}', which was not given", name);
    if (obs.at(name).rows() != static_cast<std::int64_t>(rows))
      fail("act: field '{}' must have [{}, {}] rows, got {}", name, b, to, obs.at(name).rows());
  }
  LOOM_CHECK(actions.size() == b * ta * ad, "act: actions must be [{}, {}, {}]", b, ta, ad);
  // Encoder once per call (centre crops, inference masks), then the condition into the denoiser.
  m.feeder->fill(*m.prog_enc, obs, m.rows, /*training=*/false, nullptr);
  m.prog_enc->run(m.par);
  if (m.split_film) {
    const auto film = m.prog_enc->value(m.obs_film);
    m.call_film.assign(film.begin(), film.end());
  } else {
    const auto cond = m.prog_enc->value(m.enc.cond);
    std::copy(cond.begin(), cond.end(), m.prog->input(m.den.cond).begin());
  }
  const graph::Tensor noisy = m.split_film ? m.trunk.noisy : m.den.noisy;
  const graph::Tensor eps_t = m.split_film ? m.trunk.eps_hat : m.den.eps_hat;

  graph::Rng rng = graph::Rng(seed).split("sample").split(call);
  // The whole batch's draws in sample order, this part's rows kept.
  const std::size_t of = part.of == 0 ? b : part.of;
  LOOM_CHECK(part.first + b <= of, "act: part [{}, {}) outside a batch of {}", part.first, part.first + b, of);
  const std::size_t per = m.x.size() / b, skip_before = part.first * per, skip_after = (of - part.first - b) * per;
  auto draw = [&](std::vector<float>& dst) {
    for (std::size_t i = 0; i < skip_before; ++i) (void)rng.normal();
    for (float& v : dst) v = rng.normal();
    for (std::size_t i = 0; i < skip_after; ++i) (void)rng.normal();
  };
  draw(m.x);
  for (int t : m.sched.inference_timesteps(c.num_inference_steps)) {
    std::copy(m.x.begin(), m.x.end(), m.prog->input(noisy).begin());
    if (m.split_film) models::sum_film(m.step_film, m.film_w, t, m.call_film, m.prog->input(m.trunk.film));
    else
      for (float& v : m.prog->input(m.den.timestep)) v = static_cast<float>(t);
    m.prog->run(m.par);
    const auto eps = m.prog->value(eps_t);
    if (c.sampler == "ddim") {
      m.sched.ddim_step(eps, t, m.x, m.next, c.num_inference_steps);
    } else {
      draw(m.noise);
      m.sched.ddpm_step(eps, t, m.x, m.noise, m.next, c.num_inference_steps);
    }
    m.x.swap(m.next);
  }
  // Unnormalize and keep the executed steps To-1 ... To-1+Ta-1.
  m.norm.action.unnormalize(m.x, m.next);
  const std::size_t h = static_cast<std::size_t>(c.horizon);
  for (std::size_t i = 0; i < b; ++i)
    std::copy_n(m.next.begin() + static_cast<std::ptrdiff_t>((i * h + to - 1) * ad), ta * ad,
                actions.begin() + static_cast<std::ptrdiff_t>(i * ta * ad));
}

}  // namespace loom::runtime
