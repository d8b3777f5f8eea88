// `loom demos --task clothfold`: DMfD's scripted expert (envs/cloth/cloth_expert.h; --expert gentle,
// the default, lifts at half speed, --expert dmfd is the reference) in a batch of
// ClothFold envs stepped in parallel (runtime/env_pool.h), written as a loom HDF5 dataset
// (docs/dataset_format.md), atomically.
//
// Reproducibility: a variation set of V cached initial states is generated from --seed (item i
// from its own seed, cloth_variations.h); demos draw only from its training ids [0, 0.8 V) (the
// evaluation ids [0.8 V, V) stay unseen, SoftGym's split). Demo i's reset seed is derived from
// (--seed, i, attempt), so each demo's content depends only on those: the file is the same at any
// thread count and any --envs. A demo whose episode hits a numerical failure is redone with the
// next attempt's seed (the count is logged and stored in the source JSON).
//
// Per demo (L = horizon rows): actions [L, 8]; obs/key_point [L, 18] and obs/image [L, S, S, 3]
// (with --images S) are the observations *before* each action; rewards, performance and
// normalized_performance [L, 1] are the values *after* it; variation [L, 1] the variation id.
#include <spdlog/spdlog.h>

#include <optional>

#include <memory>
#include <string>
#include <vector>

#include "common/error.h"
#include "common/rng.h"
#include "envs/cloth/cloth_config.h"
#include "envs/cloth/cloth_expert.h"
#include "envs/cloth/cloth_fold.h"
#include "envs/cloth/cloth_variations.h"
#include "envs/dataset/hdf5_dataset.h"
#include "runtime/env_pool.h"
#include "tools/command.h"

