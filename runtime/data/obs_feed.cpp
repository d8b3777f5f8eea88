#include "runtime/data/obs_feed.h"

#include <algorithm>

#include "common/error.h"

namespace loom::runtime {

void crop_image(std::span<const std::uint8_t> hwc, int s, int top, int left, int c, std::span<float> chw) {
  LOOM_CHECK(top >= 0 && left >= 0 && top + c <= s && left + c <= s, "crop {}x{} at ({}, {}) outside a {}x{} image", c, c,
             top, left, s, s);
  LOOM_CHECK(hwc.size() == static_cast<std::size_t>(s) * s * 3 && chw.size() == static_cast<std::size_t>(3) * c * c,
             "crop_image: buffer sizes");
  const std::size_t plane = static_cast<std::size_t>(c) * c;
  for (int y = 0; y < c; ++y)
    for (int x = 0; x < c; ++x) {
      const std::uint8_t* p = &hwc[(static_cast<std::size_t>(top + y) * s + static_cast<std::size_t>(left + x)) * 3];
      const std::size_t   o = static_cast<std::size_t>(y) * c + static_cast<std::size_t>(x);
      for (int ch = 0; ch < 3; ++ch) chw[static_cast<std::size_t>(ch) * plane + o] = static_cast<float>(p[ch]) / 255.0f * 2.0f - 1.0f;
    }
}

ObsFeeder::ObsFeeder(const models::PolicyConfig& cfg, const models::ObsEncoderGraph& enc, const FieldNormalizers& norm)
    : cfg_(cfg), fields_(models::obs_fields(cfg)), masks_(models::keep_masks(cfg)), inputs_(enc.inputs), norm_(norm) {
  for (const auto& f : fields_) {
    if (f.kind == models::ObsFieldSpec::Kind::vector && !norm_.count(f.name))
      fail("policy reads observation field '{}' but the checkpoint/run has no normalizer for it", f.name);
  }
  // A field is needed at inference when a present modality reads it (every field outside the fusion block).
  if (cfg.regime != "privileged") {
    for (const auto& f : fields_) inference_fields_.push_back(f.name);
  } else {
    models::PolicyConfig one = cfg;
    for (const auto& m : cfg.fusion.modalities) {
      if (m.absent_at_inference) continue;
      one.fusion.modalities = {m};
      for (const auto& f : models::obs_fields(one))
        if (std::find(inference_fields_.begin(), inference_fields_.end(), f.name) == inference_fields_.end())
          inference_fields_.push_back(f.name);
    }
  }
}

bool ObsFeeder::needed_at_inference(const std::string& field) const {
  return std::find(inference_fields_.begin(), inference_fields_.end(), field) != inference_fields_.end();
}

void ObsFeeder::fill_vector(std::span<float> dst, const std::string& field, const FieldView& view, int dim,
                            std::span<const std::int64_t> rows) const {
  const auto&       n = norm_.at(field);
  const std::size_t d = static_cast<std::size_t>(dim);
  LOOM_CHECK(n.dim() == dim, "normalizer of '{}' has {} dims, the policy reads {}", field, n.dim(), dim);
  if (view.row_elements() != d)
    fail("observation field '{}' has {} values per step, the policy reads {}", field, view.row_elements(), dim);
  const auto raw = view.f32(field);
  for (std::size_t r = 0; r < rows.size(); ++r) {
    const std::size_t src = static_cast<std::size_t>(rows[r]) * d;
    LOOM_CHECK(src + d <= raw.size(), "observation field '{}': row {} past the data ({} values)", field, rows[r], raw.size());
    n.normalize(raw.subspan(src, d), dst.subspan(r * d, d));
  }
}

void ObsFeeder::fill_images(std::span<float> dst, const std::string& field, const FieldView& src,
                            std::span<const std::int64_t> rows, bool training, graph::Rng* rng, std::size_t lo,
                            std::size_t hi) const {
  if (src.row_shape.size() != 3 || src.row_shape[0] != src.row_shape[1] || src.row_shape[2] != 3)
    fail("image field '{}' must be [rows, S, S, 3] RGB", field);
  const auto        images = src.u8(field);
  const int         s = static_cast<int>(src.row_shape[0]), c = cfg_.image.crop;
  const std::size_t in = static_cast<std::size_t>(s) * s * 3, out = static_cast<std::size_t>(3) * c * c;
  LOOM_CHECK(s == cfg_.image.image_size, "images are {}x{}, the policy was configured for {}x{}", s, s,
             cfg_.image.image_size, cfg_.image.image_size);
  const int centre = (s - c) / 2;
  for (std::size_t r = 0; r < rows.size(); ++r) {
    int top = centre, left = centre;
    if (training) {  // robomimic CropRandomizer: independent offsets per image, uniform in [0, s - c]
      top  = static_cast<int>(rng->below(static_cast<std::uint32_t>(s - c + 1)));
      left = static_cast<int>(rng->below(static_cast<std::uint32_t>(s - c + 1)));
    }
    if (r < lo || r >= hi) continue;
    const std::size_t at = static_cast<std::size_t>(rows[r]) * in;
    LOOM_CHECK(at + in <= images.size(), "image row {} past the data", rows[r]);
    crop_image(images.subspan(at, in), s, top, left, c, dst.subspan((r - lo) * out, out));
  }
}

void ObsFeeder::fill(graph::Program& prog, const FieldBatch& src, std::span<const std::int64_t> rows, bool training,
                     graph::Rng* rng, FeedPart part) const {
  LOOM_CHECK(!training || rng != nullptr, "ObsFeeder::fill: training needs a random stream");
  const auto to = static_cast<std::size_t>(cfg_.n_obs_steps);
  LOOM_CHECK(rows.size() % to == 0, "ObsFeeder::fill: {} rows is not samples x {} observation steps", rows.size(), to);
  const std::size_t samples = rows.size() / to;
  LOOM_CHECK(part.first <= samples, "ObsFeeder::fill: part starts at sample {} of {}", part.first, samples);
  const std::size_t count = std::min(part.count, samples - part.first);
  LOOM_CHECK(count > 0, "ObsFeeder::fill: an empty part");
  const std::size_t lo = part.first * to, hi = lo + count * to;  // the part's rows
  const auto        part_rows = rows.subspan(lo, hi - lo);
  for (const auto& f : fields_) {
    auto dst = prog.input(inputs_.at("obs." + f.name));
    LOOM_CHECK(dst.size() % part_rows.size() == 0, "observation input '{}' does not match {} rows", f.name,
               part_rows.size());
    if (!training && !needed_at_inference(f.name)) {  // never observed at test time
      std::fill(dst.begin(), dst.end(), 0.0f);
      continue;
    }
    if (!src.has(f.name)) fail("observation field '{}' is needed but was not provided", f.name);
    if (f.kind == models::ObsFieldSpec::Kind::image) fill_images(dst, f.name, src.at(f.name), rows, training, rng, lo, hi);
    else fill_vector(dst, f.name, src.at(f.name), f.dim, part_rows);
  }
  // Modality masks: training drops each modality's features with its rate (no rescaling, so a
  // dropped block looks exactly like an absent one at inference); inference keeps present
  // modalities and zeroes absent ones.
  for (const auto& k : masks_) {
    auto dst = prog.input(inputs_.at("keep." + k.name));
    if (!training) {
      std::fill(dst.begin(), dst.end(), k.modality.absent_at_inference ? 0.0f : 1.0f);
      continue;
    }
    // The whole batch's draws in order (per_sample values each), the part's written.
    const std::size_t per = dst.size() / count;
    for (std::size_t i = 0; i < samples * per; ++i) {
      const float keep = rng->uniform() < k.modality.dropout ? 0.0f : 1.0f;
      if (i >= part.first * per && i < (part.first + count) * per) dst[i - part.first * per] = keep;
    }
  }
}

}  // namespace loom::runtime
