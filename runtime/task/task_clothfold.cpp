// ClothFold as a task (../shared/reference/clothfold_dmfd.md sections 1.5, 2.5). Policy inputs by
// regime, each the env's field and the dataset array `loom demos` stores it as:
// - "state": the 18 key-point values (the 4 corners' xyz, then the 2 pickers'), obs/key_point /
//   key_point;
// - "image": the RGB observation, obs/image / image ([S, S, 3] u8, S = the demos' size, DMfD 32);
// - "agent_pos": the two pickers' xyz (key-point values 12..17), the proprioception an image
//   policy takes beside the image as DP's take the agent position;
// - "particle_grid": a K x K subsample of the cloth's particles (3 K K values, corners = the
//   cloth's corners), obs/particle_grid / particle_grid (`loom demos --particle-grid K`; the env
//   computes it with the K the demos were made with, their record's env.particle_grid): a richer
//   privileged state than the key points, read as the policy's "state" with
//   policy.state_input = "particle_grid" (Task policy_task, task.h);
// - "action": 8-D, per picker [dx, dy, dz] in [-1, 1] (0.01 m per frame) and the pick flag.
// Presets for the three regimes: configs/clothfold/train/ (configs/README.md).
//
// Videos (`loom eval --videos K`): the ClothFold renderer of the observation at the video's size
// (--video-size, default 256), supersampled 2 x 2.
//
// Protocol: DMfD's eval_agent_five_seeds, seeds 100, 201, 302, 403, 504 x 20 episodes = 100, 100
// env steps, score = the final step's normalized performance (equation 2); episode j of seed s
// runs env seed episode_seed(s, j). Unlike DMfD (which evaluates on training ids 0..799, section
// 1.2), every episode starts an *evaluation* variation of the set the demonstrations came from:
// the env draws id eval_begin + hash(env seed) % (eval_end - eval_begin), with replacement as
// DMfD's reset draws, and generates that id's cloth at the reset (ClothFoldConfig::variation_ids),
// so only the ids drawn are ever generated. A failed episode ends in its last good state, is
// scored there and flagged (rollout.h); the eval reports count it.
//
// Record (Task::record, from the dataset's env_args and source): {"env": the ClothFold env config
// the demos were made with, "variation_seed": S, "eval_ids": [begin, end), "train_ids_used":
// [0, u), "expert": the scripted expert's config (optional)}. Without one: the cpu preset and
// `loom demos`' defaults (seed 0, 1000 ids, 800 training), the gentle expert.
#include <algorithm>
#include <array>
#include <memory>
#include <nlohmann/json.hpp>

#include "common/error.h"
#include "envs/cloth/cloth_config.h"
#include "envs/cloth/cloth_expert.h"
#include "envs/cloth/cloth_fold.h"
#include "runtime/task/task.h"

