// loom's vectorized N_Vector operations (envs/cloth/fast_nvector.h) against SUNDIALS' serial
// ones: the element-wise operations bit for bit (every special case of N_VLinearSum and N_VScale,
// aliased and separate outputs), the norms to rounding and independent of alignment, clones
// inherit the table, and a cloth integrated with either set ends in the same place.
#include <gtest/gtest.h>

#include <nvector/nvector_serial.h>
#include <sundials/sundials_context.h>

#include <cmath>
#include <cstring>
#include <random>
#include <vector>

#include "envs/cloth/cloth_model.h"
#include "envs/cloth/cloth_sundials.h"
#include "envs/cloth/fast_nvector.h"

namespace loom::envs::cloth {
namespace {

struct Context {
  SUNContext ctx = nullptr;
  Context() { EXPECT_EQ(SUNContext_Create(nullptr, &ctx), 0); }
  ~Context() { SUNContext_Free(&ctx); }
};

// A serial vector with SUNDIALS' operations and one with loom's, holding the same values.
struct Pair {
  N_Vector serial = nullptr, fast = nullptr;
  Pair(sunindextype n, SUNContext ctx, std::mt19937_64& rng) {
    serial = N_VNew_Serial(n, ctx);
    fast   = N_VNew_Serial(n, ctx);
    use_fast_vector_ops(fast);
    std::uniform_real_distribution<double> u(-2.0, 2.0);
    for (sunindextype i = 0; i < n; ++i) NV_Ith_S(serial, i) = NV_Ith_S(fast, i) = u(rng);
  }
  ~Pair() {
    N_VDestroy(serial);
    N_VDestroy(fast);
  }
  Pair(const Pair&)            = delete;
  Pair& operator=(const Pair&) = delete;
  bool same_bits() const {
    return std::memcmp(NV_DATA_S(serial), NV_DATA_S(fast), sizeof(double) * NV_LENGTH_S(serial)) == 0;
  }
};

const sunindextype kLengths[] = {1, 15, 16, 17, 33, 3390};

TEST(FastNVector, LinearSumMatchesSerialBitForBit) {
  Context ctx;
  std::mt19937_64 rng(1);
  const double coef[][2] = {{1, 1},  {1, -1},   {-1, 1},    {-1, -1},   {1, 0.37}, {0.37, 1},
                            {-1, 0.37}, {0.37, -1}, {0.37, 0.37}, {0.37, -0.37}, {0.37, -1.9}, {0, 0}};
  for (sunindextype n : kLengths)
    for (const auto& ab : coef)
      for (int alias = 0; alias < 3; ++alias) {  // z separate, z == x, z == y
        Pair x(n, ctx.ctx, rng), y(n, ctx.ctx, rng), z(n, ctx.ctx, rng);
        N_Vector zs = alias == 0 ? z.serial : alias == 1 ? x.serial : y.serial;
        N_Vector zf = alias == 0 ? z.fast : alias == 1 ? x.fast : y.fast;
        N_VLinearSum(ab[0], x.serial, ab[1], y.serial, zs);
        N_VLinearSum(ab[0], x.fast, ab[1], y.fast, zf);
        EXPECT_TRUE(x.same_bits() && y.same_bits() && z.same_bits())
            << "n " << n << " a " << ab[0] << " b " << ab[1] << " alias " << alias;
      }
}

TEST(FastNVector, ElementwiseOperationsMatchSerialBitForBit) {
  Context ctx;
  std::mt19937_64 rng(2);
  for (sunindextype n : kLengths) {
    for (double c : {1.0, -1.0, 0.0, 0.37})
      for (int alias = 0; alias < 2; ++alias) {
        Pair x(n, ctx.ctx, rng), z(n, ctx.ctx, rng);
        N_VScale(c, x.serial, alias ? x.serial : z.serial);
        N_VScale(c, x.fast, alias ? x.fast : z.fast);
        EXPECT_TRUE(x.same_bits() && z.same_bits()) << "scale n " << n << " c " << c;
      }
    Pair x(n, ctx.ctx, rng), y(n, ctx.ctx, rng), z(n, ctx.ctx, rng);
    N_VProd(x.serial, y.serial, z.serial), N_VProd(x.fast, y.fast, z.fast);
    EXPECT_TRUE(z.same_bits()) << "prod " << n;
    N_VDiv(x.serial, y.serial, z.serial), N_VDiv(x.fast, y.fast, z.fast);
    EXPECT_TRUE(z.same_bits()) << "div " << n;
    N_VAbs(x.serial, z.serial), N_VAbs(x.fast, z.fast);
    EXPECT_TRUE(z.same_bits()) << "abs " << n;
    N_VInv(x.serial, z.serial), N_VInv(x.fast, z.fast);
    EXPECT_TRUE(z.same_bits()) << "inv " << n;
    N_VAddConst(x.serial, 0.3, z.serial), N_VAddConst(x.fast, 0.3, z.fast);
    EXPECT_TRUE(z.same_bits()) << "addconst " << n;
    N_VConst(-0.7, z.serial), N_VConst(-0.7, z.fast);
    EXPECT_TRUE(z.same_bits()) << "const " << n;
    EXPECT_EQ(N_VMaxNorm(x.serial), N_VMaxNorm(x.fast)) << "maxnorm " << n;
  }
}

TEST(FastNVector, WrmsNormMatchesSerialAndIgnoresAlignment) {
  Context ctx;
  std::mt19937_64 rng(3);
  for (sunindextype n : kLengths) {
    Pair x(n, ctx.ctx, rng), w(n, ctx.ctx, rng);
    const double ref  = N_VWrmsNorm(x.serial, w.serial);
    const double fast = N_VWrmsNorm(x.fast, w.fast);
    EXPECT_NEAR(fast, ref, 1e-14 * ref) << n;
    EXPECT_NEAR(N_VWSqrSumLocal(x.fast, w.fast), N_VWSqrSumLocal(x.serial, w.serial), 1e-14 * ref * ref * n);
    // the same values one double further into a buffer: the same bits (lanes fixed by index)
    std::vector<double> bx(static_cast<std::size_t>(n) + 1), bw(static_cast<std::size_t>(n) + 1);
    std::memcpy(bx.data() + 1, NV_DATA_S(x.fast), sizeof(double) * n);
    std::memcpy(bw.data() + 1, NV_DATA_S(w.fast), sizeof(double) * n);
    N_Vector ox = N_VMake_Serial(n, bx.data() + 1, ctx.ctx), ow = N_VMake_Serial(n, bw.data() + 1, ctx.ctx);
    use_fast_vector_ops(ox);
    EXPECT_EQ(N_VWrmsNorm(ox, ow), fast) << n;
    N_VDestroy(ox);
    N_VDestroy(ow);
  }
}

TEST(FastNVector, ClonesInheritTheOperations) {
  Context ctx;
  N_Vector serial = N_VNew_Serial(8, ctx.ctx), fast = N_VNew_Serial(8, ctx.ctx);
  use_fast_vector_ops(fast);
  N_Vector clone = N_VClone(fast);
  EXPECT_EQ(clone->ops->nvlinearsum, fast->ops->nvlinearsum);
  EXPECT_EQ(clone->ops->nvwrmsnorm, fast->ops->nvwrmsnorm);
  EXPECT_NE(fast->ops->nvlinearsum, serial->ops->nvlinearsum);
  EXPECT_NE(fast->ops->nvwrmsnorm, serial->ops->nvwrmsnorm);
  N_VDestroy(clone);
  N_VDestroy(fast);
  N_VDestroy(serial);
}

// A wavy cloth dropped onto the ground and left for 0.4 s with either operation set: the norms'
// rounding changes CVODE's step choices a little, not where the cloth ends up.
TEST(FastNVector, IntegratesLikeTheSerialOperations) {
  auto run = [](bool fast) {
    ClothModel       m(14, 11, 0.025, {});
    IntegratorConfig cfg;
    cfg.fast_vectors = fast;
    ClothIntegrator integ(m, cfg);
    auto            y = integ.state();
    y.head(3 * m.num_particles()) = m.flat_positions(0.05);
    for (int p = 0; p < m.num_particles(); ++p) y[3 * p + 1] += 0.002 * (p % 5);  // not flat
    integ.restart(0.0);
    for (int f = 0; f < 40; ++f) {
      const Eigen::VectorXd x = integ.state().head(3 * m.num_particles());
      m.begin_frame(x);
      EXPECT_TRUE(integ.advance(integ.time() + 0.01)) << integ.last_error();
    }
    return Eigen::VectorXd(integ.state().head(3 * m.num_particles()));
  };
  const Eigen::VectorXd a = run(false), b = run(true);
  double worst = 0.0;
  for (Eigen::Index i = 0; i < a.size(); ++i) worst = std::max(worst, std::abs(a[i] - b[i]));
  std::printf("max position difference serial vs fast vector operations: %.3g m\n", worst);
  EXPECT_GT(worst, 0.0);   // the fast operations are in use (their norms round differently)
  EXPECT_LT(worst, 1e-3);  // 1 mm on a 25 mm grid (measured 7.7e-5 m)
}

}  // namespace
}  // namespace loom::envs::cloth
