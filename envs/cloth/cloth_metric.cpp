#include "envs/cloth/cloth_metric.h"

#include "common/error.h"

namespace loom::envs::cloth {

FoldGroups fold_groups(int dimx, int dimy) {
  LOOM_CHECK(dimx >= 2 && dimy >= 1, "fold groups need dimx >= 2, got {}x{}", dimx, dimy);
  FoldGroups g;
  const int  x_split = dimx / 2;
  for (int r = 0; r < dimy; ++r)
    for (int c = 0; c < x_split; ++c) {
      g.a.push_back(r * dimx + c);
      g.b.push_back(r * dimx + (dimx - 1 - c));
    }
  return g;
}

FoldDistances fold_distances(const FoldGroups& g, Eigen::Ref<const Eigen::VectorXd> pos,
                             Eigen::Ref<const Eigen::VectorXd> init_pos) {
  FoldDistances d;
  for (std::size_t i = 0; i < g.a.size(); ++i) {
    d.group += (pos.segment<3>(3 * g.a[i]) - pos.segment<3>(3 * g.b[i])).norm();
    d.fixation += (pos.segment<3>(3 * g.b[i]) - init_pos.segment<3>(3 * g.b[i])).norm();
  }
  const double m = static_cast<double>(g.a.size());
  d.group /= m;
  d.fixation /= m;
  return d;
}

double fold_performance(const FoldGroups& g, Eigen::Ref<const Eigen::VectorXd> pos,
                        Eigen::Ref<const Eigen::VectorXd> init_pos) {
  const FoldDistances d = fold_distances(g, pos, init_pos);
  return -(d.group + 1.2 * d.fixation);
}

double normalized_performance(double perf, double perf_init) { return (perf - perf_init) / (0.0 - perf_init); }

}  // namespace loom::envs::cloth
