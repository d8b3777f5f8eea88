#include "envs/cloth/precond_linsol.h"

#include <nvector/nvector_serial.h>

#include <cstdlib>

namespace loom::envs::cloth {

namespace {

struct Content {
  void*       p_data = nullptr;
  SUNPSetupFn pset   = nullptr;
  SUNPSolveFn psol   = nullptr;
  int         last   = 0;
};

Content* content(SUNLinearSolver s) { return static_cast<Content*>(s->content); }

SUNLinearSolver_Type get_type(SUNLinearSolver) { return SUNLINEARSOLVER_ITERATIVE; }
SUNLinearSolver_ID   get_id(SUNLinearSolver) { return SUNLINEARSOLVER_CUSTOM; }
int set_atimes(SUNLinearSolver, void*, SUNATimesFn) { return SUNLS_SUCCESS; }  // N is never applied
int set_preconditioner(SUNLinearSolver s, void* p_data, SUNPSetupFn pset, SUNPSolveFn psol) {
  *content(s) = {.p_data = p_data, .pset = pset, .psol = psol, .last = 0};
  return SUNLS_SUCCESS;
}
int set_scaling(SUNLinearSolver, N_Vector, N_Vector) { return SUNLS_SUCCESS; }
int set_zero_guess(SUNLinearSolver, sunbooleantype) { return SUNLS_SUCCESS; }
int initialize(SUNLinearSolver) { return SUNLS_SUCCESS; }
int setup(SUNLinearSolver s, SUNMatrix) {
  Content* c = content(s);
  c->last    = c->pset ? c->pset(c->p_data) : 0;
  return c->last == 0 ? SUNLS_SUCCESS : (c->last < 0 ? SUNLS_PSET_FAIL_UNREC : SUNLS_PSET_FAIL_REC);
}
int solve(SUNLinearSolver s, SUNMatrix, N_Vector x, N_Vector b, sunrealtype tol) {
  Content* c = content(s);
  if (!c->psol) return SUNLS_PSOLVE_FAIL_UNREC;
  c->last = c->psol(c->p_data, b, x, tol, SUN_PREC_LEFT);
  return c->last == 0 ? SUNLS_SUCCESS : (c->last < 0 ? SUNLS_PSOLVE_FAIL_UNREC : SUNLS_PSOLVE_FAIL_REC);
}
int          num_iters(SUNLinearSolver) { return 1; }
sunrealtype  res_norm(SUNLinearSolver) { return 0.0; }
sunindextype last_flag(SUNLinearSolver s) { return content(s)->last; }
int free_solver(SUNLinearSolver s) {
  if (!s) return SUNLS_SUCCESS;
  delete content(s);
  s->content = nullptr;
  SUNLinSolFreeEmpty(s);
  return SUNLS_SUCCESS;
}

}  // namespace

SUNLinearSolver make_precond_linsol(SUNContext ctx) {
  SUNLinearSolver s = SUNLinSolNewEmpty(ctx);
  if (!s) return nullptr;
  s->ops->gettype           = get_type;
  s->ops->getid             = get_id;
  s->ops->setatimes         = set_atimes;
  s->ops->setpreconditioner = set_preconditioner;
  s->ops->setscalingvectors = set_scaling;
  s->ops->setzeroguess      = set_zero_guess;
  s->ops->initialize        = initialize;
  s->ops->setup             = setup;
  s->ops->solve             = solve;
  s->ops->numiters          = num_iters;
  s->ops->resnorm           = res_norm;
  s->ops->lastflag          = last_flag;
  s->ops->free              = free_solver;
  s->content                = new Content();
  return s;
}

}  // namespace loom::envs::cloth
