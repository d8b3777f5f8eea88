// Implicit cloth integration with SUNDIALS CVODE: the design.
//
// Why implicit. A 0.00625 m cloth particle weighs 7.8e-6 kg (0.2 kg/m^2); a 1000 N/m stretch spring
// gives it a natural frequency sqrt(k/m) ~ 1.1e4 rad/s, so an explicit method would need steps
// below ~0.1 ms, 100 per frame. The motions the task cares about (draping, folding, sliding) are
// slower by three orders of magnitude. CVODE's BDF takes steps sized by the accuracy of those slow
// motions while the stiff stretch modes are damped out numerically.
//
// Why BDF order <= 2. Lightly damped springs put eigenvalues near the imaginary axis. BDF1 and
// BDF2 are A-stable; BDF3-5 are not and would need CVODE's stability-limit detection to back off.
// Capping the order costs little at rtol 1e-3.
//
// The Newton system. The state is y = [x; v] with x' = v, v' = a(x, v). With K = -da/dx and
// C = -da/dv (per unit mass), CVODE's Newton matrix is
//     N = I - gamma J = [ I        -gamma I      ]
//                       [ gamma K   I + gamma C  ].
// Eliminating z_x = r_x + gamma z_v leaves the 3n x 3n system
//     (I + gamma C + gamma^2 K) z_v = r_v - gamma K r_x,
// symmetric (K is the exact spring Hessian; compressed springs make it indefinite, which LDLT does
// not mind, and clamping their transverse stiffness measurably did not reduce the Krylov
// iterations). The preconditioner solves exactly that reduced system, built from the spring
// grid's sparsity (contacts lumped onto 3x3 diagonal blocks so the pattern never changes) with one
// of three solvers:
//   line_cholesky - dense block-tridiagonal Cholesky over grid lines (line_cholesky.h), the default
//                  while the shorter side has <= line_max_side particles (compressed springs'
//                  negative transverse stiffness dropped, so P is positive definite);
//   sparse_ldlt  - Eigen's SimplicialLDLT with AMD ordering; pattern analysed once per cloth,
//                  refactorized at each CVODE preconditioner setup (new gamma or Jacobian);
//   block_jacobi - the 3x3 diagonal blocks only (cheap, but many more Krylov iterations).
// By default (krylov = false) there is no Krylov solver: CVODE's Newton iteration solves with P
// itself (precond_linsol.h), one psolve per iteration; with krylov = true SPGMR is preconditioned
// by P (the paragraph below).
// Bend springs are lumped onto the diagonal (precond_bend = false): they are 1e4 times softer
// than stretch springs and widen the stencil, i.e. the fill of the factor.
// SPGMR (with CVODE's difference-quotient J*v, so the true Jacobian including friction and
// contact coupling is what Newton sees) needs ~1-3 iterations per Newton iteration with the LDLT
// preconditioner, ~4 with block Jacobi. Measured choice and numbers: envs/cloth/README.md.
//
// Why not KLU on the full system. KLU would factor the 6n x 6n unsymmetric Newton matrix, twice
// the unknowns of the reduced SPD system and without the Schur elimination above; it also needs
// an exact analytic Jacobian of the non-smooth friction and contact terms.
//
// Kinematic particles (held by a picker) have x' = a prescribed velocity and v' = 0, and the
// forces on their neighbours use that velocity, not the state's v: their rows of N are the
// identity and only their z_x couples to the free neighbours (through K). A new picker velocity
// therefore changes the rhs, not the state, and needs no restart: the env sets CVODE's stop time
// at the next env-step end (where velocities may change), so no step straddles the kink, and
// frames in between are interpolated outputs (CVODE keeps its step size and history across
// them). Only a new pick or a release (a state change) restarts CVODE (CVodeReInit). Measured:
// envs/cloth/README.md, "Speed".
//
// All SUNDIALS callbacks are in this file. Each turns its N_Vectors into Eigen::Map views and
// returns 0 on success, a positive code for a recoverable failure (non-finite state: CVODE retries
// with a smaller step) and never throws across the C boundary.
#include "envs/cloth/cloth_sundials.h"

#include <arkode/arkode_arkstep.h>
#include <arkode/arkode_butcher.h>
#include <cvode/cvode.h>
#include <cvode/cvode_proj.h>
#include <nvector/nvector_serial.h>
#include <sundials/sundials_context.h>
#include <sunlinsol/sunlinsol_spgmr.h>

