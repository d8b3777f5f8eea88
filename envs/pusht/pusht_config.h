// PushT's env settings as a config (common/config.h field table), for config files and --set.
#pragma once

#include "common/config.h"
#include "envs/pusht/pusht.h"

namespace loom::envs::pusht {

const config::Table<PushTConfig>& config_table(const PushTConfig*);

}  // namespace loom::envs::pusht
