// Internal to envs/dataset: reads a numeric dataset without trusting the file's sizes. HDF5 1.10
// copies a chunk into the caller's array by the dataset's chunk size, not by the bytes the chunk
// holds: a damaged file (a lost filter message, a short chunk) makes H5Dread read past its own
// buffer. This reader fetches each chunk's raw bytes (H5Dread_chunk), undoes the filters itself
// (shuffle, deflate: what loom's writer uses), checks that every chunk decodes to exactly its
// size and that the chunks tile the dataset once, then converts byte order if the file's differs.
#pragma once

#include <hdf5.h>

#include <cstddef>
#include <span>
#include <string>

namespace loom::envs::h5 {

// Reads dataset `ds` (its dims, element type `file_type` of `elem` bytes) into `out` (row-major,
// the memory type `mem_type` of the same size). Throws loom::Error "<file>: <object> ..." on a
// layout, filter or chunk that does not match its declaration. `file_bytes` bounds any one
// chunk's stored size (no chunk is larger than the file).
void read_numeric_checked(hid_t ds, hid_t file_type, hid_t mem_type, std::size_t elem, std::span<std::byte> out,
                          std::uint64_t file_bytes, const std::string& file, const std::string& object);

}  // namespace loom::envs::h5
