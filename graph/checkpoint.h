// Training checkpoints as one safetensors file: the weights under their own names (DP's state_dict
// keys), the AdamW moments as "optimizer.exp_avg.<name>" / "optimizer.exp_avg_sq.<name>", the EMA
// weights as "ema.<name>", and in the metadata the format tag, the step counters and the config
// (a JSON string). Written atomically; loading checks every name and shape against the stores it
// fills before changing any of them.
#pragma once

#include <cstdint>
#include <filesystem>
#include <map>
#include <string>

#include "graph/optim.h"
#include "graph/param_store.h"

namespace loom::graph {

struct Checkpoint {
  ParamStore*  params = nullptr;  // required
  AdamW*       opt    = nullptr;  // optional: saved/loaded when set
  Ema*         ema    = nullptr;  // optional
  std::int64_t step   = 0;        // training step
  std::string  config = "{}";     // the run's configuration, JSON
};

// A non-negative integer metadata entry (decimal digits only: "1e3" or "-100" are errors naming the
// file and the key).
std::int64_t checkpoint_counter(const std::string& file, const std::map<std::string, std::string>& metadata,
                                const std::string& key);

void save_checkpoint(const std::filesystem::path& path, const Checkpoint& ck);
// Fills ck's stores (which must already hold every parameter, with the same shapes), step and
// config. The file must contain exactly the tensors ck asks for.
void load_checkpoint(const std::filesystem::path& path, Checkpoint& ck);

}  // namespace loom::graph