#include <Eigen/Dense>
#include <algorithm>
#include <Eigen/SparseCholesky>
#include <Eigen/SparseCore>
#include <chrono>
#include <limits>

#include "common/error.h"
#include "envs/cloth/fast_nvector.h"
#include "envs/cloth/line_cholesky.h"
#include "envs/cloth/precond_linsol.h"

namespace loom::envs::cloth {

using Map  = Eigen::Map<Eigen::VectorXd>;
using CMap = Eigen::Map<const Eigen::VectorXd>;
using Vec3 = Eigen::Vector3d;

namespace {

double seconds_since(std::chrono::steady_clock::time_point t0) {
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
}

Map  as_map(N_Vector v) { return {N_VGetArrayPointer(v), static_cast<Eigen::Index>(N_VGetLength(v))}; }

}  // namespace

struct ClothIntegrator::Impl {
  SUNContext       ctx  = nullptr;
  void*            mem  = nullptr;
  N_Vector         y    = nullptr;
  N_Vector         atol = nullptr;
  SUNLinearSolver  ls   = nullptr;
  bool             ark  = false;     // Method::arkode_euler
  ARKodeButcherTable euler = nullptr;  // 1 stage: c = A = b = 1 (backward Euler)
  N_Vector         y_frame = nullptr;  // arkode_euler: state at the start of advance(), for a retry
  double           t_stop  = std::numeric_limits<double>::quiet_NaN();  // CVODE's stop time (NaN: none set)
  ClothIntegrator::Projection projection;  // empty: none
  bool             proj_set = false;       // CVodeSetProjFn called
  Eigen::VectorXd  y_proj;                 // [6n] scratch

  // preconditioner data
  Preconditioner                          kind = Preconditioner::sparse_ldlt;  // the one in use for this cloth
  JacobianPieces                          jp;
  double                                  gamma = 0.0;
  Eigen::SparseMatrix<double>             P;           // [3n, 3n] I + gC + g^2 K
  std::vector<std::int32_t>               diag_off;    // [n, 9] value offsets of diagonal blocks
  std::vector<std::int32_t>               spring_off;  // [springs, 2, 9] (i,j) then (j,i)
  Eigen::SimplicialLDLT<Eigen::SparseMatrix<double>, Eigen::Lower> ldlt;
  std::vector<Eigen::Matrix3d>            diag_inv;    // block_jacobi: [n]
  LineCholesky                            line;        // line_cholesky
  Eigen::VectorXd                         rhs, zv;     // [3n] scratch
  std::vector<Eigen::Matrix3d>            diag;        // [n] scratch: diagonal blocks of P
  std::vector<std::uint8_t>               coupled;     // [springs] off-diagonal blocks in P
};

// The C callbacks, friends of ClothIntegrator.
struct Callbacks {
  static int rhs(sunrealtype t, N_Vector y, N_Vector ydot, void* ud) {
    auto*      self = static_cast<ClothIntegrator*>(ud);
    const auto t0   = std::chrono::steady_clock::now();
    const Map  ym = as_map(y);
    if (!ym.allFinite()) return 1;  // recoverable: CVODE retries with a smaller step
    Map yd = as_map(ydot);
    self->model_.rhs(t, ym, yd);
    self->stats_.rhs_seconds += seconds_since(t0);
    return yd.allFinite() ? 0 : 1;
  }

  static int psetup(sunrealtype t, N_Vector y, N_Vector, sunbooleantype jok, sunbooleantype* jcur,
                    sunrealtype gamma, void* ud) {
    auto*      self = static_cast<ClothIntegrator*>(ud);
    auto&      im   = *self->impl_;
    const auto t0   = std::chrono::steady_clock::now();
    // The pieces are cheap next to the factorization, so they are always re-evaluated (jok is
    // ignored): a stale spring direction costs far more in Krylov iterations.
    (void)jok;
    const Map ym = as_map(y);
    if (!ym.allFinite()) return 1;
    self->model_.jacobian_pieces(t, ym, im.jp);
    if (im.kind == Preconditioner::line_cholesky) {
      // drop the negative transverse stiffness of compressed springs: P stays positive definite
      for (std::size_t k = 0; k < im.jp.b.size(); ++k)
        if (im.jp.b[k] < 0.0) {
          im.jp.a_minus_b[k] += im.jp.b[k];
          im.jp.b[k] = 0.0;
        }
    }
    *jcur = SUNTRUE;
    im.gamma = gamma;
    assemble(*self, gamma);
    int rc = 0;
    if (im.kind == Preconditioner::sparse_ldlt) {
      im.ldlt.factorize(im.P);
      rc = im.ldlt.info() == Eigen::Success ? 0 : 1;
    } else if (im.kind == Preconditioner::line_cholesky) {
      rc = im.line.factorize() ? 0 : 1;
    }
    self->stats_.psetup_seconds += seconds_since(t0);
    return rc;
  }

