#include "envs/dataset/zarr.h"

#include <blosc.h>

#include <algorithm>
#include <cctype>
#include <cstring>
#include <fstream>
#include <nlohmann/json.hpp>

#include "common/config.h"
#include "common/error.h"

namespace loom::envs {

namespace fs = std::filesystem;

namespace {

constexpr std::size_t   kMaxRank     = 8;
constexpr std::uint64_t kMaxElements = std::uint64_t{1} << 48;  // as graph::Shape

// A directory opens as an ifstream on Linux and then throws std::ios_failure on the first read
// (found by tests/fuzz/zarr_fuzz): only regular files are read, and a read error is a loom error.
std::vector<char> read_file(const fs::path& p) {
  std::error_code ec;
  if (!fs::is_regular_file(p, ec)) fail("{}: not a regular file (or missing)", p.string());
  std::ifstream in(p, std::ios::binary);
  if (!in) fail("cannot open {}", p.string());
  try {
    return {std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>()};
  } catch (const std::ios_base::failure& e) {
    fail("{}: read error ({})", p.string(), e.what());
  }
}

}  // namespace

ZarrArray ZarrArray::open(const fs::path& dir) {
  const fs::path meta_path = dir / ".zarray";
  if (!fs::exists(meta_path)) fail("{} not found (expected a Zarr v2 array directory)", meta_path.string());
  const auto           bytes = read_file(meta_path);
  const nlohmann::json meta  = config::parse(std::string(bytes.begin(), bytes.end()), meta_path.string());
  auto field = [&](const char* name) -> const nlohmann::json& {
    if (!meta.contains(name)) fail("{}: missing field '{}'", meta_path.string(), name);
    return meta[name];
  };
  ZarrArray a;
  a.dir_ = dir;
  try {
    if (field("zarr_format").get<int>() != 2)
      fail("{}: field 'zarr_format' is {}, expected 2", meta_path.string(), echo(meta["zarr_format"].dump()));
    a.shape_  = field("shape").get<std::vector<std::int64_t>>();
    a.chunks_ = field("chunks").get<std::vector<std::int64_t>>();
    a.dtype_  = field("dtype").get<std::string>();
    if (field("order").get<std::string>() != "C")
      fail("{}: field 'order' is {}, expected \"C\"", meta_path.string(), echo(meta["order"].dump()));
    if (!field("filters").is_null())
      fail("{}: field 'filters' must be null (filters are not supported)", meta_path.string());
    const auto& comp = field("compressor");
    if (!comp.is_object() || comp.value("id", "") != "blosc")
      fail("{}: field 'compressor' must be Blosc, got {}", meta_path.string(), echo(comp.dump()));
  } catch (const nlohmann::json::exception& e) {
    fail("{}: bad field type ({})", meta_path.string(), e.what());
  }
  if (a.shape_.empty() || a.shape_.size() != a.chunks_.size() || a.shape_.size() > kMaxRank)
    fail("{}: 'shape' and 'chunks' must have the same rank, 1 to {}", meta_path.string(), kMaxRank);
  for (std::size_t d = 1; d < a.shape_.size(); ++d)
    if (a.chunks_[d] != a.shape_[d])
      fail("{}: chunked along axis {}; only first-axis chunking is supported", meta_path.string(), d);
  if (a.chunks_[0] <= 0 || std::any_of(a.shape_.begin(), a.shape_.end(), [](std::int64_t d) { return d < 0; }))
    fail("{}: bad 'chunks'/'shape' (dimensions must be >= 0, chunk rows >= 1)", meta_path.string());
  // "<f4", "|u1", ...: a byte order, a kind letter and the item size, one of 1, 2, 4, 8
  const std::string& dt   = a.dtype_;
  const int          item = dt.size() == 3 && dt[2] >= '1' && dt[2] <= '8' ? dt[2] - '0' : 0;
  if (dt.size() != 3 || (dt[0] != '<' && dt[0] != '|') || !std::isalpha(static_cast<unsigned char>(dt[1])) ||
      (item != 1 && item != 2 && item != 4 && item != 8))
    fail("{}: field 'dtype' is \"{}\", expected little-endian like \"<f4\"", meta_path.string(), echo(dt));
  a.item_size_ = static_cast<std::size_t>(item);
  // Sizes computed from the shape stay within 2^48 elements, and a chunk within what Blosc can
  // hold (a larger one cannot be a Blosc chunk): checked before anything multiplies or allocates.
  // The product of the non-zero dimensions bounds every partial product (a zero does not hide the rest).
  std::uint64_t nonzero = 1, row = 1;
  for (std::size_t d = 0; d < a.shape_.size(); ++d) {
    const auto n = static_cast<std::uint64_t>(a.shape_[d]);
    if (n > 1 && nonzero > kMaxElements / n)
      fail("{}: 'shape' {} has more than 2^48 elements", meta_path.string(), echo(meta["shape"].dump()));
    if (n != 0) nonzero *= n;
    if (d > 0) row *= n;
  }
  const auto chunk_rows = static_cast<std::uint64_t>(a.chunks_[0]);
  if (row * a.item_size_ != 0 && chunk_rows > BLOSC_MAX_BUFFERSIZE / (row * a.item_size_))
    fail("{}: a chunk of {} rows of {} bytes exceeds Blosc's {} bytes", meta_path.string(), chunk_rows,
         row * a.item_size_, BLOSC_MAX_BUFFERSIZE);
  return a;
}

std::size_t ZarrArray::row_elements() const {
  std::size_t n = 1;
  for (std::size_t d = 1; d < shape_.size(); ++d) n *= static_cast<std::size_t>(shape_[d]);
  return n;
}

fs::path ZarrArray::chunk_path(std::int64_t chunk_index) const {
  std::string name = std::to_string(chunk_index);
  for (std::size_t d = 1; d < shape_.size(); ++d) name += ".0";
  return dir_ / name;
}

void ZarrArray::read_rows(std::int64_t begin, std::int64_t end, std::span<std::byte> out) const {
  if (begin < 0 || end > rows() || begin > end)
    fail("{}: rows [{}, {}) out of range [0, {})", dir_.string(), begin, end, rows());
  const std::size_t row_bytes = row_elements() * item_size_;
  LOOM_CHECK(out.size() == static_cast<std::size_t>(end - begin) * row_bytes,
             "output buffer has {} bytes, need {}", out.size(), static_cast<std::size_t>(end - begin) * row_bytes);
  const std::int64_t chunk_rows  = chunks_[0];
  const std::size_t  chunk_bytes = static_cast<std::size_t>(chunk_rows) * row_bytes;
  std::vector<std::byte> decoded;  // only for chunks that overlap the range partially
  for (std::int64_t c = begin / chunk_rows; c * chunk_rows < end; ++c) {
    const fs::path p          = chunk_path(c);
    const auto     compressed = read_file(p);
    std::size_t    nbytes = 0, cbytes = 0, blocksize = 0;
    if (compressed.size() < BLOSC_MIN_HEADER_LENGTH)
      fail("{}: truncated Blosc chunk ({} bytes)", p.string(), compressed.size());
    blosc_cbuffer_sizes(compressed.data(), &nbytes, &cbytes, &blocksize);
    if (cbytes != compressed.size())
      fail("{}: Blosc header says {} compressed bytes, file has {} (truncated or corrupt)", p.string(),
           cbytes, compressed.size());
    if (nbytes != chunk_bytes)
      fail("{}: chunk decodes to {} bytes, expected {} ({} rows)", p.string(), nbytes, chunk_bytes, chunk_rows);
    const std::int64_t lo = std::max(begin, c * chunk_rows), hi = std::min(end, (c + 1) * chunk_rows);
    // A chunk wholly inside the range decodes straight into out (no copy, no scratch buffer).
    const bool whole = lo == c * chunk_rows && hi == (c + 1) * chunk_rows;
    if (!whole) decoded.resize(chunk_bytes);
    std::byte* dst = whole ? out.data() + static_cast<std::size_t>(lo - begin) * row_bytes : decoded.data();
    // blosc_decompress_ctx is thread-safe and uses no global state.
    const int got = blosc_decompress_ctx(compressed.data(), dst, chunk_bytes, 1);
    if (got < 0 || static_cast<std::size_t>(got) != chunk_bytes)
      fail("{}: Blosc decompression failed (code {}): corrupt chunk", p.string(), got);
    if (!whole)
      std::memcpy(out.data() + static_cast<std::size_t>(lo - begin) * row_bytes,
                  decoded.data() + static_cast<std::size_t>(lo - c * chunk_rows) * row_bytes,
                  static_cast<std::size_t>(hi - lo) * row_bytes);
  }
}

std::vector<float> ZarrArray::read_f32() const {
  const std::size_t n = static_cast<std::size_t>(rows()) * row_elements();
  if (dtype_ == "<f4") {
    std::vector<float> v(n);
    read_rows(0, rows(), std::as_writable_bytes(std::span(v)));
    return v;
  }
  fail("{}: dtype \"{}\" where float32 (\"<f4\") was expected", dir_.string(), dtype_);
}

std::vector<std::int64_t> ZarrArray::read_i64() const {
  const std::size_t n = static_cast<std::size_t>(rows()) * row_elements();
  if (dtype_ == "<i8") {
    std::vector<std::int64_t> v(n);
    read_rows(0, rows(), std::as_writable_bytes(std::span(v)));
    return v;
  }
  fail("{}: dtype \"{}\" where int64 (\"<i8\") was expected", dir_.string(), dtype_);
}

}  // namespace loom::envs
