#include "envs/dataset/hdf5_util.h"

#include <fcntl.h>
#include <poll.h>
#include <signal.h>
#include <sys/resource.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cerrno>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <string_view>

#include "common/error.h"

#if defined(__SANITIZE_ADDRESS__)
#define LOOM_ASAN 1
#elif defined(__has_feature)
#if __has_feature(address_sanitizer)
#define LOOM_ASAN 1
#endif
#endif
#ifdef LOOM_ASAN
#include <sanitizer/common_interface_defs.h>
#endif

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

namespace {

double env_limit(const char* name, double fallback, double max) {
  const char* env = std::getenv(name);
  if (env == nullptr) return fallback;
  char*        end = nullptr;
  const double v   = std::strtod(env, &end);
  if (end == env || *end != '\0' || !(v > 0 && v <= max)) fail("{} must be a number in (0, {}], got '{}'", name, max, echo(env));
  return v;
}

#ifdef LOOM_ASAN
constexpr bool kAddressSanitizer = true;
#else
constexpr bool kAddressSanitizer = false;
#endif

// The child's exit code when a sanitizer stopped it: a fault inside libhdf5 on a damaged file,
// the outcome the child exists to contain (the parent reports it as a crash).
constexpr int kSanitizerExit = 86;

// The child's message to the parent: 'o' + count + (length + bytes)..., or 'e' + the error text.
void put_u64(std::string& out, std::uint64_t v) { out.append(reinterpret_cast<const char*>(&v), sizeof v); }
bool get_u64(std::string_view& in, std::uint64_t& v) {
  if (in.size() < sizeof v) return false;
  std::memcpy(&v, in.data(), sizeof v);
  in.remove_prefix(sizeof v);
  return true;
}
void write_all(int fd, std::string_view bytes) {
  while (!bytes.empty()) {
    const ssize_t n = ::write(fd, bytes.data(), bytes.size());
    if (n < 0 && errno == EINTR) continue;
    if (n <= 0) return;
    bytes.remove_prefix(static_cast<std::size_t>(n));
  }
}

[[noreturn]] void child_main(const std::function<std::vector<std::string>()>& read, int fd) {
#ifdef LOOM_ASAN
  // A sanitizer report here is libhdf5 faulting on a damaged file inside the sandbox, what a
  // real build's child dies of by a signal: no report, no fuzzer crash dump, just the exit code.
  if (const int null = ::open("/dev/null", O_WRONLY); null >= 0)
    __sanitizer_set_report_fd(reinterpret_cast<void*>(static_cast<std::intptr_t>(null)));
  __sanitizer_set_death_callback(+[] { ::_exit(kSanitizerExit); });
#endif
  if (!kAddressSanitizer) {  // ASan reserves terabytes of address space: no cap there
    const double cap_mb = env_limit("LOOM_HDF5_READ_MEMORY_MB", 1024, 1 << 20);
    long         pages  = 0;
    if (std::FILE* f = std::fopen("/proc/self/statm", "r")) {
      if (std::fscanf(f, "%ld", &pages) != 1) pages = 0;
      std::fclose(f);
    }
    if (pages > 0) {
      const rlim_t  size = static_cast<rlim_t>(pages) * static_cast<rlim_t>(::sysconf(_SC_PAGESIZE));
      const rlimit  cap{size + static_cast<rlim_t>(cap_mb * 1048576.0), RLIM_INFINITY};
      ::setrlimit(RLIMIT_AS, &cap);
    }
  }
  std::string msg;
  try {
    const std::vector<std::string> strings = read();
    msg = "o";
    put_u64(msg, strings.size());
    for (const auto& s : strings) {
      put_u64(msg, s.size());
      msg += s;
    }
  } catch (const std::bad_alloc&) {
    msg = "e";
    msg += "out of memory (a damaged length?)";
  } catch (const std::exception& e) {
    msg = "e";
    msg += e.what();
  } catch (...) {
    msg = "e";
    msg += "unknown error";
  }
  write_all(fd, msg);
  ::_exit(0);  // no atexit handlers, no HDF5 shutdown: the parent owns the library's state
}

}  // namespace

