// The normalizers a policy is trained and run with, saved in every checkpoint's config.
#pragma once

#include <nlohmann/json.hpp>
#include <string>

#include "models/normalizer.h"
#include "runtime/data/obs_feed.h"

namespace loom::runtime {

// Limits normalizers (DP's default) of the policy's vector inputs by field name, and of the
// action, saved in the checkpoint config as {"action": ..., "<field>": ...}. Images use DP's fixed
// range map (runtime/data/obs_feed.h).
struct PolicyNormalizers {
  FieldNormalizers        inputs;  // "state", "agent_pos", ...
  models::FieldNormalizer action;
  nlohmann::json           to_json() const;
  // Reads today's format and the earlier {"obs", "action", "agent_pos"} one ("obs" is "state").
  static PolicyNormalizers from_json(const nlohmann::json& j, const std::string& what);
};

}  // namespace loom::runtime
