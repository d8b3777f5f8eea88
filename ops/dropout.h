// Dropout driven by a seed that is a graph input, so a training loop feeds a fresh mask every step
// without rebuilding or recompiling the graph, and no mask is stored: the keep decision of element
// i is a pure function of (step seed, the layer's salt, i), recomputed by the backward.
//
//   Tensor seed = ops::dropout_seed(g);                    // input [8], fed each step:
//   ops::set_dropout_seed(prog.input(seed), rng.split(step).next_u64());
//
//   dropout(x, seed, p, salt):           element-wise, y = keep ? x / (1 - p) : 0 (nn.Dropout,
//                                        inverted scaling); P(keep) = 1 - p per element
//   modality_dropout(x, seed, p, salt):  x [B, ...]: sample b's whole block is zeroed with
//                                        probability p (one decision per b); rescale = false by
//                                        default, because at inference the block is absent (zero),
//                                        so training sees exactly the inference input when dropped
// Both are linear in x with a fixed mask, so the backward is the same op applied to dy. Salts
// (dropout_salt("decoder.layers.0.dropout1")) keep the layers' masks independent. Inference
// graphs simply do not record the op (models take a `training` flag): it is the identity there.
// The seed travels as four floats holding 16-bit integers (exact in float, no NaN bit patterns),
// followed by the batch's part (two 16-bit halves each): a graph built for `part_batch` samples
// that computes samples [part_first, part_first + part_batch) of a larger batch (a shard of a
// data-parallel step) draws the masks that batch's graph draws for those samples. Every masked
// tensor is sample-major ([B, ...], or [B * k, ...] for attention weights), so element i of the
// part is element part_first * (n / part_batch) + i of the whole.
#pragma once

#include <cstdint>
#include <span>
#include <string_view>

#include "graph/graph.h"

namespace loom::ops {

struct DropoutAttrs {
  float         p          = 0.0f;  // drop probability, in [0, 1)
  std::uint64_t salt       = 0;     // distinguishes layers fed by the same seed
  bool          rescale    = true;  // multiply kept values by 1 / (1 - p)
  bool          per_sample = false; // one decision per index of dimension 0 (modality dropout)
};

inline constexpr int kDropoutSeedSize = 8;
graph::Tensor dropout_seed(graph::Graph& g, const std::string& name = "dropout_seed");  // input [8] (a [4] one: the seed alone)
// part_first, part_batch: the samples the graph computes of a larger batch (default: all of it).
void set_dropout_seed(std::span<float> seed_input, std::uint64_t seed, std::uint32_t part_first = 0,
                      std::uint32_t part_batch = 1);
struct DropoutStream {
  std::uint64_t seed       = 0;
  std::uint64_t part_first = 0;
  std::uint64_t part_batch = 1;
  // The whole batch's index of index i of a part's n-element (or n-decision) sample-major array.
  std::uint64_t index(std::int64_t n, std::int64_t i) const;
};
// A seed input of 4 values (the seed alone: the whole batch) or kDropoutSeedSize.
DropoutStream read_dropout_stream(const float* seed_input, std::int64_t size);
bool          is_dropout_seed_shape(const graph::Shape& s);
std::uint64_t read_dropout_seed(const float* seed_input);
std::uint64_t dropout_salt(std::string_view name);  // FNV-1a of the layer's name

graph::Tensor dropout(graph::Tensor x, graph::Tensor seed, float p, std::uint64_t salt);
graph::Tensor modality_dropout(graph::Tensor x, graph::Tensor seed, float p, std::uint64_t salt, bool rescale = false);

// The keep decision used by the kernels (and by attention's dropout on its weights): element
// `index` of the layer `salt` under `seed` is kept iff its 24-bit uniform is >= p.
bool dropout_keep(std::uint64_t seed, std::uint64_t salt, std::uint64_t index, float p);

}  // namespace loom::ops