namespace loom::tools {

namespace {

struct DemosOptions {
  std::string   task = "clothfold";
  std::string   resolution = "cpu";
  std::string   expert;             // the scripted expert's named config (cloth_expert.h); empty: the config's
  std::string   config;             // --config FILE|PRESET (envs/cloth/cloth_config.h); empty: --resolution's preset
  std::vector<std::string> sets;
  std::optional<int> images;        // image side (px); unset: the config's (presets: 0, none)
  int           episodes = 8, variations = 0, envs = 4, max_attempts = 5, horizon = 0;
  std::uint64_t seed = 0;
  std::string   out;
};

void run_demos(const DemosOptions& o) {
  using namespace envs::cloth;
  LOOM_CHECK(o.task == "clothfold", "--task: only 'clothfold' has a scripted expert, got '{}'", o.task);
  // Default: the fewest variations whose training split (80 %, SoftGym's) holds ceil(D / 8) of them,
  // the seed's 8 demonstrations per training variation (D = 8: 2 variations, 1 for training).
  int V = o.variations;
  if (V == 0) {
    const int train_needed = (o.episodes + 7) / 8;
    for (V = train_needed; V * 8 / 10 < train_needed;) ++V;
  }
  const ClothRunConfig run = resolve_cloth_config(o.config, o.resolution, o.expert, o.sets);
  ClothFoldConfig      cfg = run.env;
  if (o.images) cfg.image_size = *o.images;
  if (o.horizon > 0) cfg.horizon = o.horizon;  // shorter episodes (tests); the expert's phase 4 still starts at step 90
  spdlog::info("demos: generating {} variations ({}) from seed {}", V, cfg.resolution, o.seed);
  auto set = std::make_shared<VariationSet>(generate_variations(cfg, V, o.seed));
  LOOM_CHECK(set->train_count() > 0, "--variations {}: the training split (80%) is empty; use at least 2", V);
  cfg.variations = set;

  const int               n_env = std::min(o.envs, o.episodes);
  envs::Batch<ClothFold>  batch(cfg, n_env);
  const ClothExpertConfig expert_cfg = run.expert;
  std::vector<ClothFoldExpert> experts(static_cast<std::size_t>(n_env), ClothFoldExpert(expert_cfg));
  const int               H = cfg.horizon;
  auto&                   buf = batch.buffers();
  const int k_kp = buf.spec().field_index("key_point"), k_img = buf.spec().field_index("image");
  const int k_pf = buf.spec().field_index("performance"), k_np = buf.spec().field_index("normalized_performance");
  const int k_var = buf.spec().field_index("variation");
  const int         S = cfg.image_size;
  const std::size_t img_bytes = S > 0 ? static_cast<std::size_t>(S) * S * 3 : 0;

  std::vector<envs::Episode> done(static_cast<std::size_t>(o.episodes));
  std::vector<int>           attempts(static_cast<std::size_t>(o.episodes), 0);
  std::vector<int>           pending;
  for (int i = 0; i < o.episodes; ++i) pending.push_back(i);
  long redone = 0;
  while (!pending.empty()) {
    std::vector<int> next;
    for (std::size_t w0 = 0; w0 < pending.size(); w0 += static_cast<std::size_t>(n_env)) {
      const int                  m = static_cast<int>(std::min<std::size_t>(n_env, pending.size() - w0));
      std::vector<std::uint64_t> seeds(static_cast<std::size_t>(n_env));
      for (int e = 0; e < n_env; ++e) {
        const int i = pending[w0 + static_cast<std::size_t>(std::min(e, m - 1))];
        seeds[static_cast<std::size_t>(e)] = splitmix64(o.seed ^ splitmix64(static_cast<std::uint64_t>(i) * 1000003ull + static_cast<std::uint64_t>(attempts[static_cast<std::size_t>(i)])));
      }
      runtime::reset_all(batch, seeds);
      for (int e = 0; e < n_env; ++e) experts[static_cast<std::size_t>(e)].reset(batch.env(e));
      std::vector<float> kp(static_cast<std::size_t>(m) * H * 18), act(static_cast<std::size_t>(m) * H * 8), rew(static_cast<std::size_t>(m) * H),
          perf(rew.size()), norm(rew.size()), var(rew.size());
      std::vector<std::uint8_t> img(static_cast<std::size_t>(m) * H * img_bytes);
      std::vector<float>        actions(static_cast<std::size_t>(n_env) * 8, 0.0f);
      std::vector<char>         failed(static_cast<std::size_t>(n_env), 0);
      for (int t = 0; t < H; ++t) {
        for (int e = 0; e < m; ++e) {
          const auto r = static_cast<std::size_t>(e) * H + static_cast<std::size_t>(t);
          std::copy_n(buf.field<float>(k_kp).data() + 18 * e, 18, kp.data() + 18 * r);
          if (img_bytes) std::copy_n(buf.field<std::uint8_t>(k_img).data() + img_bytes * e, img_bytes, img.data() + img_bytes * r);
          experts[static_cast<std::size_t>(e)].act(batch.env(e), std::span<float>(actions).subspan(8 * static_cast<std::size_t>(e), 8));
          std::copy_n(actions.data() + 8 * e, 8, act.data() + 8 * r);
        }
        runtime::step_all(batch, actions);
        for (int e = 0; e < m; ++e) {
          const auto r = static_cast<std::size_t>(e) * H + static_cast<std::size_t>(t);
          failed[static_cast<std::size_t>(e)] |= static_cast<char>(batch.failed()[static_cast<std::size_t>(e)]);
          rew[r]  = batch.reward()[static_cast<std::size_t>(e)];
          perf[r] = buf.field<float>(k_pf)[static_cast<std::size_t>(e)];
          norm[r] = buf.field<float>(k_np)[static_cast<std::size_t>(e)];
          var[r]  = buf.field<float>(k_var)[static_cast<std::size_t>(e)];
        }
      }
      for (int e = 0; e < m; ++e) {
        const int  i  = pending[w0 + static_cast<std::size_t>(e)];
        const auto ui = static_cast<std::size_t>(i);
        if (failed[static_cast<std::size_t>(e)]) {
          ++redone;
          LOOM_CHECK(++attempts[ui] < o.max_attempts, "demo {}: {} attempts failed numerically (last: {})", i, o.max_attempts,
                     batch.env(e).last_failure());
          next.push_back(i);
          continue;
        }
        auto rows = [&](const std::vector<float>& v, std::int64_t w) {
          return std::vector<float>(v.begin() + static_cast<std::ptrdiff_t>(e) * H * w, v.begin() + static_cast<std::ptrdiff_t>(e + 1) * H * w);
        };
        envs::Episode ep;
        ep.seed = static_cast<std::int64_t>(seeds[static_cast<std::size_t>(e)] & 0x7fffffffffffffffull);
        ep.arrays["actions"]                = envs::Array::f32({H, 8}, rows(act, 8));
        ep.arrays["obs/key_point"]          = envs::Array::f32({H, 18}, rows(kp, 18));
        ep.arrays["rewards"]                = envs::Array::f32({H, 1}, rows(rew, 1));
        ep.arrays["performance"]            = envs::Array::f32({H, 1}, rows(perf, 1));
        ep.arrays["normalized_performance"] = envs::Array::f32({H, 1}, rows(norm, 1));
        ep.arrays["variation"]              = envs::Array::f32({H, 1}, rows(var, 1));
        if (img_bytes)
          ep.arrays["obs/image"] = envs::Array::u8({H, S, S, 3},
                                                   std::vector<std::uint8_t>(img.begin() + static_cast<std::ptrdiff_t>(e * H * img_bytes),
                                                                             img.begin() + static_cast<std::ptrdiff_t>((e + 1) * H * img_bytes)));
        done[ui] = std::move(ep);
        spdlog::info("demo {}: variation {}, final normalized performance {:.4f}", i, static_cast<int>(var[static_cast<std::size_t>(e) * H]),
                     norm[static_cast<std::size_t>(e) * H + H - 1]);
      }
    }
    pending = std::move(next);
  }

  double mean = 0.0;
  for (const auto& ep : done) mean += ep.at("normalized_performance").f32().back();
  mean /= o.episodes;
  const std::string args = fmt::format(
      R"({{"resolution":"{}","spacing":{},"horizon":{},"action_repeat":{},"image_size":{},"variations":{},"variation_seed":{},"train_ids":[0,{}],"eval_ids":[{},{}]}})",
      cfg.resolution, cfg.spacing, H, cfg.action_repeat, cfg.image_size, V, o.seed, set->train_count(), set->train_count(), V);
  std::string source = fmt::format(
      R"({{"tool":"loom demos","policy":"dmfd_scripted_expert","expert":"{}","lift_speed":{},"seed":{},"redone_after_failure":{},"mean_final_normalized_performance":{:.6f}}})",
      expert_cfg.name, expert_cfg.lift_speed, o.seed, redone, mean);
  {  // the resolved config the demos were made with (horizon and images as used)
    auto src      = nlohmann::json::parse(source);
    auto resolved = run;
    resolved.env  = cfg;
    src["config"] = config::to_json(resolved);
    source        = src.dump();
  }
  envs::write_dataset(o.out, envs::DatasetInfo{.task = "clothfold", .env_args = args, .source = source}, {},
                      [&](envs::DatasetWriter& w) {
                        for (const auto& ep : done) w.add_demo(ep);
                        w.add_subset("train", w.demos());
                      });
  spdlog::info("demos: {} episodes over {} variations ({} train ids), {} redone after a failure, mean final normalized "
               "performance {:.4f} -> {}", o.episodes, V, set->train_count(), redone, mean, o.out);
}

}  // namespace

RunFn add_demos_command(CLI::App& root) {
  auto  o   = std::make_shared<DemosOptions>();
  auto* cmd = root.add_subcommand("demos", "Scripted-expert demonstrations to a loom HDF5 dataset");
  cmd->add_option("--task", o->task, "Task (clothfold)")->check(CLI::IsMember({"clothfold"}))->capture_default_str();
  cmd->add_option("--episodes", o->episodes, "Demonstrations D")->check(CLI::Range(1, 1000000))->capture_default_str();
  cmd->add_option("--variations", o->variations, "Cached initial states V (default: the fewest whose 80 % training split holds D / 8)")->check(CLI::Range(0, 100000));
  cmd->add_option("--seed", o->seed, "Seed of the variation set and of the demos")->check(seed_u64())->capture_default_str();
  cmd->add_option("--images", o->images, "Also store obs/image [S, S, 3] (e.g. 32 as DMfD, 128)")->check(CLI::Range(0, 512));
  cmd->add_option("--expert", o->expert,
                  "gentle (DMfD's expert lifting at half speed) or dmfd (the reference expert) (default: the config's; presets: gentle)")
      ->check(CLI::IsMember({"gentle", "dmfd"}));
  auto* res = cmd->add_option("--resolution", o->resolution, "cpu or softgym (the preset configs/clothfold/<name>.json)")
                  ->check(CLI::IsMember({"cpu", "softgym"}))->capture_default_str();
  cmd->add_option("--config", o->config, "ClothFold config: a file or preset (cpu, softgym) with 'env' and 'expert'")->excludes(res);
  cmd->add_option("--set", o->sets, "Override one config value, KEY.PATH=VALUE (e.g. env.physics.bend_k=0.2); repeatable")
      ->allow_extra_args(false);
  cmd->add_option("--envs", o->envs, "Envs stepped in parallel (does not change the output)")->check(CLI::Range(1, 1024))->capture_default_str();
  cmd->add_option("--horizon", o->horizon, "Steps per demo (default: the task's 100)")->check(CLI::Range(1, 10000));
  cmd->add_option("--out", o->out, "Output .h5 (written atomically)")->required();
  return [o] { run_demos(*o); };
}

}  // namespace loom::tools
