#include "ops/dropout.h"

#include <algorithm>

#include "common/rng.h"
#include "ops/kernel.h"
#include "ops/op_table.h"

namespace loom::ops {

namespace {

// y[i] = x[i] * factor(i) for i in [lo, hi)
template <typename Range>
void apply(const KernelCtx& c, Range&& range) {
  const auto&         a      = c.node.attr<DropoutAttrs>();
  const DropoutStream ds     = read_dropout_stream(in(c, 1), in_shape(c, 1).numel());
  const float         scale  = a.rescale ? 1.0f / (1.0f - a.p) : 1.0f;
  const Shape&        s      = out_shape(c);
  const std::int64_t  n      = s.numel();
  const std::int64_t  block  = a.per_sample ? s.numel_from(1) : 1;  // elements per decision
  const float*        x      = in(c, 0);
  range(n, [&](std::int64_t lo, std::int64_t hi) {
    for (std::int64_t i = lo; i < hi; ++i) {
      const bool keep = dropout_keep(ds.seed, a.salt, ds.index(n / block, i / block), a.p);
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
  if (!is_dropout_seed_shape(seed.shape()))
    g.fail(op, "seed must be a [{}] (or [4]) input (ops::dropout_seed), got {}", kDropoutSeedSize, seed.shape().str());
  if (a.per_sample && x.rank() < 1) g.fail(op, "input must be [B, ...], got a scalar");
  return g.add_node(&dropout_op, {x, seed}, x.shape(), a);
}

}  // namespace

bool dropout_keep(std::uint64_t seed, std::uint64_t salt, std::uint64_t index, float p) {
  const std::uint64_t h = mix64(mix64(seed ^ splitmix64(salt)) + index * kGoldenGamma);
  return static_cast<float>(h >> 40) * 0x1.0p-24f >= p;
}

Tensor dropout_seed(graph::Graph& g, const std::string& name) { return g.input(name, {kDropoutSeedSize}); }

namespace {

void put16(std::span<float> dst, std::uint64_t v, int halves) {
  for (int i = 0; i < halves; ++i) dst[static_cast<std::size_t>(i)] = static_cast<float>((v >> (16 * i)) & 0xffffu);
}
std::uint64_t get16(const float* s, int halves) {
  std::uint64_t v = 0;
  for (int i = 0; i < halves; ++i) v |= (static_cast<std::uint64_t>(static_cast<std::int64_t>(s[i])) & 0xffffu) << (16 * i);
  return v;
}

}  // namespace

void set_dropout_seed(std::span<float> seed_input, std::uint64_t seed, std::uint32_t part_first, std::uint32_t part_batch) {
  LOOM_CHECK(seed_input.size() == kDropoutSeedSize || (seed_input.size() == 4 && part_first == 0),
             "a dropout seed input has {} elements (or 4 for a whole batch), got {}", kDropoutSeedSize, seed_input.size());
  LOOM_CHECK(part_batch >= 1, "a dropout part of 0 samples");
  put16(seed_input.subspan(0, 4), seed, 4);
  if (seed_input.size() == 4) return;
  put16(seed_input.subspan(4, 2), part_first, 2);
  put16(seed_input.subspan(6, 2), part_batch, 2);
}

DropoutStream read_dropout_stream(const float* s, std::int64_t size) {
  DropoutStream d{.seed = get16(s, 4)};
  if (size == kDropoutSeedSize) {
    d.part_first = get16(s + 4, 2);
    d.part_batch = std::max<std::uint64_t>(get16(s + 6, 2), 1);
  }
  return d;
}

bool is_dropout_seed_shape(const graph::Shape& s) { return s == graph::Shape{4} || s == graph::Shape{kDropoutSeedSize}; }

std::uint64_t read_dropout_seed(const float* s) { return get16(s, 4); }

std::uint64_t DropoutStream::index(std::int64_t n, std::int64_t i) const {
  if (part_first == 0) return static_cast<std::uint64_t>(i);
  LOOM_CHECK(static_cast<std::uint64_t>(n) % part_batch == 0, "dropout: {} elements are not {} samples' worth", n,
             part_batch);
  return part_first * (static_cast<std::uint64_t>(n) / part_batch) + static_cast<std::uint64_t>(i);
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
