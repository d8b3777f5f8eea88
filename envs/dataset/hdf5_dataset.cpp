#include "envs/dataset/hdf5_dataset.h"

#include <fmt/ranges.h>

#include <algorithm>
#include <charconv>
#include <nlohmann/json.hpp>

#include "common/atomic_file.h"
#include "common/error.h"
#include "envs/dataset/hdf5_chunks.h"
#include "envs/dataset/hdf5_util.h"
#include "envs/dataset/subsets.h"

namespace loom::envs {

namespace fs = std::filesystem;

namespace {

bool valid_subset_name(const std::string& name) {
  return !name.empty() && std::all_of(name.begin(), name.end(), [](char c) {
    return (c >= 'a' && c <= 'z') || (c >= 'A' && c <= 'Z') || (c >= '0' && c <= '9') || c == '_';
  });
}

// demo_<i> -> i, or -1 when the name is not of that form.
std::int64_t demo_index(const std::string& name) {
  if (name.rfind("demo_", 0) != 0 || name.size() == 5) return -1;
  std::int64_t i   = -1;
  const auto   res = std::from_chars(name.data() + 5, name.data() + name.size(), i);
  return res.ec == std::errc() && res.ptr == name.data() + name.size() ? i : -1;
}

hid_t file_type(DType d) {
  return d == DType::f32 ? H5T_IEEE_F32LE : H5T_STD_U8LE;
}
hid_t mem_type(DType d) {
  return d == DType::f32 ? H5T_NATIVE_FLOAT : H5T_NATIVE_UINT8;
}

// The largest array a dataset may declare (64 GB): beyond any demo, and any larger request is a
// damaged or hostile file, reported before allocating.
constexpr std::uint64_t kMaxArrayBytes = std::uint64_t{64} << 30;

struct ArraySchema {
  DType                     dtype;
  std::vector<std::int64_t> row_shape;
};

}  // namespace

// ---------------------------------------------------------------------------------------------
// Writer

struct DatasetWriter::Impl {
  std::string                        file;  // for errors
  WriteOptions                       options;
  h5::Handle                         fid, data;
  std::vector<std::string>           demos;
  std::map<std::string, ArraySchema> schema;  // fixed by the first demo
  std::int64_t                       total    = 0;
  bool                               finished = false;

