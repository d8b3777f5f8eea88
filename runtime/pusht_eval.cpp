#include "runtime/pusht_eval.h"

#include <oneapi/tbb/flow_graph.h>

#include <array>
#include <chrono>
#include <memory>

#include "common/error.h"
#include "envs/pusht/pusht.h"
#include "envs/pusht/pusht_render.h"
#include "envs/video.h"
#include "runtime/env_pool.h"

namespace loom::runtime {

PushTEvalConfig PushTEvalConfig::reference() {
  PushTEvalConfig c;
  for (std::uint64_t s = 100000; s < 100050; ++s) c.test_seeds.push_back(s);
  for (std::uint64_t s = 0; s < 6; ++s) c.train_seeds.push_back(s);
  return c;
}

nlohmann::json PushTEvalResult::to_json() const {
  nlohmann::json eps = nlohmann::json::array();
  for (const auto& e : episodes)
    eps.push_back({{"seed", e.seed}, {"split", e.test ? "test" : "train"}, {"score", e.score},
                   {"max_coverage", e.coverage}, {"success", e.success}, {"steps", e.steps}});
  return {{"test_mean_score", test_mean_score}, {"test_success_rate", test_success_rate},
          {"train_mean_score", train_mean_score}, {"train_success_rate", train_success_rate},
          {"seconds", seconds}, {"episodes", eps}};
}

PushTEvalResult evaluate_pusht(PolicyRunner& policy, const PushTEvalConfig& cfg, const StepObserver& observer) {
  const auto& pc = policy.config();
  const auto  n  = cfg.test_seeds.size() + cfg.train_seeds.size();
  if (policy.batch() != static_cast<int>(n)) fail("policy batch {} != {} evaluation episodes", policy.batch(), n);
  if (pc.obs_dim != 20 || pc.action_dim != 2 || pc.agent_dim != 2)
    fail("PushT evaluation needs a policy with obs_dim 20, agent_dim 2 and action_dim 2 (got {}, {} and {})", pc.obs_dim,
         pc.agent_dim, pc.action_dim);
  const ActionSource source{pc.n_obs_steps, pc.n_action_steps,
                            [&](const ObsHistory& obs, std::span<float> actions, std::uint64_t call) {
                              policy.act(obs, actions, cfg.sample_seed, call);
                            },
                            policy.needs_images()};
  return evaluate_pusht(source, cfg, observer);
}

namespace {

// One video frame: the state after a step and the action that led there (none after reset).
struct Frame {
  std::array<float, 5> state;
  std::array<float, 2> action;
  bool                 has_action;
};

// A recorded episode: its writer and the serial node that renders and encodes its frames.
struct Recording {
  std::unique_ptr<envs::VideoWriter>                         writer;
  std::vector<std::uint8_t>                                  rgb;
  std::unique_ptr<tbb::flow::function_node<Frame, tbb::flow::continue_msg>> node;
};

}  // namespace

PushTEvalResult evaluate_pusht(const ActionSource& source, const PushTEvalConfig& cfg, const StepObserver& observer) {
  std::vector<std::uint64_t> seeds = cfg.test_seeds;
  seeds.insert(seeds.end(), cfg.train_seeds.begin(), cfg.train_seeds.end());
  const int n = static_cast<int>(seeds.size());
  if (n == 0) fail("evaluation needs at least one seed");
  if (source.n_obs_steps < 1 || source.n_action_steps < 1) fail("evaluation: n_obs_steps and n_action_steps must be >= 1");
  if (cfg.videos < 0 || cfg.videos > static_cast<int>(cfg.test_seeds.size()))
    fail("evaluation: {} videos requested but there are {} test episodes", cfg.videos, cfg.test_seeds.size());
  if (cfg.videos > 0 && cfg.video_dir.empty()) fail("evaluation: videos need a video directory");
  const auto t0 = std::chrono::steady_clock::now();

  envs::pusht::PushTConfig ec;
  ec.max_steps    = cfg.max_steps;
  ec.render_image = source.needs_images;
  envs::Batch<envs::pusht::PushT> batch(ec, n);
  reset_all(batch, seeds);

  const std::size_t to = static_cast<std::size_t>(source.n_obs_steps), od = 20,
                    ta = static_cast<std::size_t>(source.n_action_steps);
  constexpr std::size_t kImage = 96 * 96 * 3;
  const auto        kp = batch.buffers().field<float>("keypoints");  // [N, 20]
  const auto        cov = batch.buffers().field<float>("coverage");  // [N, 1]
  const auto        st = batch.buffers().field<float>("state");      // [N, 5]
  std::span<const std::uint8_t> img;                                  // [N, 96, 96, 3]
  if (source.needs_images) img = batch.buffers().field<std::uint8_t>("image");
  std::vector<float>        hist(static_cast<std::size_t>(n) * to * od);  // [N, To, 20], oldest first
  std::vector<float>        agent(static_cast<std::size_t>(n) * to * 2);  // [N, To, 2]
  std::vector<std::uint8_t> images(source.needs_images ? static_cast<std::size_t>(n) * to * kImage : 0);
  // Appends env i's current observation as the newest step (k = To - 1 after shifting the rest).
  auto push_obs = [&](std::size_t i, bool fill_all) {
    for (std::size_t k = fill_all ? 0 : to - 1; k < to; ++k) {
      if (!fill_all && k == to - 1 && to > 1) {
        std::copy(hist.begin() + static_cast<std::ptrdiff_t>((i * to + 1) * od), hist.begin() + static_cast<std::ptrdiff_t>((i + 1) * to * od),
                  hist.begin() + static_cast<std::ptrdiff_t>(i * to * od));
        std::copy(agent.begin() + static_cast<std::ptrdiff_t>((i * to + 1) * 2), agent.begin() + static_cast<std::ptrdiff_t>((i + 1) * to * 2),
                  agent.begin() + static_cast<std::ptrdiff_t>(i * to * 2));
        if (!images.empty())
          std::copy(images.begin() + static_cast<std::ptrdiff_t>((i * to + 1) * kImage),
                    images.begin() + static_cast<std::ptrdiff_t>((i + 1) * to * kImage),
                    images.begin() + static_cast<std::ptrdiff_t>(i * to * kImage));
      }
      std::copy_n(kp.begin() + static_cast<std::ptrdiff_t>(i * od), od, hist.begin() + static_cast<std::ptrdiff_t>((i * to + k) * od));
      std::copy_n(st.begin() + static_cast<std::ptrdiff_t>(i * 5), 2, agent.begin() + static_cast<std::ptrdiff_t>((i * to + k) * 2));
      if (!images.empty())
        std::copy_n(img.begin() + static_cast<std::ptrdiff_t>(i * kImage), kImage,
                    images.begin() + static_cast<std::ptrdiff_t>((i * to + k) * kImage));
    }
  };
  for (std::size_t i = 0; i < static_cast<std::size_t>(n); ++i) push_obs(i, /*fill_all=*/true);
  const ObsHistory history{hist, agent, images, source.needs_images ? 96 : 0};

  PushTEvalResult r;
  r.episodes.resize(static_cast<std::size_t>(n));
  std::vector<bool> done(static_cast<std::size_t>(n), false);
  for (int i = 0; i < n; ++i) {
    auto& e = r.episodes[static_cast<std::size_t>(i)];
    e.seed  = seeds[static_cast<std::size_t>(i)];
    e.test  = i < static_cast<int>(cfg.test_seeds.size());
    e.coverage = cov[static_cast<std::size_t>(i)];
  }

  tbb::flow::graph g;
  std::vector<Recording> rec(static_cast<std::size_t>(cfg.videos));
  const std::size_t frame_bytes = static_cast<std::size_t>(cfg.video_size) * static_cast<std::size_t>(cfg.video_size) * 3;
  for (std::size_t v = 0; v < rec.size(); ++v) {
    if (v == 0) std::filesystem::create_directories(cfg.video_dir);
    auto& rv  = rec[v];
    rv.writer = std::make_unique<envs::VideoWriter>(cfg.video_dir / ("test_" + std::to_string(seeds[v]) + ".mp4"),
                                                    envs::VideoConfig{.width = cfg.video_size, .height = cfg.video_size});
    rv.rgb.resize(frame_bytes);
    rv.node = std::make_unique<tbb::flow::function_node<Frame, tbb::flow::continue_msg>>(
        g, tbb::flow::serial, [&rv, size = cfg.video_size](const Frame& f) {
          const envs::pusht::Vec2 a{f.action[0], f.action[1]};
          envs::pusht::render_human_view(envs::pusht::scene_from_state(std::span<const float, 5>(f.state)),
                                         f.has_action ? &a : nullptr, size, rv.rgb);
          rv.writer->write(rv.rgb);
          return tbb::flow::continue_msg{};
        });
  }
  auto record = [&](std::size_t i, const float* a) {
    Frame f{};
    std::copy_n(&st[i * 5], 5, f.state.begin());
    if (a != nullptr) std::copy_n(a, 2, f.action.begin());
    f.has_action = a != nullptr;
    rec[i].node->try_put(f);
  };
  for (std::size_t v = 0; v < rec.size(); ++v) record(v, nullptr);
  if (observer) observer(0, st, {});

  std::vector<float> plan(static_cast<std::size_t>(n) * ta * 2), act(static_cast<std::size_t>(n) * 2);
  int                step = 0;
  // One replanning call per message; the node sends itself the next call until every episode ended.
  std::unique_ptr<tbb::flow::function_node<std::uint64_t, tbb::flow::continue_msg>> rollout;
  rollout = std::make_unique<tbb::flow::function_node<std::uint64_t, tbb::flow::continue_msg>>(
      g, tbb::flow::serial, [&](std::uint64_t call) {
        source.act(history, plan, call);
        for (std::size_t k = 0; k < ta && step < cfg.max_steps; ++k, ++step) {
          for (std::size_t i = 0; i < static_cast<std::size_t>(n); ++i) {
            // A finished env holds its agent still (its score is final; stepping keeps the batch whole).
            const float* a = done[i] ? &st[i * 5] : &plan[(i * ta + k) * 2];
            act[i * 2]     = a[0];
            act[i * 2 + 1] = a[1];
          }
          step_all(batch, act);
          for (std::size_t i = 0; i < static_cast<std::size_t>(n); ++i) {
            if (done[i]) continue;
            auto& e = r.episodes[i];
            e.steps = step + 1;
            e.score = std::max(e.score, static_cast<double>(batch.reward()[i]));
            e.coverage = std::max(e.coverage, static_cast<double>(cov[i]));
            if (i < rec.size()) record(i, &act[i * 2]);
            if (batch.terminated()[i]) {
              e.success = true;
              done[i]   = true;
            }
            if (batch.failed()[i]) done[i] = true;
            push_obs(i, /*fill_all=*/false);  // drop the oldest step, append the newest
          }
          if (observer) observer(step + 1, st, act);
        }
        const bool all_done = std::all_of(done.begin(), done.end(), [](bool d) { return d; });
        if (step < cfg.max_steps && !all_done) rollout->try_put(call + 1);
        return tbb::flow::continue_msg{};
      });
  rollout->try_put(0);
  g.wait_for_all();  // rethrows an exception from any node
  for (auto& rv : rec) rv.writer->finish();

  double ts = 0, tsucc = 0, rs = 0, rsucc = 0;
  int    nt = 0, nr = 0;
  for (const auto& e : r.episodes) {
    if (e.test) { ts += e.score; tsucc += e.success; ++nt; }
    else { rs += e.score; rsucc += e.success; ++nr; }
  }
  if (nt) { r.test_mean_score = ts / nt; r.test_success_rate = tsucc / nt; }
  if (nr) { r.train_mean_score = rs / nr; r.train_success_rate = rsucc / nr; }
  r.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  return r;
}

}  // namespace loom::runtime
