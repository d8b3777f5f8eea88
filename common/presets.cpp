#include "common/presets.h"

#include "common/error.h"

namespace loom::config {

std::optional<std::string> preset_name(const std::string& group, const std::string& given) {
  const auto& m = embedded_configs();
  if (m.count(given)) return given;
  if (!group.empty() && m.count(group + "/" + given)) return group + "/" + given;
  return std::nullopt;
}

std::vector<std::string> preset_names(const std::string& group) {
  std::vector<std::string> out;
  for (const auto& [name, text] : embedded_configs())
    if (group.empty() || name.rfind(group + "/", 0) == 0) out.push_back(name);
  return out;
}

std::string source_name(const std::string& preset_or_file) {
  return embedded_configs().count(preset_or_file) ? "preset " + preset_or_file : preset_or_file;
}

Json load_json(const std::string& preset_or_file) {
  const auto& m = embedded_configs();
  if (const auto it = m.find(preset_or_file); it != m.end()) return parse(std::string(it->second), source_name(preset_or_file));
  return parse_file(preset_or_file);
}

}  // namespace loom::config
