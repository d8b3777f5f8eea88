#include "envs/cloth/line_cholesky.h"

#include <algorithm>
#include <cmath>
#include <cstdlib>

#include "common/error.h"

namespace loom::envs::cloth {

namespace {

// The off-diagonal factor X_l = L_{l-1}^-1 P(l, l-1)^T (ct_[l], row-major) has a staircase: row k
// of P(l, l-1)^T couples unknown k of line l-1 only to the same and the two adjacent particles of
// line l, so it is zero from column 3 (k/3 + 2) on, and L^-1 (lower triangular) keeps that: row k
// of X is nonzero only in columns [0, row_end(k)). Every kernel below stops rows there, which
// costs ~m^3/6 multiply-adds per triangular solve and per rank update instead of m^3/2 each.
int row_end(int k, int m) { return std::min(m, 3 * (k / 3 + 2)); }

// Four rows at a time, so each load and store of the updated row feeds four multiply-adds.
// y[c] -= l0 x0[c] + l1 x1[c] + l2 x2[c] + l3 x3[c] for c in [c0, c1)
template <typename S>
inline void update4(S* __restrict y, const S* __restrict x0, const S* __restrict x1, const S* __restrict x2,
                    const S* __restrict x3, S l0, S l1, S l2, S l3, int c0, int c1) {
  for (int c = c0; c < c1; ++c) y[c] -= l0 * x0[c] + l1 * x1[c] + l2 * x2[c] + l3 * x3[c];
}
template <typename S>
inline void update1(S* __restrict y, const S* __restrict x0, S l0, int c0, int c1) {
  for (int c = c0; c < c1; ++c) y[c] -= l0 * x0[c];
}

// sum a[c] b[c] over [0, n) in 8 fixed lanes (vectorized), then the lanes in order, then the tail.
template <typename S>
inline S dot(const S* __restrict a, const S* __restrict b, int n) {
  constexpr int kLanes = 8;
  S             lane[kLanes] = {};
  int           c            = 0;
  for (; c + kLanes <= n; c += kLanes)
    for (int j = 0; j < kLanes; ++j) lane[j] += a[c + j] * b[c + j];
  S sum = 0;
  for (S v : lane) sum += v;
  for (; c < n; ++c) sum += a[c] * b[c];
  return sum;
}

// X <- L^-1 X in place. L: m x m lower triangle of a column-major matrix; X: m x m row-major with
// the staircase above.
template <typename S>
void solve_staircase(const S* l, S* x, int m) {
  auto L = [&](int i, int k) { return l[i + static_cast<std::ptrdiff_t>(k) * m]; };
  auto X = [&](int k) { return x + static_cast<std::ptrdiff_t>(k) * m; };
  for (int k0 = 0; k0 < m; k0 += 4) {
    const int kb = std::min(4, m - k0);
    for (int t = 0; t < kb; ++t) {  // the diagonal block's rows, in order
      const int k = k0 + t;
      for (int s = 0; s < t; ++s) update1(X(k), X(k0 + s), L(k, k0 + s), 0, row_end(k0 + s, m));
      const S inv = S(1) / L(k, k);
      S*      xk  = X(k);
      for (int c = 0, e = row_end(k, m); c < e; ++c) xk[c] *= inv;
    }
    const int e = row_end(k0 + kb - 1, m);
    if (kb == 4) {
      for (int i = k0 + 4; i < m; ++i)
        update4(X(i), X(k0), X(k0 + 1), X(k0 + 2), X(k0 + 3), L(i, k0), L(i, k0 + 1), L(i, k0 + 2), L(i, k0 + 3), 0, e);
    } else {
      for (int i = k0 + kb; i < m; ++i)
        for (int s = 0; s < kb; ++s) update1(X(i), X(k0 + s), L(i, k0 + s), 0, e);
    }
  }
}

// Lower triangle of D -= X^T X. D: m x m column-major; X: m x m row-major with the staircase.
template <typename S>
void subtract_gram(const S* x, S* d, int m) {
  auto X = [&](int k) { return x + static_cast<std::ptrdiff_t>(k) * m; };
  for (int k0 = 0; k0 < m; k0 += 4) {
    const int kb = std::min(4, m - k0);
    const int e  = row_end(k0 + kb - 1, m);  // rows k0..k0+kb-1 are zero from e on
    for (int i = 0; i < e; ++i) {
      S* di = d + static_cast<std::ptrdiff_t>(i) * m;  // column i, rows [i, e)
      if (kb == 4) {
        update4(di, X(k0), X(k0 + 1), X(k0 + 2), X(k0 + 3), X(k0)[i], X(k0 + 1)[i], X(k0 + 2)[i], X(k0 + 3)[i], i, e);
      } else {
        for (int s = 0; s < kb; ++s) update1(di, X(k0 + s), X(k0 + s)[i], i, e);
      }
    }
  }
}

// In place A = L L^T of an m x m column-major matrix, lower triangle (the upper one is not read),
// right-looking in panels of 4 columns: each trailing column takes one 4-term update. False if a
// pivot is not positive (or not finite).
template <typename S>
bool cholesky_in_place(S* a, int m) {
  auto col = [&](int j) { return a + static_cast<std::ptrdiff_t>(j) * m; };
  for (int k0 = 0; k0 < m; k0 += 4) {
    const int kb = std::min(4, m - k0);
    for (int j = k0; j < k0 + kb; ++j) {  // the panel, column by column
      S* cj = col(j);
      if (!(cj[j] > S(0))) return false;
      const S d = std::sqrt(cj[j]), inv = S(1) / d;
      cj[j]     = d;
      for (int i = j + 1; i < m; ++i) cj[i] *= inv;
      for (int j2 = j + 1; j2 < k0 + kb; ++j2) update1(col(j2), cj, cj[j2], j2, m);
    }
    if (kb == 4) {
      for (int i = k0 + 4; i < m; ++i)
        update4(col(i), col(k0), col(k0 + 1), col(k0 + 2), col(k0 + 3), col(k0)[i], col(k0 + 1)[i], col(k0 + 2)[i],
                col(k0 + 3)[i], i, m);
    } else {
      for (int i = k0 + kb; i < m; ++i)
        for (int s = 0; s < kb; ++s) update1(col(i), col(k0 + s), col(k0 + s)[i], i, m);
    }
  }
  return true;
}

// y <- L^-1 y (L from cholesky_in_place), column-oriented, 4 columns per update.
template <typename S>
void forward_solve(const S* l, S* y, int m) {
  auto col = [&](int j) { return l + static_cast<std::ptrdiff_t>(j) * m; };
  for (int k0 = 0; k0 < m; k0 += 4) {
    const int kb = std::min(4, m - k0);
    for (int j = k0; j < k0 + kb; ++j) {
      y[j] /= col(j)[j];
      for (int i = j + 1; i < k0 + kb; ++i) y[i] -= col(j)[i] * y[j];
    }
    if (kb == 4) update4(y, col(k0), col(k0 + 1), col(k0 + 2), col(k0 + 3), y[k0], y[k0 + 1], y[k0 + 2], y[k0 + 3], k0 + 4, m);
    else
      for (int s = 0; s < kb; ++s) update1(y, col(k0 + s), y[k0 + s], k0 + kb, m);
  }
}

// y <- L^-T y: y_k = (y_k - L(k+1:m, k) . y(k+1:m)) / L(k, k), from the last row up.
template <typename S>
void backward_solve(const S* l, S* y, int m) {
  for (int k = m - 1; k >= 0; --k) {
    const S* ck = l + static_cast<std::ptrdiff_t>(k) * m;
    y[k]        = (y[k] - dot(ck + k + 1, y + k + 1, m - k - 1)) / ck[k];
  }
}

}  // namespace

template <typename Scalar>
void LineCholeskyT<Scalar>::init(int dimx, int dimy) {
  LOOM_CHECK(dimx >= 1 && dimy >= 1, "LineCholesky grid must be at least 1x1, got {}x{}", dimx, dimy);
  dimx_           = dimx;
  dimy_           = dimy;
  rows_are_lines_ = dimx <= dimy;
  w_              = rows_are_lines_ ? dimx : dimy;
  nl_             = rows_are_lines_ ? dimy : dimx;
  const int m     = 3 * w_;
  d_.assign(static_cast<std::size_t>(nl_), Matrix::Zero(m, m));
  ct_.assign(static_cast<std::size_t>(nl_), RowMatrix::Zero(m, m));
  y_.resize(3 * static_cast<Eigen::Index>(dimx) * dimy);
}

template <typename Scalar>
void LineCholeskyT<Scalar>::set_zero() {
  for (auto& d : d_) d.setZero();
  for (auto& x : ct_) x.setZero();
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
  } else if (lp == lq + 1) {  // P(l, l-1) block (ip, iq) = b: ct_[l] holds P(l, l-1)^T until factorize()
    LOOM_CHECK(std::abs(ip - iq) <= 3, "LineCholesky: particles {} and {} in adjacent lines are more than one index apart", p, q);
    ct_[static_cast<std::size_t>(lp)].template block<3, 3>(iq, ip) = b.transpose().cast<Scalar>();
  } else {
    LOOM_CHECK(lq == lp + 1 && std::abs(ip - iq) <= 3,
               "LineCholesky: particles {} and {} are not in the same line or adjacent ones at most one index apart", p, q);
    ct_[static_cast<std::size_t>(lq)].template block<3, 3>(ip, iq) = b.cast<Scalar>();
  }
}

