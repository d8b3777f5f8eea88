#include "envs/cloth/fast_nvector.h"

#include <nvector/nvector_serial.h>

#include <algorithm>
#include <cmath>

#include "common/error.h"

namespace loom::envs::cloth {

namespace {

sunindextype length(N_Vector v) { return NV_LENGTH_S(v); }
double*      data(N_Vector v) { return NV_DATA_S(v); }

// z = a x + b y with the serial version's roundings: a == b gives a (x + y), a == -b gives
// a (x - y); every other case of N_VLinearSum_Serial (axpy, sums, differences, a or b = +-1)
// rounds exactly like a x + b y, because multiplying by +-1 is exact, so needs no branch of its own.
void linear_sum(sunrealtype a, N_Vector x, sunrealtype b, N_Vector y, N_Vector z) {
  const sunindextype n  = length(x);
  const double*      xd = data(x);
  const double*      yd = data(y);
  double*            zd = data(z);
  if (a == b) {
    for (sunindextype i = 0; i < n; ++i) zd[i] = a * (xd[i] + yd[i]);
  } else if (a == -b) {
    for (sunindextype i = 0; i < n; ++i) zd[i] = a * (xd[i] - yd[i]);
  } else {
    for (sunindextype i = 0; i < n; ++i) zd[i] = a * xd[i] + b * yd[i];
  }
}

// z_i = f(x_i) and z_i = f(x_i, y_i): one loop each, inlined into every operation below.
template <typename F>
void map_elements(N_Vector x, N_Vector z, F f) {
  const sunindextype n  = length(x);
  const double*      xd = data(x);
  double*            zd = data(z);
  for (sunindextype i = 0; i < n; ++i) zd[i] = f(xd[i]);
}
template <typename F>
void map_elements(N_Vector x, N_Vector y, N_Vector z, F f) {
  const sunindextype n  = length(x);
  const double *     xd = data(x), *yd = data(y);
  double*            zd = data(z);
  for (sunindextype i = 0; i < n; ++i) zd[i] = f(xd[i], yd[i]);
}

void constant(sunrealtype c, N_Vector z) { std::fill(data(z), data(z) + length(z), c); }
void prod(N_Vector x, N_Vector y, N_Vector z) { map_elements(x, y, z, [](double a, double b) { return a * b; }); }
void div(N_Vector x, N_Vector y, N_Vector z) { map_elements(x, y, z, [](double a, double b) { return a / b; }); }
void scale(sunrealtype c, N_Vector x, N_Vector z) { map_elements(x, z, [c](double a) { return c * a; }); }
void abs_value(N_Vector x, N_Vector z) { map_elements(x, z, [](double a) { return std::fabs(a); }); }
void inverse(N_Vector x, N_Vector z) { map_elements(x, z, [](double a) { return 1.0 / a; }); }
void add_const(N_Vector x, sunrealtype b, N_Vector z) { map_elements(x, z, [b](double a) { return a + b; }); }

// sum (x_i w_i)^2 in 16 independent lanes (four AVX2 registers), lanes summed in order, then the
// tail: the order depends on n only.
sunrealtype weighted_square_sum(N_Vector x, N_Vector w) {
  constexpr int      kLanes = 16;
  const sunindextype n      = length(x);
  const double *     xd = data(x), *wd = data(w);
  double             lane[kLanes] = {};
  sunindextype       i            = 0;
  for (; i + kLanes <= n; i += kLanes)
    for (int k = 0; k < kLanes; ++k) {
      const double p = xd[i + k] * wd[i + k];
      lane[k] += p * p;
    }
  double sum = 0.0;
  for (double s : lane) sum += s;
  for (; i < n; ++i) {
    const double p = xd[i] * wd[i];
    sum += p * p;
  }
  return sum;
}

sunrealtype wrms_norm(N_Vector x, N_Vector w) {
  return std::sqrt(weighted_square_sum(x, w) / static_cast<double>(length(x)));
}

// max |x_i|: the order of a maximum does not change its value.
sunrealtype max_norm(N_Vector x) {
  const sunindextype n  = length(x);
  const double*      xd = data(x);
  double             m  = 0.0;
  for (sunindextype i = 0; i < n; ++i) m = std::fmax(m, std::fabs(xd[i]));
  return m;
}

}  // namespace

void use_fast_vector_ops(N_Vector v) {
  LOOM_CHECK(v && v->ops && N_VGetVectorID(v) == SUNDIALS_NVEC_SERIAL,
             "use_fast_vector_ops needs a SUNDIALS serial N_Vector");
  N_Vector_Ops ops     = v->ops;
  ops->nvlinearsum     = linear_sum;
  ops->nvconst         = constant;
  ops->nvprod          = prod;
  ops->nvdiv           = div;
  ops->nvscale         = scale;
  ops->nvabs           = abs_value;
  ops->nvinv           = inverse;
  ops->nvaddconst      = add_const;
  ops->nvwsqrsumlocal  = weighted_square_sum;
  ops->nvwrmsnorm      = wrms_norm;
  ops->nvmaxnorm       = max_norm;
  ops->nvmaxnormlocal  = max_norm;
}

}  // namespace loom::envs::cloth
