// A SUNDIALS linear solver that solves CVODE's Newton system by one application of the
// preconditioner (modified Newton with the preconditioner's matrix), no Krylov iterations.
//
// Why. With the exact reduced-system factorization (line_cholesky.h) the preconditioner is close
// to the Newton matrix; SPGMR then spends most of its time in its own Gram-Schmidt dot products
// and a difference-quotient J*v (one rhs) per iteration for ~2 iterations per Newton step (perf:
// N_VDotProd 23% of the run). Solving z = P^-1 r once costs one psolve; CVODE's Newton iteration
// and its convergence test take care of what P leaves out (friction's velocity direction, lumped
// self-contacts, the dashpots' geometric terms). Measured: envs/cloth/README.md, "Speed".
#pragma once

#include <sundials/sundials_context.h>
#include <sundials/sundials_linearsolver.h>

namespace loom::envs::cloth {

// Registered as an iterative solver, so CVODE hands it the preconditioner (CVodeSetPreconditioner)
// and sets it up as it would for SPGMR. Free with SUNLinSolFree.
SUNLinearSolver make_precond_linsol(SUNContext ctx);

}  // namespace loom::envs::cloth
