// A trained policy's open-loop predictions on recorded demonstrations (a diagnostic, not a test):
// for each chosen demo and step t, the policy sees the demo's own observations of steps
// t - To + 1 .. t and its first executed action is printed beside the demo's action at t, with the
// mean absolute error per action dimension over every step of those demos. A policy that matches
// here but fails in closed loop compounds its errors; one that does not match is undertrained.
// State policies only (obs/key_point or the task's "state" input as the dataset stores it).
//   loom_policy_open_loop CHECKPOINT DATASET [DEMO ...] [--print-every K]   (default demos 0; K 10)
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <algorithm>
#include <string>
#include <vector>

#include "common/error.h"
#include "envs/dataset/hdf5_dataset.h"
#include "runtime/eval/policy_runner.h"
#include "runtime/task/task.h"

int main(int argc, char** argv) {
  using namespace loom;
  try {
    if (argc < 3) {
      std::fprintf(stderr, "usage: loom_policy_open_loop CHECKPOINT DATASET [DEMO ...] [--print-every K]\n");
      return 2;
    }
    std::vector<int> demos;
    int              every = 10;
    for (int i = 3; i < argc; ++i) {
      const std::string a = argv[i];
      if (a == "--print-every" && i + 1 < argc) every = std::max(1, std::atoi(argv[++i]));
      else demos.push_back(std::atoi(a.c_str()));
    }
    if (demos.empty()) demos.push_back(0);
    runtime::PolicyRunner policy(argv[1], 1, 1);
    const auto& pc = policy.config();
    if (pc.regime != "state") fail("{}: a {} policy; this program replays state policies only", argv[1], pc.regime);
    const runtime::Task task  = runtime::policy_task(runtime::task(policy.task_name(), policy.task_record()), pc);
    const auto&         slices = task.input("state").dataset;  // concatenated per row
    const auto          reader = envs::DatasetReader::open(argv[2]);
    const int           to = pc.n_obs_steps, ad = pc.action_dim, od = pc.obs_dim;
    std::vector<double> err(static_cast<std::size_t>(ad), 0.0);
    long                rows = 0;
    for (const int d : demos) {
      if (d < 0 || d >= static_cast<int>(reader.demos().size())) fail("{}: no demo {}", argv[2], d);
      const auto demo = reader.read_demo(reader.demos()[static_cast<std::size_t>(d)]);
      const auto act = demo.at("actions").f32();
      const int  len = static_cast<int>(act.size()) / ad;
      std::vector<float> obs;  // [len, od]: the slices side by side
      obs.reserve(static_cast<std::size_t>(len * od));
      std::vector<std::vector<float>> arrays;
      for (const auto& sl : slices) arrays.push_back(demo.at(sl.key).to_f32());
      for (int t = 0; t < len; ++t)
        for (std::size_t k = 0; k < slices.size(); ++k) {
          const std::size_t width = arrays[k].size() / static_cast<std::size_t>(len);
          const std::size_t b = static_cast<std::size_t>(slices[k].begin);
          const std::size_t n = slices[k].count < 0 ? width - b : static_cast<std::size_t>(slices[k].count);
          obs.insert(obs.end(), arrays[k].begin() + static_cast<std::ptrdiff_t>(t * width + b),
                     arrays[k].begin() + static_cast<std::ptrdiff_t>(t * width + b + n));
        }
      if (obs.size() != static_cast<std::size_t>(len * od))
        fail("{}: demo {}'s state rows hold {} values, the policy reads {}", argv[2], d, obs.size() / static_cast<std::size_t>(len), od);
      std::vector<float> window(static_cast<std::size_t>(to * od)), out(static_cast<std::size_t>(pc.n_action_steps * ad));
      for (int t = 0; t < len; ++t) {
        for (int k = 0; k < to; ++k) {  // the first observation repeated before the demo's start, as after a reset
          const int r = std::max(0, t - to + 1 + k);
          for (int c = 0; c < od; ++c)
            window[static_cast<std::size_t>(k * od + c)] = obs[static_cast<std::size_t>(r * od + c)];
        }
        policy.act(window, out, 0, static_cast<std::uint64_t>(t));
        for (int c = 0; c < ad; ++c)
          err[static_cast<std::size_t>(c)] += std::fabs(out[static_cast<std::size_t>(c)] - act[static_cast<std::size_t>(t * ad + c)]);
        ++rows;
        if (t % every == 0) {
          std::printf("demo %d t %3d policy:", d, t);
          for (int c = 0; c < ad; ++c) std::printf(" %6.3f", out[static_cast<std::size_t>(c)]);
          std::printf("\n            demo:  ");
          for (int c = 0; c < ad; ++c) std::printf(" %6.3f", act[static_cast<std::size_t>(t * ad + c)]);
          std::printf("\n");
        }
      }
    }
    std::printf("mean absolute error per action dimension over %ld steps:", rows);
    for (double e : err) std::printf(" %.4f", e / static_cast<double>(rows));
    std::printf("\n");
    return 0;
  } catch (const std::exception& e) {
    std::fprintf(stderr, "loom_policy_open_loop: %s\n", e.what());
    return 1;
  }
}
