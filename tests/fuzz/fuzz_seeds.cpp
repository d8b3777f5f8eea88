// loom_fuzz_seeds OUT_DIR: the seed corpora (OUT_DIR/<target>/) and dictionaries
// (OUT_DIR/<target>.dict) of the fuzz targets, made by loom's own writers (write_safetensors,
// save_checkpoint, write_dataset, the embedded config presets) so every seed is an input loom
// itself produces; Zarr stores (loom only reads them) are written as Diffusion Policy writes them.
// Run by tools/fuzz.sh; deterministic.
#include <blosc.h>
#include <fmt/format.h>
#include <nlohmann/json.hpp>

#include <cstdio>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <set>
#include <string>
#include <vector>

#include "common/config.h"
#include "common/presets.h"
#include "envs/cloth/cloth_config.h"
#include "envs/dataset/hdf5_dataset.h"
#include "envs/pusht/numpy_random.h"
#include "graph/checkpoint.h"
#include "graph/safetensors.h"
#include "runtime/data/normalizers.h"
#include "runtime/train/run_config.h"
#include "tests/fuzz/fuzz_checkpoint_model.h"
#include "tests/zarr_writer.h"

namespace {

namespace fs = std::filesystem;
using namespace loom;
using Json = nlohmann::json;

void write_bytes(const fs::path& p, const std::string& bytes) {
  fs::create_directories(p.parent_path());
  std::ofstream(p, std::ios::binary) << bytes;
}

// libFuzzer's dictionary format: one quoted token a line, '"', '\' and non-printables escaped.
void write_dict(const fs::path& p, const std::set<std::string>& tokens) {
  std::string out;
  for (const auto& t : tokens) {
    out += '"';
    for (const unsigned char c : t) {
      if (c == '"' || c == '\\') out += fmt::format("\\{}", static_cast<char>(c));
      else if (c < 0x20 || c >= 0x7f) out += fmt::format("\\x{:02X}", c);
      else out += static_cast<char>(c);
    }
    out += "\"\n";
  }
  write_bytes(p, out);
}

// Every key and string value of a config's JSON (its defaults written out in full).
void collect_tokens(const Json& j, std::set<std::string>& out) {
  if (j.is_object())
    for (const auto& [k, v] : j.items()) {
      out.insert("\"" + k + "\"");
      collect_tokens(v, out);
    }
  else if (j.is_array())
    for (const auto& v : j) collect_tokens(v, out);
  else if (j.is_string())
    out.insert(j.dump());
}

std::vector<float> ramp(std::size_t n, float start, float step) {
  std::vector<float> v(n);
  for (std::size_t i = 0; i < n; ++i) v[i] = start + step * static_cast<float>(i);
  return v;
}

void safetensors_seeds(const fs::path& dir) {
  const auto a = ramp(6, -1.0f, 0.5f), c = ramp(1, 3.0f, 0.0f);
  graph::write_safetensors(dir / "two_tensors.safetensors",
                           {{"a", graph::Shape({2, 3}), a}, {"c", graph::Shape{}, c}}, {{"note", "fuzz seed"}});
  graph::write_safetensors(dir / "empty_tensor.safetensors", {{"e", graph::Shape({0, 4}), {}}}, {});
}

// A checkpoint as `loom train` writes it: the config metadata holds the run's policy, train and
// normalizer sections (the PushT state U-Net preset).
void checkpoint_seeds(const fs::path& dir) {
  const auto                 preset = config::load_json("pusht/state_unet_cpu");
  runtime::TrainRunConfig    run;
  config::read_into(preset, run, "preset pusht/state_unet_cpu:");
  runtime::PolicyNormalizers norm;
  norm.action          = models::FieldNormalizer::affine(run.policy.action_dim, 1.0f / 256.0f, -1.0f);
  norm.inputs["state"] = models::FieldNormalizer::affine(20, 0.01f, 0.0f);
  const Json config = {{"task", "pusht"},    {"policy", run.policy.to_json()}, {"train", run.train.to_json()},
                       {"normalizer", norm.to_json()}, {"windows", 10}, {"episodes", 2}, {"parameters", 9}};
  fuzz::CheckpointModel model;
  float                 x = 0.25f;
  for (auto& e : model.params)
    for (std::int64_t i = 0; i < e.value.size(); ++i) e.value.data()[i] = (x += 0.5f);
  graph::Checkpoint ck = model.checkpoint();
  ck.step              = 42;
  ck.config            = config.dump();
  graph::save_checkpoint(dir / "with_ema.safetensors", ck);
  ck.ema = nullptr;  // a run without EMA: eval reads the raw weights, resume rejects this model
  graph::save_checkpoint(dir / "without_ema.safetensors", ck);
}

void config_seeds(const fs::path& dir) {
  int n = 0;
  for (const auto& [name, text] : config::embedded_configs()) {
    std::string file = name;
    for (char& ch : file)
      if (ch == '/') ch = '_';
    write_bytes(dir / (file + ".json"), std::string(text));
    ++n;
  }
  // a file and --set assignments (after the NUL, one per NUL-separated part)
  write_bytes(dir / "state_unet_cpu_with_sets.json",
              std::string(config::embedded_configs().at("pusht/state_unet_cpu")) +
                  std::string("\0train.steps=3\0policy.horizon=8", 31));
  write_bytes(dir / "clothfold_cpu_with_sets.json", std::string(config::embedded_configs().at("clothfold/cpu")) +
                                                        std::string("\0env.physics.bend_k=0.2", 23));
  if (n == 0) throw Error("fuzz_seeds: no embedded config presets");
}

// Two PushT-like demos with the arrays the state policy reads (actions, obs/state, obs/keypoint)
// and robomimic-style subsets.
envs::Dataset tiny_dataset() {
  envs::Dataset ds;
  ds.info.task     = "pusht";
  ds.info.env_args = R"({"legacy": true})";
  for (int d = 0; d < 2; ++d) {
    const std::int64_t L = 5 - d;
    envs::Episode      ep;
    ep.seed                      = d;
    ep.arrays["actions"]         = envs::Array::f32({L, 2}, ramp(static_cast<std::size_t>(L * 2), 100.0f * d, 3.0f));
    ep.arrays["obs/state"]       = envs::Array::f32({L, 5}, ramp(static_cast<std::size_t>(L * 5), 50.0f, 1.5f));
    ep.arrays["obs/keypoint"]    = envs::Array::f32({L, 9, 2}, ramp(static_cast<std::size_t>(L * 18), 10.0f, 0.75f));
    ds.names.push_back("demo_" + std::to_string(d));
    ds.episodes.push_back(std::move(ep));
  }
  ds.subsets["train"] = {"demo_0"};
  ds.subsets["valid"] = {"demo_1"};
  return ds;
}

void hdf5_seeds(const fs::path& dir) {
  const auto ds = tiny_dataset();
  envs::write_dataset(dir / "deflate.h5", ds, {.deflate_level = 4, .shuffle = true});
  envs::write_dataset(dir / "stored.h5", ds, {.deflate_level = 0, .shuffle = false});
}

// One Zarr v2 array as Diffusion Policy writes it (Blosc, first-axis chunks, the last padded).
void add_zarr_array(std::vector<std::pair<std::string, std::string>>& files, const std::string& path,
                    const std::string& dtype, std::vector<std::int64_t> shape, std::int64_t chunk_rows,
                    const void* data, const char* cname) {
  for (auto& [name, bytes] : test::zarr_array_files(dtype, std::move(shape), chunk_rows, data, cname))
    files.emplace_back(path + "/" + name, std::move(bytes));
}

// The zarr target's archive: path '\0' u32-le length bytes, per file.
std::string archive(const std::vector<std::pair<std::string, std::string>>& files) {
  std::string out;
  for (const auto& [path, body] : files) {
    out += path;
    out += '\0';
    const auto len = static_cast<std::uint32_t>(body.size());
    out.append(reinterpret_cast<const char*>(&len), 4);
    out += body;
  }
  return out;
}

// A replay buffer of 9 steps in episodes [0,3) [3,5) [5,9), chunks of 4 rows (as the import test's).
void zarr_seeds(const fs::path& dir) {
  const auto                      action = ramp(18, 10.0f, 1.0f), state = ramp(45, -3.0f, 0.25f);
  std::vector<float>              img(9 * 12);
  for (std::size_t i = 0; i < img.size(); ++i) img[i] = static_cast<float>((i * 37) % 256);
  const std::vector<std::int64_t> ends = {3, 5, 9};
  for (const char* cname : {"zstd", "lz4"}) {
    std::vector<std::pair<std::string, std::string>> files = {
        {".zgroup", R"({"zarr_format": 2})"}, {"data/.zgroup", R"({"zarr_format": 2})"},
        {"meta/.zgroup", R"({"zarr_format": 2})"}};
    add_zarr_array(files, "data/action", "<f4", {9, 2}, 4, action.data(), cname);
    add_zarr_array(files, "data/state", "<f4", {9, 5}, 4, state.data(), cname);
    add_zarr_array(files, "data/img", "<f4", {9, 2, 2, 3}, 4, img.data(), cname);
    add_zarr_array(files, "meta/episode_ends", "<i8", {3}, 3, ends.data(), cname);
    write_bytes(dir / fmt::format("pusht_{}.zarchive", cname), archive(files));
  }
}

// Rows as the commands' own random policies draw them: PushT targets uniform in [0, 512) from
// numpy's RandomState (`loom env pusht --policy random`), ClothFold's 8 values in [-1, 1).
void actions_csv_seeds(const fs::path& dir) {
  envs::pusht::NumpyRandomState rs(0);
  std::string                   pusht = "action_x,action_y\n";
  for (int t = 0; t < 6; ++t) pusht += fmt::format("{},{}\n", rs.uniform(0.0, 512.0), rs.uniform(0.0, 512.0));
  write_bytes(dir / "pusht.csv", pusht);
  std::string cloth = "dx0,dy0,dz0,grip0,dx1,dy1,dz1,grip1\n";
  for (int t = 0; t < 4; ++t) {
    for (int k = 0; k < 8; ++k) cloth += fmt::format("{}{:.6g}", k ? "," : "", rs.uniform(-1.0, 1.0));
    cloth += "\r\n";
  }
  write_bytes(dir / "clothfold.csv", cloth);
}

void dictionaries(const fs::path& out) {
  const std::set<std::string> json = {"{", "}", "[", "]", ":", ",", "\"", "true", "false", "null", "-", "0", "1e999",
                                      "-0", "0.5", "\\u0000", "\\\"", "2147483648", "9223372036854775808"};
  std::set<std::string> config = json;
  collect_tokens(config::to_json(runtime::TrainRunConfig{}), config);
  collect_tokens(config::to_json(envs::cloth::ClothRunConfig{}), config);
  for (const char* set : {"train.steps=", "policy.", "env.", "expert.", "[0]"}) config.insert(set);
  config.insert(std::string(1, '\0'));
  write_dict(out / "config.dict", config);

  std::set<std::string> st = json;
  for (const char* t : {"\"dtype\"", "\"shape\"", "\"data_offsets\"", "\"__metadata__\"", "\"F32\"", "\"F16\"",
                        "\"F64\"", "\"I64\"", "\"U8\"", "\"BF16\"", "\"format\"", "\"loom-checkpoint-v1\"", "\"step\"",
                        "\"config\"", "\"optimizer_steps\"", "\"ema_updates\"", "optimizer.exp_avg.",
                        "optimizer.exp_avg_sq.", "ema.", "\"policy\"", "\"train\"", "\"normalizer\"", "\"action\"",
                        "\"scale\"", "\"offset\"", "\"input_min\"", "\"input_max\""})
    st.insert(t);
  write_dict(out / "safetensors.dict", st);
  write_dict(out / "checkpoint.dict", st);

  std::set<std::string> zarr = json;
  for (const char* t : {"\"chunks\"", "\"compressor\"", "\"blosc\"", "\"id\"", "\"cname\"", "\"zstd\"", "\"lz4\"",
                        "\"blosclz\"", "\"zlib\"", "\"clevel\"", "\"shuffle\"", "\"blocksize\"", "\"dtype\"",
                        "\"<f4\"", "\"<i8\"", "\"|u1\"", "\"<f8\"", "\"fill_value\"", "\"filters\"", "\"order\"",
                        "\"C\"", "\"F\"", "\"zarr_format\"", ".zarray", ".zgroup", "data/", "meta/episode_ends",
                        "data/action", "data/state", "data/img", ".0", "0.0"})
    zarr.insert(t);
  write_dict(out / "zarr.dict", zarr);

  write_dict(out / "actions_csv.dict", {",", "\n", "\r\n", " ", "\t", "action_x,action_y", "x,y", "nan", "inf",
                                        "-inf", "1e308", "1e39", "3.4028235e38", "0x1p-1074", "-0", ".", "e", "E-",
                                        "1000000", "1000000.0000001"});
  write_dict(out / "hdf5_dataset.dict",
             {"\x89HDF\r\n\x1a\n", "data", "mask", "demo_0", "demo_1", "actions", "obs", "state", "keypoint",
              "loom_format_version", "num_samples", "num_demos", "total", "task", "env_args", "source", "seed",
              "train", "valid", "pusht"});
}

}  // namespace

int main(int argc, char** argv) {
  if (argc != 2) {
    std::fprintf(stderr, "usage: loom_fuzz_seeds OUT_DIR\n");
    return 2;
  }
  try {
    const fs::path out = argv[1];
    struct Target {
      const char* name;
      void (*make)(const fs::path&);
    };
    for (const Target& t : {Target{"safetensors", safetensors_seeds}, Target{"checkpoint", checkpoint_seeds},
                            Target{"config", config_seeds}, Target{"hdf5_dataset", hdf5_seeds},
                            Target{"zarr", zarr_seeds}, Target{"actions_csv", actions_csv_seeds}}) {
      const fs::path dir = out / t.name;
      fs::remove_all(dir);
      fs::create_directories(dir);
      t.make(dir);
    }
    // checkpoints are safetensors files with more in them: seeds for the plain reader too
    for (const auto& f : fs::directory_iterator(out / "checkpoint"))
      fs::copy_file(f.path(), out / "safetensors" / ("checkpoint_" + f.path().filename().string()));
    dictionaries(out);
  } catch (const std::exception& e) {
    std::fprintf(stderr, "loom_fuzz_seeds: %s\n", e.what());
    return 1;
  }
  return 0;
}
