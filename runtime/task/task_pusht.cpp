// PushT as a task (pusht.md): DP's low-dim state is the 9 block keypoints then the agent position
// (20 values), its image policies read the 96x96 observation image and the agent position, and its
// env runner's protocol is 50 test seeds from 100000 and 6 train seeds from 0, 300 steps, score =
// the max reward, success = coverage above 0.95 (the env terminates there).
#include "envs/pusht/pusht.h"
#include "envs/pusht/pusht_render.h"
#include "runtime/task/task.h"

namespace loom::runtime {

Task pusht_task(const nlohmann::json& /*record*/) {
  Task t;
  t.name   = "pusht";
  t.inputs = {
      {.name = "state", .dataset = {{"obs/keypoint"}, {"obs/state", 0, 2}}, .env = {{"keypoints"}}},
      {.name = "agent_pos", .dataset = {{"obs/state", 0, 2}}, .env = {{"state", 0, 2}}},
      {.name = "image", .dataset = {{"obs/img"}}, .env = {{"image"}}},
      {.name = "action", .dataset = {{"actions"}}, .env = {}},
  };
  t.protocol.episode_max = {{"coverage", "max_coverage"}};
  t.make_env = [](int n, const std::vector<std::string>& fields, int max_steps) -> std::unique_ptr<BatchedEnv> {
    envs::pusht::PushTConfig c;
    c.max_steps    = max_steps;
    c.render_image = std::find(fields.begin(), fields.end(), "image") != fields.end();
    return std::make_unique<BatchOf<envs::pusht::PushT>>(c, n);
  };
  // A finished env holds its agent still: the target is where the agent is.
  t.idle_action = [](BatchedEnv& env, int i, std::span<float> action) {
    const auto st = env.buffers().field<float>("state");
    action[0]     = st[static_cast<std::size_t>(i) * 5];
    action[1]     = st[static_cast<std::size_t>(i) * 5 + 1];
  };
  t.snapshot = [](BatchedEnv& env, int i) {
    const auto st = env.buffers().field<float>("state").subspan(static_cast<std::size_t>(i) * 5, 5);
    return std::vector<float>(st.begin(), st.end());
  };
  // The human view with the red marker of the last target (DP's VideoRecordingWrapper).
  t.render = [](std::span<const float> state, const float* action, int size, std::span<std::uint8_t> rgb) {
    const envs::pusht::Vec2 a{action ? action[0] : 0.0f, action ? action[1] : 0.0f};
    envs::pusht::render_human_view(envs::pusht::scene_from_state(std::span<const float, 5>(state.data(), 5)),
                                   action ? &a : nullptr, size, rgb);
  };
  return t;
}

}  // namespace loom::runtime
