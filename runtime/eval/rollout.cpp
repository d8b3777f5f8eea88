#include "runtime/eval/rollout.h"

#include <oneapi/tbb/flow_graph.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <memory>
#include <tuple>

#include "common/error.h"
#include "envs/video.h"

namespace loom::runtime {

ScoreStats ScoreStats::of(std::vector<double> v) {
  ScoreStats s;
  s.n = static_cast<int>(v.size());
  if (v.empty()) return s;
  std::sort(v.begin(), v.end());
  double sum = 0;
  for (double x : v) sum += x;
  s.mean = sum / static_cast<double>(v.size());
  double ss = 0;
  for (double x : v) ss += (x - s.mean) * (x - s.mean);
  s.std = std::sqrt(ss / static_cast<double>(v.size()));
  auto pct = [&](double q) {  // numpy.percentile, linear
    const double      pos = q / 100.0 * static_cast<double>(v.size() - 1);
    const std::size_t lo  = static_cast<std::size_t>(std::floor(pos));
    const std::size_t hi  = std::min(lo + 1, v.size() - 1);
    return v[lo] + (pos - static_cast<double>(lo)) * (v[hi] - v[lo]);
  };
  s.median = pct(50);
  s.p25    = pct(25);
  s.p75    = pct(75);
  return s;
}

nlohmann::json ScoreStats::to_json() const {
  return {{"episodes", n}, {"mean", mean}, {"std", std}, {"median", median}, {"p25", p25}, {"p75", p75}};
}

nlohmann::json EvalResult::to_json() const {
  nlohmann::json eps = nlohmann::json::array();
  for (const auto& e : episodes) {
    nlohmann::json j = {{"seed", e.seed}, {"split", e.test ? "test" : "train"}, {"score", e.score},
                        {"success", e.success}, {"steps", e.steps}};
    if (grouped && e.test) {
      j["group_seed"]    = e.group_seed;
      j["group_episode"] = e.group_episode;
    }
    if (e.failed) j["failed"] = true;
    for (const auto& [name, v] : e.maxima) j[name] = v;
    eps.push_back(j);
  }
  nlohmann::json out = {{"test_mean_score", test_mean_score}, {"test_success_rate", test_success_rate},
                        {"train_mean_score", train_mean_score}, {"train_success_rate", train_success_rate},
                        {"failed_episodes", failed_episodes}, {"seconds", seconds}, {"episodes", eps}};
  if (grouped) {
    out["test_score"]           = test_stats.to_json();
    out["test_score_no_failed"] = test_stats_ok.to_json();
  }
  return out;
}

EvalResult evaluate(const Task& task, const EvalProtocol& protocol, PolicyRunner& policy, const EvalOptions& options) {
  const auto& pc    = policy.config();
  const auto  total = static_cast<std::size_t>(protocol.episodes());
  const int   count = options.episode_count < 0 ? static_cast<int>(total - std::min(total, options.first_episode))
                                                 : options.episode_count;
  if (policy.batch() != count) fail("policy batch {} != {} evaluation episodes", policy.batch(), count);
  const PolicyRunner::Part part{options.first_episode, total};
  const ActionSource source{pc.n_obs_steps, pc.n_action_steps, policy.inputs(),
                            [&, part](const FieldBatch& obs, std::span<float> actions, std::uint64_t call) {
                              policy.act(obs, actions, options.sample_seed, call, part);
                            },
                            /*bind=*/{}};
  return evaluate(policy_task(task, pc), protocol, source, options);  // its "state" as it trained on it
}

namespace {

// The observation history of one policy input: [N, To, width] of the env field slices it reads,
// oldest step first.
class InputHistory {
 public:
  InputHistory(const PolicyInput& in, const envs::EnvSpec& spec, int n, int to) : to_(static_cast<std::size_t>(to)) {
    for (const auto& s : in.env) {
      const int k = spec.field_index(s.key);
      if (k < 0) fail("task {}: input '{}' reads env field '{}', which the env does not write", spec.task, in.name, s.key);
      const auto& f   = spec.fields[static_cast<std::size_t>(k)];
      const auto  row = static_cast<std::int64_t>(f.elements());
      const auto  cnt = s.count < 0 ? row - s.begin : s.count;
      if (s.begin < 0 || cnt < 1 || s.begin + cnt > row)
        fail("task {}: slice [{}, {}) of env field '{}' is outside its {} values", spec.task, s.begin, s.begin + cnt,
             s.key, row);
      if (!parts_.empty() && f.dtype != dtype_) fail("task {}: input '{}' mixes float32 and uint8 fields", spec.task, in.name);
      dtype_ = f.dtype;
      parts_.push_back({k, static_cast<std::size_t>(s.begin), static_cast<std::size_t>(cnt)});
      width_ += static_cast<std::size_t>(cnt);
      if (in.env.size() == 1 && s.begin == 0 && s.count < 0)
        row_shape_.assign(f.shape.begin(), f.shape.end());  // a whole field keeps its shape ([S, S, 3])
    }
    if (row_shape_.empty()) row_shape_ = {static_cast<std::int64_t>(width_)};
    esize_ = envs::dtype_size(dtype_);
    data_.resize(static_cast<std::size_t>(n) * to_ * width_ * esize_);
  }

