// SoftGym ClothFold's performance metric (the seed's equations 1 and 2; reference section 1.4).
// Fold groups come from the grid columns: G_a = columns 0 .. dimx/2 - 1, G_b the mirror columns
// dimx-1-j of the same rows (the middle column of an odd grid is in neither). G_a is the half that
// is folded over; G_b should stay where it was at reset.
#pragma once

#include <Eigen/Core>

#include <cstdint>
#include <vector>

namespace loom::envs::cloth {

struct FoldGroups {
  std::vector<std::int32_t> a, b;  // [M] each, index-paired: a[i] folds onto b[i]
};

FoldGroups fold_groups(int dimx, int dimy);

// Equation 1's two terms, in m: group = mean_i |p(a_i) - p(b_i)|, fixation = mean_i |p(b_i) - p_init(b_i)|.
// pos and init_pos are [3n] (particle-major xyz).
struct FoldDistances {
  double group = 0.0, fixation = 0.0;
};
FoldDistances fold_distances(const FoldGroups& g, Eigen::Ref<const Eigen::VectorXd> pos,
                             Eigen::Ref<const Eigen::VectorXd> init_pos);

// Equation 1: P = -(group + 1.2 * fixation).
double fold_performance(const FoldGroups& g, Eigen::Ref<const Eigen::VectorXd> pos,
                        Eigen::Ref<const Eigen::VectorXd> init_pos);

// Equation 2: (P - P_init) / (0 - P_init); 1 = perfect fold, 0 = no progress.
double normalized_performance(double perf, double perf_init);

}  // namespace loom::envs::cloth
