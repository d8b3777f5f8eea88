#include "envs/dataset/episode.h"

#include <fmt/ranges.h>

#include <cstring>
#include <utility>

#include "common/error.h"

namespace loom::envs {

namespace {

std::size_t product(const std::vector<std::int64_t>& shape, std::size_t from) {
  std::size_t n = 1;
  for (std::size_t d = from; d < shape.size(); ++d) n *= static_cast<std::size_t>(shape[d]);
  return n;
}

void check_shape(const std::vector<std::int64_t>& shape, std::size_t values) {
  if (shape.empty()) fail("array shape must have at least one dimension (the steps)");
  for (const auto d : shape)
    if (d < 0) fail("array shape has a negative dimension {}", d);
  if (product(shape, 0) != values)
    fail("array of shape [{}] needs {} values, got {}", fmt::join(shape, ", "), product(shape, 0),
         values);
}

bool valid_key(const std::string& key) {
  if (key.empty() || key.front() == '/' || key.back() == '/') return false;
  char prev = '/';
  for (const char c : key) {
    const bool word =
        (c >= 'a' && c <= 'z') || (c >= 'A' && c <= 'Z') || (c >= '0' && c <= '9') || c == '_';
    if (!word && c != '/') return false;
    if (c == '/' && prev == '/') return false;
    prev = c;
  }
  return true;
}

}  // namespace

Array Array::f32(std::vector<std::int64_t> shape, std::vector<float> values) {
  check_shape(shape, values.size());
  Array a;
  a.dtype_ = DType::f32;
  a.shape_ = std::move(shape);
  a.f32_   = std::move(values);
  return a;
}

Array Array::u8(std::vector<std::int64_t> shape, std::vector<std::uint8_t> values) {
  check_shape(shape, values.size());
  Array a;
  a.dtype_ = DType::u8;
  a.shape_ = std::move(shape);
  a.u8_    = std::move(values);
  return a;
}

Array Array::zeros(DType dtype, std::vector<std::int64_t> shape) {
  if (shape.empty()) fail("array shape must have at least one dimension (the steps)");
  const std::size_t n = product(shape, 0);
  return dtype == DType::f32 ? f32(std::move(shape), std::vector<float>(n))
                             : u8(std::move(shape), std::vector<std::uint8_t>(n));
}

std::vector<std::int64_t> Array::row_shape() const {
  return shape_.size() <= 1 ? std::vector<std::int64_t>{}
                            : std::vector<std::int64_t>(shape_.begin() + 1, shape_.end());
}

std::size_t Array::row_elements() const {
  return product(shape_, 1);
}

std::span<const float> Array::f32() const {
  if (dtype_ != DType::f32) fail("array is {}, not float32", dtype_name(dtype_));
  return f32_;
}
std::span<float> Array::f32() {
  if (dtype_ != DType::f32) fail("array is {}, not float32", dtype_name(dtype_));
  return f32_;
}
std::span<const std::uint8_t> Array::u8() const {
  if (dtype_ != DType::u8) fail("array is {}, not uint8", dtype_name(dtype_));
  return u8_;
}
std::span<std::uint8_t> Array::u8() {
  if (dtype_ != DType::u8) fail("array is {}, not uint8", dtype_name(dtype_));
  return u8_;
}
std::span<const std::byte> Array::bytes() const {
  return dtype_ == DType::f32 ? std::as_bytes(std::span(f32_)) : std::as_bytes(std::span(u8_));
}
std::span<std::byte> Array::bytes() {
  return dtype_ == DType::f32 ? std::as_writable_bytes(std::span(f32_))
                              : std::as_writable_bytes(std::span(u8_));
}

std::vector<float> Array::to_f32() const {
  if (dtype_ == DType::f32) return f32_;
  return {u8_.begin(), u8_.end()};
}

Array Array::slice_rows(std::int64_t begin, std::int64_t end) const {
  if (begin < 0 || end > rows() || begin > end)
    fail("rows [{}, {}) out of range [0, {})", begin, end, rows());
  std::vector<std::int64_t> shape = shape_;
  shape[0]                        = end - begin;
  const std::size_t lo            = static_cast<std::size_t>(begin) * row_elements(),
                    hi            = static_cast<std::size_t>(end) * row_elements();
  if (dtype_ == DType::f32) return f32(std::move(shape), {f32_.begin() + lo, f32_.begin() + hi});
  return u8(std::move(shape), {u8_.begin() + lo, u8_.begin() + hi});
}

void Array::expect(DType dtype, const std::vector<std::int64_t>& row_shape_expected,
                   std::string_view what) const {
  if (dtype != dtype_ || row_shape() != row_shape_expected)
    fail("{}: expected {} [L{}{}], got {} [{}]", what, dtype_name(dtype),
         row_shape_expected.empty() ? "" : ", ", fmt::join(row_shape_expected, ", "),
         dtype_name(dtype_), fmt::join(shape_, ", "));
}

bool Array::operator==(const Array& other) const {
  if (dtype_ != other.dtype_ || shape_ != other.shape_) return false;
  const auto a = bytes(), b = other.bytes();
  return a.size() == b.size() && (a.empty() || std::memcmp(a.data(), b.data(), a.size()) == 0);
}

std::int64_t Episode::num_samples() const {
  const auto it = arrays.find("actions");
  return it == arrays.end() ? 0 : it->second.rows();
}

const Array& Episode::at(const std::string& key) const {
  const auto it = arrays.find(key);
  if (it == arrays.end()) {
    std::vector<std::string> keys;
    for (const auto& [k, v] : arrays) keys.push_back(k);
    fail("no array '{}' in the episode (it has: {})", key, fmt::join(keys, ", "));
  }
  return it->second;
}

Array& Episode::at(const std::string& key) {
  return const_cast<Array&>(std::as_const(*this).at(key));
}

void Episode::validate(std::string_view what) const {
  if (!has("actions")) fail("{}: has no 'actions' array", what);
  const std::int64_t n = num_samples();
  if (n < 1) fail("{}: 'actions' has {} rows, need at least 1", what, n);
  for (const auto& [key, array] : arrays) {
    if (!valid_key(key))
      fail("{}: bad array key '{}' (expected [A-Za-z0-9_] names joined by '/', e.g. obs/img)", what,
           key);
    if (array.rows() != n)
      fail("{}: '{}' has {} rows, 'actions' has {}", what, key, array.rows(), n);
  }
}

std::int64_t Dataset::total_samples() const {
  std::int64_t total = 0;
  for (const auto& e : episodes) total += e.num_samples();
  return total;
}

std::vector<std::int64_t> Dataset::episode_ends() const {
  std::vector<std::int64_t> ends;
  std::int64_t              end = 0;
  for (const auto& e : episodes) ends.push_back(end += e.num_samples());
  return ends;
}

Array Dataset::concat(const std::string& key) const {
  if (episodes.empty()) fail("cannot concatenate '{}': the dataset has no episodes", key);
  auto name_of = [&](std::size_t i) {
    return i < names.size() ? names[i] : fmt::format("episode {}", i);
  };
  const Array&              first = episodes[0].at(key);
  std::vector<std::int64_t> shape = first.shape();
  shape[0]                        = 0;
  for (std::size_t i = 0; i < episodes.size(); ++i) {
    const auto it = episodes[i].arrays.find(key);
    if (it == episodes[i].arrays.end()) fail("{}: no array '{}'", name_of(i), key);
    it->second.expect(first.dtype(), first.row_shape(), fmt::format("{}/{}", name_of(i), key));
    shape[0] += it->second.rows();
  }
  Array       out    = Array::zeros(first.dtype(), shape);
  auto        dst    = out.bytes();
  std::size_t offset = 0;
  for (const auto& e : episodes) {
    const auto src = e.at(key).bytes();
    if (!src.empty()) std::memcpy(dst.data() + offset, src.data(), src.size());
    offset += src.size();
  }
  return out;
}

const Episode& Dataset::episode(const std::string& name) const {
  for (std::size_t i = 0; i < names.size(); ++i)
    if (names[i] == name) return episodes.at(i);
  fail("no demonstration '{}' in the dataset ({} demos)", name, names.size());
}

Dataset Dataset::select(const std::vector<std::string>& demo_names) const {
  Dataset out;
  out.info    = info;
  out.subsets = subsets;
  for (const auto& name : demo_names) {
    out.episodes.push_back(episode(name));
    out.names.push_back(name);
  }
  out.info.num_demos = static_cast<std::int64_t>(out.episodes.size());
  out.info.total     = out.total_samples();
  return out;
}

}  // namespace loom::envs
