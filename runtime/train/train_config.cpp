#include "runtime/train/train_config.h"

namespace loom::runtime {

const config::Table<TrainConfig>& config_table(const TrainConfig*) {
  using C = TrainConfig;
  return config::make_table<C>([](config::Table<C>& t) {
    auto positive = [](auto v) { return v >= 1; };
    auto non_negative = [](auto v) { return v >= 0; };
    // upper bounds where a value beyond them can only be a typo or hostile input
    t.field("batch_size", &C::batch_size, "windows per optimizer step")
        .check([](auto v) { return v >= 1 && v <= 65536; }, "in [1, 65536]");
    t.field("batch_shards", &C::batch_shards,
            "equal parts of each batch whose gradients are summed in part order (a data-parallel run spreads them "
            "over its ranks; the result depends on this, not on the rank count)")
        .check([](const C& c, int v) { return v >= 1 && v <= c.batch_size && c.batch_size % v == 0; },
               "a divisor of batch_size")
        .written_unless_default();
    t.field("steps", &C::steps, "optimizer steps").check(positive, ">= 1");
    t.field("lr", &C::lr, "AdamW learning rate after warm-up").check([](double v) { return v > 0 && v <= 1; }, "in (0, 1]");
    t.field("beta1", &C::beta1, "AdamW beta1").check([](double v) { return v >= 0 && v < 1; }, "in [0, 1)");
    t.field("beta2", &C::beta2, "AdamW beta2").check([](double v) { return v >= 0 && v < 1; }, "in [0, 1)");
    t.field("weight_decay", &C::weight_decay, "unet: every parameter; transformer: Linear/attention weights")
        .check([](double v) { return v >= 0 && v <= 1; }, "in [0, 1]");
    t.field("obs_encoder_weight_decay", &C::obs_encoder_weight_decay, "transformer backbone: the observation encoder's")
        .check([](double v) { return v >= 0 && v <= 1; }, "in [0, 1]");
    t.field("warmup_steps", &C::warmup_steps, "linear LR warm-up steps").check(non_negative, ">= 0");
    t.field("ema", &C::ema, "keep DP's EMA of the weights");
    t.field("checkpoint_every", &C::checkpoint_every, "steps between checkpoints").check(positive, ">= 1");
    t.field("log_every", &C::log_every, "steps between metrics lines").check(positive, ">= 1");
    t.field("seed", &C::seed, "seed of initialization, shuffling and noise");
    t.field("eval", &C::eval, "evaluation during training");
  });
}

nlohmann::json TrainConfig::to_json() const { return config::to_json(*this); }

TrainConfig TrainConfig::from_json(const nlohmann::json& j, const std::string& what) {
  return config::from_json<TrainConfig>(j, what);
}

}  // namespace loom::runtime
