// PushT rendering cost per frame (Google Benchmark; run from the release build):
//   build/release/tools/loom_render_bench
// Frames cycle through the dataset's recorded states (the states rollouts actually see).
#include <benchmark/benchmark.h>

#include <vector>

#include "common/shared_data.h"
#include "envs/dataset/zarr.h"
#include "envs/pusht/pusht_contacts.h"
#include "envs/pusht/pusht_render.h"

namespace {

using namespace loom::envs::pusht;

const std::vector<SceneState>& dataset_states() {
  static const std::vector<SceneState> states = [] {
    const auto raw = loom::envs::ZarrArray::open(loom::shared_path("data/pusht/pusht_cchi_v7_replay.zarr/data/state")).read_f32();
    std::vector<SceneState> s;
    for (std::size_t i = 0; i + 5 <= raw.size(); i += 5) s.push_back(scene_from_state(std::span<const float, 5>(&raw[i], 5)));
    return s;
  }();
  return states;
}

// Arg 1: with pymunk's contact marks (the default, as the reference), 0: without.
void BM_ObsFast(benchmark::State& st) {
  const auto&               states = dataset_states();
  const ObsRenderer&        r      = obs_renderer();
  const bool                marks  = st.range(0) != 0;
  std::vector<std::uint8_t> out(kObsBytes);
  std::size_t               i = 0;
  for (auto _ : st) {
    r.render(states[i++ % states.size()], out, marks);
    benchmark::DoNotOptimize(out.data());
  }
  st.SetItemsProcessed(st.iterations());
}
BENCHMARK(BM_ObsFast)->Arg(1)->Arg(0);

void BM_ContactMarks(benchmark::State& st) {
  const auto& states = dataset_states();
  std::size_t i = 0;
  for (auto _ : st) benchmark::DoNotOptimize(contact_marks(states[i++ % states.size()]).count);
  st.SetItemsProcessed(st.iterations());
}
BENCHMARK(BM_ContactMarks);

void BM_ObsReference(benchmark::State& st) {
  const auto&               states = dataset_states();
  std::vector<std::uint8_t> out(kObsBytes);
  std::size_t               i = 0;
  for (auto _ : st) {
    render_obs_reference(states[i++ % states.size()], out);
    benchmark::DoNotOptimize(out.data());
  }
  st.SetItemsProcessed(st.iterations());
}
BENCHMARK(BM_ObsReference);

void BM_HumanView(benchmark::State& st) {
  const auto&               states = dataset_states();
  const int                 size   = static_cast<int>(st.range(0));
  std::vector<std::uint8_t> out(static_cast<std::size_t>(size * size * 3));
  const Vec2                action{300, 200};
  std::size_t               i = 0;
  for (auto _ : st) {
    render_human_view(states[i++ % states.size()], &action, size, out);
    benchmark::DoNotOptimize(out.data());
  }
  st.SetItemsProcessed(st.iterations());
}
BENCHMARK(BM_HumanView)->Arg(512)->Arg(680);

}  // namespace

BENCHMARK_MAIN();
