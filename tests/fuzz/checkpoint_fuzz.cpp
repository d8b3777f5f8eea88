// Training checkpoints (graph/checkpoint.h) on both paths that read one:
//  - evaluation (`loom eval`): the metadata's policy config, normalizers, step and EMA flag
//    (runtime::read_checkpoint_policy, PolicyRunner's first step), then the noise scheduler;
//  - resuming (`loom train --resume`): load_checkpoint into parameter, AdamW and EMA stores, then
//    the saved config's policy, train and normalizer sections read back as the trainer reads them.
// The stores are a fixed two-tensor model (fuzz_seeds writes checkpoints of it): building a policy
// from a fuzzed config would spend each input in model construction, not in the loader.
#include <cstdint>

#include "common/config.h"
#include "graph/checkpoint.h"
#include "graph/safetensors.h"
#include "models/diffusion/noise_scheduler.h"
#include "runtime/eval/policy_runner.h"
#include "runtime/train/train_config.h"
#include "tests/fuzz/fuzz_checkpoint_model.h"
#include "tests/fuzz/fuzz_util.h"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  using namespace loom;
  const fuzz::ScratchDir dir;
  const auto             path = dir.write("in.checkpoint.safetensors", fuzz::as_text(data, size));
  fuzz::expect_loom_errors_only([&] {
    const auto file = graph::read_safetensors(path);
    const auto meta = runtime::read_checkpoint_policy(path, file);
    models::NoiseScheduler sched(meta.cfg.scheduler);
    (void)sched;
  });
  fuzz::expect_loom_errors_only([&] {
    fuzz::CheckpointModel model;
    graph::Checkpoint     ck = model.checkpoint();
    graph::load_checkpoint(path, ck);
    const auto what  = path.string();
    const auto saved = config::parse(ck.config, what + ": config metadata");
    for (const char* key : {"policy", "train", "normalizer"})
      if (!saved.is_object() || !saved.contains(key)) fail("{}: config metadata lacks '{}'", what, key);
    (void)models::PolicyConfig::from_json(saved.at("policy"), what);
    (void)runtime::TrainConfig::from_json(saved.at("train"), what);
    (void)runtime::PolicyNormalizers::from_json(saved.at("normalizer"), what);
  });
  return 0;
}
