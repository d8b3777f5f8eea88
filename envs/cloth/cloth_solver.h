// The interface ClothFold steps a cloth through: the SUNDIALS integrator (cloth_sundials.h, the
// accurate reference) and the position-based solver (cloth_xpbd.h, FleX's method family) both
// implement it, so the env picks one by IntegratorConfig::method and is otherwise unchanged.
// The state is [x (3n) | v (3n)] (m, m/s) in both; held particles are ClothModel's kinematic ones,
// whose v the env sets to the picker's velocity.
#pragma once

#include <Eigen/Core>

#include <functional>
#include <memory>
#include <string>

namespace loom::envs::cloth {

class ClothModel;
struct IntegratorConfig;

// Cumulative solver work since construction (summed over CVodeReInit calls). The position-based
// solver counts its substeps as steps and its constraint sweeps as newton_iters.
struct IntegratorStats {
  long   steps = 0, rhs_evals = 0, newton_iters = 0, krylov_iters = 0;
  long   prec_setups = 0, prec_solves = 0, conv_fails = 0, err_fails = 0, reinits = 0;
  long   retries = 0;       // arkode_euler: frames redone with retry_factor x the substeps
  double cvode_seconds = 0.0;   // wall time inside the solver (CVode(), or the substeps)
  double rhs_seconds = 0.0, psetup_seconds = 0.0, psolve_seconds = 0.0;
  // xpbd: wall time in the sweeps' spring constraints, self-contacts, and ground + picker contacts
  double spring_seconds = 0.0, self_contact_seconds = 0.0, shape_contact_seconds = 0.0;
};

class ClothSolver {
 public:
  virtual ~ClothSolver() = default;

  // The state [x (3n) | v (3n)]. Edit it, then restart().
  virtual Eigen::Map<Eigen::VectorXd> state() = 0;
  virtual double                      time() const = 0;
  // Restart at time t from state() after any discontinuity (a teleported particle, a pick).
  virtual void restart(double t) = 0;
  // Integrates to t_end and never steps past t_stop (>= t_end). False on failure (last_error()).
  virtual bool advance(double t_end, double t_stop) = 0;
  bool         advance(double t_end) { return advance(t_end, t_end); }

  virtual const IntegratorStats& stats() = 0;

  // A geometric projection of the state [6n] (ClothFold's contact projection, cloth_projection.h),
  // edited in place; it returns whether it changed anything. A solver that can apply it inside
  // its own steps (CVODE's projection hook) says so with projects_inside() and takes it here; for
  // the others the caller projects after advance() and restarts.
  using Projection = std::function<bool(Eigen::Ref<Eigen::VectorXd> y)>;
  virtual bool projects_inside() const { return false; }
  virtual void set_projection(Projection) {}
  virtual const std::string&     last_error() const = 0;
  virtual std::string            diagnose() = 0;  // one line on the last step, for traces
};

// The solver IntegratorConfig::method names, on `model` (which must outlive it).
std::unique_ptr<ClothSolver> make_cloth_solver(ClothModel& model, const IntegratorConfig& cfg);

}  // namespace loom::envs::cloth