  static int psolve(sunrealtype, N_Vector, N_Vector, N_Vector r, N_Vector z, sunrealtype gamma,
                    sunrealtype, int, void* ud) {
    auto*              self = static_cast<ClothIntegrator*>(ud);
    auto&              im   = *self->impl_;
    const auto         t0   = std::chrono::steady_clock::now();
    const ClothModel&  m    = self->model_;
    const std::int64_t n    = m.num_particles();
    const Map          rm = as_map(r);
    Map                zm = as_map(z);
    const auto         rx = rm.head(3 * n), rv = rm.tail(3 * n);
    const auto&        jp = im.jp;
    const double       g  = gamma;

    // rhs = r_v - gamma K r_x on free rows
    Eigen::VectorXd& rhs = im.rhs;
    rhs                  = rv;
    for (std::int64_t p = 0; p < n; ++p)
      rhs.segment<3>(3 * p) -= g * (jp.kd[static_cast<std::size_t>(p)] * rx.segment<3>(3 * p));
    const auto& springs = m.springs();
    for (std::size_t k = 0; k < springs.size(); ++k) {
      const Vec3& nr = jp.n[k];
      const Vec3  du = rx.segment<3>(3 * springs[k].i) - rx.segment<3>(3 * springs[k].j);
      const Vec3  kd = jp.a_minus_b[k] * nr.dot(du) * nr + jp.b[k] * du;  // K_s (x_i - x_j)
      rhs.segment<3>(3 * springs[k].i) -= g * kd;
      rhs.segment<3>(3 * springs[k].j) += g * kd;
    }
    // kinematic rows of N are the identity (x' = prescribed vel, v' = 0): z = r there. Forces do
    // not depend on a kinematic particle's state v, so only its z_x = r_x (already in the
    // K r_x term above) reaches the free neighbours.
    for (std::int32_t p : m.kinematic()) rhs.segment<3>(3 * p) = rv.segment<3>(3 * p);

    auto zv = zm.tail(3 * n);
    if (im.kind == Preconditioner::sparse_ldlt) {
      im.zv = im.ldlt.solve(rhs);
      zv    = im.zv;
    } else if (im.kind == Preconditioner::line_cholesky) {
      im.line.solve(rhs, im.zv);
      zv = im.zv;
    } else {
      for (std::int64_t p = 0; p < n; ++p)
        zv.segment<3>(3 * p) = im.diag_inv[static_cast<std::size_t>(p)] * rhs.segment<3>(3 * p);
    }
    zm.head(3 * n) = rx + g * zv;
    for (std::int32_t p : m.kinematic()) zm.segment<3>(3 * p) = rx.segment<3>(3 * p);
    self->stats_.psolve_seconds += seconds_since(t0);
    return zm.allFinite() ? 0 : 1;
  }

  // CVODE's projection: corr = P(ycur) - ycur. The local error estimate is left as CVODE computed it.
  static int project(sunrealtype, N_Vector ycur, N_Vector corr, sunrealtype, N_Vector, void* ud) {
    auto*              self = static_cast<ClothIntegrator*>(ud);
    auto&              im   = *self->impl_;
    const Map          y    = as_map(ycur);
    Map                c    = as_map(corr);
    if (!y.allFinite()) return 1;  // recoverable: CVODE retries with a smaller step
    c.setZero();
    if (im.projection) {
      im.y_proj = y;
      bool changed = false;
      try {
        changed = im.projection(im.y_proj);
      } catch (...) {
        return -1;
      }
      if (changed) {
        c = im.y_proj - y;
      }
    }
    return 0;
  }

  static void error_handler(int, const char* module, const char* function, char* msg, void* ud) {
    static_cast<ClothIntegrator*>(ud)->last_error_ = fmt::format("{} {}: {}", module, function, msg);
  }

