// Implicit time integration of a ClothModel with SUNDIALS CVODE (BDF, Newton, preconditioned
// SPGMR). The design essay is at the top of cloth_sundials.cpp.
#pragma once

#include <Eigen/Core>

#include <functional>
#include <memory>
#include <string>

#include "envs/cloth/cloth_model.h"
#include "envs/cloth/cloth_solver.h"
#include "envs/cloth/cloth_xpbd.h"

namespace loom::envs::cloth {

// line_cholesky: the exact reduced system by a dense block-tridiagonal Cholesky over grid lines
// (line_cholesky.h), used while the cloth's shorter side has at most line_max_side particles, else
// sparse_ldlt. Its spring blocks drop the negative transverse stiffness of compressed springs so
// P is positive definite.
enum class Preconditioner { block_jacobi, sparse_ldlt, line_cholesky };

// cvode_bdf: CVODE's adaptive BDF (order <= max_order) with local error control (the default).
// arkode_euler: ARKODE's ARKStep with a one-stage DIRK (backward Euler) at a fixed step of
// frame_dt / substeps, like FleX's fixed substeps. Measured and rejected for now: Newton fails to
// converge on lifted/contacting cloth even at 0.6 ms steps, and linearized (one Newton iteration,
// Baraff-Witkin) steps run away (envs/cloth/README.md, "Fixed-step ARKODE").
// xpbd: not this integrator but the position-based solver of cloth_xpbd.h (FleX's method family,
// fixed substeps and constraint sweeps), with the settings in IntegratorConfig::xpbd.
enum class Method { cvode_bdf, arkode_euler, xpbd };

struct IntegratorConfig {
  Method         method        = Method::cvode_bdf;
  int            substeps      = 2;      // arkode_euler: fixed steps per advance() (per frame)
  int            retry_factor  = 8;      // arkode_euler: a failed frame is redone with this many times more steps
  int            max_newton    = 3;      // Newton iterations per step before a convergence failure
  bool           linearized    = true;   // arkode_euler: one Newton iteration per step (Baraff-Witkin)
  double         nl_coef       = 0.1;    // arkode_euler: Newton tolerance, x the WRMS unit of rtol/atol
  double         rtol          = 1e-3;   // relative tolerance of CVODE's local error test
  double         atol_x        = 1e-4;   // m, absolute tolerance on positions
  double         atol_v        = 1e-2;   // m/s, absolute tolerance on velocities
  int            max_order     = 2;      // BDF order cap: BDF1-2 are A-stable (undamped springs)
  int            max_steps     = 400;    // CVODE steps per frame before reporting a failure
  bool           krylov        = false;  // SPGMR; false: one preconditioner solve per Newton iteration (precond_linsol.h)
  int            krylov_dim    = 20;     // SPGMR Krylov subspace size
  Preconditioner precond       = Preconditioner::line_cholesky;
  int            line_max_side = 128;    // line_cholesky up to this shorter side (all SoftGym sizes), else sparse_ldlt
  long           lsetup_every  = 6;      // CVODE steps between preconditioner setups (at most)
  double         dgamma_max    = 0.3;    // relative change of gamma that forces a setup
  bool           precond_bend  = false;  // bend springs in the LDLT pattern (else lumped on the diagonal)
  bool           reuse_step    = false;  // restart() starts from the last step size (else CVODE's estimate)
  bool           fast_vectors  = true;   // loom's vectorized N_Vector operations (fast_nvector.h); false: SUNDIALS' serial ones
  XpbdConfig     xpbd;                   // method xpbd: substeps, sweeps, constraint stiffnesses (cloth_xpbd.h)
};

class ClothIntegrator final : public ClothSolver {
 public:
  ClothIntegrator(ClothModel& model, const IntegratorConfig& cfg);
  ~ClothIntegrator();
  ClothIntegrator(const ClothIntegrator&)            = delete;
  ClothIntegrator& operator=(const ClothIntegrator&) = delete;

  // The state [x (3n) | v (3n)], a view of SUNDIALS' own vector. Edit it, then restart().
  Eigen::Map<Eigen::VectorXd> state() override;
  double                      time() const override { return t_; }

  // Forget the BDF history and restart at time t from state() (after any discontinuity: a
  // teleported particle, a changed kinematic velocity, a new pick).
  void restart(double t) override;

  // Integrates to t_end and never steps past t_stop (>= t_end; CVODE may step beyond t_end and
  // interpolates state() there; arkode_euler: `substeps` equal steps to t_end). Returns true on
  // success; on failure, the CVODE message is in last_error().
  bool advance(double t_end, double t_stop) override;
  using ClothSolver::advance;

  const IntegratorStats& stats() override;

  // cvode_bdf: every internal step's solution is projected through CVODE's own hook
  // (CVodeSetProjFn), so the step history is kept and nothing restarts. CVODE projects before its
  // error test, so a projected step may still be rejected and retried: fn must not take the state
  // it sees as accepted. arkode_euler has no such hook (the caller projects after advance()). An
  // empty fn removes the projection.
  void set_projection(Projection fn) override;
  bool projects_inside() const override { return cfg_.method == Method::cvode_bdf; }

  // Test hook: sets the preconditioner up at (t, state()) for `gamma` and applies it to r [6n].
  Eigen::VectorXd apply_preconditioner(double t, double gamma, const Eigen::VectorXd& r);
  const std::string&     last_error() const override { return last_error_; }
  // Last step size and order, and the component with the largest weighted local error estimate.
  std::string diagnose() override;

 private:
  struct Impl;
  friend struct Callbacks;
  void accumulate_counters();

  ClothModel&           model_;
  IntegratorConfig      cfg_;
  std::unique_ptr<Impl> impl_;
  double                t_ = 0.0;
  IntegratorStats       stats_, since_init_;
  std::string           last_error_;
};

}  // namespace loom::envs::cloth
