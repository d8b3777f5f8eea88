// `loom demos --task clothfold`: DMfD's scripted expert (envs/cloth/cloth_expert.h; --expert gentle,
// the default, lifts at half speed, --expert dmfd is the reference) in a batch of
// ClothFold envs stepped in parallel (runtime/env_pool.h), written as a loom HDF5 dataset
// (docs/dataset_format.md), atomically. Made for the sample-efficiency study (issue 25).
//
// Variations: a set of V ids (--variations, default 1000 as SoftGym's cloth_fold_init_states)
// generated from --seed, item i from its own seed (cloth_variations.h), split as SoftGym: training
// ids [0, 0.8 V), evaluation ids [0.8 V, V). Demo i starts training variation i / K (K =
// --per-variation, default 8: the seed's fixed ratio), so the first D demos cover exactly the
// first ceil(D / K) training ids whatever the whole set's size: the sets for different D are
// nested (first_<N> subsets, as PushT's) and never touch an evaluation id, which stays the same
// block for every D. Only the training ids used are generated; the evaluation block is recorded
// (env_args) for `loom eval`.
//
// Reproducibility: demo i depends only on (--seed, i, its attempt): its variation, and with
// --action-noise its noise stream. The file is the same at any thread count and any --envs. The
// expert and the env are deterministic, so without noise the K demos of a variation are the same
// episode (simulated once and copied); a demo that fails numerically is redone with the next
// attempt's noise stream (with noise) or is an error (without: a redo would fail the same way).
//
// Per demo (L = horizon rows): actions [L, 8] (as executed, noise included); obs/key_point [L, 18],
// obs/image [L, S, S, 3] (--images S, default 32 as DMfD; 0: none), obs/particles [L, P, 3]
// (--particles all: every particle, P = the resolution's largest cloth, rows past dimx * dimy
// zero, the env's privileged field), obs/cloth_dims [L, 2] (dimx, dimy) and, with --particle-grid
// K, obs/particle_grid [L, 3 K K] (a K x K subsample of the cloth, corners = its corners: the env's
// particle_grid field, envs/cloth/cloth_fold.h) are the observations
// *before* each action; rewards, performance and normalized_performance [L, 1] are the values
// *after* it; variation [L, 1] the variation id. The demo's seed attribute is its training
// variation index (reset(seed) with variation_by_index).
#include <spdlog/spdlog.h>

#include <algorithm>
#include <cmath>
#include <memory>
#include <nlohmann/json.hpp>
#include <optional>
#include <string>
#include <vector>

#include "common/error.h"
#include "common/rng.h"
#include "envs/cloth/cloth_config.h"
#include "envs/cloth/cloth_expert.h"
#include "envs/cloth/cloth_fold.h"
#include "envs/cloth/cloth_variations.h"
#include "envs/dataset/hdf5_dataset.h"
#include "envs/dataset/subsets.h"
#include "runtime/env_pool.h"
#include "tools/command.h"