std::vector<std::string> read_in_child(const std::function<std::vector<std::string>()>& read, const std::string& file,
                                       const std::string& what) {
  const double limit_s = env_limit("LOOM_HDF5_READ_TIMEOUT", 5.0, 3600);
  int          fds[2];
  if (::pipe(fds) != 0) return read();  // no pipe or no fork: read unguarded
  const pid_t child = ::fork();
  if (child < 0) {
    ::close(fds[0]);
    ::close(fds[1]);
    return read();
  }
  if (child == 0) {
    ::close(fds[0]);
    child_main(read, fds[1]);
  }
  ::close(fds[1]);
  // Drain the pipe until the child closes it (it exits) or the time is up.
  const auto  deadline = std::chrono::steady_clock::now() + std::chrono::duration<double>(limit_s);
  std::string msg;
  bool        timed_out = false;
  char        buf[65536];
  for (;;) {
    const auto left = std::chrono::duration_cast<std::chrono::milliseconds>(deadline - std::chrono::steady_clock::now());
    if (left.count() <= 0) {
      timed_out = true;
      break;
    }
    pollfd    p{fds[0], POLLIN, 0};
    const int r = ::poll(&p, 1, static_cast<int>(std::min<long long>(left.count() + 1, 1000)));
    if (r < 0 && errno == EINTR) continue;
    if (r <= 0) continue;
    const ssize_t n = ::read(fds[0], buf, sizeof buf);
    if (n < 0 && errno == EINTR) continue;
    if (n <= 0) break;  // EOF: the child is done
    msg.append(buf, static_cast<std::size_t>(n));
  }
  ::close(fds[0]);
  int status = 0;
  if (timed_out) ::kill(child, SIGKILL);
  while (::waitpid(child, &status, 0) < 0 && errno == EINTR) {}
  if (timed_out)
    fail("{}: {}: HDF5 did not finish within {} s (a damaged file; LOOM_HDF5_READ_TIMEOUT sets the limit)", file, what,
         limit_s);
  if (WIFSIGNALED(status))
    fail("{}: {}: HDF5 crashed reading it (signal {}): a damaged file", file, what, WTERMSIG(status));
  if (WIFEXITED(status) && WEXITSTATUS(status) == kSanitizerExit)
    fail("{}: {}: HDF5 crashed reading it (stopped by the sanitizer): a damaged file", file, what);
  std::string_view in(msg);
  if (!in.empty() && in.front() == 'e') throw Error(std::string(in.substr(1)));
  std::vector<std::string> out;
  std::uint64_t            count = 0;
  bool                     ok    = !in.empty() && in.front() == 'o';
  if (ok) in.remove_prefix(1);
  ok = ok && get_u64(in, count) && count <= in.size() / sizeof(std::uint64_t);
  for (std::uint64_t i = 0; ok && i < count; ++i) {
    std::uint64_t len = 0;
    ok = get_u64(in, len) && len <= in.size();
    if (ok) {
      out.emplace_back(in.substr(0, len));
      in.remove_prefix(len);
    }
  }
  if (!ok || !in.empty())
    fail("{}: {}: the read stopped without a result (exit status {}; out of memory? a damaged file)", file, what,
         WIFEXITED(status) ? WEXITSTATUS(status) : -1);
  return out;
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
    return read_in_child(
               [&] {
                 char* p = nullptr;
                 check(H5Aread(attr, mem, &p), file, what);
                 std::string s = p != nullptr ? p : "";
                 H5free_memory(p);
                 return std::vector<std::string>{std::move(s)};
               },
               file, what)
        .front();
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
  // What the shape declares against what the file stores (a variable-length element is 16 bytes
  // on disk): a damaged header is an error, not a 6 TB buffer.
  const std::size_t width  = H5Tis_variable_str(type) > 0 ? 16 : H5Tget_size(type);
  const hsize_t     stored = H5Dget_storage_size(ds);
  std::size_t       bytes  = 0;
  if (__builtin_mul_overflow(n, std::max<std::size_t>(width, 1), &bytes) || !storage_can_hold(bytes, stored))
    fail("{}: {} declares {} strings of {} bytes but stores {} bytes (damaged file?)", file, path, n, width, stored);
  if (H5Tis_variable_str(type) > 0) {
    Handle mem = string_type(true);
    H5Tset_cset(mem, H5Tget_cset(type));
    return read_in_child(
        [&] {
          std::vector<char*> ptrs(n, nullptr);
          check(H5Dread(ds, mem, H5S_ALL, H5S_ALL, H5P_DEFAULT, ptrs.data()), file, "cannot read " + path);
          std::vector<std::string> strings;
          for (char* p : ptrs) strings.emplace_back(p != nullptr ? p : "");
          H5Dvlen_reclaim(mem, space, H5P_DEFAULT, ptrs.data());
          return strings;
        },
        file, "reading " + path);
  }
  std::string buffer(n * width, '\0');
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
