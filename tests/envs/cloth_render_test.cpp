// ClothFold's rasterizer: deterministic bytes, a flat cloth covers exactly the pixels whose camera
// ray (SoftGym's camera, derived here independently) hits the cloth rectangle, a folded cloth
// shows its back side, and the env's "image" field is the renderer's output.
#include <gtest/gtest.h>

#include <cmath>
#include <cstdlib>
#include <numbers>
#include <random>
#include <string>
#include <vector>

#include "common/hash.h"
#include "envs/cloth/cloth_fold.h"
#include "envs/cloth/cloth_render.h"

namespace loom::envs::cloth {
namespace {

constexpr double kSpacing = 0.025;  // m
constexpr double kHeight  = 0.005;  // m, a flat cloth's particles

// dimx x dimy grid centred on the origin at y = kHeight, rotated by `angle` about +y.
std::vector<double> flat_grid(int dimx, int dimy, double angle) {
  std::vector<double> x(static_cast<std::size_t>(3 * dimx * dimy));
  const double cx = 0.5 * (dimx - 1) * kSpacing, cz = 0.5 * (dimy - 1) * kSpacing;
  const double c = std::cos(angle), s = std::sin(angle);
  for (int r = 0; r < dimy; ++r)
    for (int k = 0; k < dimx; ++k) {
      const double px = k * kSpacing - cx, pz = r * kSpacing - cz;
      const auto   u  = static_cast<std::size_t>(3 * (r * dimx + k));
      x[u]     = c * px + s * pz;
      x[u + 1] = kHeight;
      x[u + 2] = -s * px + c * pz;
    }
  return x;
}

bool is_front(const std::uint8_t* p) { return p[0] > p[2] + 60; }  // orange
bool is_back(const std::uint8_t* p) { return p[2] > p[0] + 60; }   // blue

ClothRenderConfig exact_config() {
  ClothRenderConfig c;
  c.supersample = 1;  // each pixel is one sample at its centre: exact coverage comparison
  return c;
}

TEST(ClothRender, SameBytesEveryTime) {
  ClothRenderer             r;
  const auto                x = flat_grid(20, 17, 0.3);
  const std::vector<Eigen::Vector3d> pk{{-0.2, 0.1, 0.1}, {-0.2, 0.1, -0.1}};
  std::vector<std::uint8_t> a(32 * 32 * 3), b(a.size());
  r.render(20, 17, x, pk, 0.05, 32, a);
  ClothRenderer r2;
  r2.render(20, 17, x, pk, 0.05, 32, b);
  r.render(20, 17, x, pk, 0.05, 32, b);
  Hasher ha, hb;
  ha.add<std::uint8_t>(a);
  hb.add<std::uint8_t>(b);
  EXPECT_EQ(ha.digest(), hb.digest());
}

// Expected coverage by ray casting from the reference's camera numbers (pos (0, 0.82, 0.82),
// pitch -45 deg, vertical FOV 45 deg), written out here rather than taken from ClothCamera.
TEST(ClothRender, FlatClothCoversTheCameraFootprint) {
  const int    dimx = 25, dimy = 19, size = 128;
  const double angle = 0.35;
  const auto   x = flat_grid(dimx, dimy, angle);
  ClothRenderer r(exact_config());
  std::vector<std::uint8_t> img(static_cast<std::size_t>(size) * size * 3);
  r.render(dimx, dimy, x, {}, 0.05, size, img);

  const double s45 = std::sqrt(0.5), t = std::tan(std::numbers::pi / 8);
  const double hx = 0.5 * (dimx - 1) * kSpacing, hz = 0.5 * (dimy - 1) * kSpacing;
  long expected = 0, rendered = 0, mismatched = 0;
  for (int py = 0; py < size; ++py)
    for (int px = 0; px < size; ++px) {
      const double nx = 2.0 * (px + 0.5) / size - 1.0, ny = 1.0 - 2.0 * (py + 0.5) / size;
      // forward (0, -s, -s), up (0, s, -s), right (1, 0, 0)
      const double dx = nx * t, dy = -s45 + ny * t * s45, dz = -s45 - ny * t * s45;
      const double k  = (kHeight - 0.82) / dy;
      const double wx = k * dx, wz = 0.82 + k * dz;
      const double lx = std::cos(angle) * wx - std::sin(angle) * wz;  // back to the grid frame
      const double lz = std::sin(angle) * wx + std::cos(angle) * wz;
      const bool   in = std::abs(lx) < hx && std::abs(lz) < hz;
      const bool   on = is_front(&img[3 * (static_cast<std::size_t>(py) * size + px)]);
      expected += in;
      rendered += on;
      mismatched += in != on;
    }
  std::printf("flat %dx%d cloth at %.2f rad: %ld pixels expected, %ld rendered, %ld differ\n", dimx, dimy, angle,
              expected, rendered, mismatched);
  EXPECT_GT(expected, 1000);
  // only pixel centres within rounding of the cloth's edge may disagree
  EXPECT_LE(mismatched, 4);
}

TEST(ClothRender, FoldedHalfShowsTheBackSide) {
  const int dimx = 24, dimy = 18, size = 64;
  auto      x = flat_grid(dimx, dimy, 0.0);
  ClothRenderer r;
  std::vector<std::uint8_t> flat(static_cast<std::size_t>(size) * size * 3), folded(flat.size());
  r.render(dimx, dimy, x, {}, 0.05, size, flat);
  // fold columns 0..dimx/2-1 over the x = 0 line onto the other half, 2 cm above it
  for (int row = 0; row < dimy; ++row)
    for (int c = 0; c < dimx / 2; ++c) {
      const auto u = static_cast<std::size_t>(3 * (row * dimx + c));
      x[u]         = -x[u];
      x[u + 1]     = kHeight + 0.02;
    }
  r.render(dimx, dimy, x, {}, 0.05, size, folded);
  long back_flat = 0, back_folded = 0, front_flat = 0, front_folded = 0;
  for (std::size_t p = 0; p < flat.size(); p += 3) {
    back_flat += is_back(&flat[p]);
    back_folded += is_back(&folded[p]);
    front_flat += is_front(&flat[p]);
    front_folded += is_front(&folded[p]);
  }
  std::printf("flat: %ld front / %ld back pixels; folded: %ld front / %ld back\n", front_flat, back_flat, front_folded,
              back_folded);
  EXPECT_EQ(back_flat, 0);
  EXPECT_GT(back_folded, front_flat / 3);  // the folded half covers about half the footprint
  EXPECT_LT(front_folded + back_folded, front_flat * 3 / 4);  // the footprint halved
}

// The fast renderer (row spans, 1/z depth, only the cloth's screen rectangle filtered) against the
// reference (per-sample barycentric tests over each bounding box, the whole image filtered) on
// flat, folded, crumpled and partly off-screen cloths, with and without pickers: the images may
// differ only where a sample lies within rounding of a triangle edge or a depth tie.
TEST(ClothRender, FastMatchesReference) {
  struct Scene { const char* name; int dimx, dimy, size, ss; double scale, angle, crumple; bool pickers; };
  const Scene scenes[] = {
      {"flat 32px", 20, 17, 32, 4, 1.0, 0.3, 0.0, true},      {"flat 128px", 31, 25, 128, 4, 1.0, -0.6, 0.0, true},
      {"folded 64px", 24, 18, 64, 2, 1.0, 0.0, 0.0, false},   {"crumpled 128px", 29, 26, 128, 4, 1.0, 0.2, 0.03, true},
      {"crumpled 1 spp", 25, 19, 96, 1, 1.0, 0.7, 0.05, true}, {"beyond the screen", 30, 30, 64, 4, 12.0, 0.4, 0.0, true},
  };
  for (const Scene& sc : scenes) {
    auto x = flat_grid(sc.dimx, sc.dimy, sc.angle);
    std::mt19937 rng(7);
    std::normal_distribution<double> noise(0.0, sc.crumple);
    for (std::size_t i = 0; i < x.size(); ++i) x[i] = sc.scale * x[i] + (sc.crumple > 0 ? noise(rng) : 0.0);
    if (std::string(sc.name).starts_with("folded"))
      for (int row = 0; row < sc.dimy; ++row)
        for (int c = 0; c < sc.dimx / 2; ++c) {
          const auto u = static_cast<std::size_t>(3 * (row * sc.dimx + c));
          x[u]         = -x[u];
          x[u + 1]     = kHeight + 0.02;
        }
    std::vector<Eigen::Vector3d> pk;
    if (sc.pickers) pk = {{-0.1, 0.08, 0.1}, {0.15, 0.2, -0.12}};
    ClothRenderConfig cfg;
    cfg.supersample = sc.ss;
    ClothRenderer             fast(cfg);
    std::vector<std::uint8_t> got(static_cast<std::size_t>(sc.size) * sc.size * 3), want(got.size());
    fast.render(sc.dimx, sc.dimy, x, pk, 0.05, sc.size, got);
    fast.render(sc.dimx, sc.dimy, x, pk, 0.05, sc.size, got);  // the caches reused
    render_reference(cfg, sc.dimx, sc.dimy, x, pk, 0.05, sc.size, want);
    long   differ = 0, cloth = 0;
    double sum_abs = 0;
    for (std::size_t p = 0; p < got.size(); p += 3) {
      int worst = 0;
      for (int k = 0; k < 3; ++k) worst = std::max(worst, std::abs(int(got[p + k]) - int(want[p + k])));
      sum_abs += worst;
      differ += worst > 2;
      cloth += is_front(&want[p]) || is_back(&want[p]);
    }
    const long pixels = sc.size * sc.size;
    std::printf("%-18s cloth pixels %5ld, pixels differing by > 2 levels %ld of %ld, mean |diff| %.4f\n", sc.name,
                cloth, differ, pixels, sum_abs / pixels);
    EXPECT_GT(cloth, pixels / 50) << sc.name;
    EXPECT_LE(differ, pixels / 1000 + 2) << sc.name;
    EXPECT_LT(sum_abs / pixels, 0.02) << sc.name;
  }
}

TEST(ClothRender, EnvImageFieldIsTheRendering) {
  ClothFoldConfig cfg = ClothFoldConfig::cpu();
  cfg.max_side_sg     = 62;
  cfg.image_size      = 32;
  Batch<ClothFold> batch(cfg, 1);
  const Slot       slot = batch.buffers().slot(0);
  batch.env(0).reset(5, slot);
  const auto field = batch.buffers().field<std::uint8_t>("image");
  ASSERT_EQ(field.size(), 32u * 32u * 3u);
  std::vector<std::uint8_t> again(field.size());
  batch.env(0).render(32, again);
  EXPECT_TRUE(std::equal(again.begin(), again.end(), field.begin()));
  long cloth = 0;
  for (std::size_t p = 0; p < again.size(); p += 3) cloth += is_front(&again[p]);
  EXPECT_GT(cloth, 32);  // the cloth is in view
}

}  // namespace
}  // namespace loom::envs::cloth
