// `loom env clothfold` (and its older alias `loom cloth`): run one ClothFold episode (actions from
// a CSV, or the random, scripted-expert or still policy) and write a per-step CSV (normalized
// performance, performance, reward, failure). --dump writes every step's particle positions (a
// loom HDF5 dataset with one demo if the name ends in .h5, else CSV) so the metric can be
// recomputed independently; --video an H.264 MP4 of a larger view than the policy's images.
#include <spdlog/spdlog.h>

#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <limits>
#include <optional>
#include <random>
#include <sstream>
#include <string>

#include "common/atomic_file.h"
#include "common/error.h"
#include "envs/cloth/cloth_config.h"
#include "envs/cloth/cloth_expert.h"
#include "envs/cloth/cloth_fold.h"
#include "envs/cloth/cloth_variations.h"
#include "envs/dataset/hdf5_dataset.h"
#include "envs/video.h"
#include "tools/actions_csv.h"
#include "tools/command.h"

namespace loom::tools {

namespace {

struct ClothOptions {
  std::string   resolution = "cpu";
  std::uint64_t seed       = 0;
  std::string   policy     = "random";
  std::string   expert;                 // the scripted expert's named config (cloth_expert.h); empty: the config's
  std::string   config;                 // --config FILE|PRESET (envs/cloth/cloth_config.h); empty: --resolution's preset
  std::vector<std::string> sets;
  int           steps      = 100;
  std::string   variations, out, dump, actions, video;
  int           video_size = 480;  // px, square
};

// Rows of 8 normalized actions, at most `horizon` of them (tools/actions_csv.h).
std::vector<std::array<float, 8>> read_actions(const std::string& path, int horizon) {
  std::ifstream in(path);
  if (!in) fail("cannot open actions file '{}'", path);
  return read_cloth_actions(in, path, horizon);
}

// An output path must name a file in an existing directory; checked before the episode runs.
void check_output_path(const std::string& flag, const std::string& path) {
  namespace fs = std::filesystem;
  if (fs::is_directory(path)) fail("{} {}: is a directory; expected a file path", flag, path);
  const fs::path parent = fs::path(path).parent_path();
  if (!parent.empty() && !fs::is_directory(parent)) fail("{} {}: directory {} does not exist", flag, path, parent.string());
}

bool ends_with(const std::string& s, const std::string& suffix) {
  return s.size() >= suffix.size() && s.compare(s.size() - suffix.size(), suffix.size(), suffix) == 0;
}

void run_cloth(const ClothOptions& o) {
  using namespace envs::cloth;
  const ClothRunConfig run = resolve_cloth_config(o.config, o.resolution, o.expert, o.sets);
  ClothFoldConfig      cfg = run.env;
  if (!o.variations.empty()) cfg.variations = std::make_shared<const VariationSet>(load_variations(o.variations));
  check_output_path("--out", o.out);
  if (!o.dump.empty()) check_output_path("--dump", o.dump);
  if (!o.video.empty()) check_output_path("--video", o.video);
  envs::Batch<ClothFold> batch(cfg, 1);
  ClothFold&             env  = batch.env(0);
  const envs::Slot       slot = batch.buffers().slot(0);
  env.reset(o.seed, slot);
  ClothFoldExpert expert(run.expert);
  expert.reset(env);
  std::mt19937_64                        rng(o.seed ^ 0x5eedull);
  std::uniform_real_distribution<float>  u(-1.0f, 1.0f);
  std::vector<float>                     a(8, 0.0f);
  std::vector<std::array<float, 8>>      given;
  int                                    steps = o.steps;
  if (!o.actions.empty()) {
    given = read_actions(o.actions, cfg.horizon);
    steps = static_cast<int>(given.size());
  }
  const bool dump_h5 = ends_with(o.dump, ".h5");
  std::vector<float> dump_pos, dump_act;  // [T+1, n, 3], [T+1, 8] (row 0: the reset, no action)
  std::unique_ptr<envs::VideoWriter> video;
  std::vector<std::uint8_t>          frame;
  if (!o.video.empty()) {
    video = std::make_unique<envs::VideoWriter>(
        o.video, envs::VideoConfig{.width = o.video_size, .height = o.video_size, .fps = 1.0 / (cfg.action_repeat * cfg.frame_dt)});
    frame.resize(static_cast<std::size_t>(o.video_size) * o.video_size * 3);
  }
  auto add_frame = [&] {
    if (!video) return;
    env.render(o.video_size, frame);
    video->write(frame);
  };
  add_frame();
  std::string csv = "step,normalized_performance,performance,reward,failed,failure\n", dump;
  auto        add_dump = [&](int t) {
    if (o.dump.empty()) return;
    if (dump_h5) {
      const Eigen::VectorXd x = env.positions();
      for (Eigen::Index i = 0; i < x.size(); ++i) dump_pos.push_back(static_cast<float>(x[i]));
      for (float v : a) dump_act.push_back(t == 0 ? 0.0f : v);
      return;
    }
    const Eigen::VectorXd x = env.positions();
    for (int p = 0; p < env.dimx() * env.dimy(); ++p)
      dump += fmt::format("{},{},{},{:.9g},{:.9g},{:.9g}\n", t, p / env.dimx(), p % env.dimx(), x[3 * p],
                          x[3 * p + 1], x[3 * p + 2]);
  };
  if (!o.dump.empty() && !dump_h5) dump = "step,row,col,x,y,z\n";
  add_dump(0);
  const int dimx0 = env.dimx(), dimy0 = env.dimy();
  int       stepped = 0;  // steps taken: a failure ends the episode early
  for (int t = 1; t <= steps; ++t) {
    if (!given.empty()) std::copy(given[static_cast<std::size_t>(t - 1)].begin(), given[static_cast<std::size_t>(t - 1)].end(), a.begin());
    else if (o.policy == "expert") expert.act(env, a);
    else if (o.policy == "random") for (float& v : a) v = u(rng);
    const envs::StepOutcome r = env.step(a, slot);
    stepped                   = t;
    if (r.failed)
      spdlog::warn("step {}: {} failure ({}): the episode ends here", t,
                   envs::cloth::failure_name(static_cast<envs::cloth::Failure>(batch.buffers().field<float>("failure")[0])),
                   env.last_failure());
    csv += fmt::format("{},{:.9g},{:.9g},{:.9g},{},{}\n", t, batch.buffers().field<float>("normalized_performance")[0],
                       batch.buffers().field<float>("performance")[0], r.reward, r.failed ? 1 : 0,
                       batch.buffers().field<float>("failure")[0]);
    add_dump(t);
    add_frame();
    if (r.failed) break;  // the last row says failed; the env does not start another cloth
  }
  write_file_atomically(o.out, csv);
  if (!o.dump.empty() && !dump_h5) write_file_atomically(o.dump, dump);
  if (dump_h5) {
    envs::Episode ep;
    ep.seed                          = static_cast<std::int64_t>(o.seed);
    const auto T1                    = static_cast<std::int64_t>(stepped + 1);
    ep.arrays["actions"]             = envs::Array::f32({T1, 8}, dump_act);
    ep.arrays["obs/particles"]       = envs::Array::f32({T1, static_cast<std::int64_t>(dimx0) * dimy0, 3}, dump_pos);
    const std::string args = fmt::format(R"({{"resolution":"{}","seed":{},"dimx":{},"dimy":{},"spacing":{}}})", cfg.resolution, o.seed,
                                         dimx0, dimy0, cfg.spacing);
    // the resolved config the episode ran with
    const std::string source = nlohmann::json{{"tool", "loom env clothfold --dump"}, {"config", config::to_json(run)}}.dump();
    envs::write_dataset(o.dump, envs::DatasetInfo{.task = "clothfold", .env_args = args, .source = source},
                        {}, [&](envs::DatasetWriter& w) { w.add_demo(ep); });
  }
  if (video) video->finish();
  spdlog::info("clothfold {}x{}, {} steps, final normalized performance {:.4f}", env.dimx(), env.dimy(), stepped,
               batch.buffers().field<float>("normalized_performance")[0]);
}

void add_cloth_options(CLI::App* cmd, const std::shared_ptr<ClothOptions>& opts) {
  auto* res = cmd->add_option("--resolution", opts->resolution, "cpu or softgym (the preset configs/clothfold/<name>.json)")
                  ->check(CLI::IsMember({"cpu", "softgym"}))->capture_default_str();
  cmd->add_option("--config", opts->config, "ClothFold config: a file or preset (cpu, softgym) with 'env' and 'expert'")->excludes(res);
  cmd->add_option("--set", opts->sets, "Override one config value, KEY.PATH=VALUE (e.g. env.physics.bend_k=0.2); repeatable")
      ->allow_extra_args(false);
  cmd->add_option("--seed", opts->seed, "Episode seed")->check(seed_u64())->capture_default_str();
  cmd->add_option("--policy", opts->policy, "random, expert or still")->check(CLI::IsMember({"random", "expert", "still"}))->capture_default_str();
  cmd->add_option("--expert", opts->expert,
                  "With --policy expert: gentle (half-speed lift) or dmfd (the reference expert) (default: the config's; presets: gentle)")
      ->check(CLI::IsMember({"gentle", "dmfd"}));
  cmd->add_option("--steps", opts->steps, "Env steps")->check(CLI::Range(1, 100000))->capture_default_str();
  cmd->add_option("--variations", opts->variations, "Cached variations file (default: generate from the seed)");
  cmd->add_option("--out", opts->out, "Per-step CSV")->required();
  cmd->add_option("--dump", opts->dump, "Every step's particle positions: HDF5 (.h5, obs/particles [T+1, n, 3]) or CSV");
  auto* actions = cmd->add_option("--actions", opts->actions, "CSV of 8 normalized actions per row (one row per step)");
  actions->excludes(cmd->get_option("--steps"));
  cmd->add_option("--video", opts->video, "H.264 MP4 of the episode (one frame per env step)");
  cmd->add_option("--video-size", opts->video_size, "Video frame size (px)")->check(CLI::Range(16, 2048))->capture_default_str();
}

}  // namespace

RunFn add_cloth_env_command(CLI::App& root) {
  auto  opts = std::make_shared<ClothOptions>();
  auto* cmd  = root.add_subcommand("cloth", "Run one ClothFold episode and write per-step CSV (= loom env clothfold)");
  add_cloth_options(cmd, opts);
  return [opts] { run_cloth(*opts); };
}

RunFn add_env_clothfold_command(CLI::App& env) {
  auto  opts = std::make_shared<ClothOptions>();
  auto* cmd  = env.add_subcommand("clothfold", "One ClothFold episode; CSV columns step,normalized_performance,"
                                              "performance,reward,failed,failure");
  add_cloth_options(cmd, opts);
  return [opts, cmd] {
    if (cmd->parsed()) run_cloth(*opts);
  };
}

}  // namespace loom::tools
