#include "envs/dataset/hdf5_util.h"

#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cstdlib>
#include <cstring>
#include <thread>

#include "common/error.h"

namespace loom::envs::h5 {

namespace {

herr_t take_innermost(unsigned n, const H5E_error2_t* err, void* out) {
  // Walking upward, entry 0 is where the error was first detected: the most specific message.
  if (n == 0 && err->desc != nullptr) *static_cast<std::string*>(out) = err->desc;
  return 0;
}

// libhdf5's I/O failures read "file write failed: time = ..., filename = ..., errno = 27, error
// message = 'File too large', buf = ..." (400 characters with a newline): the reason is kept.
std::string short_detail(const std::string& detail) {
  const std::string mark = "error message = '";
  const auto        at   = detail.find(mark);
  const auto        end  = at == std::string::npos ? at : detail.find('\'', at + mark.size());
  if (end == std::string::npos) return echo(detail, 2 * kEchoMax);
  return echo(detail.substr(0, detail.find(':')) + ": " + detail.substr(at + mark.size(), end - at - mark.size()));
}

std::string with_detail(const std::string& message) {
  const std::string detail = last_error();
  return detail.empty() ? message : message + " (HDF5: " + short_detail(detail) + ")";
}

Handle string_type(bool variable) {
  Handle t(H5Tcopy(H5T_C_S1), H5Tclose);
  if (variable) {
    H5Tset_size(t, H5T_VARIABLE);
    H5Tset_cset(t, H5T_CSET_UTF8);
  }
  return t;
}

}  // namespace

void probe_in_child(const std::function<void()>& read, const std::string& file, const std::string& what) {
  double limit_s = 5.0;
  if (const char* env = std::getenv("LOOM_HDF5_READ_TIMEOUT")) {
    char*        end = nullptr;
    const double v   = std::strtod(env, &end);
    if (end == env || *end != '\0' || !(v > 0 && v <= 3600))
      fail("LOOM_HDF5_READ_TIMEOUT must be a number of seconds in (0, 3600], got '{}'", echo(env));
    limit_s = v;
  }
  const pid_t child = ::fork();
  if (child < 0) return;  // cannot fork: read unguarded, as before
  if (child == 0) {
    int code = 0;
    try {
      read();
    } catch (...) {
      code = 1;  // a clean error: the parent's own read reports it
    }
    ::_exit(code);  // no atexit handlers, no HDF5 shutdown: the parent owns the library's state
  }
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::duration<double>(limit_s);
  int        status   = 0;
  auto       wait_ms  = std::chrono::microseconds(200);
  while (::waitpid(child, &status, WNOHANG) == 0) {
    if (std::chrono::steady_clock::now() > deadline) {
      ::kill(child, SIGKILL);
      ::waitpid(child, &status, 0);
      fail("{}: {}: HDF5 did not finish within {} s (a damaged file; LOOM_HDF5_READ_TIMEOUT sets the limit)", file,
           what, limit_s);
    }
    std::this_thread::sleep_for(wait_ms);
    wait_ms = std::min(wait_ms * 2, std::chrono::microseconds(20000));
  }
  if (WIFSIGNALED(status))
    fail("{}: {}: HDF5 crashed reading it (signal {}): a damaged file", file, what, WTERMSIG(status));
}

void quiet() {
  // Before the library's first call: no HDF5 shutdown at exit. loom closes each file itself; after a
  // failed write (a full disk) the file cannot be closed, and the exit-time shutdown retried its
  // flush and crashed (SIGSEGV after the error was printed, issue 29).
  static const bool no_shutdown_at_exit = [] { return H5dont_atexit() >= 0; }();
  (void)no_shutdown_at_exit;
  H5Eset_auto2(H5E_DEFAULT, nullptr, nullptr);
}

std::string last_error() {
  std::string out;
  H5Ewalk2(H5E_DEFAULT, H5E_WALK_UPWARD, take_innermost, &out);
  return out;
}

Handle check(hid_t id, Handle::Closer close, const std::string& file, const std::string& what) {
  if (id < 0) throw Error(with_detail(file + ": " + what));
  return {id, close};
}

void check(herr_t status, const std::string& file, const std::string& what) {
  if (status < 0) throw Error(with_detail(file + ": " + what));
}

bool exists(hid_t loc, const std::string& path) {
  std::size_t pos = 0;
  while (true) {
    const std::size_t slash = path.find('/', pos + 1);
    const std::string part  = path.substr(0, slash);
    if (!part.empty() && part != "/" && H5Lexists(loc, part.c_str(), H5P_DEFAULT) <= 0)
      return false;
    if (slash == std::string::npos) return true;
    pos = slash;
  }
}

Handle open_group(hid_t loc, const std::string& path, const std::string& file) {
  if (!exists(loc, path) || !is_group(loc, path)) fail("{}: group {} not found", file, path);
  return check(H5Gopen2(loc, path.c_str(), H5P_DEFAULT), H5Gclose, file,
               "cannot open group " + path);
}

Handle create_group(hid_t loc, const std::string& path, const std::string& file) {
  ensure_parents(loc, path, file);
  Handle gcpl(H5Pcreate(H5P_GROUP_CREATE), H5Pclose);
  H5Pset_obj_track_times(gcpl, 0);
  return check(H5Gcreate2(loc, path.c_str(), H5P_DEFAULT, gcpl, H5P_DEFAULT), H5Gclose, file,
               "cannot create group " + path);
}

void ensure_parents(hid_t loc, const std::string& path, const std::string& file) {
  for (std::size_t slash = path.find('/'); slash != std::string::npos;
       slash             = path.find('/', slash + 1)) {
    const std::string parent = path.substr(0, slash);
    if (!exists(loc, parent)) create_group(loc, parent, file);
  }
}

std::vector<std::string> link_names(hid_t group, const std::string& file, const std::string& what) {
  H5G_info_t info;
  check(H5Gget_info(group, &info), file, "cannot list " + what);
  std::vector<std::string> names;
  for (hsize_t i = 0; i < info.nlinks; ++i) {
    const ssize_t len =
        H5Lget_name_by_idx(group, ".", H5_INDEX_NAME, H5_ITER_INC, i, nullptr, 0, H5P_DEFAULT);
    check(static_cast<herr_t>(len < 0 ? -1 : 0), file, "cannot list " + what);
    std::string name(static_cast<std::size_t>(len), '\0');
    H5Lget_name_by_idx(group, ".", H5_INDEX_NAME, H5_ITER_INC, i, name.data(), name.size() + 1,
                       H5P_DEFAULT);
    names.push_back(std::move(name));
  }
  return names;
}

static H5I_type_t object_type(hid_t loc, const std::string& name) {
  if (!exists(loc, name)) return H5I_BADID;
  const hid_t id = H5Oopen(loc, name.c_str(), H5P_DEFAULT);
  if (id < 0) return H5I_BADID;
  const H5I_type_t t = H5Iget_type(id);
  H5Oclose(id);
  return t;
}

bool is_group(hid_t loc, const std::string& name) {
  return object_type(loc, name) == H5I_GROUP;
}
bool is_dataset(hid_t loc, const std::string& name) {
  return object_type(loc, name) == H5I_DATASET;
}

void write_attr_i64(hid_t obj, const std::string& name, std::int64_t value,
                    const std::string& file) {
  Handle space(H5Screate(H5S_SCALAR), H5Sclose);
  Handle attr = check(H5Acreate2(obj, name.c_str(), H5T_STD_I64LE, space, H5P_DEFAULT, H5P_DEFAULT),
                      H5Aclose, file, "cannot create attribute " + name);
  check(H5Awrite(attr, H5T_NATIVE_INT64, &value), file, "cannot write attribute " + name);
}

void write_attr_str(hid_t obj, const std::string& name, const std::string& value,
                    const std::string& file) {
  Handle      space(H5Screate(H5S_SCALAR), H5Sclose);
  Handle      type = string_type(true);
  Handle      attr = check(H5Acreate2(obj, name.c_str(), type, space, H5P_DEFAULT, H5P_DEFAULT),
                           H5Aclose, file, "cannot create attribute " + name);
  const char* p    = value.c_str();
  check(H5Awrite(attr, type, &p), file, "cannot write attribute " + name);
}

static Handle open_attr(hid_t obj, const std::string& object, const std::string& name,
                        const std::string& file) {
  if (H5Aexists(obj, name.c_str()) <= 0)
    fail("{}: attribute '{}' of {} is missing", file, name, object);
  return check(H5Aopen(obj, name.c_str(), H5P_DEFAULT), H5Aclose, file,
               fmt::format("cannot open attribute '{}' of {}", name, object));
}

std::int64_t read_attr_i64(hid_t obj, const std::string& object, const std::string& name,
                           const std::string& file) {
  Handle attr = open_attr(obj, object, name, file);
  Handle type(H5Aget_type(attr), H5Tclose);
  Handle space(H5Aget_space(attr), H5Sclose);
  if (H5Tget_class(type) != H5T_INTEGER || H5Sget_simple_extent_npoints(space) != 1)
    fail("{}: attribute '{}' of {} must be one integer", file, name, object);
  std::int64_t v = 0;
  check(H5Aread(attr, H5T_NATIVE_INT64, &v), file,
        fmt::format("cannot read attribute '{}' of {}", name, object));
  return v;
}

std::string read_attr_str(hid_t obj, const std::string& object, const std::string& name,
                          const std::string& file) {
  Handle attr = open_attr(obj, object, name, file);
  Handle type(H5Aget_type(attr), H5Tclose);
  Handle space(H5Aget_space(attr), H5Sclose);
  if (H5Tget_class(type) != H5T_STRING || H5Sget_simple_extent_npoints(space) != 1)
    fail("{}: attribute '{}' of {} must be one string", file, name, object);
  const std::string what = fmt::format("cannot read attribute '{}' of {}", name, object);
  if (H5Tis_variable_str(type) > 0) {
    Handle mem = string_type(true);
    H5Tset_cset(mem, H5Tget_cset(type));  // HDF5 does not convert between ASCII and UTF-8
    char* p = nullptr;
    probe_in_child([&] { check(H5Aread(attr, mem, &p), file, what); }, file, what);
    check(H5Aread(attr, mem, &p), file, what);
    std::string s = p != nullptr ? p : "";
    H5free_memory(p);
    return s;
  }
  // Fixed-length: read with the file's own type (converting NULLPAD to a NULLTERM type of the
  // same width would drop the last character).
  std::string s(H5Tget_size(type), '\0');
  check(H5Aread(attr, type, s.data()), file, what);
  s.resize(std::strlen(s.c_str()));
  return s;
}

void write_strings(hid_t loc, const std::string& path, const std::vector<std::string>& values,
                   const std::string& file) {
  std::size_t width = 1;
  for (const auto& v : values) width = std::max(width, v.size());
  Handle type = string_type(false);
  H5Tset_size(type, width);
  H5Tset_strpad(type, H5T_STR_NULLPAD);  // numpy "S<width>", as robomimic writes its masks
  std::string buffer(values.size() * width, '\0');
  for (std::size_t i = 0; i < values.size(); ++i)
    std::memcpy(buffer.data() + i * width, values[i].data(), values[i].size());
  const hsize_t dims[1] = {values.size()};
  Handle        space(H5Screate_simple(1, dims, nullptr), H5Sclose);
  Handle        dcpl(H5Pcreate(H5P_DATASET_CREATE), H5Pclose);
  H5Pset_obj_track_times(dcpl, 0);
  ensure_parents(loc, path, file);
  Handle ds = check(H5Dcreate2(loc, path.c_str(), type, space, H5P_DEFAULT, dcpl, H5P_DEFAULT),
                    H5Dclose, file, "cannot create dataset " + path);
  if (!values.empty())
    check(H5Dwrite(ds, type, H5S_ALL, H5S_ALL, H5P_DEFAULT, buffer.data()), file,
          "cannot write " + path);
}

std::vector<std::string> read_strings(hid_t loc, const std::string& path, const std::string& file) {
  if (!is_dataset(loc, path)) fail("{}: dataset {} not found", file, path);
  Handle ds =
      check(H5Dopen2(loc, path.c_str(), H5P_DEFAULT), H5Dclose, file, "cannot open " + path);
  Handle type(H5Dget_type(ds), H5Tclose);
  Handle space(H5Dget_space(ds), H5Sclose);
  if (H5Tget_class(type) != H5T_STRING || H5Sget_simple_extent_ndims(space) != 1)
    fail("{}: {} must be a 1-D array of strings", file, path);
  const auto               n = static_cast<std::size_t>(H5Sget_simple_extent_npoints(space));
  std::vector<std::string> out;
  if (n == 0) return out;
  if (H5Tis_variable_str(type) > 0) {
    Handle mem = string_type(true);
    H5Tset_cset(mem, H5Tget_cset(type));
    std::vector<char*> ptrs(n, nullptr);
    probe_in_child([&] { check(H5Dread(ds, mem, H5S_ALL, H5S_ALL, H5P_DEFAULT, ptrs.data()), file, "cannot read " + path); },
                   file, "reading " + path);
    check(H5Dread(ds, mem, H5S_ALL, H5S_ALL, H5P_DEFAULT, ptrs.data()), file,
          "cannot read " + path);
    for (char* p : ptrs) out.emplace_back(p != nullptr ? p : "");
    H5Dvlen_reclaim(mem, space, H5P_DEFAULT, ptrs.data());
    return out;
  }
  const std::size_t width = H5Tget_size(type);
  std::string       buffer(n * width, '\0');
  check(H5Dread(ds, type, H5S_ALL, H5S_ALL, H5P_DEFAULT, buffer.data()), file,
        "cannot read " + path);
  for (std::size_t i = 0; i < n; ++i) {
    std::string s = buffer.substr(i * width, width);
    s.resize(std::strlen(s.c_str()));
    out.push_back(std::move(s));
  }
  return out;
}

}  // namespace loom::envs::h5
