// Which training items (windows, transitions) each optimizer step reads: epochs of a seeded
// Fisher-Yates shuffle, cut into batches with the last partial batch dropped (PyTorch's
// DataLoader(shuffle=True, drop_last=True)). The order is a function of (seed, epoch) only, so a
// resumed run and every rank of a data-parallel run see the same global batch at each step; a rank
// reads its contiguous shard of it.
#pragma once

#include <cstdint>
#include <span>
#include <utility>
#include <vector>

#include "common/error.h"
#include "graph/rng.h"

namespace loom::runtime {

class BatchSampler {
 public:
  BatchSampler(std::size_t items, int batch, std::uint64_t seed) : items_(items), batch_(batch), seed_(seed) {
    if (batch < 1) fail("batch size must be >= 1, got {}", batch);
    if (items < static_cast<std::size_t>(batch))
      fail("only {} training items for batch size {}: use a smaller batch or more data", items, batch);
  }

  int         batch() const { return batch_; }
  std::size_t steps_per_epoch() const { return items_ / static_cast<std::size_t>(batch_); }
  std::int64_t epoch_of(std::int64_t step) const {
    return static_cast<std::int64_t>(static_cast<std::size_t>(step) / steps_per_epoch());
  }

  // The global batch of optimizer step `step` (0-based): batch() item indices.
  std::span<const std::uint32_t> batch_at(std::int64_t step) {
    const std::int64_t epoch = epoch_of(step);
    if (epoch != epoch_) {
      order_.resize(items_);
      for (std::size_t i = 0; i < items_; ++i) order_[i] = static_cast<std::uint32_t>(i);
      graph::Rng rng = graph::Rng(seed_).split("shuffle").split(static_cast<std::uint64_t>(epoch));
      for (std::size_t i = items_; i > 1; --i) std::swap(order_[i - 1], order_[rng.below(static_cast<std::uint32_t>(i))]);
      epoch_ = epoch;
    }
    const std::size_t first = (static_cast<std::size_t>(step) % steps_per_epoch()) * static_cast<std::size_t>(batch_);
    return std::span<const std::uint32_t>(order_).subspan(first, static_cast<std::size_t>(batch_));
  }

  // Rank `rank` of `ranks`' contiguous part of the global batch: rows [lo, hi) of batch_at(step),
  // lo = rank * B / ranks (so shards differ in size by at most one when ranks does not divide B).
  struct Shard {
    std::size_t lo, hi;
  };
  Shard shard(int rank, int ranks) const {
    LOOM_CHECK(ranks >= 1 && rank >= 0 && rank < ranks, "shard {} of {}", rank, ranks);
    const auto b = static_cast<std::size_t>(batch_);
    return {b * static_cast<std::size_t>(rank) / static_cast<std::size_t>(ranks),
            b * static_cast<std::size_t>(rank + 1) / static_cast<std::size_t>(ranks)};
  }

 private:
  std::size_t                items_;
  int                        batch_;
  std::uint64_t              seed_;
  std::int64_t               epoch_ = -1;
  std::vector<std::uint32_t> order_;
};

}  // namespace loom::runtime
