// Named-field data, the one currency between datasets, envs and policies: field name -> a typed
// [rows, ...] array (float32 or uint8). Training holds the demonstrations' fields (rows = frames);
// the rollout holds the envs' observation history (rows = envs x steps); the observation feeder
// and the policy runner read both by name. A field either views memory owned elsewhere (an env
// history buffer) or shares an immutable array the batch keeps alive, so copies are cheap and never
// dangle.
#pragma once

#include <cstddef>
#include <cstdint>
#include <map>
#include <memory>
#include <span>
#include <string>
#include <vector>

#include "envs/dataset/episode.h"
#include "envs/dtype.h"

namespace loom::runtime {

// One field: rows of row_shape values, contiguous, C order.
struct FieldView {
  envs::DType                dtype = envs::DType::f32;
  std::vector<std::int64_t>  row_shape;  // per row, e.g. {20} or {96, 96, 3}
  std::span<const std::byte> bytes;

  std::size_t  row_elements() const;
  std::int64_t rows() const;
  // Typed views; the wrong dtype is an error naming `what` (the field).
  std::span<const float>        f32(const std::string& what) const;
  std::span<const std::uint8_t> u8(const std::string& what) const;

  static FieldView of(std::span<const float> v, std::vector<std::int64_t> row_shape);
  static FieldView of(std::span<const std::uint8_t> v, std::vector<std::int64_t> row_shape);
};

class FieldBatch {
 public:
  // Adds a view of memory the caller keeps alive and unchanged while the batch is read.
  void set(const std::string& name, FieldView view);
  // Adds an array the batch keeps (rows = its first dimension).
  void set(const std::string& name, envs::Array array);

  bool                     has(const std::string& name) const { return fields_.count(name) != 0; }
  // The field; an error naming it and listing the fields present otherwise.
  const FieldView&         at(const std::string& name) const;
  std::span<const float>   f32(const std::string& name) const { return at(name).f32(name); }
  std::span<const std::uint8_t> u8(const std::string& name) const { return at(name).u8(name); }
  std::vector<std::string> names() const;
  bool                     empty() const { return fields_.empty(); }
  // Rows of every field (all fields have the same number); 0 when empty.
  std::int64_t             rows() const;

 private:
  struct Field {
    FieldView                          view;
    std::shared_ptr<const envs::Array> owner;  // null for views
  };
  std::map<std::string, Field> fields_;
};

}  // namespace loom::runtime
