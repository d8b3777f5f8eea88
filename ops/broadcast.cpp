#include "ops/broadcast.h"

#include "ops/binary.h"
#include "ops/kernel.h"
#include "ops/op_table.h"

namespace loom::ops {

namespace {

// ---- expand ----------------------------------------------------------------------------------

void expand_ref(const KernelCtx& c) {
  const Shape& s  = out_shape(c);
  const int    r  = s.rank();
  const auto   sx = broadcast_strides(in_shape(c, 0), r);
  for (std::int64_t i = 0; i < s.numel(); ++i) {
    std::int64_t rem = i, o = 0;
    for (int d = r - 1; d >= 0; --d) {
      o += (rem % s[d]) * sx[static_cast<std::size_t>(d)];
      rem /= s[d];
    }
    c.out[i] = in(c, 0)[o];
  }
}

void expand_fast(const KernelCtx& c) {
  const Shape&       s    = out_shape(c);
  const int          r    = s.rank();
  const auto         sx   = broadcast_strides(in_shape(c, 0), r);
  const std::int64_t last = r ? s[r - 1] : 1;
  const std::int64_t ix   = r ? sx[static_cast<std::size_t>(r - 1)] : 0;
  const float*       x    = in(c, 0);
  c.par.for_range(s.numel() / (last ? last : 1), grain_for(last), [&](std::int64_t lo, std::int64_t hi, int) {
    for (std::int64_t row = lo; row < hi; ++row) {
      std::int64_t rem = row, o = 0;
      for (int d = r - 2; d >= 0; --d) {
        o += (rem % s[d]) * sx[static_cast<std::size_t>(d)];
        rem /= s[d];
      }
      float* y = c.out + row * last;
      if (ix == 1) std::copy(x + o, x + o + last, y);
      else std::fill(y, y + last, x[o]);
    }
  });
}

void expand_backward(graph::BackwardCtx& c) { c.set(0, sum_to(c.dy, c.input(0).shape())); }

// ---- sum_to ----------------------------------------------------------------------------------

// The target aligned to x's rank, x's contiguous strides, and the reduced dimensions.
struct Reduction {
  int                                       r = 0;
  std::array<std::int64_t, Shape::kMaxRank> tdim{}, xdim{}, xstride{};
  std::array<int, Shape::kMaxRank>          red{};
  int                                       nred = 0;

  Reduction(const Shape& x, const Shape& target) : r(x.rank()) {
    std::int64_t stride = 1;
    for (int d = r - 1, j = target.rank() - 1; d >= 0; --d, --j) {
      xdim[static_cast<std::size_t>(d)]    = x[d];
      tdim[static_cast<std::size_t>(d)]    = j >= 0 ? target[j] : 1;
      xstride[static_cast<std::size_t>(d)] = stride;
      stride *= x[d];
    }
    for (int d = 0; d < r; ++d)
      if (tdim[static_cast<std::size_t>(d)] != xdim[static_cast<std::size_t>(d)]) red[static_cast<std::size_t>(nred++)] = d;
  }

