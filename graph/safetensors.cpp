#include "graph/safetensors.h"

#include <nlohmann/json.hpp>

#include <algorithm>
#include <bit>
#include <cstring>
#include <fstream>

#include "common/atomic_file.h"
#include "common/config.h"
#include "common/error.h"

namespace loom::graph {

static_assert(std::endian::native == std::endian::little, "safetensors data is little-endian");

namespace {
constexpr std::uint64_t kMaxHeader = 100u << 20;  // the reference implementation's limit (100 MB)
}

void write_safetensors(const std::filesystem::path& path, const std::vector<SafeTensor>& tensors,
                       const std::map<std::string, std::string>& metadata) {
  nlohmann::ordered_json header;
  if (!metadata.empty()) header["__metadata__"] = metadata;
  std::uint64_t offset = 0;
  for (const SafeTensor& t : tensors) {
    if (t.name.empty() || t.name == "__metadata__") fail("safetensors {}: invalid tensor name '{}'", path.string(), t.name);
    if (header.contains(t.name)) fail("safetensors {}: tensor '{}' written twice", path.string(), t.name);
    if (static_cast<std::int64_t>(t.data.size()) != t.shape.numel())
      fail("safetensors {}: tensor '{}' has {} values for shape {}", path.string(), t.name, t.data.size(), t.shape.str());
    std::vector<std::int64_t> shape;
    for (int i = 0; i < t.shape.rank(); ++i) shape.push_back(t.shape[i]);
    const std::uint64_t bytes = t.data.size() * 4;
    header[t.name] = {{"dtype", "F32"}, {"shape", shape}, {"data_offsets", {offset, offset + bytes}}};
    offset += bytes;
  }
  std::string h = header.dump();
  h.append((8 - h.size() % 8) % 8, ' ');
  write_atomically(path, [&](const std::filesystem::path& tmp) {
    std::ofstream out(tmp, std::ios::binary);
    if (!out) fail("cannot open {} for writing", tmp.string());
    const std::uint64_t n = h.size();
    out.write(reinterpret_cast<const char*>(&n), 8);
    out.write(h.data(), static_cast<std::streamsize>(h.size()));
    for (const SafeTensor& t : tensors)
      out.write(reinterpret_cast<const char*>(t.data.data()), static_cast<std::streamsize>(t.data.size() * 4));
    out.flush();
    if (!out) fail("write to {} failed", tmp.string());
  });
}

const SafeTensor* SafetensorsFile::find(const std::string& name) const {
  for (const SafeTensor& t : tensors)
    if (t.name == name) return &t;
  return nullptr;
}

SafetensorsFile read_safetensors(const std::filesystem::path& path) {
  const std::string file = path.string();
  std::ifstream     in(path, std::ios::binary | std::ios::ate);
  if (!in) fail("cannot open safetensors file {}", file);
  const std::uint64_t size = static_cast<std::uint64_t>(in.tellg());
  if (size < 8) fail("{}: not a safetensors file ({} bytes, the header length alone is 8)", file, size);
  in.seekg(0);
  std::uint64_t n = 0;
  in.read(reinterpret_cast<char*>(&n), 8);
  if (n > kMaxHeader || n > size - 8)
    fail("{}: header length {} exceeds the file ({} bytes) or the 100 MB limit: truncated or not safetensors", file, n, size);
  std::string hs(n, '\0');
  in.read(hs.data(), static_cast<std::streamsize>(n));

  const nlohmann::json header = config::parse(hs, file + ": the header");
  if (!header.is_object()) fail("{}: the header is not a JSON object", file);

  SafetensorsFile f;
  const std::uint64_t data_size = size - 8 - n;
  // 8-aligned storage for the data (a float view of it is then aligned)
  f.bytes.resize(data_size + 8);
  char* data = f.bytes.data() + (8 - reinterpret_cast<std::uintptr_t>(f.bytes.data()) % 8) % 8;
  in.read(data, static_cast<std::streamsize>(data_size));
  if (!in) fail("{}: could not read {} data bytes", file, data_size);

  std::vector<std::pair<std::uint64_t, std::uint64_t>> spans;
  for (const auto& [name, e] : header.items()) {
    if (name == "__metadata__") {
      if (!e.is_object()) fail("{}: __metadata__ must be an object of strings", file);
      for (const auto& [k, v] : e.items()) {
        if (!v.is_string()) fail("{}: __metadata__ entry '{}' is not a string", file, echo(k));
        f.metadata[k] = v.get<std::string>();
      }
      continue;
    }
    if (!e.is_object() || !e.contains("dtype") || !e.contains("shape") || !e.contains("data_offsets"))
      fail("{}: tensor '{}' lacks dtype, shape or data_offsets", file, echo(name));
    if (!e["dtype"].is_string() || e["dtype"].get<std::string>() != "F32")
      fail("{}: tensor '{}' has dtype {}, loom reads only F32", file, echo(name), echo(e["dtype"].dump()));
    SafeTensor t;
    t.name = name;
    if (!e["shape"].is_array() || e["shape"].size() > static_cast<std::size_t>(Shape::kMaxRank))
      fail("{}: tensor '{}' has an invalid shape {}", file, echo(name), echo(e["shape"].dump()));
    for (const auto& d : e["shape"]) {
      if (!d.is_number_unsigned())
        fail("{}: tensor '{}' has an invalid shape {}", file, echo(name), echo(e["shape"].dump()));
      if (!t.shape.can_push_back(d.get<std::uint64_t>()))
        fail("{}: tensor '{}' has shape {}: more than 2^48 elements (the element count would overflow)", file,
             echo(name), echo(e["shape"].dump()));
      t.shape.push_back(d.get<std::int64_t>());
    }
    const auto& off = e["data_offsets"];
    if (!off.is_array() || off.size() != 2 || !off[0].is_number_unsigned() || !off[1].is_number_unsigned())
      fail("{}: tensor '{}' has invalid data_offsets {}", file, echo(name), echo(off.dump()));
    const std::uint64_t b = off[0].get<std::uint64_t>(), end = off[1].get<std::uint64_t>();
    if (end < b || end - b != static_cast<std::uint64_t>(t.shape.numel()) * 4)
      fail("{}: tensor '{}' spans bytes [{}, {}), but shape {} needs {} bytes", file, echo(name), b, end, t.shape.str(), t.shape.numel() * 4);
    if (end > data_size)
      fail("{}: tensor '{}' ends at byte {} of a {}-byte data section: the file is truncated", file, echo(name), end,
           data_size);
    if (b % 4 != 0) fail("{}: tensor '{}' starts at byte {}, not a multiple of 4", file, echo(name), b);
    t.data = {reinterpret_cast<const float*>(data + b), static_cast<std::size_t>(t.shape.numel())};
    spans.emplace_back(b, end);
    f.tensors.push_back(std::move(t));
  }
  // the tensors must tile the data section exactly: no overlap, no hole, no trailing bytes
  std::sort(spans.begin(), spans.end());
  std::uint64_t at = 0;
  for (const auto& [b, end] : spans) {
    if (b != at) fail("{}: tensor data is not contiguous at byte {} (overlap or hole)", file, at);
    at = end;
  }
  if (at != data_size) fail("{}: {} bytes after the last tensor (the data section is {} bytes)", file, data_size - at, data_size);
  return f;
}

}  // namespace loom::graph
