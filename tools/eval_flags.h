// The --eval-* flags `loom train` and `loom study` share: each given one replaces the value of the
// config's train.eval (whose presets hold the task's protocol: pusht 50 test + 6 train episodes of
// 300 steps, clothfold DMfD's 100 episodes of 100 steps).
#pragma once

#include <CLI/CLI.hpp>

#include <cstdint>

#include "runtime/train/periodic_eval.h"

namespace loom::tools {

inline void add_eval_override_flags(CLI::App& cmd, runtime::PeriodicEvalOverrides& o) {
  cmd.add_option("--eval-every", o.every, "Evaluate the EMA weights every N steps (0 = only at the end of a study run; "
                 "default: the config's, presets 0)")->check(CLI::Range(std::int64_t{0}, std::int64_t{100000000}));
  cmd.add_option("--eval-episodes", o.test_episodes, "Test episodes per evaluation (default: the config's, the task's "
                 "protocol: pusht 50 from seed 100000, clothfold 100 = DMfD's 5 seeds x 20)")->check(CLI::Range(0, 100000));
  cmd.add_option("--eval-train-episodes", o.train_episodes, "Train-seed episodes per evaluation (seeds 0..; default: "
                 "the config's, pusht 6, clothfold 0)")->check(CLI::Range(0, 100000));
  cmd.add_option("--eval-max-steps", o.max_steps, "Env steps per evaluation episode (default: the config's, pusht 300, "
                 "clothfold 100)")->check(CLI::Range(1, 100000));
  cmd.add_option("--eval-sampler", o.sampler, "Evaluation sampler (default: the policy's, DDPM 100)")
      ->check(CLI::IsMember({"ddpm", "ddim"}));
  cmd.add_option("--eval-inference-steps", o.inference_steps, "Evaluation denoising steps (e.g. 10 with ddim)")
      ->check(CLI::Range(1, 1000));
}

}  // namespace loom::tools
