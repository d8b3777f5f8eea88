#include "envs/dataset/hdf5_chunks.h"

#include <fmt/format.h>
#include <fmt/ranges.h>
#include <zlib.h>

#include <cstring>
#include <limits>
#include <vector>

#include "common/error.h"
#include "envs/dataset/hdf5_util.h"

namespace loom::envs::h5 {

namespace {

// HDF5's deflate filter writes a zlib stream (compress2): inflate it into exactly `out`.
bool inflate_exact(std::span<const std::byte> in, std::span<std::byte> out) {
  z_stream z{};
  if (inflateInit(&z) != Z_OK) return false;
  z.next_in   = reinterpret_cast<Bytef*>(const_cast<std::byte*>(in.data()));
  z.avail_in  = static_cast<uInt>(in.size());
  z.next_out  = reinterpret_cast<Bytef*>(out.data());
  z.avail_out = static_cast<uInt>(out.size());
  const int rc = inflate(&z, Z_FINISH);
  const bool ok = rc == Z_STREAM_END && z.total_out == out.size();
  inflateEnd(&z);
  return ok;
}

// HDF5's shuffle filter stores byte k of every element together; leftover bytes (size not a
// multiple of the element) stay at the end unchanged.
void unshuffle(std::span<const std::byte> in, std::span<std::byte> out, std::size_t elem) {
  const std::size_t n = in.size() / elem;
  for (std::size_t b = 0; b < elem; ++b)
    for (std::size_t i = 0; i < n; ++i) out[i * elem + b] = in[b * n + i];
  std::memcpy(out.data() + n * elem, in.data() + n * elem, in.size() - n * elem);
}

// Copies the part of a decoded chunk (dims `chunk`, at `offset`) that lies inside the dataset
// (`dims`) into the row-major array `out`.
void place_chunk(std::span<const std::byte> c, std::span<const hsize_t> chunk, std::span<const hsize_t> offset,
                 std::span<const hsize_t> dims, std::size_t elem, std::span<std::byte> out) {
  const std::size_t rank = dims.size();
  std::vector<hsize_t> extent(rank);
  for (std::size_t d = 0; d < rank; ++d) extent[d] = std::min(chunk[d], dims[d] - offset[d]);
  // Contiguous runs along the last dimension; an index over the others.
  std::vector<hsize_t> idx(rank, 0);
  const std::size_t    run = static_cast<std::size_t>(extent[rank - 1]) * elem;
  for (;;) {
    std::size_t src = 0, dst = 0;
    for (std::size_t d = 0; d + 1 < rank; ++d) {
      src = src * chunk[d] + idx[d];
      dst = dst * dims[d] + offset[d] + idx[d];
    }
    src = (src * chunk[rank - 1]) * elem;
    dst = (dst * dims[rank - 1] + offset[rank - 1]) * elem;
    std::memcpy(out.data() + dst, c.data() + src, run);
    std::size_t d = rank - 1;
    while (d-- > 0) {
      if (++idx[d] < extent[d]) break;
      idx[d] = 0;
    }
    if (d == static_cast<std::size_t>(-1)) return;
  }
}

}  // namespace

void read_numeric_checked(hid_t ds, hid_t file_type, hid_t mem_type, std::size_t elem, std::span<std::byte> out,
                          std::uint64_t file_bytes, const std::string& file, const std::string& object) {
  Handle            space(H5Dget_space(ds), H5Sclose);
  Handle            dcpl(H5Dget_create_plist(ds), H5Pclose);
  const int         rank = H5Sget_simple_extent_ndims(space);
  std::vector<hsize_t> dims(static_cast<std::size_t>(std::max(rank, 0)));
  H5Sget_simple_extent_dims(space, dims.data(), nullptr);
  const H5D_layout_t layout = H5Pget_layout(dcpl);
  const hsize_t      stored = H5Dget_storage_size(ds);

  if (layout == H5D_COMPACT || layout == H5D_CONTIGUOUS) {
    // The library copies exactly the shape's bytes from the stored block: it must hold them.
    if (stored != out.size())
      fail("{}: {} has shape {} ({} bytes) but its {} storage holds {} bytes (damaged file?)", file, object,
           fmt::join(dims, " x "), out.size(), layout == H5D_COMPACT ? "compact" : "contiguous", stored);
    check(H5Dread(ds, mem_type, H5S_ALL, H5S_ALL, H5P_DEFAULT, out.data()), file,
          "cannot read " + object + " (corrupt or truncated data?)");
    return;
  }
  if (layout != H5D_CHUNKED)
    fail("{}: {} has an unsupported storage layout (HDF5 layout {}), expected chunked, contiguous or compact", file,
         object, static_cast<int>(layout));

  std::vector<hsize_t> chunk(dims.size());
  if (H5Pget_chunk(dcpl, rank, chunk.data()) != rank)
    fail("{}: {}: cannot read its chunk shape (damaged file?)", file, object);
  std::uint64_t chunk_bytes = elem;
  std::vector<hsize_t> grid(dims.size());
  std::uint64_t        n_chunks = 1;
  for (std::size_t d = 0; d < dims.size(); ++d) {
    if (chunk[d] == 0 || __builtin_mul_overflow(chunk_bytes, static_cast<std::uint64_t>(chunk[d]), &chunk_bytes) ||
        chunk_bytes > out.size() * 2 + (std::uint64_t{1} << 20))  // a chunk may pad the edge, never more
      fail("{}: {} has chunk shape {} for shape {} (damaged file?)", file, object, fmt::join(chunk, " x "),
           fmt::join(dims, " x "));
    grid[d] = (dims[d] + chunk[d] - 1) / chunk[d];
    n_chunks *= grid[d];
  }

  // The filter pipeline, in the order it was applied on write.
  enum class Filter { shuffle, deflate };
  std::vector<Filter> pipeline;
  const int           n_filters = H5Pget_nfilters(dcpl);
  for (int f = 0; f < n_filters; ++f) {
    unsigned     flags = 0;
    std::size_t  n_values = 0;
    char         name[64] = {};
    const H5Z_filter_t id = H5Pget_filter2(dcpl, static_cast<unsigned>(f), &flags, &n_values, nullptr, sizeof name, name, nullptr);
    if (id == H5Z_FILTER_SHUFFLE) pipeline.push_back(Filter::shuffle);
    else if (id == H5Z_FILTER_DEFLATE) pipeline.push_back(Filter::deflate);
    else
      fail("{}: {} uses HDF5 filter {} ('{}'); loom reads shuffle and deflate only", file, object, static_cast<int>(id),
           echo(name));
  }

  hsize_t listed = 0;
  check(H5Dget_num_chunks(ds, space, &listed), file, "cannot list the chunks of " + object);
  if (listed != n_chunks)
    fail("{}: {} has {} chunks stored, its shape {} in chunks of {} needs {} (damaged or unfinished file?)", file,
         object, listed, fmt::join(dims, " x "), fmt::join(chunk, " x "), n_chunks);
  std::vector<char>      seen(n_chunks, 0);
  std::vector<hsize_t>   offset(dims.size());
  std::vector<std::byte> raw, a(chunk_bytes), b(chunk_bytes);
  for (hsize_t k = 0; k < listed; ++k) {
    unsigned mask = 0;
    haddr_t  addr = 0;
    hsize_t  size = 0;
    check(H5Dget_chunk_info(ds, space, k, offset.data(), &mask, &addr, &size), file,
          fmt::format("cannot read chunk {} of {}", k, object));
    std::uint64_t cell = 0;
    for (std::size_t d = 0; d < dims.size(); ++d) {
      if (offset[d] % chunk[d] != 0 || offset[d] >= dims[d])
        fail("{}: {}: chunk {} is at offset {}, not on its chunk grid (damaged file?)", file, object, k,
             fmt::join(offset, ", "));
      cell = cell * grid[d] + offset[d] / chunk[d];
    }
    if (seen[cell]++) fail("{}: {}: two chunks at offset {} (damaged file?)", file, object, fmt::join(offset, ", "));
    if (size == 0 || size > file_bytes)
      fail("{}: {}: chunk at offset {} declares {} bytes in a file of {} (damaged file?)", file, object,
           fmt::join(offset, ", "), size, file_bytes);
    if (size > std::numeric_limits<uInt>::max())
      fail("{}: {}: the chunk at offset {} holds {} bytes, more than a deflate stream may", file, object,
           fmt::join(offset, ", "), size);
    raw.resize(size);
    unsigned read_mask = 0;
    check(H5Dread_chunk(ds, H5P_DEFAULT, offset.data(), &read_mask, raw.data()), file,
          fmt::format("cannot read the chunk at offset {} of {} (corrupt or truncated file?)", fmt::join(offset, ", "), object));
    // Undo the filters in reverse order; a set bit in the mask means that filter was skipped
    // (shuffling single bytes changes nothing). A chunk whose rows are whole and inside the
    // dataset decodes straight into its place in `out`.
    std::vector<Filter> stages;
    for (std::size_t f = pipeline.size(); f-- > 0;)
      if (!(read_mask & (1u << f)) && !(pipeline[f] == Filter::shuffle && elem == 1)) stages.push_back(pipeline[f]);
    bool whole_rows = offset[0] + chunk[0] <= dims[0];
    std::uint64_t at = offset[0];
    for (std::size_t d = 1; d < dims.size(); ++d) {
      whole_rows = whole_rows && chunk[d] == dims[d];
      at *= dims[d];
    }
    const std::span<std::byte> in_place = whole_rows ? out.subspan(at * elem, chunk_bytes) : std::span<std::byte>();
    std::span<const std::byte> cur(raw);
    for (std::size_t i = 0; i < stages.size(); ++i) {
      const std::span<std::byte> dst =
          i + 1 == stages.size() && whole_rows ? in_place : std::span<std::byte>(cur.data() == a.data() ? b : a);
      if (stages[i] == Filter::deflate) {
        if (!inflate_exact(cur, dst))
          fail("{}: {}: the chunk at offset {} does not inflate to its {} bytes (damaged file?)", file, object,
               fmt::join(offset, ", "), chunk_bytes);
      } else {
        if (cur.size() != chunk_bytes)
          fail("{}: {}: the shuffled chunk at offset {} holds {} bytes, expected {} (damaged file?)", file, object,
               fmt::join(offset, ", "), cur.size(), chunk_bytes);
        unshuffle(cur, dst, elem);
      }
      cur = dst;
    }
    if (cur.size() != chunk_bytes)
      fail("{}: {}: the chunk at offset {} holds {} bytes, its shape {} needs {} (damaged file?)", file, object,
           fmt::join(offset, ", "), cur.size(), fmt::join(chunk, " x "), chunk_bytes);
    if (cur.data() != in_place.data()) place_chunk(cur, chunk, offset, dims, elem, out);
  }
  // Stored in another byte order (a valid file from elsewhere): convert in place, same size.
  if (H5Tequal(file_type, mem_type) <= 0)
    check(H5Tconvert(file_type, mem_type, out.size() / elem, out.data(), nullptr, H5P_DEFAULT), file,
          "cannot convert the element type of " + object);
}

}  // namespace loom::envs::h5