  // Appends env i's current observation as the newest step (after shifting the older ones), or
  // fills every step with it (after reset).
  void push(envs::BatchBuffers& buf, std::size_t i, bool fill_all) {
    const std::size_t row = width_ * esize_;
    std::byte*        env = data_.data() + i * to_ * row;
    if (!fill_all && to_ > 1) std::copy(env + row, env + to_ * row, env);
    for (std::size_t k = fill_all ? 0 : to_ - 1; k < to_; ++k) {
      std::byte* dst = env + k * row;
      for (const auto& p : parts_) {
        const std::byte* src = buf.row(p.field, static_cast<int>(i)) + p.begin * esize_;
        dst                  = std::copy_n(src, p.count * esize_, dst);
      }
    }
  }

  FieldView view() const { return {dtype_, row_shape_, std::span<const std::byte>(data_)}; }

 private:
  struct Part {
    int         field;
    std::size_t begin, count;
  };
  std::size_t               to_, width_ = 0, esize_ = 4;
  envs::DType               dtype_ = envs::DType::f32;
  std::vector<Part>         parts_;
  std::vector<std::int64_t> row_shape_;
  std::vector<std::byte>    data_;
};

// One video frame: what the task's renderer needs of the state after a step, and the action that
// led there (none after reset).
struct Frame {
  std::vector<float> snapshot;
  std::vector<float> action;
};

// A recorded episode: its writer and the serial node that renders and encodes its frames.
struct Recording {
  std::unique_ptr<envs::VideoWriter>                                        writer;
  std::vector<std::uint8_t>                                                 rgb;
  std::unique_ptr<tbb::flow::function_node<Frame, tbb::flow::continue_msg>> node;
};

}  // namespace

EvalResult evaluate(const Task& task, const EvalProtocol& protocol, const ActionSource& source,
                    const EvalOptions& options) {
  if (!protocol.train_seeds && protocol.train_episodes > 0)
    fail("task {} has no train-seed episodes (its evaluation draws only evaluation variations); got {}", task.name,
         protocol.train_episodes);
  const std::vector<std::uint64_t> all_seeds = protocol.seeds();
  if (all_seeds.empty()) fail("evaluation needs at least one episode");
  // The range of the protocol's episodes this evaluation runs (all of them by default).
  const std::size_t first = options.first_episode;
  if (first >= all_seeds.size() || (options.episode_count >= 0 && first + static_cast<std::size_t>(options.episode_count) > all_seeds.size()) || options.episode_count == 0)
    fail("evaluation: episodes [{}, {}) outside the protocol's {}", first,
         options.episode_count < 0 ? all_seeds.size() : first + static_cast<std::size_t>(options.episode_count),
         all_seeds.size());
  const std::vector<std::uint64_t> seeds(all_seeds.begin() + static_cast<std::ptrdiff_t>(first),
                                         options.episode_count < 0
                                             ? all_seeds.end()
                                             : all_seeds.begin() + static_cast<std::ptrdiff_t>(first + static_cast<std::size_t>(options.episode_count)));
  const int n = static_cast<int>(seeds.size());
  if (protocol.max_steps < 1) fail("evaluation: max_steps must be >= 1, got {}", protocol.max_steps);
  if (source.n_obs_steps < 1 || source.n_action_steps < 1) fail("evaluation: n_obs_steps and n_action_steps must be >= 1");
  if (options.videos < 0 || options.videos > protocol.test_episodes)
    fail("evaluation: {} videos requested but there are {} test episodes", options.videos, protocol.test_episodes);
  if (options.videos > 0 && options.video_dir.empty()) fail("evaluation: videos need a video directory");
  if (options.videos > 0 && !(task.snapshot && task.render)) fail("task {} cannot render videos", task.name);
  const auto t0 = std::chrono::steady_clock::now();

  std::unique_ptr<BatchedEnv> env = task.make_env(n, env_fields(task, source.inputs), protocol.max_steps);
  env->reset(seeds);
  if (source.bind) source.bind(*env);
  const auto& spec = env->spec();
  const auto  ad   = static_cast<std::size_t>(spec.action_dim);

  const std::size_t         ta = static_cast<std::size_t>(source.n_action_steps);
  std::vector<InputHistory> hist;
  for (const auto& name : source.inputs) hist.emplace_back(task.input(name), spec, n, source.n_obs_steps);
  auto push_obs = [&](std::size_t i, bool fill_all) {
    for (auto& h : hist) h.push(env->buffers(), i, fill_all);
  };
  for (std::size_t i = 0; i < static_cast<std::size_t>(n); ++i) push_obs(i, /*fill_all=*/true);
  FieldBatch history;
  for (std::size_t k = 0; k < hist.size(); ++k) history.set(source.inputs[k], hist[k].view());

  // The scored field (the reward unless the protocol names an env field).
  std::span<const float> score_field;
  if (!protocol.score_field.empty()) {
    const int k = spec.field_index(protocol.score_field);
    if (k < 0 || spec.fields[static_cast<std::size_t>(k)].elements() != 1 ||
        spec.fields[static_cast<std::size_t>(k)].dtype != envs::DType::f32)
      fail("task {}: the protocol scores env field '{}', which is not a scalar float field of the env", task.name,
           protocol.score_field);
    score_field = env->buffers().field<float>(k);
  }

  // Per-episode maxima of scalar env fields, from the state after reset on.
  std::vector<std::span<const float>> max_fields;
  for (const auto& [field, name] : protocol.episode_max) {
    const int k = spec.field_index(field);
    if (k < 0 || spec.fields[static_cast<std::size_t>(k)].elements() != 1 ||
        spec.fields[static_cast<std::size_t>(k)].dtype != envs::DType::f32)
      fail("task {}: the protocol tracks env field '{}', which is not a scalar float field of the env", task.name, field);
    max_fields.push_back(env->buffers().field<float>(k));
  }

  EvalResult r;
  r.episodes.resize(static_cast<std::size_t>(n));
  std::vector<bool> done(static_cast<std::size_t>(n), false);
  for (std::size_t i = 0; i < static_cast<std::size_t>(n); ++i) {
    auto& e = r.episodes[i];
    e.seed  = seeds[i];
    const int k = static_cast<int>(first + i);  // the episode's index in the protocol
    e.test  = k < protocol.test_episodes;
    if (e.test) std::tie(e.group_seed, e.group_episode) = protocol.test_group(k);
    for (std::size_t m = 0; m < max_fields.size(); ++m) e.maxima.emplace_back(protocol.episode_max[m].second, max_fields[m][i]);
  }

  tbb::flow::graph       g;
  // The range's share of the first `videos` test episodes (local index i is episode first + i).
  const std::size_t      n_videos = static_cast<std::size_t>(options.videos) > first
                                        ? std::min(static_cast<std::size_t>(options.videos) - first, seeds.size())
                                        : 0;
  std::vector<Recording> rec(n_videos);
  const std::size_t frame_bytes = static_cast<std::size_t>(options.video_size) * static_cast<std::size_t>(options.video_size) * 3;
  for (std::size_t v = 0; v < rec.size(); ++v) {
    if (v == 0) std::filesystem::create_directories(options.video_dir);
    auto& rv  = rec[v];
    rv.writer = std::make_unique<envs::VideoWriter>(options.video_dir / ("test_" + std::to_string(seeds[v]) + ".mp4"),
                                                    envs::VideoConfig{.width = options.video_size, .height = options.video_size});
    rv.rgb.resize(frame_bytes);
    rv.node = std::make_unique<tbb::flow::function_node<Frame, tbb::flow::continue_msg>>(
        g, tbb::flow::serial, [&rv, &task, size = options.video_size](const Frame& f) {
          task.render(f.snapshot, f.action.empty() ? nullptr : f.action.data(), size, rv.rgb);
          rv.writer->write(rv.rgb);
          return tbb::flow::continue_msg{};
        });
  }
  auto record = [&](std::size_t i, const float* a) {
    Frame f{task.snapshot(*env, static_cast<int>(i)), {}};
    if (a != nullptr) f.action.assign(a, a + ad);
    rec[i].node->try_put(std::move(f));
  };
  for (std::size_t v = 0; v < rec.size(); ++v) record(v, nullptr);

  std::vector<float> plan(static_cast<std::size_t>(n) * ta * ad), act(static_cast<std::size_t>(n) * ad);
  int                step = 0;
  // One replanning call per message; the node sends itself the next call until every episode ended.
  std::unique_ptr<tbb::flow::function_node<std::uint64_t, tbb::flow::continue_msg>> rollout;
  rollout = std::make_unique<tbb::flow::function_node<std::uint64_t, tbb::flow::continue_msg>>(
      g, tbb::flow::serial, [&](std::uint64_t call) {
        const auto tp = std::chrono::steady_clock::now();
        source.act(history, plan, call);
        r.policy_seconds += std::chrono::duration<double>(std::chrono::steady_clock::now() - tp).count();
        for (std::size_t k = 0; k < ta && step < protocol.max_steps; ++k, ++step) {
          for (std::size_t i = 0; i < static_cast<std::size_t>(n); ++i) {
            const std::span<float> a(&act[i * ad], ad);
            if (done[i]) task.idle_action(*env, static_cast<int>(i), a);
            else std::copy_n(&plan[(i * ta + k) * ad], ad, a.begin());
          }
          const auto te = std::chrono::steady_clock::now();
          env->step(act);
          r.env_seconds += std::chrono::duration<double>(std::chrono::steady_clock::now() - te).count();
          for (std::size_t i = 0; i < static_cast<std::size_t>(n); ++i) {
            if (done[i]) continue;
            auto&        e = r.episodes[i];
            const double reward = score_field.empty() ? env->reward()[i] : score_field[i];
            e.steps = step + 1;
            e.score = protocol.score == EvalProtocol::Score::max_reward ? std::max(e.score, reward) : reward;
            for (std::size_t m = 0; m < max_fields.size(); ++m)
              e.maxima[m].second = std::max(e.maxima[m].second, static_cast<double>(max_fields[m][i]));
            if (i < rec.size()) record(i, &act[i * ad]);
            if (env->terminated()[i]) {
              e.success = true;
              done[i]   = true;
            }
            if (env->failed()[i]) {
              e.failed = true;
              done[i]  = true;
            }
            if (env->truncated()[i]) done[i] = true;  // the env's own time limit (at most max_steps)
            push_obs(i, /*fill_all=*/false);  // drop the oldest step, append the newest
          }
        }
        const bool all_done = std::all_of(done.begin(), done.end(), [](bool d) { return d; });
        if (step < protocol.max_steps && !all_done) rollout->try_put(call + 1);
        return tbb::flow::continue_msg{};
      });
  rollout->try_put(0);
  g.wait_for_all();  // rethrows an exception from any node
  for (auto& rv : rec) rv.writer->finish();

  summarize(r, protocol);
  r.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  return r;
}

void summarize(EvalResult& r, const EvalProtocol& protocol) {
  r.failed_episodes = 0;
  r.test_mean_score = r.test_success_rate = r.train_mean_score = r.train_success_rate = 0;
  double ts = 0, tsucc = 0, rs = 0, rsucc = 0;
  int    nt = 0, nr = 0;
  for (const auto& e : r.episodes) {
    r.failed_episodes += e.failed;
    if (e.test) { ts += e.score; tsucc += e.success; ++nt; }
    else { rs += e.score; rsucc += e.success; ++nr; }
  }
  if (nt) { r.test_mean_score = ts / nt; r.test_success_rate = tsucc / nt; }
  if (nr) { r.train_mean_score = rs / nr; r.train_success_rate = rsucc / nr; }
  r.grouped = !protocol.seed_groups.empty();
  std::vector<double> all, ok;
  for (const auto& e : r.episodes) {
    if (!e.test) continue;
    all.push_back(e.score);
    if (!e.failed) ok.push_back(e.score);
  }
  r.test_stats    = ScoreStats::of(all);
  r.test_stats_ok = ScoreStats::of(ok);
}

EvalResult gather_evaluation(const dist::Communicator& comm, const EvalResult& mine, const EvalProtocol& protocol) {
  if (!comm.distributed()) return mine;
  // Episodes as CBOR (doubles as their 8 bytes, so the gathered scores are exactly the computed ones).
  nlohmann::json eps = nlohmann::json::array();
  for (const auto& e : mine.episodes) {
    nlohmann::json maxima = nlohmann::json::array();
    for (const auto& [name, v] : e.maxima) maxima.push_back({name, v});
    eps.push_back({e.seed, e.group_seed, e.group_episode, e.test, e.score, e.success, e.failed, e.steps, maxima});
  }
  const auto     cbor = nlohmann::json::to_cbor(eps);
  EvalResult     all  = mine;
  all.episodes.clear();
  for (const auto& bytes : comm.all_gather_bytes(std::string(cbor.begin(), cbor.end()))) {
    for (const auto& j : nlohmann::json::from_cbor(bytes)) {
      EpisodeResult e;
      e.seed          = j[0].get<std::uint64_t>();
      e.group_seed    = j[1].get<std::uint64_t>();
      e.group_episode = j[2].get<int>();
      e.test          = j[3].get<bool>();
      e.score         = j[4].get<double>();
      e.success       = j[5].get<bool>();
      e.failed        = j[6].get<bool>();
      e.steps         = j[7].get<int>();
      for (const auto& m : j[8]) e.maxima.emplace_back(m[0].get<std::string>(), m[1].get<double>());
      all.episodes.push_back(std::move(e));
    }
  }
  summarize(all, protocol);
  return all;
}

EvalResult evaluate_expert(const Task& task, const EvalProtocol& protocol, const EvalOptions& options) {
  if (!task.expert) fail("task {} has no scripted expert", task.name);
  auto         expert = std::make_shared<Task::Expert>(task.expert());
  BatchedEnv*  bound  = nullptr;
  ActionSource source;
  source.n_obs_steps    = 1;
  source.n_action_steps = 1;  // the expert decides every env step from the state it sees
  source.bind = [expert, &bound](BatchedEnv& env) {
    bound = &env;
    expert->begin(env);
  };
  source.act = [expert, &bound](const FieldBatch&, std::span<float> actions, std::uint64_t) { expert->act(*bound, actions); };
  return evaluate(task, protocol, source, options);
}

}  // namespace loom::runtime
