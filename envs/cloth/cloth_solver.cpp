#include "envs/cloth/cloth_solver.h"

#include "envs/cloth/cloth_sundials.h"
#include "envs/cloth/cloth_xpbd.h"

namespace loom::envs::cloth {

std::unique_ptr<ClothSolver> make_cloth_solver(ClothModel& model, const IntegratorConfig& cfg) {
  if (cfg.method == Method::xpbd) return std::make_unique<ClothXpbd>(model, cfg.xpbd);
  return std::make_unique<ClothIntegrator>(model, cfg);
}

}  // namespace loom::envs::cloth
