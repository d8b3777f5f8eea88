// ClothFold's cached initial states ("variations"), as SoftGym's cloth_fold_init_states.pkl: each
// is a random cloth size (60..119 particles per side at SoftGym's spacing, mapped to the
// resolution), laid flat at y = 0.005, settled, re-centred and rotated about the vertical by an
// angle in [-45 deg, 45 deg). Variation i of a set is generated from its own seed derived from
// (set seed, i), so a set is reproducible from its seed and any prefix of it is the same.
// Train/eval split as SoftGym: ids [0, 0.8 V) train, [0.8 V, V) evaluation, unless the set says
// otherwise (VariationSet::train: `loom demos` holds only the training ids it uses).
#pragma once

#include <Eigen/Core>

#include <cstdint>
#include <filesystem>
#include <string>
#include <vector>

namespace loom::envs::cloth {

struct ClothFoldConfig;

struct ClothVariation {
  std::int32_t    dimx = 0, dimy = 0;
  double          angle = 0.0;    // rad, SoftGym's rotate_particles angle: x' = c x - s z, z' = s x + c z
  Eigen::VectorXd positions;      // [3 * dimx * dimy] settled, rotated
};

struct VariationSet {
  std::string                 resolution;     // preset name, checked against the env config
  double                      spacing = 0.0;  // m
  std::uint64_t               seed = 0;
  std::vector<ClothVariation> items;
  int                         train = -1;  // ids [0, train) are training ids; -1: SoftGym's 80 % (not saved)

  int train_count() const { return train >= 0 ? train : static_cast<int>(items.size() * 8 / 10); }
};

std::uint64_t   variation_seed(std::uint64_t set_seed, int index);
ClothVariation  generate_variation(const ClothFoldConfig& cfg, std::uint64_t seed);
VariationSet    generate_variations(const ClothFoldConfig& cfg, int count, std::uint64_t seed);

// Binary file (magic, version, header, then per variation dims, angle and positions), written
// atomically; load() checks every field and names the file and item on error.
void         save_variations(const std::filesystem::path& path, const VariationSet& set);
VariationSet load_variations(const std::filesystem::path& path);

}  // namespace loom::envs::cloth