template <typename Scalar>
bool LineCholeskyT<Scalar>::factorize() {
  // Line by line: L_l L_l^T = D_l - X_l^T X_l with X_l = L_{l-1}^-1 B_l^T (ct_[l]).
  const int m = 3 * w_;
  for (int l = 0; l < nl_; ++l) {
    auto& d = d_[static_cast<std::size_t>(l)];
    if (l > 0) subtract_gram(ct_[static_cast<std::size_t>(l)].data(), d.data(), m);
    if (!cholesky_in_place(d.data(), m)) return false;  // d's lower triangle becomes L_l
    if (l + 1 < nl_) solve_staircase(d.data(), ct_[static_cast<std::size_t>(l + 1)].data(), m);  // B^T -> L^-1 B^T
  }
  return true;
}

template <typename Scalar>
void LineCholeskyT<Scalar>::solve(const Eigen::VectorXd& b, Eigen::VectorXd& x) const {
  const int          m = 3 * w_;
  const std::int32_t n = dimx_ * dimy_;
  for (std::int32_t p = 0; p < n; ++p) y_.template segment<3>(3 * (line_of(p) * w_ + index_in_line(p))) = b.segment<3>(3 * p).template cast<Scalar>();
  // forward: L_l y_l = b_l - X_l^T y_{l-1}
  for (int l = 0; l < nl_; ++l) {
    Scalar* yl = y_.data() + static_cast<std::ptrdiff_t>(l) * m;
    if (l > 0) {
      const Scalar* xl    = ct_[static_cast<std::size_t>(l)].data();
      const Scalar* yprev = yl - m;
      auto          row   = [&](int k) { return xl + static_cast<std::ptrdiff_t>(k) * m; };
      int           k     = 0;
      for (; k + 4 <= m; k += 4)
        update4(yl, row(k), row(k + 1), row(k + 2), row(k + 3), yprev[k], yprev[k + 1], yprev[k + 2], yprev[k + 3], 0, row_end(k + 3, m));
      for (; k < m; ++k) update1(yl, row(k), yprev[k], 0, row_end(k, m));
    }
    forward_solve(d_[static_cast<std::size_t>(l)].data(), yl, m);
  }
  // backward: L_l^T x_l = y_l - X_{l+1} x_{l+1}
  for (int l = nl_ - 1; l >= 0; --l) {
    Scalar* yl = y_.data() + static_cast<std::ptrdiff_t>(l) * m;
    if (l + 1 < nl_) {
      const Scalar* xn    = ct_[static_cast<std::size_t>(l + 1)].data();
      const Scalar* ynext = yl + m;
      for (int k = 0; k < m; ++k) yl[k] -= dot(xn + static_cast<std::ptrdiff_t>(k) * m, ynext, row_end(k, m));
    }
    backward_solve(d_[static_cast<std::size_t>(l)].data(), yl, m);
  }
  x.resize(3 * n);
  for (std::int32_t p = 0; p < n; ++p) x.segment<3>(3 * p) = y_.template segment<3>(3 * (line_of(p) * w_ + index_in_line(p))).template cast<double>();
}

template class LineCholeskyT<float>;
template class LineCholeskyT<double>;

}  // namespace loom::envs::cloth
