// Internal to envs/dataset: RAII handles and typed helpers over the HDF5 C API, with errors that
// name the file and object and carry HDF5's own innermost message (its automatic stderr dump is
// turned off).
#pragma once

#include <hdf5.h>

#include <cstdint>
#include <functional>
#include <string>
#include <utility>
#include <vector>

namespace loom::envs::h5 {

// Owns one hid_t and closes it with the right H5?close.
class Handle {
 public:
  using Closer = herr_t (*)(hid_t);
  Handle()     = default;
  Handle(hid_t id, Closer close) : id_(id), close_(close) {}
  Handle(Handle&& o) noexcept : id_(std::exchange(o.id_, H5I_INVALID_HID)), close_(o.close_) {}
  Handle& operator=(Handle&& o) noexcept {
    if (this != &o) {
      reset();
      id_    = std::exchange(o.id_, H5I_INVALID_HID);
      close_ = o.close_;
    }
    return *this;
  }
  Handle(const Handle&)            = delete;
  Handle& operator=(const Handle&) = delete;
  ~Handle() { reset(); }
  void reset() {
    if (id_ >= 0 && close_ != nullptr) close_(id_);
    id_ = H5I_INVALID_HID;
  }
  hid_t get() const { return id_; }
  hid_t release() { return std::exchange(id_, H5I_INVALID_HID); }  // caller closes (and checks)
        operator hid_t() const { return id_; }  // NOLINT: handles are passed straight to the C API

 private:
  hid_t  id_    = H5I_INVALID_HID;
  Closer close_ = nullptr;
};

// Turns off HDF5's automatic error printing for this thread (errors are reported as loom::Error).
void quiet();
// HDF5's most specific message for the last failed call on this thread ("" if none).
std::string last_error();

// The calls below throw loom::Error "<file>: <what>" with HDF5's detail appended.
Handle check(hid_t id, Handle::Closer close, const std::string& file, const std::string& what);
void   check(herr_t status, const std::string& file, const std::string& what);

bool   exists(hid_t loc, const std::string& path);  // every link on the path exists
Handle open_group(hid_t loc, const std::string& path, const std::string& file);
// Groups and datasets are created without modification times (HDF5 stores them by default), so
// the same content always gives the same file bytes.
Handle create_group(hid_t loc, const std::string& path,
                    const std::string& file);  // intermediate too
void   ensure_parents(hid_t loc, const std::string& path,
                      const std::string& file);  // "a/b/c": a, a/b

// Names of the links in a group, in HDF5's name order.
std::vector<std::string> link_names(hid_t group, const std::string& file, const std::string& what);
// Is the object at `name` (relative to loc) a group / a dataset?
bool is_group(hid_t loc, const std::string& name);
bool is_dataset(hid_t loc, const std::string& name);

// Can `stored` bytes in the file hold a dataset that declares `declared` bytes? Deflate expands at
// most 1032:1, so anything beyond that is a damaged header, to be refused before allocating it.
inline bool storage_can_hold(std::uint64_t declared, std::uint64_t stored) {
  return declared / 1100 <= stored + (std::uint64_t{1} << 20);
}

// Runs `read` in a forked child process and returns its strings: on some damaged files libhdf5
// loops forever, crashes, or allocates what a damaged length declares (a 4 GB string), which
// only a separate process can be timed out of, capped and survive. The child runs under a time
// limit (LOOM_HDF5_READ_TIMEOUT seconds, default 5) and, outside sanitizer builds, an address-space
// cap (LOOM_HDF5_READ_MEMORY_MB above its size at the fork, default 1024); it sends back the
// strings or its error, and the parent never repeats the read. Throws "<file>: <what>: ..." if the
// child hangs, crashes, runs out of memory or fails. Used for every read of variable-length
// data, the part of a file libhdf5 cannot be trusted with. Without fork, reads in this process.
std::vector<std::string> read_in_child(const std::function<std::vector<std::string>()>& read, const std::string& file,
                                       const std::string& what);

// Scalar attributes. `object` names the object in errors ("/data", "/data/demo_3").
void         write_attr_i64(hid_t obj, const std::string& name, std::int64_t value,
                            const std::string& file);
void         write_attr_str(hid_t obj, const std::string& name, const std::string& value,
                            const std::string& file);
std::int64_t read_attr_i64(hid_t obj, const std::string& object, const std::string& name,
                           const std::string& file);
std::string  read_attr_str(hid_t obj, const std::string& object, const std::string& name,
                           const std::string& file);

// 1-D string datasets (fixed-length NUL-padded ASCII on write; fixed or variable on read).
void write_strings(hid_t loc, const std::string& path, const std::vector<std::string>& values,
                   const std::string& file);
std::vector<std::string> read_strings(hid_t loc, const std::string& path, const std::string& file);

}  // namespace loom::envs::h5