namespace loom::tools {

namespace {

// The study's demonstration counts (issue 25); each N <= D becomes the subset first_<N>.
const std::vector<std::int64_t> kStudyCounts = {8, 16, 40, 80, 160, 400, 800};

struct DemosOptions {
  std::string   task = "clothfold";
  std::string   resolution = "cpu";
  std::string   expert;             // the scripted expert's named config (cloth_expert.h); empty: the config's
  std::string   config;             // --config FILE|PRESET (envs/cloth/cloth_config.h); empty: --resolution's preset
  std::vector<std::string> sets;
  std::optional<int> images;        // image side (px); unset: the config's, or 32 when that is 0 (presets)
  std::string   particles = "all";  // all | none
  std::optional<int> particle_grid;  // K: obs/particle_grid [3 K K]; 0: none; unset: the config's (presets: 0)
  std::vector<std::int64_t> subsets;  // empty: the study's counts up to D
  int           episodes = 800, variations = 1000, per_variation = 8, envs = 4, max_attempts = 5, horizon = 0;
  double        action_noise = 0.0;
  std::uint64_t seed = 0;
  std::string   out;
};

// Mean final normalized performance (each demo's last row) over demos [0, n).
template <typename DemoFn>
double expert_mean(const DemoFn& demo, std::int64_t n) {
  double sum = 0.0;
  for (std::int64_t i = 0; i < n; ++i) sum += demo(i).at("normalized_performance").f32().back();
  return sum / static_cast<double>(n);
}

void run_demos(const DemosOptions& o) {
  using namespace envs::cloth;
  LOOM_CHECK(o.task == "clothfold", "--task: only 'clothfold' has a scripted expert, got '{}'", o.task);
  // The split and the ratio: demo i on training id i / K, so D demos need ceil(D / K) of them.
  const int train_ids = o.variations * 8 / 10;  // SoftGym's 80 %
  const int used      = (o.episodes + o.per_variation - 1) / o.per_variation;
  LOOM_CHECK(train_ids > 0, "--variations {}: the training split (80%) is empty; use at least 2", o.variations);
  if (used > train_ids)
    fail("--episodes {} needs {} training variations at --per-variation {}, but --variations {} has {} (80 %); "
         "raise --variations to at least {}", o.episodes, used, o.per_variation, o.variations, train_ids,
         (used * 10 + 7) / 8);
  std::vector<std::int64_t> counts;
  for (const std::int64_t n : o.subsets.empty() ? kStudyCounts : o.subsets) {
    if (n > o.episodes && o.subsets.empty()) continue;
    if (n > o.episodes) fail("--subsets: first_{} is larger than --episodes {}", n, o.episodes);
    if (std::find(counts.begin(), counts.end(), n) == counts.end()) counts.push_back(n);
  }
  if (std::find(counts.begin(), counts.end(), o.episodes) == counts.end()) counts.push_back(o.episodes);
  std::sort(counts.begin(), counts.end());
  LOOM_CHECK(o.action_noise >= 0.0 && std::isfinite(o.action_noise), "--action-noise must be finite and >= 0, got {}",
             o.action_noise);

  const ClothRunConfig run = resolve_cloth_config(o.config, o.resolution, o.expert, o.sets);
  ClothFoldConfig      cfg = run.env;
  if (o.images) cfg.image_size = *o.images;
  else if (cfg.image_size == 0) cfg.image_size = 32;  // DMfD's 32x32
  if (o.horizon > 0) cfg.horizon = o.horizon;  // shorter episodes (tests); the expert's phase 4 still starts at step 90
  cfg.privileged = true;                       // cloth_dims always; particles unless --particles none
  if (o.particle_grid) {
    if (*o.particle_grid != 0 && (*o.particle_grid < 2 || *o.particle_grid > cfg.max_grid_side()))
      fail("--particle-grid {}: must be 0 (none) or in [2, {}], the side of the smallest cloth at resolution {}",
           *o.particle_grid, cfg.max_grid_side(), cfg.resolution);
    cfg.particle_grid = *o.particle_grid;
  }
  const int grid_k = cfg.particle_grid;
  cfg.eval = false;
  cfg.variation_by_index = true;               // reset(k) starts training id k
  spdlog::info("demos: generating training variations [0, {}) of {} ({}) from seed {}", used, o.variations, cfg.resolution, o.seed);
  auto set   = std::make_shared<VariationSet>(generate_variations(cfg, used, o.seed));
  set->train = used;  // only the training ids the demos use are held; the evaluation block is not generated
  cfg.variations = set;

  // Without noise the K demos of a variation are the same episode (a deterministic expert on a
  // deterministic env): simulate the first of each and copy it (same bytes, K times less work).
  const bool copies = o.action_noise == 0.0;
  const int               n_env = std::min(o.envs, copies ? used : o.episodes);
  envs::Batch<ClothFold>  batch(cfg, n_env);
  const ClothExpertConfig expert_cfg = run.expert;
  std::vector<ClothFoldExpert> experts(static_cast<std::size_t>(n_env), ClothFoldExpert(expert_cfg));
  const int               H = cfg.horizon;
  auto&                   buf = batch.buffers();
  const int k_kp = buf.spec().field_index("key_point"), k_img = buf.spec().field_index("image");
  const int k_pf = buf.spec().field_index("performance"), k_np = buf.spec().field_index("normalized_performance");
  const int k_var = buf.spec().field_index("variation"), k_dims = buf.spec().field_index("cloth_dims");
  const int k_part = buf.spec().field_index("particles"), k_grid = buf.spec().field_index("particle_grid");
  const int         S = cfg.image_size;
  const std::size_t img_bytes = S > 0 ? static_cast<std::size_t>(S) * S * 3 : 0;
  const bool        keep_particles = o.particles == "all";
  const int         P = cfg.max_particles();
  const std::size_t part_n = keep_particles ? static_cast<std::size_t>(P) * 3 : 0;
  const std::size_t grid_n = static_cast<std::size_t>(3 * grid_k * grid_k);
  const Rng         noise_root = Rng(o.seed).split("demos/action_noise");

  std::vector<envs::Episode> done(static_cast<std::size_t>(o.episodes));
  std::vector<int>           attempts(static_cast<std::size_t>(o.episodes), 0);
  std::vector<int>           pending;
  for (int i = 0; i < o.episodes; ++i)
    if (!copies || i % o.per_variation == 0) pending.push_back(i);
  long redone = 0;
  while (!pending.empty()) {
    std::vector<int> next;
    for (std::size_t w0 = 0; w0 < pending.size(); w0 += static_cast<std::size_t>(n_env)) {
      const int                  m = static_cast<int>(std::min<std::size_t>(static_cast<std::size_t>(n_env), pending.size() - w0));
      std::vector<std::uint64_t> seeds(static_cast<std::size_t>(n_env));
      std::vector<Rng>           noise;
      for (int e = 0; e < n_env; ++e) {
        const int i = pending[w0 + static_cast<std::size_t>(std::min(e, m - 1))];
        seeds[static_cast<std::size_t>(e)] = static_cast<std::uint64_t>(i / o.per_variation);  // training id
        noise.push_back(noise_root.split(static_cast<std::uint64_t>(i)).split(static_cast<std::uint64_t>(attempts[static_cast<std::size_t>(i)])));
      }
      runtime::reset_all(batch, seeds);
      for (int e = 0; e < n_env; ++e) experts[static_cast<std::size_t>(e)].reset(batch.env(e));
      const auto rows_n = static_cast<std::size_t>(m) * H;
      std::vector<float> kp(rows_n * 18), act(rows_n * 8), rew(rows_n), perf(rows_n), norm(rows_n), var(rows_n), dims(rows_n * 2);
      std::vector<float>        part(rows_n * part_n), grid(rows_n * grid_n);
      std::vector<std::uint8_t> img(rows_n * img_bytes);
      std::vector<float>        actions(static_cast<std::size_t>(n_env) * 8, 0.0f);
      std::vector<char>         failed(static_cast<std::size_t>(n_env), 0);
      for (int t = 0; t < H; ++t) {
        for (int e = 0; e < m; ++e) {
          const auto r = static_cast<std::size_t>(e) * H + static_cast<std::size_t>(t);
          std::copy_n(buf.field<float>(k_kp).data() + 18 * e, 18, kp.data() + 18 * r);
          std::copy_n(buf.field<float>(k_dims).data() + 2 * e, 2, dims.data() + 2 * r);
          if (part_n) std::copy_n(buf.field<float>(k_part).data() + part_n * static_cast<std::size_t>(e), part_n, part.data() + part_n * r);
          if (grid_n) std::copy_n(buf.field<float>(k_grid).data() + grid_n * static_cast<std::size_t>(e), grid_n, grid.data() + grid_n * r);
          if (img_bytes) std::copy_n(buf.field<std::uint8_t>(k_img).data() + img_bytes * e, img_bytes, img.data() + img_bytes * r);
          const auto a = std::span<float>(actions).subspan(8 * static_cast<std::size_t>(e), 8);
          experts[static_cast<std::size_t>(e)].act(batch.env(e), a);
          if (o.action_noise > 0.0)  // the pickers' motion only; the pick flags stay the expert's
            for (int p = 0; p < 2; ++p)
              for (int k = 0; k < 3; ++k) {
                float& v = a[static_cast<std::size_t>(4 * p + k)];
                v        = std::clamp(v + static_cast<float>(o.action_noise) * noise[static_cast<std::size_t>(e)].normal(), -1.0f, 1.0f);
              }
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
          if (o.action_noise == 0.0)
            fail("demo {} (training variation {}) failed numerically ({}); the expert is deterministic, so a redo would "
                 "fail the same way: try --action-noise or another --seed", i, seeds[static_cast<std::size_t>(e)],
                 batch.env(e).last_failure());
          ++redone;
          LOOM_CHECK(++attempts[ui] < o.max_attempts, "demo {}: {} attempts failed numerically (last: {})", i, o.max_attempts,
                     batch.env(e).last_failure());
          next.push_back(i);
          continue;
        }
        auto rows = [&](const std::vector<float>& v, std::size_t w) {
          return std::vector<float>(v.begin() + static_cast<std::ptrdiff_t>(static_cast<std::size_t>(e) * H * w),
                                    v.begin() + static_cast<std::ptrdiff_t>(static_cast<std::size_t>(e + 1) * H * w));
        };
        envs::Episode ep;
        ep.seed = static_cast<std::int64_t>(seeds[static_cast<std::size_t>(e)]);
        ep.arrays["actions"]                = envs::Array::f32({H, 8}, rows(act, 8));
        ep.arrays["obs/key_point"]          = envs::Array::f32({H, 18}, rows(kp, 18));
        ep.arrays["obs/cloth_dims"]         = envs::Array::f32({H, 2}, rows(dims, 2));
        if (part_n) ep.arrays["obs/particles"] = envs::Array::f32({H, P, 3}, rows(part, part_n));
        if (grid_n) ep.arrays["obs/particle_grid"] = envs::Array::f32({H, static_cast<std::int64_t>(grid_n)}, rows(grid, grid_n));
        ep.arrays["rewards"]                = envs::Array::f32({H, 1}, rows(rew, 1));
        ep.arrays["performance"]            = envs::Array::f32({H, 1}, rows(perf, 1));
        ep.arrays["normalized_performance"] = envs::Array::f32({H, 1}, rows(norm, 1));
        ep.arrays["variation"]              = envs::Array::f32({H, 1}, rows(var, 1));
        if (img_bytes)
          ep.arrays["obs/image"] = envs::Array::u8({H, S, S, 3},
                                                   std::vector<std::uint8_t>(img.begin() + static_cast<std::ptrdiff_t>(static_cast<std::size_t>(e) * H * img_bytes),
                                                                             img.begin() + static_cast<std::ptrdiff_t>(static_cast<std::size_t>(e + 1) * H * img_bytes)));
        done[ui] = std::move(ep);
        spdlog::debug("demo {}: variation {}, final normalized performance {:.4f}", i, static_cast<int>(var[static_cast<std::size_t>(e) * H]),
                      norm[static_cast<std::size_t>(e) * H + H - 1]);
      }
    }
    pending = std::move(next);
  }
  // demo i's episode (a copy of its variation's first demo when noise is off: written, not held, K times)
  auto demo = [&](std::int64_t i) -> const envs::Episode& {
    return done[static_cast<std::size_t>(copies ? i - i % o.per_variation : i)];
  };

  // the expert's mean final normalized performance on each nested subset
  nlohmann::json by_subset = nlohmann::json::object();
  for (const std::int64_t n : counts) {
    const double m = expert_mean(demo, n);
    by_subset[fmt::format("first_{}", n)] = std::round(m * 1e6) / 1e6;
    spdlog::info("demos: first_{}: {} demos over {} training variations, expert mean final normalized performance {:.4f}", n, n,
                 (n + o.per_variation - 1) / o.per_variation, m);
  }
  const double   mean = expert_mean(demo, o.episodes);
  nlohmann::json args = {
      {"resolution", cfg.resolution}, {"spacing", cfg.spacing}, {"horizon", H}, {"action_repeat", cfg.action_repeat},
      {"image_size", cfg.image_size}, {"particles", o.particles}, {"max_particles", P},
      {"variations", o.variations}, {"variation_seed", o.seed},
      {"train_ids", {0, train_ids}}, {"eval_ids", {train_ids, o.variations}}, {"train_ids_used", {0, used}},
      {"demos_per_variation", o.per_variation},
      {"demo_variation", "demo i starts training variation i / demos_per_variation (its seed attribute)"},
      {"action_noise", o.action_noise}};
  if (grid_k > 0) args["particle_grid"] = grid_k;  // absent when off: the default files keep their bytes
  nlohmann::json src = {{"tool", "loom demos"}, {"policy", "dmfd_scripted_expert"}, {"expert", expert_cfg.name},
                        {"lift_speed", expert_cfg.lift_speed}, {"seed", o.seed}, {"redone_after_failure", redone},
                        {"mean_final_normalized_performance", std::round(mean * 1e6) / 1e6},
                        {"expert_mean_by_subset", by_subset}};
  {  // the resolved config the demos were made with (horizon, images and privileged fields as used)
    auto resolved = run;
    resolved.env  = cfg;
    src["config"] = config::to_json(resolved);
  }
  envs::write_dataset(o.out, envs::DatasetInfo{.task = "clothfold", .env_args = args.dump(), .source = src.dump()}, {},
                      [&](envs::DatasetWriter& w) {
                        for (int i = 0; i < o.episodes; ++i) w.add_demo(demo(i));
                        w.add_subset("train", w.demos());
                        for (const std::int64_t n : counts) w.add_subset(fmt::format("first_{}", n), envs::first_n_demos(w.demos(), n));
                      });
  spdlog::info("demos: {} episodes over training variations [0, {}) of {} (evaluation ids [{}, {})), {} redone after a failure, "
               "mean final normalized performance {:.4f} -> {}", o.episodes, used, o.variations, train_ids, o.variations, redone,
               mean, o.out);
}

}  // namespace

RunFn add_demos_command(CLI::App& root) {
  auto  o   = std::make_shared<DemosOptions>();
  auto* cmd = root.add_subcommand("demos", "Scripted-expert demonstrations to a loom HDF5 dataset");
  cmd->add_option("--task", o->task, "Task (clothfold)")->check(CLI::IsMember({"clothfold"}))->capture_default_str();
  cmd->add_option("--episodes", o->episodes, "Demonstrations D (demo i starts training variation i / --per-variation)")
      ->check(CLI::Range(1, 1000000))->capture_default_str();
  cmd->add_option("--variations", o->variations,
                  "Variation ids V of the set: training ids [0, 0.8 V), evaluation ids [0.8 V, V) (SoftGym's 1000 and 80 %); "
                  "only the training ids used are generated")->check(CLI::Range(2, 1000000))->capture_default_str();
  cmd->add_option("--per-variation", o->per_variation, "Demonstrations per training variation (the seed's 8)")
      ->check(CLI::Range(1, 100000))->capture_default_str();
  cmd->add_option("--subsets", o->subsets, "Nested subsets first_<N> to store, N <= D (comma list; default: 8,16,40,80,160,400,800 up to D; first_<D> always)")
      ->delimiter(',')->check(CLI::Range(int64_t{1}, int64_t{1000000}));
  cmd->add_option("--seed", o->seed, "Seed of the variation set and of the demos")->check(seed_u64())->capture_default_str();
  cmd->add_option("--images", o->images, "obs/image [S, S, 3] side (default: the config's, or 32 as DMfD when it is 0; 0: none)")
      ->check(CLI::Range(0, 512));
  cmd->add_option("--particles", o->particles,
                  "all: obs/particles [P, 3] per step, every particle (zero rows past dimx * dimy); none: only obs/cloth_dims")
      ->check(CLI::IsMember({"all", "none"}))->capture_default_str();
  cmd->add_option("--particle-grid", o->particle_grid,
                  "K: also obs/particle_grid [3 K K] per step, a K x K subsample of the cloth's particles (rows and columns "
                  "evenly spaced, corners = the cloth's corners; 2 <= K <= the smallest cloth's side, 16 at cpu); 0: none "
                  "(default: the config's env.particle_grid, 0 in the presets)");
  cmd->add_option("--action-noise", o->action_noise,
                  "Std of Gaussian noise added to the expert's picker motion (normalized units; 0: the plain expert, whose "
                  "demos of one variation are the same episode)")->check(CLI::Range(0.0, 10.0))->capture_default_str();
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
