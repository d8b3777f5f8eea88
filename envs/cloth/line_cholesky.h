// Dense block-tridiagonal Cholesky of a symmetric positive definite matrix on a particle grid
// with 3 unknowns per particle, for the cloth preconditioner (cloth_sundials.cpp).
//
// Why. The preconditioner matrix P = I + gC + g^2 K couples each particle only to its grid
// neighbours (stretch and shear springs; bend springs are lumped). Cut the grid into lines along
// its shorter side: a particle couples only to its own line and the two next to it, so in line
// order P is block tridiagonal with dense m x m blocks, m = 3 x (shorter side). Its Cholesky
// factor keeps that structure (fill only inside the blocks), and every operation is a dense
// Eigen kernel (LLT, triangular solve, rank update) instead of Eigen's scalar simplicial LDLT
// with indirect indexing. The off-diagonal factor is zero above a staircase (line_cholesky.cpp),
// which the solves skip: ~m^3 flops per line. Measured per setup (envs/cloth/README.md): right for
// the `cpu` preset (shorter side 16..31, m <= 93); at `softgym` (110x100, m = 300) 0.28 s against
// the sparse LDLT's 0.66 s, both far too slow for that preset's speed target.
//
// Scalar: the factor's precision. CVODE's modified Newton applies P^-1 once per iteration and its
// convergence test absorbs what P leaves out (friction's direction, lumped contacts), which is far
// more than float's rounding, so the env factors in float (twice the SIMD lanes, half the bytes);
// the double version stays for tests and comparisons.
#pragma once

#include <Eigen/Cholesky>
#include <Eigen/Core>

#include <cstdint>
#include <vector>

namespace loom::envs::cloth {

template <typename Scalar>
class LineCholeskyT {
 public:
  // A dimx x dimy grid, particle p = row * dimx + col. Lines are rows if dimx <= dimy, else columns.
  // col_block: columns per block of the staircase solves (a multiple of 3; 0: chosen by line size).
  void init(int dimx, int dimy, int col_block = 0);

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
  int  dimx_ = 0, dimy_ = 0, w_ = 0, nl_ = 0, cb_ = 12;
  bool rows_are_lines_ = true;
  using Matrix = Eigen::Matrix<Scalar, Eigen::Dynamic, Eigen::Dynamic>;
  using Vector = Eigen::Matrix<Scalar, Eigen::Dynamic, 1>;
  std::vector<Matrix> d_;   // [nl] m x m: diagonal line blocks, then their Cholesky factors
  std::vector<Matrix> b_;   // [nl] m x m: P(line l, line l-1) (b_[0] unused)
  std::vector<Matrix> ct_;  // [nl] m x m: L_{l-1}^-1 P(l, l-1)^T, the factor's off-diagonal block transposed
  mutable Vector      y_;   // [3n] scratch in line order
};

using LineCholesky = LineCholeskyT<float>;  // what the env uses (see above)

}  // namespace loom::envs::cloth
