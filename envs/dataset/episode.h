// In-memory demonstrations: what the HDF5 writer takes and the reader returns, what training
// windows are cut from and what the ClothFold demo generator fills. Task-agnostic: an episode is
// a set of named per-step arrays ("actions", "obs/<key>", "rewards", ...), each [L, ...].
#pragma once

#include <cstddef>
#include <cstdint>
#include <map>
#include <span>
#include <string>
#include <string_view>
#include <vector>

#include "envs/dtype.h"

namespace loom::envs {


// One per-step array: shape [L, d1, d2, ...] (C order, L = steps), float32 or uint8.
class Array {
 public:
  Array() = default;
  static Array f32(std::vector<std::int64_t> shape, std::vector<float> values);
  static Array u8(std::vector<std::int64_t> shape, std::vector<std::uint8_t> values);
  static Array zeros(DType dtype, std::vector<std::int64_t> shape);

  DType                            dtype() const { return dtype_; }
  const std::vector<std::int64_t>& shape() const { return shape_; }
  std::int64_t                     rows() const { return shape_.empty() ? 0 : shape_[0]; }
  std::vector<std::int64_t>        row_shape() const;     // shape[1:]
  std::size_t                      row_elements() const;  // product of shape[1:]
  std::size_t size() const { return static_cast<std::size_t>(rows()) * row_elements(); }

  // Typed views; asking for the wrong dtype is a loom::Error naming both dtypes.
  std::span<const float>        f32() const;
  std::span<float>              f32();
  std::span<const std::uint8_t> u8() const;
  std::span<std::uint8_t>       u8();
  std::span<const std::byte>    bytes() const;
  std::span<std::byte>          bytes();

  // The values as float32 whatever the stored dtype (uint8 converts exactly).
  std::vector<float> to_f32() const;
  // Rows [begin, end) as a new array.
  Array slice_rows(std::int64_t begin, std::int64_t end) const;
  // Throws loom::Error "<what>: expected <dtype> [L, ...row_shape], got ..." unless it matches.
  void expect(DType dtype, const std::vector<std::int64_t>& row_shape, std::string_view what) const;

  // Same dtype, shape and bytes (bitwise: -0.0 != 0.0, NaN payloads count).
  bool operator==(const Array& other) const;

 private:
  DType                     dtype_ = DType::f32;
  std::vector<std::int64_t> shape_;
  std::vector<float>        f32_;
  std::vector<std::uint8_t> u8_;
};

// One demonstration. Keys are paths relative to the demo group: "actions" (required),
// "obs/<name>" for observations, anything else for per-step extras ("rewards", "dones", ...).
struct Episode {
  std::int64_t                 seed = -1;  // env seed the episode starts from (-1: unknown)
  std::map<std::string, Array> arrays;

  std::int64_t num_samples() const;  // rows of "actions" (0 when empty)
  // The array at `key`; a loom::Error naming the key and listing the keys present otherwise.
  const Array& at(const std::string& key) const;
  Array&       at(const std::string& key);
  bool         has(const std::string& key) const { return arrays.count(key) != 0; }
  // Checks "actions" exists, every key is well formed ([A-Za-z0-9_] segments joined by '/') and
  // every array has num_samples() >= 1 rows. `what` names the episode in the error.
  void validate(std::string_view what) const;
};

// Dataset-level metadata (the /data attributes).
struct DatasetInfo {
  std::string  task;                   // "pusht", "clothfold", ...
  std::string  env_args       = "{}";  // JSON string: the env configuration that produced the data
  std::string  source         = "{}";  // JSON string: provenance (importer, source files, ...)
  std::int64_t total          = 0;     // total samples over all demos (set by the writer)
  std::int64_t num_demos      = 0;     // set by the writer
  std::int64_t format_version = 0;  // loom_format_version read from a file (writer writes current)
};

// Many episodes in memory, with their names (demo_<i>) and the file's named subsets.
struct Dataset {
  DatasetInfo                                     info;
  std::vector<std::string>                        names;  // one per episode, in order
  std::vector<Episode>                            episodes;
  std::map<std::string, std::vector<std::string>> subsets;  // /mask/<name> -> demo names

  std::int64_t total_samples() const;
  // Exclusive end row of each episode in the concatenation (Diffusion Policy's episode_ends).
  std::vector<std::int64_t> episode_ends() const;
  // Every episode's `key` rows joined in episode order: [total, ...]. Errors name the episode
  // when the key is missing or dtype / row shape differ.
  Array concat(const std::string& key) const;
  // The episode called `name`; an error naming it otherwise.
  const Episode& episode(const std::string& name) const;
  // A dataset of the named episodes (copied, in the given order), e.g. a /mask subset or
  // first_n_demos(names, n) of a dataset loaded once. Keeps info and subsets.
  Dataset select(const std::vector<std::string>& demo_names) const;
};

}  // namespace loom::envs
