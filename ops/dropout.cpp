#include "ops/dropout.h"

#include "common/rng.h"
#include "ops/kernel.h"
#include "ops/op_table.h"

namespace loom::ops {

namespace {

// y[i] = x[i] * factor(i) for i in [lo, hi)
template <typename Range>
void apply(const KernelCtx& c, Range&& range) {
  const auto&         a      = c.node.attr<DropoutAttrs>();
  const std::uint64_t seed   = read_dropout_seed(in(c, 1));
  const float         scale  = a.rescale ? 1.0f / (1.0f - a.p) : 1.0f;
  const Shape&        s      = out_shape(c);
  const std::int64_t  n      = s.numel();
  const std::int64_t  block  = a.per_sample ? s.numel_from(1) : 1;  // elements per decision
  const float*        x      = in(c, 0);
  range(n, [&](std::int64_t lo, std::int64_t hi) {
    for (std::int64_t i = lo; i < hi; ++i) {
      const bool keep = dropout_keep(seed, a.salt, static_cast<std::uint64_t>(i / block), a.p);
      c.out[i]        = keep ? x[i] * scale : 0.0f;
    }
  });
}

void dropout_ref(const KernelCtx& c) {
  apply(c, [](std::int64_t n, auto&& fn) { fn(0, n); });
}

void dropout_fast(const KernelCtx& c) {
  apply(c, [&](std::int64_t n, auto&& fn) { for_blocks(c.par, n, 16384, fn); });
}

void dropout_rule(graph::BackwardCtx& c) {
  if (c.need(1)) c.g.fail("dropout", "the seed is not differentiable");
  const std::any attrs = c.node().attrs;
  c.set(0, c.g.add_node(&dropout_op, {c.dy, c.input(1)}, c.dy.shape(), attrs));
}

Tensor record(Tensor x, Tensor seed, const DropoutAttrs& a, const char* op) {
  graph::Graph& g = x.graph();
  if (!(a.p >= 0.0f && a.p < 1.0f)) g.fail(op, "p must be in [0, 1), got {}", a.p);
  if (!(seed.shape() == graph::Shape{4})) g.fail(op, "seed must be a [4] input (ops::dropout_seed), got {}", seed.shape().str());
  if (a.per_sample && x.rank() < 1) g.fail(op, "input must be [B, ...], got a scalar");
  return g.add_node(&dropout_op, {x, seed}, x.shape(), a);
}

}  // namespace

bool dropout_keep(std::uint64_t seed, std::uint64_t salt, std::uint64_t index, float p) {
  const std::uint64_t h = mix64(mix64(seed ^ splitmix64(salt)) + index * kGoldenGamma);
  return static_cast<float>(h >> 40) * 0x1.0p-24f >= p;
}

Tensor dropout_seed(graph::Graph& g, const std::string& name) { return g.input(name, {4}); }

void set_dropout_seed(std::span<float> seed_input, std::uint64_t seed) {
  LOOM_CHECK(seed_input.size() == 4, "a dropout seed input has 4 elements, got {}", seed_input.size());
  for (int i = 0; i < 4; ++i) seed_input[static_cast<std::size_t>(i)] = static_cast<float>((seed >> (16 * i)) & 0xffffu);
}

std::uint64_t read_dropout_seed(const float* s) {
  std::uint64_t seed = 0;
  for (int i = 0; i < 4; ++i) seed |= (static_cast<std::uint64_t>(static_cast<std::int64_t>(s[i])) & 0xffffu) << (16 * i);
  return seed;
}

std::uint64_t dropout_salt(std::string_view name) {
  std::uint64_t h = 0xcbf29ce484222325ull;
  for (char ch : name) h = (h ^ static_cast<unsigned char>(ch)) * 0x100000001b3ull;
  return h;
}

Tensor dropout(Tensor x, Tensor seed, float p, std::uint64_t salt) {
  return record(x, seed, {.p = p, .salt = salt, .rescale = true, .per_sample = false}, "dropout");
}

Tensor modality_dropout(Tensor x, Tensor seed, float p, std::uint64_t salt, bool rescale) {
  return record(x, seed, {.p = p, .salt = salt, .rescale = rescale, .per_sample = true}, "modality_dropout");
}

const graph::OpDef dropout_op = {"dropout", dropout_ref, dropout_fast, dropout_rule};

}  // namespace loom::ops
