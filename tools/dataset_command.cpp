// `loom dataset FILE [--subset NAME] [--read]`: what a loom dataset holds (attributes, subsets,
// arrays of demo_0 with dtypes and shapes) as JSON; --read loads every array of the subset (or of
// all demos) and reports how long that took, a check that the whole file decodes.
#include <chrono>
#include <cstdio>
#include <nlohmann/json.hpp>

#include "common/config.h"
#include "common/error.h"
#include "envs/dataset/hdf5_dataset.h"
#include "tools/command.h"

namespace loom::tools {

namespace {

struct DatasetOptions {
  std::string file;
  std::string subset;
  bool        read = false;
};

// An attribute holding JSON, parsed with loom's limits (a hostile file's 100k-deep value would
// overflow the stack when printed); anything else is shown as the text it is.
nlohmann::json json_or_text(const std::string& text, const std::string& what) {
  try {
    return config::parse(text, what);
  } catch (const Error&) {
    return text;
  }
}

void run_dataset(const DatasetOptions& o) {
  const auto     reader = envs::DatasetReader::open(o.file);
  const auto&    info   = reader.info();
  nlohmann::json j      = {{"file", o.file},
                           {"format_version", info.format_version},
                           {"task", info.task},
                           {"num_demos", info.num_demos},
                           {"total", info.total},
                           {"env_args", json_or_text(info.env_args, o.file + ": env_args")},
                           {"source", json_or_text(info.source, o.file + ": source")}};
  j["subsets"]          = nlohmann::json::object();
  for (const auto& name : reader.subset_names()) j["subsets"][name] = reader.subset(name).size();
  const envs::Episode first = reader.read_demo(reader.demos().front());
  for (const auto& [key, array] : first.arrays)
    j["arrays"][key] = {{"dtype", envs::dtype_name(array.dtype())},
                        {"row_shape", array.row_shape()}};

  if (o.read) {
    const auto   start   = std::chrono::steady_clock::now();
    const auto   dataset = o.subset.empty() ? reader.read_all() : reader.read_subset(o.subset);
    const double seconds =
        std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
    std::size_t bytes = 0;
    for (const auto& e : dataset.episodes)
      for (const auto& [key, array] : e.arrays) bytes += array.bytes().size();
    j["read"] = {{"subset", o.subset.empty() ? "(all)" : o.subset},
                 {"demos", dataset.episodes.size()},
                 {"samples", dataset.total_samples()},
                 {"bytes", bytes},
                 {"seconds", seconds}};
  }
  std::printf("%s\n", j.dump(2).c_str());
}

}  // namespace

RunFn add_dataset_command(CLI::App& root) {
  auto  opts = std::make_shared<DatasetOptions>();
  auto* cmd  = root.add_subcommand("dataset",
                                   "Describe a loom HDF5 dataset (JSON); --read loads and times it");
  cmd->add_option("file", opts->file, "Dataset file (.h5)")->required();
  cmd->add_option("--subset", opts->subset, "With --read: only this /mask subset");
  cmd->add_flag("--read", opts->read, "Read every array (of the subset) and report the time taken");
  return [opts] { run_dataset(*opts); };
}

}  // namespace loom::tools
