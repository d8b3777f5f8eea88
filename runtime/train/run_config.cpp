#include "runtime/train/run_config.h"

#include <fmt/ranges.h>

#include <filesystem>
#include <set>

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

namespace {

// The sizes of a group's presets: the last '_' part of each name ("cpu", "paper", "tiny").
std::set<std::string> preset_sizes(const std::string& group) {
  std::set<std::string> sizes;
  for (const auto& name : config::preset_names(group))
    if (const auto u = name.rfind('_'); u != std::string::npos && name.find('/', group.size() + 1) == std::string::npos)
      sizes.insert(name.substr(u + 1));
  return sizes;
}

}  // namespace

std::string train_preset_name(const std::string& config, const std::string& regime, const std::string& backbone,
                              const TrainPresets& presets) {
  if (const auto full = config::preset_name("", config); full && full->rfind(presets.group + "/", 0) == 0) return *full;
  if (!preset_sizes(presets.group).count(config)) return "";
  return fmt::format("{}/{}_{}_{}", presets.group, regime, backbone.empty() ? presets.backbone : backbone, config);
}

std::pair<models::PolicyConfig, TrainConfig> resolve_train_config(const std::string& config, const std::string& regime,
                                                                  const std::string& backbone,
                                                                  const std::vector<std::string>& sets,
                                                                  const TrainPresets& presets) {
  const std::string preset = train_preset_name(config, regime, backbone, presets);
  if (!preset.empty() && !config::embedded_configs().count(preset))
    fail("--config {}: no preset {} (regime \"{}\", backbone \"{}\"; presets: {})", config, preset, regime,
         backbone.empty() ? presets.backbone : backbone, fmt::join(config::preset_names(presets.group), ", "));
  if (preset.empty() && !std::filesystem::is_regular_file(config))
    fail("--config: '{}' is neither a preset ({}, {}/<regime>_<backbone>_<size>) nor a readable JSON file", config,
         fmt::join(preset_sizes(presets.group), ", "), presets.group);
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