  void write_array(hid_t group, const std::string& object, const std::string& key,
                   const Array& a) const {
    const int            rank = static_cast<int>(a.shape().size());
    std::vector<hsize_t> dims(a.shape().begin(), a.shape().end());
    const std::size_t    row_bytes =
        std::max<std::size_t>(1, a.row_elements() * dtype_size(a.dtype()));
    std::vector<hsize_t> chunk = dims;
    chunk[0]                   = std::clamp<hsize_t>(options.chunk_bytes / row_bytes, 1, dims[0]);
    for (auto& c : chunk)
      c = std::max<hsize_t>(c, 1);  // zero-sized trailing dims still need chunk >= 1
    h5::Handle space(H5Screate_simple(rank, dims.data(), nullptr), H5Sclose);
    h5::Handle dcpl(H5Pcreate(H5P_DATASET_CREATE), H5Pclose);
    h5::check(H5Pset_chunk(dcpl, rank, chunk.data()), file,
              "cannot set chunking for " + object + "/" + key);
    if (options.deflate_level > 0) {
      if (options.shuffle) H5Pset_shuffle(dcpl);
      h5::check(H5Pset_deflate(dcpl, static_cast<unsigned>(options.deflate_level)), file,
                "cannot enable deflate");
    }
    H5Pset_obj_track_times(dcpl, 0);       // reproducible bytes
    h5::ensure_parents(group, key, file);  // "obs/img" needs obs/
    h5::Handle ds = h5::check(
        H5Dcreate2(group, key.c_str(), file_type(a.dtype()), space, H5P_DEFAULT, dcpl, H5P_DEFAULT),
        H5Dclose, file, "cannot create dataset " + object + "/" + key);
    h5::check(H5Dwrite(ds, mem_type(a.dtype()), H5S_ALL, H5S_ALL, H5P_DEFAULT, a.bytes().data()),
              file, "cannot write " + object + "/" + key);
  }
};

DatasetWriter::DatasetWriter(const fs::path& path, const DatasetInfo& info,
                             const WriteOptions& options)
    : impl_(std::make_unique<Impl>()) {
  h5::quiet();
  if (options.deflate_level < 0 || options.deflate_level > 9)
    fail("deflate level {} out of range 0..9", options.deflate_level);
  if (options.deflate_level > 0 && H5Zfilter_avail(H5Z_FILTER_DEFLATE) <= 0)
    fail("this HDF5 library has no deflate (gzip) filter");
  if (!nlohmann::json::accept(info.env_args))
    fail("{}: env_args is not valid JSON: {}", path.string(), info.env_args);
  if (!nlohmann::json::accept(info.source))
    fail("{}: source is not valid JSON: {}", path.string(), info.source);
  impl_->file    = path.string();
  impl_->options = options;
  impl_->fid = h5::check(H5Fcreate(path.c_str(), H5F_ACC_TRUNC, H5P_DEFAULT, H5P_DEFAULT), H5Fclose,
                         impl_->file, "cannot create HDF5 file");
  impl_->data = h5::create_group(impl_->fid, "data", impl_->file);
  h5::write_attr_i64(impl_->data, "loom_format_version", kLoomFormatVersion, impl_->file);
  h5::write_attr_str(impl_->data, "task", info.task, impl_->file);
  h5::write_attr_str(impl_->data, "env_args", info.env_args, impl_->file);
  h5::write_attr_str(impl_->data, "source", info.source, impl_->file);
}

DatasetWriter::~DatasetWriter() = default;

const std::vector<std::string>& DatasetWriter::demos() const {
  return impl_->demos;
}

std::string DatasetWriter::add_demo(const Episode& episode) {
  Impl& m = *impl_;
  if (m.finished) fail("{}: add_demo after finish", m.file);
  const std::string name = demo_name(static_cast<std::int64_t>(m.demos.size()));
  episode.validate(name);
  if (m.demos.empty()) {
    for (const auto& [key, a] : episode.arrays) m.schema[key] = {a.dtype(), a.row_shape()};
  } else {
    for (const auto& [key, s] : m.schema)
      if (!episode.has(key))
        fail("{}: {} has no '{}' (demo_0 has it; every demo needs the same arrays)", m.file, name,
             key);
    for (const auto& [key, a] : episode.arrays) {
      const auto it = m.schema.find(key);
      if (it == m.schema.end())
        fail("{}: {} has an array '{}' that demo_0 does not have", m.file, name, key);
      a.expect(it->second.dtype, it->second.row_shape,
               fmt::format("{}: {}/{} (as in demo_0)", m.file, name, key));
    }
  }
  const std::string object = "/data/" + name;
  h5::Handle        group  = h5::create_group(m.data, name, m.file);
  h5::write_attr_i64(group, "num_samples", episode.num_samples(), m.file);
  h5::write_attr_i64(group, "seed", episode.seed, m.file);
  for (const auto& [key, a] : episode.arrays) m.write_array(group, object, key, a);
  m.demos.push_back(name);
  m.total += episode.num_samples();
  return name;
}

void DatasetWriter::add_subset(const std::string& name, const std::vector<std::string>& demos) {
  Impl& m = *impl_;
  if (!valid_subset_name(name))
    fail("{}: bad subset name '{}' (expected [A-Za-z0-9_]+)", m.file, name);
  if (h5::exists(m.fid, "mask/" + name)) fail("{}: subset '{}' added twice", m.file, name);
  for (const auto& d : demos)
    if (std::find(m.demos.begin(), m.demos.end(), d) == m.demos.end())
      fail("{}: subset '{}' names demo '{}', which has not been added", m.file, name, d);
  h5::write_strings(m.fid, "mask/" + name, demos, m.file);
}

void DatasetWriter::finish() {
  Impl& m = *impl_;
  if (m.finished) return;
  if (m.demos.empty()) fail("{}: a dataset needs at least one demo", m.file);
  h5::write_attr_i64(m.data, "total", m.total, m.file);
  h5::write_attr_i64(m.data, "num_demos", static_cast<std::int64_t>(m.demos.size()), m.file);
  m.data.reset();
  h5::check(H5Fflush(m.fid, H5F_SCOPE_GLOBAL), m.file, "cannot flush");
  h5::check(H5Fclose(m.fid.release()), m.file, "cannot close");
  m.finished = true;
}

void write_dataset(const fs::path& path, const DatasetInfo& info, const WriteOptions& options,
                   const std::function<void(DatasetWriter&)>& fill) {
  if (fs::is_directory(path))
    fail("{}: is a directory, expected a dataset file path (.h5)", path.string());
  remove_stale_temps_beside(path);  // what a killed earlier write of this file left
  write_atomically(path, [&](const fs::path& tmp) {
    DatasetWriter writer(tmp, info, options);
    fill(writer);
    writer.finish();
  });
}

void write_dataset(const fs::path& path, const Dataset& dataset, const WriteOptions& options) {
  write_dataset(path, dataset.info, options, [&](DatasetWriter& w) {
    for (const auto& e : dataset.episodes) w.add_demo(e);
    for (const auto& [name, demos] : dataset.subsets) w.add_subset(name, demos);
  });
}

// ---------------------------------------------------------------------------------------------
// Reader

struct DatasetReader::Impl {
  fs::path                 path;
  std::string              file;
  h5::Handle               fid, data;
  std::uint64_t            file_bytes = 0;  // bounds any one chunk a damaged index declares
  DatasetInfo              info;
  std::vector<std::string> demos;

