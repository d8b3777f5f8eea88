// ClothFold's settings as config files: the field tables of the physics, solver, renderer, task
// and expert configs (common/config.h), and the presets under configs/clothfold/. A ClothFold
// config file is {"env": ClothFoldConfig, "expert": ClothExpertConfig}; `loom env clothfold`,
// `loom demos` and loom_cloth_bench read the same file.
#pragma once

#include <string>
#include <vector>

#include "common/config.h"
#include "envs/cloth/cloth_expert.h"
#include "envs/cloth/cloth_fold.h"

namespace loom::envs::cloth {

const config::Table<ClothPhysics>&      config_table(const ClothPhysics*);
const config::Table<IntegratorConfig>&  config_table(const IntegratorConfig*);
const config::Table<ProjectionConfig>&  config_table(const ProjectionConfig*);
const config::Table<XpbdConfig>&        config_table(const XpbdConfig*);
const config::Table<ClothCamera>&       config_table(const ClothCamera*);
const config::Table<ClothRenderConfig>& config_table(const ClothRenderConfig*);
const config::Table<ClothFoldConfig>&   config_table(const ClothFoldConfig*);
const config::Table<ClothExpertConfig>& config_table(const ClothExpertConfig*);
const config::EnumNames<Method>&         config_enum(const Method*);
const config::EnumNames<Preconditioner>& config_enum(const Preconditioner*);

// A ClothFold run's settings (env and scripted expert).
struct ClothRunConfig {
  ClothFoldConfig   env;
  ClothExpertConfig expert;
};
const config::Table<ClothRunConfig>& config_table(const ClothRunConfig*);

// --config FILE|PRESET (a preset: "cpu", "softgym" or "clothfold/cpu", ...) then the --set
// assignments, checked; errors name the file or assignment and the key.
ClothRunConfig load_cloth_config(const std::string& file_or_preset, const std::vector<std::string>& sets = {});

// What the ClothFold commands resolve: `config` if given, else the preset of `resolution`; a
// non-empty `expert` ("gentle", "dmfd": configs/clothfold/expert/<name>.json) replaces its
// expert; then the --set assignments.
ClothRunConfig resolve_cloth_config(const std::string& config, const std::string& resolution,
                                    const std::string& expert, const std::vector<std::string>& sets);

}  // namespace loom::envs::cloth
