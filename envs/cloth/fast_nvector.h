// Vectorized replacements for the hot operations of a SUNDIALS serial N_Vector.
//
// Why. Debian's SUNDIALS is built for the x86-64 baseline (SSE2, no auto-vectorization of its
// loops), and CVODE's own vector work on the cloth's 6n state (N_VLinearSum, the WRMS norms of the
// Newton and error tests, the error weights) took 27 % of a ClothFold expert run (perf, seventh
// session's machine), as much as the preconditioner setups. These versions are compiled with the
// rest of loom (-O3, -march=native in release builds) and put into the vector's operation table,
// which N_VClone copies, so CVODE's internal vectors cloned from the state use them too.
//
// Semantics. The element-wise operations give the same bits as N_V*_Serial (same formulas, per
// element, including N_VLinearSum's special cases; no FMA contraction: the file is compiled with
// -ffp-contract=off). The WRMS norm sums in 16 fixed lanes, then the lanes in order, then the
// tail: a different rounding from the serial loop's, but fixed by the length alone (not by
// alignment or thread count). Tested against the serial operations in tests/cloth_fast_nvector_test.
#pragma once

#include <sundials/sundials_nvector.h>

namespace loom::envs::cloth {

// Installs the operations into v's table (v must be a serial vector: N_VGetVectorID ==
// SUNDIALS_NVEC_SERIAL; throws otherwise). Vectors cloned from v afterwards inherit them.
void use_fast_vector_ops(N_Vector v);

}  // namespace loom::envs::cloth