  void require_demo(const std::string& demo) const {
    if (std::find(demos.begin(), demos.end(), demo) == demos.end())
      fail("{}: no demo '{}' (the file has demo_0 .. demo_{})", file, echo(demo), demos.size() - 1);
  }

  // The datasets under a demo group. Only hard links are followed, and each group once: a soft,
  // external or second hard link to a group (a cycle back to itself, in a hostile file) is an
  // error, not an endless walk.
  void walk(hid_t group, const std::string& prefix, std::vector<std::string>& out,
            std::vector<haddr_t>& groups_seen) const {
    for (const auto& name : h5::link_names(group, file, "/data/" + prefix)) {
      const std::string key = prefix.empty() ? name : prefix + "/" + name;
      H5L_info_t        link;
      h5::check(H5Lget_info(group, name.c_str(), &link, H5P_DEFAULT), file, "cannot inspect /data/" + key);
      if (link.type != H5L_TYPE_HARD)
        fail("{}: /data/{} is a {} link; loom datasets hold only groups and datasets (hard links)", file, echo(key),
             link.type == H5L_TYPE_SOFT ? "soft" : "external");
      if (h5::is_dataset(group, name)) {
        out.push_back(key);
      } else if (h5::is_group(group, name)) {
        if (std::find(groups_seen.begin(), groups_seen.end(), link.u.address) != groups_seen.end())
          fail("{}: /data/{} links to a group already seen (a link cycle or alias)", file, echo(key));
        groups_seen.push_back(link.u.address);
        h5::Handle sub = h5::open_group(group, name, file);
        walk(sub, key, out, groups_seen);
      }
    }
  }

