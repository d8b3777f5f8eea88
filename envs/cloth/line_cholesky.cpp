#include "envs/cloth/line_cholesky.h"

#include <algorithm>
#include <cstdlib>

#include "common/error.h"

namespace loom::envs::cloth {

namespace {

// columns per block: 12 (4 particles) for the `cpu` preset's lines (m <= 93); wider lines
// (`softgym`, m = 300) take 96: there Eigen's kernels on narrow blocks are slow (per setup
// 0.54 s with 12 columns, 0.33 s with 48, 0.28 s with 96; envs/cloth/README.md)
int default_col_block(int m) { return m > 150 ? 96 : 12; }

// The off-diagonal factor ct_[l] = L_{l-1}^-1 P(l, l-1)^T is zero above a staircase: P(l, l-1)
// couples a particle only to the same and the two adjacent indices of the previous line, so
// column c of P(l, l-1)^T is zero above row 3 (c/3 - 1), and L^-1 (lower triangular) keeps it so.
// Working in column blocks from that row on skips the zeros: the triangular solve and the rank
// update cost ~m^3/3 and ~m^3/6 instead of m^3 and m^3/2 (docs/results.md, "line Cholesky").
// fn(c0, w, r0, k): columns [c0, c0 + w) of an m x m block, nonzero in rows [r0, r0 + k = m).
template <typename Fn>
void for_staircase_blocks(int m, int cb, Fn&& fn) {
  for (int c0 = 0; c0 < m; c0 += cb) {
    const int r0 = 3 * std::max(0, c0 / 3 - 1);
    fn(c0, std::min(cb, m - c0), r0, m - r0);
  }
}

}  // namespace

template <typename Scalar>
void LineCholeskyT<Scalar>::init(int dimx, int dimy, int col_block) {
  LOOM_CHECK(dimx >= 1 && dimy >= 1, "LineCholesky grid must be at least 1x1, got {}x{}", dimx, dimy);
  dimx_           = dimx;
  dimy_           = dimy;
  rows_are_lines_ = dimx <= dimy;
  w_              = rows_are_lines_ ? dimx : dimy;
  nl_             = rows_are_lines_ ? dimy : dimx;
  const int m     = 3 * w_;
  LOOM_CHECK(col_block >= 0 && col_block % 3 == 0, "LineCholesky column block must be a multiple of 3, got {}", col_block);
  cb_             = col_block > 0 ? col_block : default_col_block(m);
  d_.assign(static_cast<std::size_t>(nl_), Matrix::Zero(m, m));
  b_.assign(static_cast<std::size_t>(nl_), Matrix::Zero(m, m));
  ct_.assign(static_cast<std::size_t>(nl_), Matrix::Zero(m, m));
  y_.resize(3 * static_cast<Eigen::Index>(dimx) * dimy);
}

template <typename Scalar>
void LineCholeskyT<Scalar>::set_zero() {
  for (auto& d : d_) d.setZero();
  for (auto& b : b_) b.setZero();
}

template <typename Scalar>
void LineCholeskyT<Scalar>::set_diag(std::int32_t p, const Eigen::Matrix3d& b) {
  const int i = 3 * index_in_line(p);
  d_[static_cast<std::size_t>(line_of(p))].template block<3, 3>(i, i) = b.cast<Scalar>();
}

template <typename Scalar>
void LineCholeskyT<Scalar>::set_pair(std::int32_t p, std::int32_t q, const Eigen::Matrix3d& b) {
  const int lp = line_of(p), lq = line_of(q), ip = 3 * index_in_line(p), iq = 3 * index_in_line(q);
  if (lp == lq) {
    auto& d = d_[static_cast<std::size_t>(lp)];
    d.template block<3, 3>(ip, iq) = b.cast<Scalar>();
    d.template block<3, 3>(iq, ip) = b.transpose().cast<Scalar>();
  } else if (lp == lq + 1) {
    LOOM_CHECK(std::abs(ip - iq) <= 3, "LineCholesky: particles {} and {} in adjacent lines are more than one index apart", p, q);
    b_[static_cast<std::size_t>(lp)].template block<3, 3>(ip, iq) = b.cast<Scalar>();
  } else {
    LOOM_CHECK(lq == lp + 1 && std::abs(ip - iq) <= 3,
               "LineCholesky: particles {} and {} are not in the same line or adjacent ones at most one index apart", p, q);
    b_[static_cast<std::size_t>(lq)].template block<3, 3>(iq, ip) = b.transpose().cast<Scalar>();
  }
}

template <typename Scalar>
bool LineCholeskyT<Scalar>::factorize() {
  // Line by line: L_l L_l^T = D_l - C_l C_l^T with C_l = B_l L_{l-1}^-T, kept transposed as ct_[l]
  // (= L_{l-1}^-1 B_l^T) so both the rank update and the solves read it column-wise.
  const int m = 3 * w_;
  for (int l = 0; l < nl_; ++l) {
    auto& d = d_[static_cast<std::size_t>(l)];
    if (l > 0) {
      // lower triangle of D_l -= ct^T ct, a strip of cb_ rows at a time (the strip's part
      // right of the diagonal is written too and never read)
      const auto& ct = ct_[static_cast<std::size_t>(l)];
      for_staircase_blocks(m, cb_, [&](int c0, int w, int r0, int k) {
        d.block(c0, 0, w, c0 + w).noalias() -= ct.block(r0, c0, k, w).transpose() * ct.block(r0, 0, k, c0 + w);
      });
    }
    Eigen::LLT<Eigen::Ref<Matrix>, Eigen::Lower> llt(d);  // in place: d's lower triangle becomes L_l
    if (llt.info() != Eigen::Success) return false;
    if (l + 1 < nl_) {
      auto& ct = ct_[static_cast<std::size_t>(l + 1)];
      ct       = b_[static_cast<std::size_t>(l + 1)].transpose();
      for_staircase_blocks(m, cb_, [&](int c0, int w, int r0, int k) {
        d.bottomRightCorner(k, k).template triangularView<Eigen::Lower>().solveInPlace(ct.block(r0, c0, k, w));
      });
    }
  }
  return true;
}

template <typename Scalar>
void LineCholeskyT<Scalar>::solve(const Eigen::VectorXd& b, Eigen::VectorXd& x) const {
  const int          m = 3 * w_;
  const std::int32_t n = dimx_ * dimy_;
  for (std::int32_t p = 0; p < n; ++p) y_.template segment<3>(3 * (line_of(p) * w_ + index_in_line(p))) = b.segment<3>(3 * p).template cast<Scalar>();
  // forward: L_l y_l = b_l - C_l y_{l-1}
  for (int l = 0; l < nl_; ++l) {
    auto yl = y_.segment(static_cast<Eigen::Index>(l) * m, m);
    if (l > 0) {
      const auto& ct    = ct_[static_cast<std::size_t>(l)];
      const auto  yprev = y_.segment(static_cast<Eigen::Index>(l - 1) * m, m);
      for_staircase_blocks(m, cb_, [&](int c0, int w, int r0, int k) {
        yl.segment(c0, w).noalias() -= ct.block(r0, c0, k, w).transpose() * yprev.tail(k);
      });
    }
    d_[static_cast<std::size_t>(l)].template triangularView<Eigen::Lower>().solveInPlace(yl);
  }
  // backward: L_l^T x_l = y_l - C_{l+1}^T x_{l+1}
  for (int l = nl_ - 1; l >= 0; --l) {
    auto yl = y_.segment(static_cast<Eigen::Index>(l) * m, m);
    if (l + 1 < nl_) {
      const auto& ct    = ct_[static_cast<std::size_t>(l + 1)];
      const auto  ynext = y_.segment(static_cast<Eigen::Index>(l + 1) * m, m);
      for_staircase_blocks(m, cb_, [&](int c0, int w, int r0, int k) {
        yl.tail(k).noalias() -= ct.block(r0, c0, k, w) * ynext.segment(c0, w);
      });
    }
    d_[static_cast<std::size_t>(l)].template triangularView<Eigen::Lower>().transpose().solveInPlace(yl);
  }
  x.resize(3 * n);
  for (std::int32_t p = 0; p < n; ++p) x.segment<3>(3 * p) = y_.template segment<3>(3 * (line_of(p) * w_ + index_in_line(p))).template cast<double>();
}

template class LineCholeskyT<float>;
template class LineCholeskyT<double>;

}  // namespace loom::envs::cloth
