#include "runtime/train/run_config.h"

#include <fmt/ranges.h>

#include <filesystem>

#include "common/error.h"
#include "common/presets.h"

namespace loom::runtime {

const config::Table<TrainRunConfig>& config_table(const TrainRunConfig*) {
  using C = TrainRunConfig;
  return config::make_table<C>([](config::Table<C>& t) {
    t.field("policy", &C::policy, "the diffusion policy (models/policy/diffusion_policy.h)");
    t.field("train", &C::train, "the optimizer, schedule and checkpoints (runtime/train/train_config.h)");
  });
}

std::string train_preset_name(const std::string& config, const std::string& regime, const std::string& backbone) {
  if (const auto full = config::preset_name("", config); full && full->rfind("pusht/", 0) == 0) return *full;
  if (config != "cpu" && config != "paper") return "";
  return fmt::format("pusht/{}_{}_{}", regime, backbone.empty() ? "unet" : backbone, config);
}

std::pair<models::PolicyConfig, TrainConfig> resolve_train_config(const std::string& config, const std::string& regime,
                                                                  const std::string& backbone,
                                                                  const std::vector<std::string>& sets) {
  const std::string preset = train_preset_name(config, regime, backbone);
  if (!preset.empty() && !config::embedded_configs().count(preset))
    fail("--config {}: no preset {} (regime \"{}\", backbone \"{}\"; presets: {})", config, preset, regime, backbone,
         fmt::join(config::preset_names("pusht"), ", "));
  if (preset.empty() && !std::filesystem::is_regular_file(config))
    fail("--config: '{}' is neither a preset (cpu, paper, pusht/<regime>_<backbone>_<cpu|paper>) nor a readable JSON file",
         config);
  const std::string source = preset.empty() ? config : "preset " + preset;
  auto              j      = config::load_json(preset.empty() ? config : preset);
  if (!j.is_object() || !j.contains("policy")) fail("--config {}: missing field 'policy'", source);
  // A run's config.json is a config too: its record of the data (normalizer, sizes) is not read.
  for (const char* record : {"normalizer", "windows", "episodes", "parameters"}) j.erase(record);
  TrainRunConfig c;
  config::read_into(j, c, source + ":");
  if (!backbone.empty() && backbone != c.policy.backbone)
    fail("--backbone {} but the config {} has backbone \"{}\" (edit its policy.backbone, or drop --backbone)", backbone,
         config, c.policy.backbone);
  c = config::with_sets(c, sets);
  return {c.policy, c.train};
}

}  // namespace loom::runtime
