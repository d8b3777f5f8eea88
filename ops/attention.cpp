#include "ops/attention.h"

#include <cmath>
#include <limits>

#include "ops/binary.h"
#include "ops/dropout.h"
#include "ops/kernel.h"
#include "ops/matmul.h"
#include "ops/op_table.h"
#include "ops/shape_ops.h"

namespace loom::ops {

namespace {

using Stride  = Eigen::OuterStride<>;
using HeadMap = Eigen::Map<MatR, 0, Stride>;
using CHead   = Eigen::Map<const MatR, 0, Stride>;

constexpr float kNegInf = -std::numeric_limits<float>::infinity();

// Everything a kernel needs about one node's geometry; `off` = 1 for the backward ops (dy first).
struct Geo {
  std::int64_t b, lq, lk, e, h, dh;
  float        scale;
  const float *q, *k, *v, *mask, *dy;
  std::int64_t msb, msi;  // mask strides over batch and query (0 where broadcast)
  DropoutStream stream;
  float         p, keep_scale;
  std::uint64_t salt;
};

Geo geo_of(const KernelCtx& c, int off) {
  const auto&  a  = c.node.attr<AttentionAttrs>();
  const Shape &sq = in_shape(c, off), &sk = in_shape(c, off + 1);
  Geo          g{};
  g.b = sq[0], g.lq = sq[1], g.lk = sk[1], g.e = sq[2], g.h = a.heads, g.dh = sq[2] / a.heads;
  g.scale = 1.0f / std::sqrt(static_cast<float>(g.dh));
  g.q = in(c, off), g.k = in(c, off + 1), g.v = in(c, off + 2), g.dy = off ? in(c, 0) : nullptr;
  int next = off + 3;
  if (a.has_mask) {
    const Shape& sm = in_shape(c, next);
    g.mask          = in(c, next++);
    const int r     = sm.rank();
    g.msi           = sm[r - 2] == 1 ? 0 : g.lk;
    g.msb           = r == 3 && sm[0] != 1 ? sm[r - 2] * g.lk : 0;
  }
  if (a.has_seed) g.stream = read_dropout_stream(in(c, next), in_shape(c, next).numel());
  g.p          = a.has_seed ? a.p : 0.0f;
  g.keep_scale = g.p > 0.0f ? 1.0f / (1.0f - g.p) : 1.0f;
  g.salt       = a.salt;
  return g;
}

// dropout factor of weight (bi, hi, i, j)
float keep_factor(const Geo& g, std::int64_t bi, std::int64_t hi, std::int64_t i, std::int64_t j) {
  if (g.p <= 0.0f) return 1.0f;
  const auto idx = static_cast<std::uint64_t>(((bi * g.h + hi) * g.lq + i) * g.lk + j);
  return dropout_keep(g.stream.seed, g.salt, g.stream.index(g.b * g.h * g.lq * g.lk, static_cast<std::int64_t>(idx)), g.p)
             ? g.keep_scale
             : 0.0f;
}

// ---- reference: plain loops in double, one (b, h) at a time ----------------------------------

// P (softmax weights, before dropout) of (bi, hi), row-major [Lq, Lk], in double.
std::vector<double> ref_weights(const Geo& g, std::int64_t bi, std::int64_t hi) {
  std::vector<double> p(static_cast<std::size_t>(g.lq * g.lk));
  for (std::int64_t i = 0; i < g.lq; ++i) {
    double m = -std::numeric_limits<double>::infinity();
    for (std::int64_t j = 0; j < g.lk; ++j) {
      double s = 0.0;
      for (std::int64_t d = 0; d < g.dh; ++d)
        s += static_cast<double>(g.q[(bi * g.lq + i) * g.e + hi * g.dh + d]) * g.k[(bi * g.lk + j) * g.e + hi * g.dh + d];
      s *= g.scale;
      if (g.mask) s += g.mask[bi * g.msb + i * g.msi + j];
      p[static_cast<std::size_t>(i * g.lk + j)] = s;
      m = std::max(m, s);
    }
    double z = 0.0;
    for (std::int64_t j = 0; j < g.lk; ++j) {
      double& v = p[static_cast<std::size_t>(i * g.lk + j)];
      v         = m == -std::numeric_limits<double>::infinity() ? 0.0 : std::exp(v - m);
      z += v;
    }
    for (std::int64_t j = 0; j < g.lk; ++j) p[static_cast<std::size_t>(i * g.lk + j)] /= z > 0.0 ? z : 1.0;
  }
  return p;
}

void attention_ref(const KernelCtx& c) {
  const Geo g = geo_of(c, 0);
  for (std::int64_t bi = 0; bi < g.b; ++bi)
    for (std::int64_t hi = 0; hi < g.h; ++hi) {
      const auto p = ref_weights(g, bi, hi);
      for (std::int64_t i = 0; i < g.lq; ++i)
        for (std::int64_t d = 0; d < g.dh; ++d) {
          double o = 0.0;
          for (std::int64_t j = 0; j < g.lk; ++j)
            o += p[static_cast<std::size_t>(i * g.lk + j)] * keep_factor(g, bi, hi, i, j) * g.v[(bi * g.lk + j) * g.e + hi * g.dh + d];
          c.out[(bi * g.lq + i) * g.e + hi * g.dh + d] = static_cast<float>(o);
        }
    }
}

void attention_backward_ref(const KernelCtx& c) {
  const Geo g     = geo_of(c, 1);
  const int which = c.node.attr<AttentionAttrs>().which;
  auto      at    = [&](const float* t, std::int64_t l, std::int64_t bi, std::int64_t r, std::int64_t hi, std::int64_t d) {
    return static_cast<double>(t[(bi * l + r) * g.e + hi * g.dh + d]);
  };
  for (std::int64_t bi = 0; bi < g.b; ++bi)
    for (std::int64_t hi = 0; hi < g.h; ++hi) {
      const auto          p = ref_weights(g, bi, hi);
      std::vector<double> ds(p.size());  // dL/dS
      for (std::int64_t i = 0; i < g.lq; ++i) {
        double rs = 0.0;  // sum_j dP_ij P_ij
        std::vector<double> dp(static_cast<std::size_t>(g.lk));
        for (std::int64_t j = 0; j < g.lk; ++j) {
          double s = 0.0;
          for (std::int64_t d = 0; d < g.dh; ++d) s += at(g.dy, g.lq, bi, i, hi, d) * at(g.v, g.lk, bi, j, hi, d);
          dp[static_cast<std::size_t>(j)] = s * keep_factor(g, bi, hi, i, j);
          rs += dp[static_cast<std::size_t>(j)] * p[static_cast<std::size_t>(i * g.lk + j)];
        }
        for (std::int64_t j = 0; j < g.lk; ++j)
          ds[static_cast<std::size_t>(i * g.lk + j)] = p[static_cast<std::size_t>(i * g.lk + j)] * (dp[static_cast<std::size_t>(j)] - rs);
      }
      if (which == 0)
        for (std::int64_t i = 0; i < g.lq; ++i)
          for (std::int64_t d = 0; d < g.dh; ++d) {
            double s = 0.0;
            for (std::int64_t j = 0; j < g.lk; ++j) s += ds[static_cast<std::size_t>(i * g.lk + j)] * at(g.k, g.lk, bi, j, hi, d);
            c.out[(bi * g.lq + i) * g.e + hi * g.dh + d] = static_cast<float>(s * g.scale);
          }
      else
        for (std::int64_t j = 0; j < g.lk; ++j)
          for (std::int64_t d = 0; d < g.dh; ++d) {
            double s = 0.0;
            for (std::int64_t i = 0; i < g.lq; ++i)
              s += which == 1 ? ds[static_cast<std::size_t>(i * g.lk + j)] * at(g.q, g.lq, bi, i, hi, d)
                              : p[static_cast<std::size_t>(i * g.lk + j)] * keep_factor(g, bi, hi, i, j) * at(g.dy, g.lq, bi, i, hi, d);
            c.out[(bi * g.lk + j) * g.e + hi * g.dh + d] = static_cast<float>(which == 1 ? s * g.scale : s);
          }
    }
}

// ---- fast: per (b, h) item, Eigen GEMMs on strided head maps, weights in per-worker scratch ----

std::int64_t round16(std::int64_t n) { return (n + 15) / 16 * 16; }

std::int64_t scratch_floats(const graph::Graph& gr, const graph::Node& n) {
  const int    off = n.attr<AttentionAttrs>().which >= 0 ? 1 : 0;
  const Shape &sq = gr.node(n.inputs[static_cast<std::size_t>(off)]).shape, &sk = gr.node(n.inputs[static_cast<std::size_t>(off + 1)]).shape;
  return 2 * round16(sq[1] * sk[1]);  // S/P and dP
}

// S = scale Q_h K_h^T + mask, then the row softmax in place (a fully masked row becomes zeros)
void weights_fast(const Geo& g, std::int64_t bi, std::int64_t hi, float* p) {
  const CHead Q(g.q + bi * g.lq * g.e + hi * g.dh, g.lq, g.dh, Stride(g.e));
  const CHead K(g.k + bi * g.lk * g.e + hi * g.dh, g.lk, g.dh, Stride(g.e));
  MapR        S(p, g.lq, g.lk);
  S.noalias() = Q * K.transpose();
  for (std::int64_t i = 0; i < g.lq; ++i) {
    float*       row = p + i * g.lk;
    const float* m   = g.mask ? g.mask + bi * g.msb + i * g.msi : nullptr;
    float        mx  = kNegInf;
    for (std::int64_t j = 0; j < g.lk; ++j) {
      row[j] = row[j] * g.scale + (m ? m[j] : 0.0f);
      mx     = std::max(mx, row[j]);
    }
    if (mx == kNegInf) {
      std::fill(row, row + g.lk, 0.0f);
      continue;
    }
    double z = 0.0;
    for (std::int64_t j = 0; j < g.lk; ++j) {
      row[j] = std::exp(row[j] - mx);
      z += row[j];
    }
    const float inv = static_cast<float>(1.0 / z);
    for (std::int64_t j = 0; j < g.lk; ++j) row[j] *= inv;
  }
}

void apply_dropout(const Geo& g, std::int64_t bi, std::int64_t hi, float* p) {
  if (g.p <= 0.0f) return;
  for (std::int64_t i = 0; i < g.lq; ++i)
    for (std::int64_t j = 0; j < g.lk; ++j) p[i * g.lk + j] *= keep_factor(g, bi, hi, i, j);
}

void attention_fast(const KernelCtx& c) {
  const Geo g = geo_of(c, 0);
  c.par.for_range(g.b * g.h, 1, [&](std::int64_t lo, std::int64_t hi_, int worker) {
    float* p = c.scratch + worker * c.scratch_floats;
    for (std::int64_t item = lo; item < hi_; ++item) {
      const std::int64_t bi = item / g.h, hi = item % g.h;
      weights_fast(g, bi, hi, p);
      apply_dropout(g, bi, hi, p);
      const CHead V(g.v + bi * g.lk * g.e + hi * g.dh, g.lk, g.dh, Stride(g.e));
      HeadMap     O(c.out + bi * g.lq * g.e + hi * g.dh, g.lq, g.dh, Stride(g.e));
      O.noalias() = CMapR(p, g.lq, g.lk) * V;
    }
  });
}

void attention_backward_fast(const KernelCtx& c) {
  const Geo g     = geo_of(c, 1);
  const int which = c.node.attr<AttentionAttrs>().which;
  c.par.for_range(g.b * g.h, 1, [&](std::int64_t lo, std::int64_t hi_, int worker) {
    float* p  = c.scratch + worker * c.scratch_floats;
    float* dp = p + round16(g.lq * g.lk);
    for (std::int64_t item = lo; item < hi_; ++item) {
      const std::int64_t bi = item / g.h, hi = item % g.h;
      weights_fast(g, bi, hi, p);
      const CHead dO(g.dy + bi * g.lq * g.e + hi * g.dh, g.lq, g.dh, Stride(g.e));
      if (which == 2) {  // dV_h = (P o M)^T dO_h
        apply_dropout(g, bi, hi, p);
        HeadMap dV(c.out + bi * g.lk * g.e + hi * g.dh, g.lk, g.dh, Stride(g.e));
        dV.noalias() = CMapR(p, g.lq, g.lk).transpose() * dO;
        continue;
      }
      // dP = (dO_h V_h^T) o M;  dS = P o (dP - rowsum(dP o P)), scaled by 1/sqrt(dh) below
      const CHead V(g.v + bi * g.lk * g.e + hi * g.dh, g.lk, g.dh, Stride(g.e));
      MapR        dP(dp, g.lq, g.lk);
      dP.noalias() = dO * V.transpose();
      for (std::int64_t i = 0; i < g.lq; ++i) {
        float* dr = dp + i * g.lk;
        const float* pr = p + i * g.lk;
        double rs = 0.0;
        for (std::int64_t j = 0; j < g.lk; ++j) {
          dr[j] *= keep_factor(g, bi, hi, i, j);
          rs += static_cast<double>(dr[j]) * pr[j];
        }
        const float rsf = static_cast<float>(rs);
        for (std::int64_t j = 0; j < g.lk; ++j) dr[j] = pr[j] * (dr[j] - rsf) * g.scale;
      }
      if (which == 0) {  // dQ_h = dS K_h
        const CHead K(g.k + bi * g.lk * g.e + hi * g.dh, g.lk, g.dh, Stride(g.e));
        HeadMap     dQ(c.out + bi * g.lq * g.e + hi * g.dh, g.lq, g.dh, Stride(g.e));
        dQ.noalias() = CMapR(dp, g.lq, g.lk) * K;
      } else {  // dK_h = dS^T Q_h
        const CHead Q(g.q + bi * g.lq * g.e + hi * g.dh, g.lq, g.dh, Stride(g.e));
        HeadMap     dK(c.out + bi * g.lk * g.e + hi * g.dh, g.lk, g.dh, Stride(g.e));
        dK.noalias() = CMapR(dp, g.lq, g.lk).transpose() * Q;
      }
    }
  });
}

void attention_rule(graph::BackwardCtx& c) {
  const AttentionAttrs a = c.node().attr<AttentionAttrs>();
  const int            n = static_cast<int>(c.node().inputs.size());
  for (int i = 3; i < n; ++i)
    if (c.need(i)) c.g.fail("attention", "the mask and the dropout seed are not differentiable");
  std::vector<Tensor> ins{c.dy};
  for (int i = 0; i < n; ++i) ins.push_back(c.input(i));
  for (int w = 0; w < 3; ++w) {
    if (!c.need(w)) continue;
    AttentionAttrs b = a;
    b.which          = w;
    c.set(w, c.g.add_node(&attention_backward_op, ins, c.input(w).shape(), b));
  }
}

void mask_constant_ref(const KernelCtx& c) {
  const auto& v = c.node.attr<MaskConstantAttrs>().values;
  std::copy(v.begin(), v.end(), c.out);
}

}  // namespace

Tensor attention(Tensor q, Tensor k, Tensor v, int heads, Tensor mask, const AttentionDropout& drop) {
  graph::Graph& g = q.graph();
  if (q.rank() != 3 || k.rank() != 3 || v.rank() != 3)
    g.fail("attention", "q, k, v must be [B, L, E], got {}, {}, {}", q.shape().str(), k.shape().str(), v.shape().str());
  const std::int64_t b = q.dim(0), lq = q.dim(1), e = q.dim(2), lk = k.dim(1);
  if (!(k.shape() == v.shape()) || k.dim(0) != b || k.dim(2) != e)
    g.fail("attention", "k {} and v {} must both be [{}, Lk, {}] (q is {})", k.shape().str(), v.shape().str(), b, e, q.shape().str());
  if (heads < 1 || e % heads != 0) g.fail("attention", "embedding {} does not split into {} heads", e, heads);
  if (lk < 1) g.fail("attention", "no keys (k is {})", k.shape().str());
  std::vector<Tensor> ins{q, k, v};
  AttentionAttrs      a{.heads = heads};
  if (mask.valid()) {
    const graph::Shape& m  = mask.shape();
    const int           r  = m.rank();
    const bool          ok = (r == 2 || r == 3) && m[r - 1] == lk && (m[r - 2] == lq || m[r - 2] == 1) &&
                    (r == 2 || m[0] == b || m[0] == 1);
    if (!ok) g.fail("attention", "mask {} must be [{}|1, {}] or [{}|1, {}|1, {}]", m.str(), lq, lk, b, lq, lk);
    ins.push_back(mask);
    a.has_mask = true;
  }
  if (drop.seed.valid() && drop.p > 0.0f) {
    if (!(drop.p < 1.0f)) g.fail("attention", "dropout p must be in [0, 1), got {}", drop.p);
    if (!is_dropout_seed_shape(drop.seed.shape()))
      g.fail("attention", "dropout seed must be [{}] (or [4]), got {}", kDropoutSeedSize, drop.seed.shape().str());
    ins.push_back(drop.seed);
    a.has_seed = true, a.p = drop.p, a.salt = drop.salt;
  }
  return g.add_node(&attention_op, ins, q.shape(), a);
}

Tensor multihead_attention(Tensor query, Tensor key, Tensor value, int heads, Tensor w_in, Tensor b_in, Tensor w_out,
                           Tensor b_out, Tensor mask, const AttentionDropout& drop) {
  graph::Graph& g = query.graph();
  if (query.rank() != 3 || key.rank() != 3 || value.rank() != 3)
    g.fail("multihead_attention", "query, key, value must be [B, L, E], got {}, {}, {}", query.shape().str(),
           key.shape().str(), value.shape().str());
  const std::int64_t e = query.dim(2);
  if (!(w_in.shape() == graph::Shape{3 * e, e}) || !(b_in.shape() == graph::Shape{3 * e}) ||
      !(w_out.shape() == graph::Shape{e, e}) || !(b_out.shape() == graph::Shape{e}))
    g.fail("multihead_attention", "weights for E = {} must be [{}, {}], [{}], [{}, {}], [{}]; got {}, {}, {}, {}", e, 3 * e,
           e, 3 * e, e, e, e, w_in.shape().str(), b_in.shape().str(), w_out.shape().str(), b_out.shape().str());
  // project with row slices of the packed weight: slicing [E, E] weights is far cheaper than
  // slicing [B L, 3E] activations, and q/k/v may come from different tensors (cross-attention)
  auto project = [&](Tensor x, int part) {  // x [B, L, E] -> [B, L, E]
    const Tensor x2 = reshape(x, {x.dim(0) * x.dim(1), e});
    const Tensor y  = matmul(x2, slice(w_in, 0, part * e, e), false, true) + slice(b_in, 0, part * e, e);
    return reshape(y, x.shape());
  };
  const Tensor core = attention(project(query, 0), project(key, 1), project(value, 2), heads, mask, drop);  // [B, Lq, E]
  const Tensor y    = matmul(reshape(core, {query.dim(0) * query.dim(1), e}), w_out, false, true) + b_out;
  return reshape(y, query.shape());
}

Tensor multihead_attention(const graph::Scope& s, Tensor query, Tensor key, Tensor value, int heads, Tensor mask,
                           const AttentionDropout& drop) {
  auto          guard = s.enter();
  graph::Graph& g     = query.graph();
  if (query.rank() != 3) g.fail("multihead_attention", "query must be [B, L, E], got {}", query.shape().str());
  const std::int64_t e      = query.dim(2);
  const float        xavier = std::sqrt(6.0f / static_cast<float>(e + 3 * e));
  const Tensor       w_in   = s.param("in_proj_weight", {3 * e, e}, graph::ParamInit::uniform(xavier));  // [3E, E]
  const Tensor       b_in   = s.param("in_proj_bias", {3 * e}, graph::ParamInit::constant_(0.0f));
  const graph::Scope o      = s / "out_proj";
  const Tensor w_o = o.param("weight", {e, e}, graph::ParamInit::uniform(1.0f / std::sqrt(static_cast<float>(e))));
  const Tensor b_o = o.param("bias", {e}, graph::ParamInit::constant_(0.0f));
  return multihead_attention(query, key, value, heads, w_in, b_in, w_o, b_o, mask, drop);
}

Tensor mask_constant(graph::Graph& g, const graph::Shape& shape, std::vector<float> values) {
  if (static_cast<std::int64_t>(values.size()) != shape.numel())
    g.fail("mask_constant", "{} values for shape {}", values.size(), shape.str());
  return g.add_node(&mask_constant_op, {}, shape, MaskConstantAttrs{std::move(values)});
}

std::vector<float> causal_mask_values(std::int64_t t) {
  std::vector<float> m(static_cast<std::size_t>(t * t));
  for (std::int64_t i = 0; i < t; ++i)
    for (std::int64_t j = 0; j < t; ++j) m[static_cast<std::size_t>(i * t + j)] = j <= i ? 0.0f : kNegInf;
  return m;
}

std::vector<float> memory_mask_values(std::int64_t t, std::int64_t s) {
  std::vector<float> m(static_cast<std::size_t>(t * s));
  for (std::int64_t i = 0; i < t; ++i)
    for (std::int64_t j = 0; j < s; ++j) m[static_cast<std::size_t>(i * s + j)] = i >= j - 1 ? 0.0f : kNegInf;
  return m;
}

Tensor causal_mask(graph::Graph& g, std::int64_t t) { return mask_constant(g, {t, t}, causal_mask_values(t)); }
Tensor memory_mask(graph::Graph& g, std::int64_t t, std::int64_t s) { return mask_constant(g, {t, s}, memory_mask_values(t, s)); }

const graph::OpDef attention_op          = {"attention", attention_ref, attention_fast, attention_rule, scratch_floats};
const graph::OpDef attention_backward_op = {"attention_backward", attention_backward_ref, attention_backward_fast, nullptr,
                                            scratch_floats};
const graph::OpDef mask_constant_op      = {"mask_constant", mask_constant_ref, mask_constant_ref};

}  // namespace loom::ops