namespace loom::runtime {

namespace {

using envs::cloth::ClothFold;
using envs::cloth::ClothFoldConfig;
using envs::cloth::ClothExpertConfig;
using envs::cloth::ClothFoldExpert;

// The record's env config and evaluation ids (the defaults for a null record).
struct ClothRecord {
  ClothFoldConfig    env = ClothFoldConfig::cpu();
  ClothExpertConfig  expert;  // the expert the demos were made with (the record's "expert"; default gentle)
  std::uint64_t      variation_seed = 0;
  std::array<int, 2> eval_ids = {800, 1000};
};

ClothRecord read_record(const nlohmann::json& r) {
  ClothRecord c;
  if (r.is_null()) return c;
  const std::string what = "clothfold task record";
  if (!r.is_object() || !r.contains("env") || !r.contains("variation_seed") || !r.contains("eval_ids"))
    fail("{}: needs 'env', 'variation_seed' and 'eval_ids'", what);
  c.env            = config::from_json<ClothFoldConfig>(r.at("env"), what + ": env");
  c.variation_seed = r.at("variation_seed").get<std::uint64_t>();
  c.eval_ids       = r.at("eval_ids").get<std::array<int, 2>>();
  if (r.contains("expert")) c.expert = config::from_json<ClothExpertConfig>(r.at("expert"), what + ": expert");
  if (c.eval_ids[0] < 0 || c.eval_ids[1] <= c.eval_ids[0])
    fail("{}: eval_ids [{}, {}) is empty", what, c.eval_ids[0], c.eval_ids[1]);
  return c;
}

// The record of a `loom demos` dataset: its env_args' set and split, its source's resolved env config.
nlohmann::json record_of_dataset(const envs::DatasetInfo& info, const std::string& file) {
  const auto parse = [&](const std::string& text, const char* attr) {
    try {
      return nlohmann::json::parse(text);
    } catch (const nlohmann::json::exception&) {
      fail("{}: its {} attribute is not JSON", file, attr);
    }
  };
  const auto args = parse(info.env_args, "env_args");
  const auto src  = parse(info.source, "source");
  for (const char* key : {"variation_seed", "eval_ids"})
    if (!args.is_object() || !args.contains(key))
      fail("{}: env_args has no '{}' (not a `loom demos --task clothfold` dataset?)", file, key);
  if (!src.is_object() || !src.contains("config") || !src["config"].contains("env"))
    fail("{}: source has no 'config.env' (the env config the demos were made with)", file);
  nlohmann::json r = {{"env", src["config"]["env"]}, {"variation_seed", args["variation_seed"]},
                      {"eval_ids", args["eval_ids"]}};
  if (args.contains("train_ids_used")) r["train_ids_used"] = args["train_ids_used"];
  if (src["config"].contains("expert")) r["expert"] = src["config"]["expert"];
  (void)read_record(r);  // checked here, where the file can be named
  return r;
}

// The observation's camera and colours with a video's supersampling: 4 x 4 samples per pixel
// matter at 32 px, where a pixel spans several particles; at a video's 128-256 px, 2 x 2 are
// smooth and 4 times cheaper.
std::shared_ptr<const envs::cloth::ClothRenderConfig> video_render_config(envs::cloth::ClothRenderConfig c) {
  c.supersample = std::min(c.supersample, 2);
  return std::make_shared<const envs::cloth::ClothRenderConfig>(c);
}

}  // namespace

Task clothfold_task(const nlohmann::json& record) {
  const ClothRecord rec = read_record(record);
  Task              t;
  t.name    = "clothfold";
  t.record  = record;
  t.presets = {.group = "clothfold/train", .backbone = "transformer"};  // the seed's backbone on ClothFold
  t.inputs  = {
      {.name = "state", .dataset = {{"obs/key_point"}}, .env = {{"key_point"}}},
      {.name = "agent_pos", .dataset = {{"obs/key_point", 12, 6}}, .env = {{"key_point", 12, 6}}},
      {.name = "image", .dataset = {{"obs/image"}}, .env = {{"image"}}},
      {.name = "particle_grid", .dataset = {{"obs/particle_grid"}}, .env = {{"particle_grid"}}},
      {.name = "action", .dataset = {{"actions"}}, .env = {}},
  };
  auto& p              = t.protocol;
  p.seed_groups        = {100, 201, 302, 403, 504};
  p.episodes_per_group = 20;
  p.test_episodes      = 100;
  p.train_episodes     = 0;
  p.train_seeds        = false;  // every env draws an evaluation id: "train" episodes would be more of the same
  p.max_steps          = 100;  // SoftGym's horizon
  p.score              = EvalProtocol::Score::final_reward;
  p.score_field        = "normalized_performance";
  p.score_label        = "final normalized performance";
  p.success_label      = "";  // DMfD reports the performance only
  p.episode_max        = {{"variation", "variation"}, {"normalized_performance", "max_normalized_performance"}};
  t.record_of          = record_of_dataset;
  t.make_env = [rec](int n, const std::vector<std::string>& fields, int max_steps) -> std::unique_ptr<BatchedEnv> {
    auto has = [&](const char* f) { return std::find(fields.begin(), fields.end(), f) != fields.end(); };
    ClothFoldConfig c    = rec.env;
    c.horizon            = max_steps;
    c.privileged         = has("particles") || has("cloth_dims");
    c.image_size         = has("image") ? (rec.env.image_size > 0 ? rec.env.image_size : 32) : 0;
    // the grid's K is the demos' (a policy trained on it reads that width); off unless read
    if (has("particle_grid") && rec.env.particle_grid == 0)
      fail("clothfold task: the policy reads 'particle_grid' but the demos were made without one (loom demos --particle-grid K)");
    c.particle_grid      = has("particle_grid") ? rec.env.particle_grid : 0;
    c.variations         = nullptr;
    c.eval               = false;
    c.variation_by_index = false;
    c.variation_seed     = rec.variation_seed;
    c.variation_ids      = rec.eval_ids;
    return std::make_unique<BatchOf<ClothFold>>(c, n);
  };
  t.expert_name = rec.expert.name;
  t.expert      = [rec] {
    auto experts = std::make_shared<std::vector<ClothFoldExpert>>();
    return Task::Expert{
        .begin =
            [rec, experts](BatchedEnv& env) {
              auto& batch = dynamic_cast<BatchOf<ClothFold>&>(env).batch();
              experts->assign(static_cast<std::size_t>(batch.size()), ClothFoldExpert(rec.expert));
              for (int i = 0; i < batch.size(); ++i) (*experts)[static_cast<std::size_t>(i)].reset(batch.env(i));
            },
        .act =
            [experts](BatchedEnv& env, std::span<float> actions) {
              auto&             batch = dynamic_cast<BatchOf<ClothFold>&>(env).batch();
              const std::size_t ad    = static_cast<std::size_t>(batch.spec().action_dim);
              for (int i = 0; i < batch.size(); ++i)
                (*experts)[static_cast<std::size_t>(i)].act(batch.env(i), actions.subspan(static_cast<std::size_t>(i) * ad, ad));
            }};
  };
  // A finished episode's env holds its pickers still with nothing picked (a failed env no longer simulates).
  t.idle_action = [](BatchedEnv&, int, std::span<float> action) { std::fill(action.begin(), action.end(), 0.0f); };
  // Videos: the snapshot is the cloth and pickers, [dimx, dimy, pickers 6, x 3n]
  // (floats: the frame is 8-bit anyway); the renderer is the observation's (same camera and
  // colours) at the video's size. Picking shows as the cloth moving with a picker, so the
  // action draws no marker.
  t.snapshot = [](BatchedEnv& env, int i) {
    auto* batch = dynamic_cast<BatchOf<ClothFold>*>(&env);
    LOOM_CHECK(batch != nullptr, "clothfold task: videos need the task's own env batch");
    const ClothFold&      e = batch->batch().env(i);
    const Eigen::VectorXd x = e.positions();
    std::vector<float>    s = {static_cast<float>(e.dimx()), static_cast<float>(e.dimy())};
    for (const auto& p : e.pickers())
      for (int k = 0; k < 3; ++k) s.push_back(static_cast<float>(p[k]));
    for (Eigen::Index k = 0; k < x.size(); ++k) s.push_back(static_cast<float>(x[k]));
    return s;
  };
  t.render = [render_cfg = video_render_config(rec.env.render), radius = rec.env.physics.picker_radius](
                 std::span<const float> s, const float* /*action*/, int size, std::span<std::uint8_t> rgb) {
    LOOM_CHECK(s.size() >= 8, "clothfold render: a snapshot of {} values", s.size());
    const int dimx = static_cast<int>(s[0]), dimy = static_cast<int>(s[1]);
    LOOM_CHECK(s.size() == 8 + 3 * static_cast<std::size_t>(dimx) * static_cast<std::size_t>(dimy),
               "clothfold render: a snapshot of {} values for a {}x{} cloth", s.size(), dimx, dimy);
    const std::vector<double>            x(s.begin() + 8, s.end());
    const std::array<Eigen::Vector3d, 2> pickers = {Eigen::Vector3d(s[2], s[3], s[4]), Eigen::Vector3d(s[5], s[6], s[7])};
    // One renderer (caches, z-buffer) per thread: videos render on several threads at once. It
    // holds its config, so another task's config cannot reuse the address it is keyed by.
    thread_local std::unique_ptr<envs::cloth::ClothRenderer>         renderer;
    thread_local std::shared_ptr<const envs::cloth::ClothRenderConfig> renderer_of;
    if (renderer_of != render_cfg) {
      renderer    = std::make_unique<envs::cloth::ClothRenderer>(*render_cfg);
      renderer_of = render_cfg;
    }
    renderer->render(dimx, dimy, x, pickers, radius, size, rgb);
  };
  return t;
}

}  // namespace loom::runtime