  // Output element o: contributors summed in increasing input order (last dimension fastest).
  float sum(const float* x, std::int64_t o) const {
    std::int64_t base = 0, rem = o;
    for (int d = r - 1; d >= 0; --d) {
      const std::int64_t td = tdim[static_cast<std::size_t>(d)];
      base += (rem % td) * xstride[static_cast<std::size_t>(d)] * (td == xdim[static_cast<std::size_t>(d)] ? 1 : 0);
      rem /= td;
    }
    if (nred == 0) return x[base];
    std::array<std::int64_t, Shape::kMaxRank> k{};
    const int          inner   = red[static_cast<std::size_t>(nred - 1)];
    const std::int64_t n_inner = xdim[static_cast<std::size_t>(inner)], s_inner = xstride[static_cast<std::size_t>(inner)];
    float              acc     = 0.0f;
    while (true) {
      std::int64_t off = base;
      for (int q = 0; q < nred - 1; ++q) off += k[static_cast<std::size_t>(q)] * xstride[static_cast<std::size_t>(red[static_cast<std::size_t>(q)])];
      for (std::int64_t j = 0; j < n_inner; ++j) acc += x[off + j * s_inner];
      int q = nred - 2;
      for (; q >= 0; --q) {
        if (++k[static_cast<std::size_t>(q)] < xdim[static_cast<std::size_t>(red[static_cast<std::size_t>(q)])]) break;
        k[static_cast<std::size_t>(q)] = 0;
      }
      if (q < 0) break;
    }
    return acc;
  }
};

// reference: scatter every input element into its output slot, in input order
void sum_to_ref(const KernelCtx& c) {
  const Shape& xs = in_shape(c, 0);
  const Shape& ts = out_shape(c);
  const int    r  = xs.rank();
  std::fill(c.out, c.out + ts.numel(), 0.0f);
  std::array<std::int64_t, Shape::kMaxRank> tdim{}, tstride{};
  std::int64_t                              stride = 1;
  for (int d = r - 1, j = ts.rank() - 1; d >= 0; --d, --j) {
    tdim[static_cast<std::size_t>(d)]    = j >= 0 ? ts[j] : 1;
    tstride[static_cast<std::size_t>(d)] = stride;
    stride *= tdim[static_cast<std::size_t>(d)];
  }
  for (std::int64_t i = 0; i < xs.numel(); ++i) {
    std::int64_t rem = i, o = 0;
    for (int d = r - 1; d >= 0; --d) {
      const std::int64_t k = rem % xs[d];
      rem /= xs[d];
      if (tdim[static_cast<std::size_t>(d)] != 1) o += k * tstride[static_cast<std::size_t>(d)];
    }
    c.out[o] += in(c, 0)[i];
  }
}

// When the target's leading (batch) dimension is 1 and x's is not, the batch is summed first:
// acc [rest] = sum_b x[b, rest], the rows added in b order with vector adds over fixed blocks of
// the row (shared scratch), and the rest of the reduction gathers from acc, B times smaller. The
// per-output gather alone is one scalar dependency chain per output: the U-Net's bias gradients
// ([B, C, T] -> [1, C, 1]) took 6 % of its training step that way.
bool batch_first(const Shape& x, const Shape& target) {
  return x.rank() >= 2 && x[0] > 1 && (target.rank() < x.rank() || target[0] == 1);
}

std::int64_t sum_to_shared(const graph::Graph& gr, const graph::Node& n) {
  const Shape& x = gr.node(n.inputs[0]).shape;
  return batch_first(x, n.shape) ? x.numel() / x[0] : 0;
}

// fast: one writer per output element (gather, contributors in increasing input order), after
// the batch rows are summed when batch_first
void sum_to_fast(const KernelCtx& c) {
  const Shape &      xs = in_shape(c, 0), &ts = out_shape(c);
  const std::int64_t n  = ts.numel();
  const float*       x  = in(c, 0);
  if (batch_first(xs, ts)) {
    const std::int64_t row = xs.numel() / xs[0];
    float*             acc = c.shared;  // [rest]
    for_blocks(c.par, row, 4096, [&](std::int64_t lo, std::int64_t hi) {
      std::copy(x + lo, x + hi, acc + lo);
      for (std::int64_t b = 1; b < xs[0]; ++b) {
        const float* xb = x + b * row;
        for (std::int64_t j = lo; j < hi; ++j) acc[j] += xb[j];
      }
    });
    Shape rest, trest;  // x and the target without the batch dimension (same output order)
    for (int d = 1; d < xs.rank(); ++d) rest.push_back(xs[d]);
    if (ts.rank() == xs.rank())
      for (int d = 1; d < ts.rank(); ++d) trest.push_back(ts[d]);
    else
      trest = ts;
    const Reduction red(rest, trest);
    c.par.for_range(n, grain_for(row / (n ? n : 1)), [&](std::int64_t lo, std::int64_t hi, int) {
      for (std::int64_t o = lo; o < hi; ++o) c.out[o] = red.sum(acc, o);
    });
    return;
  }
  const Reduction    red(xs, ts);
  const std::int64_t per = xs.numel() / (n ? n : 1);
  c.par.for_range(n, grain_for(per), [&](std::int64_t lo, std::int64_t hi, int) {
    for (std::int64_t o = lo; o < hi; ++o) c.out[o] = red.sum(x, o);
  });
}

void sum_to_backward(graph::BackwardCtx& c) { c.set(0, expand(c.dy, c.input(0).shape())); }

// ---- full ------------------------------------------------------------------------------------

void full_ref(const KernelCtx& c) { std::fill(c.out, c.out + out_shape(c).numel(), c.node.attr<FullAttrs>().value); }

}  // namespace

Tensor expand(Tensor x, const Shape& shape) {
  graph::Graph& g = x.graph();
  const Shape   b = broadcast_shape(g, "expand", x.shape(), shape);
  if (!(b == shape)) g.fail("expand", "cannot expand {} to {}", x.shape().str(), shape.str());
  return g.add_node(&expand_op, {x}, shape, ShapeAttrs{shape});
}

Tensor sum_to(Tensor x, const Shape& shape) {
  graph::Graph& g = x.graph();
  if (shape.rank() > x.rank()) g.fail("sum_to", "target {} has a higher rank than {}", shape.str(), x.shape().str());
  for (int i = shape.rank() - 1, j = x.rank() - 1; i >= 0; --i, --j)
    if (shape[i] != 1 && shape[i] != x.shape()[j])
      g.fail("sum_to", "cannot sum {} down to {} (dimension {})", x.shape().str(), shape.str(), j);
  return g.add_node(&sum_to_op, {x}, shape, ShapeAttrs{shape});
}

Tensor sum_to_if_needed(Tensor x, const Shape& shape) { return x.shape() == shape ? x : sum_to(x, shape); }

Tensor full(graph::Graph& g, const Shape& shape, float value) { return g.add_node(&full_op, {}, shape, FullAttrs{value}); }

const graph::OpDef expand_op = {"expand", expand_ref, expand_fast, expand_backward};
const graph::OpDef sum_to_op = {"sum_to", sum_to_ref, sum_to_fast, sum_to_backward, nullptr, false, sum_to_shared};
const graph::OpDef full_op   = {"full", full_ref, full_ref};

}  // namespace loom::ops
