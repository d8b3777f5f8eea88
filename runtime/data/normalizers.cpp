#include "runtime/data/normalizers.h"

#include "common/error.h"

namespace loom::runtime {

nlohmann::json PolicyNormalizers::to_json() const {
  nlohmann::json j = {{"action", action.to_json()}};
  for (const auto& [name, n] : inputs) j[name] = n.to_json();
  return j;
}

PolicyNormalizers PolicyNormalizers::from_json(const nlohmann::json& j, const std::string& what) {
  if (!j.is_object() || !j.contains("action")) fail("{}: normalizer needs an 'action' entry", what);
  PolicyNormalizers n{{}, models::FieldNormalizer::from_json(j["action"], what + ".action")};
  for (const auto& [k, v] : j.items()) {
    if (k == "action") continue;
    n.inputs.emplace(k == "obs" ? "state" : k, models::FieldNormalizer::from_json(v, what + "." + k));
  }
  return n;
}

}  // namespace loom::runtime
