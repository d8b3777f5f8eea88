#include "models/normalizer.h"

#include <gtest/gtest.h>

#include "common/error.h"

namespace loom::models {
namespace {

TEST(Normalizer, LimitsMapMinMaxToMinusOneOne) {
  // Two dims: [10, 30] and a constant 5 (range < 1e-4: shifted to 0, scale 1).
  const std::vector<float> x{10, 5, 20, 5, 30, 5};
  const auto               n = FieldNormalizer::fit_limits(x, 2);
  std::vector<float>       y(6), back(6);
  n.normalize(x, y);
  EXPECT_FLOAT_EQ(y[0], -1.0f);
  EXPECT_NEAR(y[2], 0.0f, 1e-6);  // x * scale + offset: a fused multiply-add (release) leaves ~3e-8
  EXPECT_FLOAT_EQ(y[4], 1.0f);
  EXPECT_FLOAT_EQ(y[1], 0.0f);
  EXPECT_FLOAT_EQ(n.scale[1], 1.0f);
  n.unnormalize(y, back);
  for (std::size_t i = 0; i < x.size(); ++i) EXPECT_NEAR(back[i], x[i], 1e-5);
}

TEST(Normalizer, PushTActionLimits) {
  // pusht.md 2.4: action min (12, 25), max (511, 511).
  const std::vector<float> a{12, 511, 511, 25, 100, 100};
  const auto               n = FieldNormalizer::fit_limits(a, 2);
  EXPECT_FLOAT_EQ(n.scale[0], 2.0f / 499.0f);
  EXPECT_FLOAT_EQ(n.offset[1], -1.0f - 2.0f / 486.0f * 25.0f);
}

TEST(Normalizer, JsonRoundTripAndBadInput) {
  const auto n = FieldNormalizer::fit_limits(std::vector<float>{0, 1, 2, 3}, 2);
  const auto m = FieldNormalizer::from_json(n.to_json(), "test");
  EXPECT_EQ(m.scale, n.scale);
  EXPECT_EQ(m.offset, n.offset);
  EXPECT_THROW(FieldNormalizer::from_json(nlohmann::json{{"scale", {1.0}}}, "x"), Error);
  EXPECT_THROW(FieldNormalizer::from_json(nlohmann::json{{"scale", {0.0}}, {"offset", {1.0}}}, "x"), Error);
}

}  // namespace
}  // namespace loom::models
