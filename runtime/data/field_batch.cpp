#include "runtime/data/field_batch.h"

#include "common/error.h"

namespace loom::runtime {

std::size_t FieldView::row_elements() const {
  std::size_t n = 1;
  for (auto d : row_shape) n *= static_cast<std::size_t>(d);
  return n;
}

std::int64_t FieldView::rows() const {
  const std::size_t per = row_elements() * envs::dtype_size(dtype);
  return per == 0 ? 0 : static_cast<std::int64_t>(bytes.size() / per);
}

std::span<const float> FieldView::f32(const std::string& what) const {
  if (dtype != envs::DType::f32) fail("field '{}' is {}, read as float32", what, envs::dtype_name(dtype));
  return {reinterpret_cast<const float*>(bytes.data()), bytes.size() / sizeof(float)};
}

std::span<const std::uint8_t> FieldView::u8(const std::string& what) const {
  if (dtype != envs::DType::u8) fail("field '{}' is {}, read as uint8", what, envs::dtype_name(dtype));
  return {reinterpret_cast<const std::uint8_t*>(bytes.data()), bytes.size()};
}

FieldView FieldView::of(std::span<const float> v, std::vector<std::int64_t> row_shape) {
  return {envs::DType::f32, std::move(row_shape), std::as_bytes(v)};
}

FieldView FieldView::of(std::span<const std::uint8_t> v, std::vector<std::int64_t> row_shape) {
  return {envs::DType::u8, std::move(row_shape), std::as_bytes(v)};
}

void FieldBatch::set(const std::string& name, FieldView view) {
  const std::size_t per = view.row_elements() * envs::dtype_size(view.dtype);
  LOOM_CHECK(per > 0 && view.bytes.size() % per == 0, "field '{}': {} bytes are not whole rows of {} bytes", name,
             view.bytes.size(), per);
  for (const auto& [other, f] : fields_)
    if (other != name && f.view.rows() != view.rows())
      fail("field '{}' has {} rows, field '{}' {}", name, view.rows(), other, f.view.rows());
  fields_[name] = Field{std::move(view), nullptr};
}

void FieldBatch::set(const std::string& name, envs::Array array) {
  auto      owner = std::make_shared<const envs::Array>(std::move(array));
  FieldView v{owner->dtype(), owner->row_shape(), owner->bytes()};
  set(name, v);
  fields_[name].owner = std::move(owner);
}

const FieldView& FieldBatch::at(const std::string& name) const {
  const auto it = fields_.find(name);
  if (it == fields_.end()) {
    std::string present;
    for (const auto& [n, f] : fields_) present += (present.empty() ? "" : ", ") + n;
    fail("no field '{}' (fields present: {})", name, present.empty() ? "none" : present);
  }
  return it->second.view;
}

std::vector<std::string> FieldBatch::names() const {
  std::vector<std::string> n;
  for (const auto& [k, f] : fields_) n.push_back(k);
  return n;
}

std::int64_t FieldBatch::rows() const { return fields_.empty() ? 0 : fields_.begin()->second.view.rows(); }

}  // namespace loom::runtime
