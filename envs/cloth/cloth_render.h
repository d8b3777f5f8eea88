// ClothFold's RGB observation: loom's own rasterizer of the particle grid as SoftGym's camera sees
// it (../shared/reference/clothfold_dmfd.md section 1.5: camera at (0, 0.82, 0.82) m, pitch -45 deg,
// vertical field of view 45 deg, square image). Two triangles per grid cell, a z-buffer, flat
// two-sided Lambert shading with a different colour for each side (so the folded-over half, seen
// from its back, stands out from the half beneath it), the picker spheres and the ground plane.
// SoftGym renders 720x720 and resizes; loom renders at `supersample` x the output size and
// averages each supersample x supersample block (an area filter, no aliasing at 32x32).
// Output: RGB, uint8, HWC, row 0 at the top.
#pragma once

#include <Eigen/Core>

#include <array>
#include <cstdint>
#include <span>
#include <vector>

namespace loom::envs::cloth {

struct ClothCamera {
  Eigen::Vector3d position = {0.0, 0.82, 0.82};  // m (SoftGym cam_pos)
  double          pitch_deg = -45.0;             // deg about +x (SoftGym cam_angle[1]); yaw 0
  double          fov_deg   = 45.0;              // deg, vertical (FleX pi/4)

  // Pixel coordinates (x right, y down, in [0, size)) of world point p, and its depth (m along
  // the view direction; <= 0 behind the camera).
  Eigen::Vector3d project(const Eigen::Vector3d& p, int size) const;
  // World-space direction of the ray through pixel coordinates (px, py) (not normalized).
  Eigen::Vector3d ray(double px, double py, int size) const;
};

struct ClothRenderConfig {
  ClothCamera camera;
  int         supersample = 4;  // rendered at size * supersample, then box-averaged
  std::array<float, 3> front = {0.95f, 0.55f, 0.15f};  // cloth side facing +y when flat (orange)
  std::array<float, 3> back  = {0.20f, 0.45f, 0.90f};  // the other side (blue)
  std::array<float, 3> floor_a = {0.55f, 0.55f, 0.55f}, floor_b = {0.45f, 0.45f, 0.45f};  // 0.1 m checker
  std::array<float, 3> picker = {0.95f, 0.95f, 0.95f};
  Eigen::Vector3d      light = {0.3, 1.0, 0.5};  // direction towards the light (normalized on use)
  float                ambient = 0.35f;           // + (1 - ambient) * |n . l|
};

class ClothRenderer {
 public:
  explicit ClothRenderer(const ClothRenderConfig& cfg = {});

  // Renders a dimx x dimy particle grid (x [3 * dimx * dimy], particle p = row * dimx + col) and
  // the picker spheres (radius m; none if pickers is empty) into rgb [size, size, 3].
  // Allocates only when the size or grid changes.
  void render(int dimx, int dimy, std::span<const double> x, std::span<const Eigen::Vector3d> pickers,
              double picker_radius, int size, std::span<std::uint8_t> rgb);

 private:
  struct Rect { int x0, x1, y0, y1; };  // inclusive sample bounds

  void ensure_floor(int size);
  void box_filter(std::span<const float> samples, int full, int ox0, int ox1, int oy0, int oy1, int size,
                  std::span<std::uint8_t> rgb);

  ClothRenderConfig            cfg_;
  int                          floor_size_ = 0;  // output size the caches below are for
  std::vector<float>           floor_rgb_;       // [full, full, 3] ground-plane samples (full = size * supersample)
  std::vector<std::uint8_t>    floor_out_;       // [size, size, 3] the ground plane filtered
  std::vector<float>           inv_depth_;       // [full, full] 1 / depth; 0 = the floor
  std::vector<float>           color_;           // [full, full, 3]
  std::vector<float>           row_acc_;         // [3 * size] one output row's sums
  std::vector<Eigen::Vector3d> proj_;            // [n] pixel x, y, depth
  std::vector<Rect>            picker_rect_;     // [pickers] screen boxes
};

// The plain renderer the fast one is tested against: every triangle's bounding box tested sample by
// sample with barycentric weights, the whole image filtered. Same scene, camera and shading.
void render_reference(const ClothRenderConfig& cfg, int dimx, int dimy, std::span<const double> x,
                      std::span<const Eigen::Vector3d> pickers, double picker_radius, int size,
                      std::span<std::uint8_t> rgb);

}  // namespace loom::envs::cloth
