// Compatibility alias: Rng lives in common/rng.h (below graph/ and envs/).
#pragma once

#include "common/rng.h"

namespace loom::graph { using Rng = loom::Rng; }
