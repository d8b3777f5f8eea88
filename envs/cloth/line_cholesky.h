// Dense block-tridiagonal Cholesky of a symmetric positive definite matrix on a particle grid
// with 3 unknowns per particle, for the cloth preconditioner (cloth_sundials.cpp).
//
// Why. The preconditioner matrix P = I + gC + g^2 K couples each particle only to its grid
// neighbours (stretch and shear springs; bend springs are lumped). Cut the grid into lines along
// its shorter side: a particle couples only to its own line and the two next to it, so in line
// order P is block tridiagonal with dense m x m blocks, m = 3 x (shorter side). Its Cholesky
// factor keeps that structure (fill only inside the blocks), and every operation is a dense kernel
// (Cholesky, triangular solve, rank update) instead of a scalar sparse LDLT with indirect
// indexing. The off-diagonal factor is zero above a staircase (line_cholesky.cpp), which every
// kernel skips: ~m^3/6 multiply-adds per line for each of the three.
// Kernels. loom's own (line_cholesky.cpp): plain loops over contiguous rows or columns, four
// rank-1 terms per pass, vectorized by the compiler. At the `cpu` preset's sizes (m = 48..93)
// Eigen's blocked LLT / TRSM / GEMM spent more time packing and in short strips than computing;
// the own kernels halve a setup (envs/cloth/README.md, "Speed, follow-up 6"). Tested against a
// dense Cholesky in both precisions and against the sparse LDLT (tests/envs/cloth_physics_test).
// Scalar: the factor's precision. CVODE's modified Newton applies P^-1 once per iteration and its
// convergence test absorbs what P leaves out (friction's direction, lumped contacts), which is far
// more than float's rounding, so the env factors in float (twice the SIMD lanes, half the bytes);
// the double version stays for tests and comparisons.
#pragma once

#include <Eigen/Core>

#include <cstdint>
#include <vector>

namespace loom::envs::cloth {

template <typename Scalar>
class LineCholeskyT {
 public:
  // A dimx x dimy grid, particle p = row * dimx + col. Lines are rows if dimx <= dimy, else columns.
  void init(int dimx, int dimy);

  int line_of(std::int32_t p) const { return rows_are_lines_ ? p / dimx_ : p % dimx_; }
  int index_in_line(std::int32_t p) const { return rows_are_lines_ ? p % dimx_ : p / dimx_; }
  int line_size() const { return w_; }   // particles per line
  int num_lines() const { return nl_; }

  // Zero all blocks (the pattern is fixed: diagonal line blocks and the coupling to the previous line).
  void set_zero();
  // P(p, p) block (3x3). Only the lower triangle of each diagonal line block is read.
  void set_diag(std::int32_t p, const Eigen::Matrix3d& b);
  // P(p, q) = b and P(q, p) = b^T, for p != q in the same or adjacent lines.
  void set_pair(std::int32_t p, std::int32_t q, const Eigen::Matrix3d& b);

  // Factorizes P = L L^T. False if a pivot is not positive (P not positive definite).
  bool factorize();
  // x = P^-1 b, both [3n] in particle order. x may alias b.
  void solve(const Eigen::VectorXd& b, Eigen::VectorXd& x) const;

 private:
  int  dimx_ = 0, dimy_ = 0, w_ = 0, nl_ = 0;
  bool rows_are_lines_ = true;
  using Matrix = Eigen::Matrix<Scalar, Eigen::Dynamic, Eigen::Dynamic>;
  using RowMatrix = Eigen::Matrix<Scalar, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;
  using Vector = Eigen::Matrix<Scalar, Eigen::Dynamic, 1>;
  std::vector<Matrix>    d_;   // [nl] m x m: diagonal line blocks, then their Cholesky factors
  std::vector<RowMatrix> ct_;  // [nl] m x m: P(l, l-1)^T, then (factorize) L_{l-1}^-1 P(l, l-1)^T (ct_[0] unused)
  mutable Vector      y_;   // [3n] scratch in line order
};

using LineCholesky = LineCholeskyT<float>;  // what the env uses (see above)

}  // namespace loom::envs::cloth
