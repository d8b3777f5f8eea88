#include "envs/cloth/cloth_variations.h"

#include <cmath>
#include <cstring>
#include <fstream>
#include <numbers>
#include <random>

#include "common/atomic_file.h"
#include "common/error.h"
#include "common/rng.h"
#include "envs/cloth/cloth_fold.h"

namespace loom::envs::cloth {

namespace {

constexpr char          kMagic[8] = {'L', 'O', 'O', 'M', 'C', 'L', 'T', 'H'};
constexpr std::uint32_t kVersion  = 1;

}  // namespace

std::uint64_t variation_seed(std::uint64_t set_seed, int index) {
  return splitmix64(splitmix64(set_seed) ^ static_cast<std::uint64_t>(index));
}

ClothVariation generate_variation(const ClothFoldConfig& cfg, std::uint64_t seed) {
  std::mt19937_64 rng(seed);
  auto uniform_int = [&](int lo, int hi) {  // [lo, hi]
    return lo + static_cast<int>(rng() % static_cast<std::uint64_t>(hi - lo + 1));
  };
  auto uniform01 = [&] { return static_cast<double>(rng() >> 11) * 0x1.0p-53; };

  ClothVariation v;
  v.dimx  = cfg.side_count(uniform_int(cfg.min_side_sg, cfg.max_side_sg));
  v.dimy  = cfg.side_count(uniform_int(cfg.min_side_sg, cfg.max_side_sg));
  v.angle = (uniform01() - 0.5) * 0.5 * std::numbers::pi;  // [-45 deg, 45 deg)

  // Flat at y = 0.005, pickers parked away, settle: 5 frames, then until every velocity
  // component is below settle_speed (at most settle_frames more).
  // Settled by the reference integrator whichever solver the env runs (method xpbd settles with
  // CVODE): a seed gives both solvers the same initial cloth, so their scores compare episode by episode.
  IntegratorConfig settle = cfg.integrator;
  if (settle.method == Method::xpbd) settle.method = Method::cvode_bdf;
  ClothModel      model(v.dimx, v.dimy, cfg.spacing, cfg.physics);
  ClothIntegrator integ(model, settle);
  const auto      n = model.num_particles();
  auto            y = integ.state();
  y.head(3 * n)     = model.flat_positions(cfg.physics.ground_offset);
  y.tail(3 * n).setZero();
  integ.restart(0.0);
  auto frame = [&] {
    model.begin_frame(integ.state().head(3 * n));
    if (!integ.advance(integ.time() + cfg.frame_dt))
      fail("variation {}: the cloth failed to settle: {}", seed, integ.last_error());
  };
  for (int f = 0; f < 5; ++f) frame();
  for (int f = 0; f < cfg.settle_frames; ++f) {  // as SoftGym: step, then test
    frame();
    if (max_abs(integ.state().tail(3 * n)) < cfg.settle_speed) break;
  }
  // re-centre x/z on the origin, one more frame
  Eigen::Vector3d mean = Eigen::Vector3d::Zero();
  for (std::int64_t p = 0; p < n; ++p) mean += y.segment<3>(3 * p);
  mean /= static_cast<double>(n);
  for (std::int64_t p = 0; p < n; ++p) {
    y[3 * p] -= mean.x();
    y[3 * p + 2] -= mean.z();
  }
  model.clear_friction_anchors();  // teleported
  integ.restart(integ.time());
  frame();
  // rotate about the vertical axis through the centroid, as SoftGym's rotate_particles:
  // x' = c x - s z, z' = s x + c z (by -angle about +y, right-handed)
  mean.setZero();
  for (std::int64_t p = 0; p < n; ++p) mean += y.segment<3>(3 * p);
  mean /= static_cast<double>(n);
  const double c = std::cos(v.angle), s = std::sin(v.angle);
  v.positions.resize(3 * n);
  for (std::int64_t p = 0; p < n; ++p) {
    const double dx = y[3 * p] - mean.x(), dz = y[3 * p + 2] - mean.z();
    v.positions[3 * p]     = mean.x() + c * dx - s * dz;
    v.positions[3 * p + 1] = y[3 * p + 1];
    v.positions[3 * p + 2] = mean.z() + s * dx + c * dz;
  }
  return v;
}

VariationSet generate_variations(const ClothFoldConfig& cfg, int count, std::uint64_t seed) {
  LOOM_CHECK(count > 0, "number of variations must be positive, got {}", count);
  VariationSet set{.resolution = cfg.resolution, .spacing = cfg.spacing, .seed = seed, .items = {}};
  for (int i = 0; i < count; ++i) set.items.push_back(generate_variation(cfg, variation_seed(seed, i)));
  return set;
}

void save_variations(const std::filesystem::path& path, const VariationSet& set) {
  std::string buf;
  auto        put = [&](const auto& v) { buf.append(reinterpret_cast<const char*>(&v), sizeof v); };
  buf.append(kMagic, sizeof kMagic);
  put(kVersion);
  const auto name_len = static_cast<std::uint32_t>(set.resolution.size());
  put(name_len);
  buf += set.resolution;
  put(set.spacing);
  put(set.seed);
  put(static_cast<std::uint32_t>(set.items.size()));
  for (const ClothVariation& v : set.items) {
    put(v.dimx);
    put(v.dimy);
    put(v.angle);
    buf.append(reinterpret_cast<const char*>(v.positions.data()), sizeof(double) * static_cast<std::size_t>(v.positions.size()));
  }
  write_file_atomically(path, buf);
}

VariationSet load_variations(const std::filesystem::path& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) fail("cannot open ClothFold variations file {}", path.string());
  const std::string buf((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  std::size_t       at = 0;
  auto get = [&](auto& v, const char* what) {
    if (at + sizeof v > buf.size())
      fail("{}: truncated at byte {} while reading {}", path.string(), at, what);
    std::memcpy(&v, buf.data() + at, sizeof v);
    at += sizeof v;
  };
  if (buf.size() < sizeof kMagic || std::memcmp(buf.data(), kMagic, sizeof kMagic) != 0)
    fail("{}: not a loom ClothFold variations file (bad magic)", path.string());
  at = sizeof kMagic;
  std::uint32_t version = 0, name_len = 0, count = 0;
  get(version, "version");
  if (version != kVersion) fail("{}: version {} , expected {}", path.string(), version, kVersion);
  get(name_len, "resolution name length");
  if (name_len > 64 || at + name_len > buf.size()) fail("{}: bad resolution name length {}", path.string(), name_len);
  VariationSet set;
  set.resolution = buf.substr(at, name_len);
  at += name_len;
  get(set.spacing, "spacing");
  get(set.seed, "seed");
  get(count, "count");
  if (!(set.spacing > 0.0)) fail("{}: spacing must be positive, got {}", path.string(), set.spacing);
  for (std::uint32_t i = 0; i < count; ++i) {
    ClothVariation v;
    get(v.dimx, "dimx");
    get(v.dimy, "dimy");
    get(v.angle, "angle");
    if (v.dimx < 2 || v.dimy < 2 || v.dimx > 4096 || v.dimy > 4096)
      fail("{}: variation {}: grid {}x{} out of range", path.string(), i, v.dimx, v.dimy);
    const std::size_t bytes = sizeof(double) * 3 * static_cast<std::size_t>(v.dimx) * static_cast<std::size_t>(v.dimy);
    if (at + bytes > buf.size()) fail("{}: variation {}: truncated positions", path.string(), i);
    v.positions.resize(3 * v.dimx * v.dimy);
    std::memcpy(v.positions.data(), buf.data() + at, bytes);
    at += bytes;
    if (!v.positions.allFinite()) fail("{}: variation {}: non-finite positions", path.string(), i);
    set.items.push_back(std::move(v));
  }
  if (at != buf.size()) fail("{}: {} trailing bytes after {} variations", path.string(), buf.size() - at, count);
  return set;
}

}  // namespace loom::envs::cloth
