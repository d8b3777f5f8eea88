// Test helper: the files of one Zarr v2 array as Diffusion Policy writes them (Blosc, bit-shuffle,
// first-axis chunks, the last chunk padded to full size), for synthetic stores in the import
// tests and the Zarr fuzz target's seeds.
#pragma once

#include <blosc.h>

#include <algorithm>
#include <cstdint>
#include <cstring>
#include <nlohmann/json.hpp>
#include <stdexcept>
#include <string>
#include <utility>
#include <vector>

namespace loom::test {

// (name inside the array's directory, bytes): ".zarray" and one file per chunk ("0.0", "1.0", ...).
// `data` holds shape[0] rows of the dtype ("<f4", "<i8"); `cname` is Blosc's compressor.
inline std::vector<std::pair<std::string, std::string>> zarr_array_files(const std::string& dtype, std::vector<std::int64_t> shape,
                                                                         std::int64_t chunk_rows, const void* data,
                                                                         const char* cname = "zstd") {
  std::vector<std::pair<std::string, std::string>> files;
  std::vector<std::int64_t>                        chunks = shape;
  chunks[0]                                               = chunk_rows;
  const nlohmann::json meta = {{"chunks", chunks},
                               {"compressor", {{"blocksize", 0}, {"clevel", 5}, {"cname", cname}, {"id", "blosc"}, {"shuffle", 2}}},
                               {"dtype", dtype},
                               {"fill_value", 0},
                               {"filters", nullptr},
                               {"order", "C"},
                               {"shape", shape},
                               {"zarr_format", 2}};
  files.emplace_back(".zarray", meta.dump());
  const auto  item = static_cast<std::size_t>(std::stoi(dtype.substr(2)));
  std::size_t row  = item;
  for (std::size_t d = 1; d < shape.size(); ++d) row *= static_cast<std::size_t>(shape[d]);
  for (std::int64_t c = 0; c * chunk_rows < shape[0]; ++c) {
    std::vector<char>  block(static_cast<std::size_t>(chunk_rows) * row, 0);
    const std::int64_t n = std::min(chunk_rows, shape[0] - c * chunk_rows);
    std::memcpy(block.data(), static_cast<const char*>(data) + static_cast<std::size_t>(c * chunk_rows) * row,
                static_cast<std::size_t>(n) * row);
    std::vector<char> out(block.size() + BLOSC_MAX_OVERHEAD);
    const int cbytes = blosc_compress_ctx(5, BLOSC_BITSHUFFLE, item, block.size(), block.data(), out.data(), out.size(), cname, 0, 1);
    if (cbytes <= 0) throw std::runtime_error("zarr_array_files: blosc failed");
    std::string name = std::to_string(c);
    for (std::size_t d = 1; d < shape.size(); ++d) name += ".0";
    files.emplace_back(std::move(name), std::string(out.data(), static_cast<std::size_t>(cbytes)));
  }
  return files;
}

}  // namespace loom::test
