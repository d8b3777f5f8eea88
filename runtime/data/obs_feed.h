// Filling the observation encoder's inputs (models/policy/obs_encoder.h) from raw observations,
// shared by training (windows of demonstrations, random crops, dropout masks) and by the policy
// runner (the envs' observation history, centre crops, inference masks). One place decides how
// raw data becomes network input, so training and evaluation cannot drift apart.
//
// Image preprocessing as DP (pusht.md 3.3): u8 HWC [S, S, 3] -> crop [3, c, c], pixel / 255 * 2 - 1;
// the crop is uniformly random per image in training (robomimic CropRandomizer) and centred at
// inference (rows/cols 6..89 for 96 -> 84).
#pragma once

#include <cstdint>
#include <map>
#include <span>
#include <string>
#include <vector>

#include "graph/program.h"
#include "graph/rng.h"
#include "models/normalizer.h"
#include "models/policy/obs_encoder.h"
#include "runtime/data/field_batch.h"

namespace loom::runtime {

// The normalizers of the policy's vector fields, by field name ("state", "agent_pos").
using FieldNormalizers = std::map<std::string, models::FieldNormalizer>;

// Samples [first, first + count) of a batch (ObsFeeder::fill).
struct FeedPart {
  std::size_t first = 0;
  std::size_t count = static_cast<std::size_t>(-1);  // to the batch's end
};

class ObsFeeder {
 public:
  ObsFeeder(const models::PolicyConfig& cfg, const models::ObsEncoderGraph& enc, const FieldNormalizers& norm);

  // Sample i's step k reads row rows[i * To + k] of the fields of `src` (the policy's input names:
  // vector fields [rows, dim] in raw units, images [rows, S, S, 3] u8).
  // training: random crops and dropout masks from `rng`; otherwise centre crops and the inference
  // masks (1 for present modalities, 0 for absent ones; absent fields are not read and get zeros).
  // part: the program's inputs hold only samples [first, first + count) of that batch (a shard of
  // a data-parallel or sharded step); the random draws are still made for every sample of the
  // batch in order, so a shard gets exactly the crops and masks the whole batch would.
  void fill(graph::Program& prog, const FieldBatch& src, std::span<const std::int64_t> rows, bool training,
            graph::Rng* rng, FeedPart part = {}) const;

  // Whether field "obs.<name>" is read at inference (absent-at-inference modalities' fields are not).
  bool needed_at_inference(const std::string& field) const;
  // The fields read at inference, in the encoder's order.
  const std::vector<std::string>& inference_fields() const { return inference_fields_; }

 private:
  void fill_vector(std::span<float> dst, const std::string& field, const FieldView& raw, int dim,
                   std::span<const std::int64_t> rows) const;
  // Crops every row of `rows` (drawing its offsets in training) and writes rows [lo, hi) to dst.
  void fill_images(std::span<float> dst, const std::string& field, const FieldView& src,
                   std::span<const std::int64_t> rows, bool training, graph::Rng* rng, std::size_t lo,
                   std::size_t hi) const;

  models::PolicyConfig                  cfg_;
  std::vector<models::ObsFieldSpec>     fields_;
  std::vector<models::KeepMaskSpec>     masks_;
  std::map<std::string, graph::Tensor>  inputs_;
  FieldNormalizers                      norm_;
  std::vector<std::string>              inference_fields_;
};

// DP's image crop: u8 HWC [s, s, 3] at (top, left) -> float CHW [3, c, c] in [-1, 1].
void crop_image(std::span<const std::uint8_t> hwc, int s, int top, int left, int c, std::span<float> chw);

}  // namespace loom::runtime
