#include "ops/matmul.h"

#include <cmath>

#include "ops/binary.h"
#include "ops/gemm.h"
#include "ops/kernel.h"
#include "ops/op_table.h"

namespace loom::ops {

namespace {

constexpr std::int64_t kRowBlock   = 64;
constexpr std::int64_t kDotMaxRows = 4;   // op(A) rows up to which A B^T runs as dot products (dots_nt)
constexpr std::int64_t kDotBlock   = 64;  // B rows (output columns) per work item there

struct Dims {
  std::int64_t m, k, n;
};

Dims dims_of(const Shape& a, const Shape& b, const MatmulAttrs& at) {
  return {at.ta ? a[1] : a[0], at.ta ? a[0] : a[1], at.tb ? b[0] : b[1]};
}

// reference: triple loop, accumulating in double
void matmul_ref(const KernelCtx& c) {
  const auto&  at = c.node.attr<MatmulAttrs>();
  const Shape &sa = in_shape(c, 0), &sb = in_shape(c, 1);
  const Dims   d  = dims_of(sa, sb, at);
  const float *a = in(c, 0), *b = in(c, 1);
  for (std::int64_t i = 0; i < d.m; ++i)
    for (std::int64_t j = 0; j < d.n; ++j) {
      double acc = 0.0;
      for (std::int64_t p = 0; p < d.k; ++p) {
        const float av = at.ta ? a[p * sa[1] + i] : a[i * sa[1] + p];
        const float bv = at.tb ? b[j * sb[1] + p] : b[p * sb[1] + j];
        acc += static_cast<double>(av) * bv;
      }
      c.out[i * d.n + j] = static_cast<float>(acc);
    }
}

// fast: one sgemm per block of kRowBlock output rows (op(A)'s rows r0.. are A's rows, or with ta
// its columns)
void matmul_fast(const KernelCtx& c) {
  const auto&        at = c.node.attr<MatmulAttrs>();
  const Shape &      sa = in_shape(c, 0), &sb = in_shape(c, 1);
  const Dims         d  = dims_of(sa, sb, at);
  if (!at.ta && at.tb && d.m <= kDotMaxRows) {
    // a linear layer on a few rows (sampling): dot products of the input rows with W's rows, in
    // blocks of W's rows, so both cores stream W once and nothing packs it
    const std::int64_t wblocks = (d.n + kDotBlock - 1) / kDotBlock;
    c.par.for_range(wblocks, 1, [&](std::int64_t lo, std::int64_t hi, int) {
      for (std::int64_t blk = lo; blk < hi; ++blk) {
        const std::int64_t j0 = blk * kDotBlock, cols = std::min(kDotBlock, d.n - j0);
        dots_nt(d.m, cols, d.k, in(c, 0), sa[1], in(c, 1) + j0 * sb[1], sb[1], c.out + j0, d.n, 1);
      }
    });
    return;
  }
  const std::int64_t blocks = (d.m + kRowBlock - 1) / kRowBlock;
  c.par.for_range(blocks, 1, [&](std::int64_t lo, std::int64_t hi, int) {
    for (std::int64_t blk = lo; blk < hi; ++blk) {
      const std::int64_t r0 = blk * kRowBlock, rows = std::min(kRowBlock, d.m - r0);
      const float*       a0 = in(c, 0) + (at.ta ? r0 : r0 * sa[1]);
      sgemm(at.ta, at.tb, rows, d.n, d.k, 1.0f, a0, sa[1], in(c, 1), sb[1], 0.0f, c.out + r0 * d.n, d.n);
    }
  });
}

// C = op(A) op(B):  dA = dC op(B)^T (or its transpose), dB = op(A)^T dC (or its transpose)
void matmul_backward(graph::BackwardCtx& c) {
  const auto   at = c.node().attr<MatmulAttrs>();
  const Tensor a = c.input(0), b = c.input(1), dy = c.dy;
  if (c.need(0)) c.set(0, at.ta ? matmul(b, dy, at.tb, true) : matmul(dy, b, false, !at.tb));
  if (c.need(1)) c.set(1, at.tb ? matmul(dy, a, true, at.ta) : matmul(a, dy, !at.ta, false));
}

}  // namespace

Tensor matmul(Tensor a, Tensor b, bool ta, bool tb) {
  graph::Graph& g = a.graph();
  if (a.rank() != 2 || b.rank() != 2) g.fail("matmul", "needs rank-2 inputs, got {} and {}", a.shape().str(), b.shape().str());
  const MatmulAttrs at{ta, tb};
  const Dims        d  = dims_of(a.shape(), b.shape(), at);
  const std::int64_t kb = tb ? b.dim(1) : b.dim(0);
  if (d.k != kb)
    g.fail("matmul", "inner dimensions differ: op(a) is [{}, {}], op(b) is [{}, {}]", d.m, d.k, kb, d.n);
  return g.add_node(&matmul_op, {a, b}, {d.m, d.n}, at);
}

Tensor linear(const graph::Scope& s, Tensor x, int out, const LinearDef& def) {
  auto          guard = s.enter();
  graph::Graph& g     = x.graph();
  if (x.rank() != 2) g.fail("linear", "input must be [B, in], got {}", x.shape().str());
  const std::int64_t in    = x.dim(1);
  const float        bound = 1.0f / std::sqrt(static_cast<float>(in));
  Tensor             w     = s.param("weight", {out, in}, graph::ParamInit::uniform(bound));  // [out, in]
  Tensor             y     = matmul(x, w, false, true);                                      // [B, out]
  if (def.bias) y = add(y, s.param("bias", {out}, graph::ParamInit::uniform(bound)));        // + [out]
  return y;
}

const graph::OpDef matmul_op = {"matmul", matmul_ref, matmul_fast, matmul_backward};

}  // namespace loom::ops
