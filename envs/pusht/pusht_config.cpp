#include "envs/pusht/pusht_config.h"

namespace loom::envs::pusht {

const config::Table<PushTConfig>& config_table(const PushTConfig*) {
  using C = PushTConfig;
  return config::make_table<C>([](config::Table<C>& t) {
    t.field("legacy_set_state", &C::legacy_set_state, "set block position, then angle (the dataset's order)");
    t.field("max_steps", &C::max_steps, "control steps per episode").check([](int v) { return v >= 1; }, ">= 1");
    t.field("render_image", &C::render_image, "also write the 96x96 RGB observation image");
  });
}

}  // namespace loom::envs::pusht