  Array read_array(hid_t demo_group, const std::string& demo, const std::string& key,
                   std::int64_t rows) const {
    const std::string object = echo("/data/" + demo + "/" + key);
    if (!h5::is_dataset(demo_group, key)) fail("{}: dataset {} not found", file, object);
    h5::Handle        ds = h5::check(H5Dopen2(demo_group, key.c_str(), H5P_DEFAULT), H5Dclose, file,
                                     "cannot open " + object);
    h5::Handle        type(H5Dget_type(ds), H5Tclose);
    h5::Handle        space(H5Dget_space(ds), H5Sclose);
    const H5T_class_t cls  = H5Tget_class(type);
    const std::size_t size = H5Tget_size(type);
    DType             dtype;
    if (cls == H5T_FLOAT && size == 4) {
      dtype = DType::f32;
    } else if (cls == H5T_INTEGER && size == 1 && H5Tget_sign(type) == H5T_SGN_NONE) {
      dtype = DType::u8;
    } else if (cls == H5T_FLOAT || cls == H5T_INTEGER) {
      const char* kind = cls == H5T_FLOAT                    ? "float"
                         : H5Tget_sign(type) == H5T_SGN_NONE ? "uint"
                                                             : "int";
      fail("{}: {} has dtype {}{}, expected float32 or uint8", file, object, kind, size * 8);
    } else {
      fail("{}: {} has a non-numeric dtype (HDF5 type class {}), expected float32 or uint8", file,
           object, static_cast<int>(cls));
    }
    const int rank = H5Sget_simple_extent_ndims(space);
    if (rank < 1) fail("{}: {} is a scalar, expected [num_samples, ...]", file, object);
    std::vector<hsize_t> dims(static_cast<std::size_t>(rank));
    H5Sget_simple_extent_dims(space, dims.data(), nullptr);
    if (static_cast<std::int64_t>(dims[0]) != rows)
      fail("{}: {} has {} rows, but num_samples of /data/{} is {}", file, object, dims[0], demo,
           rows);
    // The size the array needs, checked before allocating: a hostile file can declare any dims.
    std::uint64_t bytes = dtype_size(dtype);
    for (const hsize_t d : dims)
      if (__builtin_mul_overflow(bytes, static_cast<std::uint64_t>(d), &bytes) || bytes > kMaxArrayBytes)
        fail("{}: {} has shape {}, more than the {} GB an array may hold", file, object, fmt::join(dims, " x "),
             kMaxArrayBytes >> 30);
    // Storage never written (a dataset created with dims but no data) reads as fill values: not a demo.
    const hsize_t stored = H5Dget_storage_size(ds);
    if (bytes > 0 && stored == 0)
      fail("{}: {} has shape {} but no data written (unallocated storage)", file, object, fmt::join(dims, " x "));
    if (!h5::storage_can_hold(bytes, stored))
      fail("{}: {} has shape {} ({} bytes) but stores only {} bytes (damaged file?)", file, object,
           fmt::join(dims, " x "), bytes, stored);
    Array a = [&] {
      try {
        return Array::zeros(dtype, std::vector<std::int64_t>(dims.begin(), dims.end()));
      } catch (const std::bad_alloc&) {
        fail("{}: {} needs {:.1f} GB, more than this machine could allocate", file, object,
             static_cast<double>(bytes) / 1e9);
      }
    }();
    if (a.size() > 0)
      h5::read_numeric_checked(ds, type, mem_type(dtype), dtype_size(dtype), a.bytes(), file_bytes, file, object);
    return a;
  }
};

DatasetReader::DatasetReader(std::unique_ptr<Impl> impl) : impl_(std::move(impl)) {}
DatasetReader::~DatasetReader()                                   = default;
DatasetReader::DatasetReader(DatasetReader&&) noexcept            = default;
DatasetReader& DatasetReader::operator=(DatasetReader&&) noexcept = default;

DatasetReader DatasetReader::open(const fs::path& path) {
  h5::quiet();
  auto m                  = std::make_unique<Impl>();
  m->path                 = path;
  m->file                 = path.string();
  const std::string& file = m->file;
  if (!fs::exists(path)) fail("{}: dataset file not found", file);
  if (fs::is_directory(path)) fail("{}: is a directory, expected a loom dataset file (.h5)", file);
  const htri_t is_h5 = H5Fis_hdf5(path.c_str());
  if (is_h5 == 0)
    fail("{}: not an HDF5 file (expected a loom dataset, e.g. from `loom import`)", file);
  m->file_bytes = fs::file_size(path);
  m->fid = h5::check(H5Fopen(path.c_str(), H5F_ACC_RDONLY, H5P_DEFAULT), H5Fclose, file,
                     "cannot open as HDF5 (truncated or corrupt file?)");
  if (!h5::exists(m->fid, "data") || !h5::is_group(m->fid, "data"))
    fail("{}: not a loom dataset: group /data is missing", file);
  m->data = h5::open_group(m->fid, "data", file);
  if (H5Aexists(m->data, "loom_format_version") <= 0)
    fail("{}: not a loom dataset: attribute 'loom_format_version' of /data is missing", file);

  DatasetInfo& info   = m->info;
  info.format_version = h5::read_attr_i64(m->data, "/data", "loom_format_version", file);
  if (info.format_version < 1 || info.format_version > kLoomFormatVersion)
    fail("{}: loom_format_version {} is not supported (this build reads 1..{})", file,
         info.format_version, kLoomFormatVersion);
  info.task      = h5::read_attr_str(m->data, "/data", "task", file);
  info.env_args  = h5::read_attr_str(m->data, "/data", "env_args", file);
  info.source    = h5::read_attr_str(m->data, "/data", "source", file);
  info.total     = h5::read_attr_i64(m->data, "/data", "total", file);
  info.num_demos = h5::read_attr_i64(m->data, "/data", "num_demos", file);

  std::vector<std::pair<std::int64_t, std::string>> found;
  for (const auto& name : h5::link_names(m->data, file, "/data"))
    if (const auto i = demo_index(name); i >= 0 && h5::is_group(m->data, name))
      found.emplace_back(i, name);
  std::sort(found.begin(), found.end());
  if (static_cast<std::int64_t>(found.size()) != info.num_demos)
    fail("{}: attribute num_demos of /data is {} but the file has {} demo_<i> groups", file,
         info.num_demos, found.size());
  for (std::size_t i = 0; i < found.size(); ++i) {
    if (found[i].first != static_cast<std::int64_t>(i))
      fail("{}: group /data/{} is missing", file, demo_name(i));
    m->demos.push_back(found[i].second);
  }
  return DatasetReader(std::move(m));
}

const fs::path& DatasetReader::path() const {
  return impl_->path;
}
const DatasetInfo& DatasetReader::info() const {
  return impl_->info;
}
const std::vector<std::string>& DatasetReader::demos() const {
  return impl_->demos;
}

std::vector<std::string> DatasetReader::subset_names() const {
  if (!h5::exists(impl_->fid, "mask")) return {};
  h5::Handle mask = h5::open_group(impl_->fid, "mask", impl_->file);
  return h5::link_names(mask, impl_->file, "/mask");
}

std::vector<std::string> DatasetReader::subset(const std::string& name) const {
  const Impl& m = *impl_;
  if (!valid_subset_name(name) || !h5::exists(m.fid, "mask/" + name))
    fail("{}: no subset '{}' (the file has: {})", m.file, name, fmt::join(subset_names(), ", "));
  auto demos = h5::read_strings(m.fid, "mask/" + name, m.file);
  for (const auto& d : demos)
    if (std::find(m.demos.begin(), m.demos.end(), d) == m.demos.end())
      fail("{}: /mask/{} names demo '{}', which is not in the file", m.file, name, echo(d));
  return demos;
}

DemoInfo DatasetReader::demo_info(const std::string& demo) const {
  const Impl& m = *impl_;
  m.require_demo(demo);
  h5::Handle        g      = h5::open_group(m.data, demo, m.file);
  const std::string object = "/data/" + demo;
  return {h5::read_attr_i64(g, object, "num_samples", m.file),
          h5::read_attr_i64(g, object, "seed", m.file)};
}

std::vector<std::string> DatasetReader::keys(const std::string& demo) const {
  const Impl& m = *impl_;
  m.require_demo(demo);
  h5::Handle               g = h5::open_group(m.data, demo, m.file);
  std::vector<std::string> out;
  H5O_info_t               self;
  h5::check(H5Oget_info2(g, &self, H5O_INFO_BASIC), m.file, "cannot inspect /data/" + demo);
  std::vector<haddr_t> groups_seen{self.addr};
  m.walk(g, demo, out, groups_seen);
  for (auto& k : out) k = k.substr(demo.size() + 1);
  return out;
}

Episode DatasetReader::read_demo(const std::string&              demo,
                                 const std::vector<std::string>& keys_wanted) const {
  const Impl&    m    = *impl_;
  const DemoInfo info = demo_info(demo);
  if (info.num_samples < 1)
    fail("{}: num_samples of /data/{} is {}, expected >= 1", m.file, demo, info.num_samples);
  h5::Handle g = h5::open_group(m.data, demo, m.file);
  Episode    e;
  e.seed = info.seed;
  for (const auto& key : keys_wanted.empty() ? keys(demo) : keys_wanted)
    e.arrays[key] = m.read_array(g, demo, key, info.num_samples);
  if (keys_wanted.empty() && !e.has("actions"))
    fail("{}: dataset /data/{}/actions not found", m.file, demo);
  return e;
}

Dataset DatasetReader::read(const std::vector<std::string>& demos,
                            const std::vector<std::string>& keys_wanted) const {
  Dataset d;
  d.info = impl_->info;
  for (const auto& name : subset_names()) d.subsets[name] = subset(name);
  for (const auto& demo : demos) {
    d.episodes.push_back(read_demo(demo, keys_wanted));
    d.names.push_back(demo);
  }
  return d;
}

Dataset DatasetReader::read_subset(const std::string&              name,
                                   const std::vector<std::string>& keys_wanted) const {
  return read(subset(name), keys_wanted);
}

Dataset DatasetReader::read_all(const std::vector<std::string>& keys_wanted) const {
  return read(demos(), keys_wanted);
}

}  // namespace loom::envs