  // P = I + gamma C + gamma^2 K into the fixed pattern (kinematic rows/columns: identity).
  static void assemble(ClothIntegrator& self, double g) {
    auto&             im = *self.impl_;
    const ClothModel& m  = self.model_;
    const auto&       jp = im.jp;
    const std::int64_t n = m.num_particles();
    const bool        line = im.kind == Preconditioner::line_cholesky;
    double*           val = im.P.valuePtr();
    if (line) im.line.set_zero();
    else std::fill(val, val + im.P.nonZeros(), 0.0);
    auto& diag = im.diag;
    diag.resize(static_cast<std::size_t>(n));
    for (std::int64_t p = 0; p < n; ++p) {
      const auto u = static_cast<std::size_t>(p);
      diag[u]      = Eigen::Matrix3d::Identity() + g * jp.cd[u] + g * g * jp.kd[u];
    }
    const auto& springs = m.springs();
    for (std::size_t k = 0; k < springs.size(); ++k) {
      const Vec3&           nr    = jp.n[k];
      const Eigen::Matrix3d block = (g * jp.c[k] + g * g * jp.a_minus_b[k]) * (nr * nr.transpose()) +
                                    g * g * jp.b[k] * Eigen::Matrix3d::Identity();
      const std::int32_t i = springs[k].i, j = springs[k].j;
      const bool         ki = m.is_kinematic(i), kj = m.is_kinematic(j);
      diag[static_cast<std::size_t>(i)] += block;
      diag[static_cast<std::size_t>(j)] += block;
      if (ki || kj || !im.coupled[k]) continue;  // kinematic: on the rhs in psolve
      if (line) {
        im.line.set_pair(i, j, -block);
        continue;
      }
      const std::int32_t* off = &im.spring_off[k * 18];
      for (int e = 0; e < 9; ++e) {
        val[off[e]]     = -block(e / 3, e % 3);
        val[off[9 + e]] = -block(e % 3, e / 3);
      }
    }
    for (std::int32_t p : m.kinematic()) diag[static_cast<std::size_t>(p)].setIdentity();
    if (im.kind == Preconditioner::block_jacobi) im.diag_inv.resize(static_cast<std::size_t>(n));
    for (std::int64_t p = 0; p < n; ++p) {
      const auto u = static_cast<std::size_t>(p);
      if (line) {
        im.line.set_diag(static_cast<std::int32_t>(p), diag[u]);
        continue;
      }
      const auto* off = &im.diag_off[u * 9];
      for (int e = 0; e < 9; ++e) val[off[e]] = diag[u](e / 3, e % 3);
      if (im.kind == Preconditioner::block_jacobi) im.diag_inv[u] = diag[u].inverse();
    }
  }
};

namespace {

void check_flag(int flag, const char* what) {
  LOOM_CHECK(flag >= 0, "SUNDIALS call {} failed with flag {}", what, flag);
}

}  // namespace

ClothIntegrator::ClothIntegrator(ClothModel& model, const IntegratorConfig& cfg)
    : model_(model), cfg_(cfg), impl_(std::make_unique<Impl>()) {
  auto&              im = *impl_;
  const std::int64_t n  = model.num_particles();
  check_flag(SUNContext_Create(nullptr, &im.ctx), "SUNContext_Create");
  im.y    = N_VNew_Serial(6 * n, im.ctx);
  im.atol = N_VNew_Serial(6 * n, im.ctx);
  LOOM_CHECK(im.y && im.atol, "cannot allocate SUNDIALS vectors of length {}", 6 * n);
  if (cfg.fast_vectors) {  // before CVodeInit/ARKStepCreate: their internal vectors are clones of y
    use_fast_vector_ops(im.y);
    use_fast_vector_ops(im.atol);
  }
  Map y = as_map(im.y), atol = as_map(im.atol);
  y.head(3 * n)    = model.flat_positions(model.physics().ground_offset);
  y.tail(3 * n).setZero();
  atol.head(3 * n).setConstant(cfg.atol_x);
  atol.tail(3 * n).setConstant(cfg.atol_v);

  LOOM_CHECK(cfg.method != Method::xpbd, "ClothIntegrator is CVODE/ARKODE; method xpbd is ClothXpbd (make_cloth_solver)");
  im.ark = cfg.method == Method::arkode_euler;
  if (im.ark) {
    LOOM_CHECK(cfg.substeps >= 1 && cfg.retry_factor >= 1 && cfg.max_newton >= 1,
               "invalid ARKODE settings (substeps {}, retry_factor {}, max_newton {})", cfg.substeps,
               cfg.retry_factor, cfg.max_newton);
    im.mem = ARKStepCreate(nullptr, Callbacks::rhs, 0.0, im.y, im.ctx);  // fully implicit
    LOOM_CHECK(im.mem, "ARKStepCreate failed");
    sunrealtype c = 1.0, a = 1.0, b = 1.0;
    im.euler = ARKodeButcherTable_Create(1, 1, 0, &c, &a, &b, nullptr);
    LOOM_CHECK(im.euler, "ARKodeButcherTable_Create failed");
    check_flag(ARKStepSetTables(im.mem, 1, 0, im.euler, nullptr), "ARKStepSetTables");
    check_flag(ARKStepSetUserData(im.mem, this), "ARKStepSetUserData");
    check_flag(ARKStepSetErrHandlerFn(im.mem, Callbacks::error_handler, this), "ARKStepSetErrHandlerFn");
    check_flag(ARKStepSVtolerances(im.mem, cfg.rtol, im.atol), "ARKStepSVtolerances");
    check_flag(ARKStepSetMaxNumSteps(im.mem, cfg.max_steps), "ARKStepSetMaxNumSteps");
    check_flag(ARKStepSetMaxNonlinIters(im.mem, cfg.max_newton), "ARKStepSetMaxNonlinIters");
    check_flag(ARKStepSetNonlinConvCoef(im.mem, cfg.nl_coef), "ARKStepSetNonlinConvCoef");
    if (cfg.linearized) check_flag(ARKStepSetLinear(im.mem, 1), "ARKStepSetLinear");
    im.ls = SUNLinSol_SPGMR(im.y, SUN_PREC_LEFT, cfg.krylov_dim, im.ctx);
    LOOM_CHECK(im.ls, "SUNLinSol_SPGMR failed");
    check_flag(ARKStepSetLinearSolver(im.mem, im.ls, nullptr), "ARKStepSetLinearSolver");
    check_flag(ARKStepSetPreconditioner(im.mem, Callbacks::psetup, Callbacks::psolve), "ARKStepSetPreconditioner");
    check_flag(ARKStepSetLSetupFrequency(im.mem, static_cast<int>(cfg.lsetup_every)), "ARKStepSetLSetupFrequency");
    check_flag(SUNLinSol_SPGMRSetGSType(im.ls, SUN_CLASSICAL_GS), "SUNLinSol_SPGMRSetGSType");
    im.y_frame = N_VClone(im.y);
    LOOM_CHECK(im.y_frame, "cannot allocate SUNDIALS vector of length {}", 6 * n);
  } else {
    im.mem = CVodeCreate(CV_BDF, im.ctx);
    LOOM_CHECK(im.mem, "CVodeCreate failed");
    check_flag(CVodeInit(im.mem, Callbacks::rhs, 0.0, im.y), "CVodeInit");
    check_flag(CVodeSetUserData(im.mem, this), "CVodeSetUserData");
    check_flag(CVodeSetErrHandlerFn(im.mem, Callbacks::error_handler, this), "CVodeSetErrHandlerFn");
    check_flag(CVodeSVtolerances(im.mem, cfg.rtol, im.atol), "CVodeSVtolerances");
    check_flag(CVodeSetMaxOrd(im.mem, cfg.max_order), "CVodeSetMaxOrd");
    check_flag(CVodeSetMaxNumSteps(im.mem, cfg.max_steps), "CVodeSetMaxNumSteps");
    check_flag(CVodeSetMaxNonlinIters(im.mem, cfg.max_newton), "CVodeSetMaxNonlinIters");
    im.ls = cfg.krylov ? SUNLinSol_SPGMR(im.y, SUN_PREC_LEFT, cfg.krylov_dim, im.ctx) : make_precond_linsol(im.ctx);
    LOOM_CHECK(im.ls, "cannot create the CVODE linear solver");
    check_flag(CVodeSetLinearSolver(im.mem, im.ls, nullptr), "CVodeSetLinearSolver");
    check_flag(CVodeSetPreconditioner(im.mem, Callbacks::psetup, Callbacks::psolve), "CVodeSetPreconditioner");
    check_flag(CVodeSetLSetupFrequency(im.mem, cfg.lsetup_every), "CVodeSetLSetupFrequency");
    check_flag(CVodeSetDeltaGammaMaxLSetup(im.mem, cfg.dgamma_max), "CVodeSetDeltaGammaMaxLSetup");
    if (cfg.krylov) check_flag(SUNLinSol_SPGMRSetGSType(im.ls, SUN_CLASSICAL_GS), "SUNLinSol_SPGMRSetGSType");
  }

  im.kind = cfg.precond;
  if (im.kind == Preconditioner::line_cholesky && std::min(model.dimx(), model.dimy()) > cfg.line_max_side)
    im.kind = Preconditioner::sparse_ldlt;
  if (im.kind == Preconditioner::line_cholesky) im.line.init(model.dimx(), model.dimy());

  // Fixed sparsity of the reduced system: 3x3 diagonal blocks plus both off-diagonal blocks of
  // every spring. Value offsets are found once so assembly writes straight into the matrix.
  std::vector<Eigen::Triplet<double>> trip;
  const auto&                         springs = model.springs();
  trip.reserve(static_cast<std::size_t>(9 * n) + 18 * springs.size());
  auto block = [&](std::int64_t bi, std::int64_t bj) {
    for (int e = 0; e < 9; ++e) trip.emplace_back(3 * bi + e / 3, 3 * bj + e % 3, 1.0);
  };
  for (std::int64_t p = 0; p < n; ++p) block(p, p);
  im.coupled.resize(springs.size());
  for (std::size_t k = 0; k < springs.size(); ++k) {
    const Spring& s = springs[k];
    im.coupled[k] = cfg.precond_bend || s.kind != SpringKind::bend;
    if (im.kind == Preconditioner::line_cholesky)  // only the same or the next line (bend springs may skip one)
      im.coupled[k] = im.coupled[k] && std::abs(im.line.line_of(s.i) - im.line.line_of(s.j)) <= 1;
    if (!im.coupled[k]) continue;
    block(s.i, s.j);
    block(s.j, s.i);
  }
  im.P.resize(3 * n, 3 * n);
  im.P.setFromTriplets(trip.begin(), trip.end());
  im.P.makeCompressed();
  const double* base = im.P.valuePtr();
  auto          off  = [&](std::int64_t r, std::int64_t c) {
    return static_cast<std::int32_t>(&im.P.coeffRef(r, c) - base);
  };
  im.diag_off.resize(static_cast<std::size_t>(9 * n));
  for (std::int64_t p = 0; p < n; ++p)
    for (int e = 0; e < 9; ++e) im.diag_off[static_cast<std::size_t>(9 * p + e)] = off(3 * p + e / 3, 3 * p + e % 3);
  im.spring_off.resize(18 * springs.size());
  for (std::size_t k = 0; k < springs.size(); ++k)
    for (int e = 0; e < 9 && im.coupled[k]; ++e) {
      im.spring_off[18 * k + static_cast<std::size_t>(e)]     = off(3 * springs[k].i + e / 3, 3 * springs[k].j + e % 3);
      im.spring_off[18 * k + 9 + static_cast<std::size_t>(e)] = off(3 * springs[k].j + e / 3, 3 * springs[k].i + e % 3);
    }
  if (im.kind == Preconditioner::sparse_ldlt) {
    im.ldlt.analyzePattern(im.P);
  }
  im.rhs.resize(3 * n);
}

ClothIntegrator::~ClothIntegrator() {
  auto& im = *impl_;
  if (im.mem && im.ark) ARKStepFree(&im.mem);
  if (im.mem) CVodeFree(&im.mem);
  if (im.euler) ARKodeButcherTable_Free(im.euler);
  if (im.y_frame) N_VDestroy(im.y_frame);
  if (im.ls) SUNLinSolFree(im.ls);
  if (im.y) N_VDestroy(im.y);
  if (im.atol) N_VDestroy(im.atol);
  if (im.ctx) SUNContext_Free(&im.ctx);
}

Eigen::Map<Eigen::VectorXd> ClothIntegrator::state() { return as_map(impl_->y); }

void ClothIntegrator::accumulate_counters() {
  auto& im = *impl_;
  long  v  = 0;
  auto  add = [&](int (*get)(void*, long*), long IntegratorStats::*field) {
    get(im.mem, &v);
    stats_.*field += v - since_init_.*field;
    since_init_.*field = v;
  };
  if (im.ark) {
    long fe = 0, fi = 0;
    ARKStepGetNumRhsEvals(im.mem, &fe, &fi);
    stats_.rhs_evals += fi - since_init_.rhs_evals;
    since_init_.rhs_evals = fi;
    add(ARKStepGetNumSteps, &IntegratorStats::steps);
    add(ARKStepGetNumNonlinSolvIters, &IntegratorStats::newton_iters);
    add(ARKStepGetNumLinIters, &IntegratorStats::krylov_iters);
    add(ARKStepGetNumPrecEvals, &IntegratorStats::prec_setups);
    add(ARKStepGetNumPrecSolves, &IntegratorStats::prec_solves);
    add(ARKStepGetNumNonlinSolvConvFails, &IntegratorStats::conv_fails);
    return;
  }
  add(CVodeGetNumSteps, &IntegratorStats::steps);
  add(CVodeGetNumRhsEvals, &IntegratorStats::rhs_evals);
  add(CVodeGetNumNonlinSolvIters, &IntegratorStats::newton_iters);
  add(CVodeGetNumLinIters, &IntegratorStats::krylov_iters);
  add(CVodeGetNumPrecEvals, &IntegratorStats::prec_setups);
  add(CVodeGetNumPrecSolves, &IntegratorStats::prec_solves);
  add(CVodeGetNumNonlinSolvConvFails, &IntegratorStats::conv_fails);
  add(CVodeGetNumErrTestFails, &IntegratorStats::err_fails);
}

void ClothIntegrator::restart(double t) {
  if (impl_->ark) {  // ARKStepReset keeps the counters; a one-step method has no history to lose
    check_flag(ARKStepReset(impl_->mem, t, impl_->y), "ARKStepReset");
    last_error_.clear();
    t_ = t;
    ++stats_.reinits;
    return;
  }
  accumulate_counters();
  // Restart with the step size CVODE had reached (not its conservative initial estimate), so a
  // restart at every picker-velocity change costs one BDF1 step, not a ramp-up from ~1e-5 s.
  sunrealtype h = 0.0;
  if (since_init_.steps > 0 && cfg_.reuse_step && CVodeGetCurrentStep(impl_->mem, &h) == CV_SUCCESS && h > 0.0)
    check_flag(CVodeSetInitStep(impl_->mem, h), "CVodeSetInitStep");
  else
    check_flag(CVodeSetInitStep(impl_->mem, 0.0), "CVodeSetInitStep");
  since_init_ = {};
  check_flag(CVodeReInit(impl_->mem, t, impl_->y), "CVodeReInit");
  impl_->t_stop = std::numeric_limits<double>::quiet_NaN();  // set it again
  last_error_.clear();
  t_ = t;
  ++stats_.reinits;
}

bool ClothIntegrator::advance(double t_end, double t_stop) {
  auto&      im = *impl_;
  const auto t0 = std::chrono::steady_clock::now();
  if (im.ark) {
    // Fixed steps of (t_end - t) / substeps; if Newton fails to converge (a hard contact, a fast
    // pick), the frame is redone from its start with retry_factor x the steps before giving up.
    const double t_start = t_;
    N_VScale(1.0, im.y, im.y_frame);
    int flag = 0;
    for (int attempt = 0; attempt < 2; ++attempt) {
      const int steps = cfg_.substeps * (attempt == 0 ? 1 : cfg_.retry_factor);
      if (attempt > 0) {
        ++stats_.retries;
        N_VScale(1.0, im.y_frame, im.y);
        check_flag(ARKStepReset(im.mem, t_start, im.y), "ARKStepReset");
        last_error_.clear();
      }
      check_flag(ARKStepSetFixedStep(im.mem, (t_end - t_start) / steps), "ARKStepSetFixedStep");
      check_flag(ARKStepSetStopTime(im.mem, t_end), "ARKStepSetStopTime");
      sunrealtype tret = t_start;
      flag             = ARKStepEvolve(im.mem, t_end, im.y, &tret, ARK_NORMAL);
      t_               = tret;
      if (flag >= 0) break;
    }
    stats_.cvode_seconds += seconds_since(t0);
    if (flag < 0) {
      if (last_error_.empty()) last_error_ = fmt::format("ARKStepEvolve returned {}", flag);
      return false;
    }
    return true;
  }
  // a stop time is set once per value, and only ahead of CVODE's own time (which may already be
  // past t_end, up to the previous stop)
  t_stop = std::max(t_end, t_stop);
  if (t_stop != im.t_stop) {
    sunrealtype tn = t_;
    CVodeGetCurrentTime(im.mem, &tn);
    if (t_stop > tn) check_flag(CVodeSetStopTime(im.mem, t_stop), "CVodeSetStopTime");
    im.t_stop = t_stop;
  }
  sunrealtype tret = t_;
  const int   flag = CVode(im.mem, t_end, im.y, &tret, CV_NORMAL);
  stats_.cvode_seconds += seconds_since(t0);
  t_ = tret;
  if (flag < 0) {
    if (last_error_.empty()) last_error_ = fmt::format("CVode returned {}", flag);
    return false;
  }
  return true;
}

void ClothIntegrator::set_projection(Projection fn) {
  auto& im      = *impl_;
  im.projection = std::move(fn);
  if (im.ark || !im.projection || im.proj_set) return;
  check_flag(CVodeSetProjFn(im.mem, Callbacks::project), "CVodeSetProjFn");
  check_flag(CVodeSetProjErrEst(im.mem, SUNFALSE), "CVodeSetProjErrEst");
  im.proj_set = true;
}

Eigen::VectorXd ClothIntegrator::apply_preconditioner(double t, double gamma, const Eigen::VectorXd& r) {
  auto&          im = *impl_;
  sunbooleantype jcur = SUNFALSE;
  LOOM_CHECK(Callbacks::psetup(t, im.y, im.y, SUNFALSE, &jcur, gamma, this) == 0, "psetup failed");
  N_Vector rv = N_VClone(im.y), zv = N_VClone(im.y);
  as_map(rv)  = r;
  const int rc = Callbacks::psolve(t, im.y, im.y, rv, zv, gamma, 0.0, 1, this);
  Eigen::VectorXd z = as_map(zv);
  N_VDestroy(rv);
  N_VDestroy(zv);
  LOOM_CHECK(rc == 0, "psolve failed");
  return z;
}

std::string ClothIntegrator::diagnose() {
  auto& im = *impl_;
  if (im.ark) return {};
  sunrealtype h = 0, hcur = 0;
  int         q = 0;
  CVodeGetLastStep(im.mem, &h);
  CVodeGetCurrentStep(im.mem, &hcur);
  CVodeGetLastOrder(im.mem, &q);
  N_Vector ele = N_VClone(im.y), w = N_VClone(im.y);
  CVodeGetEstLocalErrors(im.mem, ele);
  CVodeGetErrWeights(im.mem, w);
  const Map          e = as_map(ele), wm = as_map(w), y = as_map(im.y);
  const std::int64_t n = model_.num_particles();
  Eigen::Index       worst = 0;
  double             wv    = 0;
  for (Eigen::Index i = 0; i < e.size(); ++i)
    if (std::abs(e[i] * wm[i]) > wv) wv = std::abs(e[i] * wm[i]), worst = i;
  const std::int64_t p = (worst % (3 * n)) / 3;
  std::string        s = fmt::format("h {:.2e} hcur {:.2e} q {} worst {}{} p {} ({},{}) y {:.4f} v {:.3f},{:.3f},{:.3f} kin {} werr {:.2f}", h, hcur,
                                     q, worst < 3 * n ? "x" : "v", "xyz"[worst % 3], p, p % model_.dimx(), p / model_.dimx(),
                                     y[3 * p + 1], y[3 * n + 3 * p], y[3 * n + 3 * p + 1], y[3 * n + 3 * p + 2],
                                     model_.is_kinematic(static_cast<std::int32_t>(p)), wv);
  const auto& sp = model_.spheres();
  for (const auto& s0 : sp) {
    const Vec3 c = s0.c0 + s0.vel * (t_ - model_.frame_t0);
    s += fmt::format(" dsph {:.4f}", (y.segment<3>(3 * p) - c).norm());
  }
  N_VDestroy(ele);
  N_VDestroy(w);
  return s;
}

const IntegratorStats& ClothIntegrator::stats() {
  accumulate_counters();
  return stats_;
}

}  // namespace loom::envs::cloth
