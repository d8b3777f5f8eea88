// common/rng.h: SplitMix64 as published, and Rng's streams unchanged by its move out of graph/.
#include "common/rng.h"

#include <gtest/gtest.h>

#include <type_traits>

#include "graph/rng.h"

namespace loom {
namespace {

TEST(SplitMix64, MatchesVignasReferenceSeededWithZero) {
  // splitmix64.c: x += 0x9e3779b97f4a7c15, then the finaliser; its first three outputs for x = 0.
  std::uint64_t x = 0;
  const std::uint64_t expect[3] = {0xe220a8397b1dcdafull, 0x6e789e6aa1b965f4ull, 0x06c45d188009454full};
  for (std::uint64_t e : expect) {
    EXPECT_EQ(splitmix64(x), e);
    x += kGoldenGamma;
  }
  EXPECT_EQ(splitmix64(12345), mix64(12345 + kGoldenGamma));
  static_assert(mix64(0) == 0);  // the finaliser alone fixes zero: splitmix64 adds the gamma first
}

TEST(Rng, StreamsAreThoseOfTheFormerGraphRng) {
  // Values printed by graph/rng.h before the move (commit 69a223f).
  Rng r(42);
  EXPECT_EQ(r.next_u64(), 0x57e1faba65107204ull);
  EXPECT_EQ(r.next_u64(), 0xf4abd143feb24055ull);
  EXPECT_EQ(Rng(7).split("init/x").next_u64(), 0x713574c7bd29c42ull);
  EXPECT_EQ(Rng(7).split(std::uint64_t{3}).next_u64(), 0x423d5c14c2ba1949ull);
  Rng c(9);
  EXPECT_EQ(c.uniform(), 0x1.716984p-1f);
  EXPECT_EQ(c.normal(), -0x1.c4cb4ap-1f);
  EXPECT_EQ(c.below(1000), 604u);
  static_assert(std::is_same_v<graph::Rng, Rng>);
}

}  // namespace
}  // namespace loom
