// Config presets: the JSON files under configs/, embedded at build time (cmake/EmbedConfigs.cmake),
// named by their path without ".json" ("pusht/state_unet_cpu", "clothfold/softgym"). Commands take
// `--config FILE|PRESET` and `--set key.path=value` and resolve them here.
#pragma once

#include <map>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include "common/config.h"

namespace loom::config {

const std::map<std::string, std::string_view>& embedded_configs();  // name -> file text

// The preset `given` names: itself if it is a preset's full name, else "<group>/<given>" if that
// is one; nullopt if neither (then it is a file name).
std::optional<std::string> preset_name(const std::string& group, const std::string& given);
std::vector<std::string>   preset_names(const std::string& group);  // e.g. every "pusht/..." preset

// A preset's JSON (`name` as embedded_configs() keys it) or a file's, duplicate keys rejected.
// The source for errors is "preset NAME" or the file's path.
Json        load_json(const std::string& preset_or_file);
std::string source_name(const std::string& preset_or_file);

// v with the assignments applied (checked one by one).
template <HasTable T>
T with_sets(const T& v, const std::vector<std::string>& sets) {
  T out = v;
  for (const auto& s : sets) {
    Json j;
    {  // with the keys written only off their defaults (written_unless_default), so --set can name them
      const WritingForSet all_keys;
      j = to_json(out);
    }
    apply_set(j, s);
    try {
      out = from_json<T>(j, "");  // the message names the key path
    } catch (const Error& e) {
      throw Error("--set " + s + ": " + e.what());
    }
  }
  return out;
}

// Reads a complete T from the preset or file, then applies each --set assignment (on the resolved
// config's JSON, so keys must exist) and rereads it; errors name the file or the assignment.
template <HasTable T>
T load(const std::string& preset_or_file, const std::vector<std::string>& sets) {
  T v = from_json<T>(load_json(preset_or_file), source_name(preset_or_file) + ":");
  return with_sets(v, sets);
}

}  // namespace loom::config
