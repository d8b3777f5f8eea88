// A position-based cloth solver in FleX's family (Macklin et al., "Unified Particle Physics for
// Real-Time Applications" 2014; XPBD, Macklin, Mueller, Chentanez 2016), beside the SUNDIALS
// integrator (cloth_sundials.h), which stays the accurate reference. The design is at the top of
// cloth_xpbd.cpp.
#pragma once

#include <Eigen/Core>

#include <array>
#include <cstdint>
#include <string>
#include <vector>

#include "envs/cloth/cloth_model.h"
#include "envs/cloth/cloth_solver.h"

namespace loom::envs::cloth {

// FleX's cloth-scene settings (../shared/reference/clothfold_dmfd.md section 1.1). The physical
// constants shared with the reference (particle mass, gravity, air drag, collision distances,
// friction coefficients, self-contact distance, picker radius) come from ClothPhysics.
struct XpbdConfig {
  int    substeps          = 4;     // per frame (FleX numSubsteps): 2.5 ms at frame_dt 0.01 s
  int    iterations        = 30;    // Gauss-Seidel sweeps over all constraints per substep (FleX numIterations)
  double stretch_stiffness = 0.8;   // FleX ClothStiff: fraction of a spring constraint's correction
  double bend_stiffness    = 1.0;   // applied per sweep, in [0, 1]
  double shear_stiffness   = 0.9;
  double compliance        = 0.0;   // m/N, XPBD compliance of every spring constraint; 0: FleX's rigid ones
  double sleep_threshold   = 0.02;  // m/s, FleX sleepThreshold: a slower particle keeps its position
};

// Springs (i, i - offset) for i = first + k * stride, k < count, all of one kind: no two share a
// particle, so a run is projected as independent lanes (vectorized), in the same order every time.
struct ClothXpbdRun {
  std::int32_t first = 0, count = 0, stride = 1, offset = 1;
  std::int32_t lambda0 = 0;                   // index of its first multiplier
  float        rest = 0.0f, stiffness = 1.0f;  // m, FleX stiffness in [0, 1]
};

class ClothXpbd final : public ClothSolver {
 public:
  ClothXpbd(ClothModel& model, const XpbdConfig& cfg);

  Eigen::Map<Eigen::VectorXd> state() override { return {y_.data(), y_.size()}; }
  double                      time() const override { return t_; }
  void                        restart(double t) override;
  // `substeps` equal substeps to t_end (t_stop is irrelevant: a substep never straddles a frame).
  bool advance(double t_end, double t_stop) override;
  using ClothSolver::advance;

  const IntegratorStats& stats() override { return stats_; }
  const std::string&     last_error() const override { return last_error_; }
  std::string            diagnose() override;

 private:
  void build_runs();
  void substep(double h);
  void sweep_springs(double alpha_tilde);
  void sweep_self_contacts();
  void sweep_shape_contacts(const Eigen::Vector3d* c0, const Eigen::Vector3d* c1, int num_spheres);

  ClothModel&               model_;
  XpbdConfig                cfg_;
  Eigen::VectorXd           y_;             // [6n] state: x then v
  std::vector<float>        px_, py_, pz_;  // [n] positions being projected within a substep (SoA, float: the runs vectorize)
  std::vector<float>        w_;             // [n] inverse mass in units of the particle mass: 1, or 0 if held
  std::vector<ClothXpbdRun>    runs_;          // every ClothModel spring once, in sweep order
  std::vector<float>        lambda_;        // [springs] XPBD multipliers of the substep (times 1 / particle mass)
  // contact candidates of the substep, from its predicted positions (the sweeps test only these)
  std::vector<std::array<std::int32_t, 2>> near_pairs_;   // self-contact pairs within (1 + margin) self_distance
  std::array<std::vector<std::int32_t>, 2> near_sphere_;  // free particles within (1 + margin) of each picker's reach
  double                    t_ = 0.0;
  IntegratorStats           stats_;
  std::string               last_error_;
};

}  // namespace loom::envs::cloth
