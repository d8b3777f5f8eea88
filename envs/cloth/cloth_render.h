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
  void render(int dimx, int dimy, std::span<const double> x, std::span<const Eigen::Vector3d> pickers,
              double picker_radius, int size, std::span<std::uint8_t> rgb);

 private:
  void ensure_floor(int full);

  ClothRenderConfig              cfg_;
  int                            floor_size_ = 0;
  std::vector<float>             floor_rgb_;  // [full, full, 3] ground plane, cached per size
  std::vector<float>             depth_;      // [full, full]
  std::vector<float>             color_;      // [full, full, 3]
  std::vector<Eigen::Vector3d>   proj_;       // [n] pixel x, y, depth
};

}  // namespace loom::envs::cloth
