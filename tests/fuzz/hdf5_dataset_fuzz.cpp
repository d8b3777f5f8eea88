// loom's HDF5 dataset files (envs/dataset/hdf5_dataset.h) as `loom train --dataset` reads them:
// open (format, attributes, the demo and key walk), every named subset, every demo's every array
// (read_all), then the PushT state policy's training data through the task adapter (shapes,
// slices, normalizers fitted on all demos).
#include <cstdint>

#include "envs/dataset/hdf5_dataset.h"
#include "models/policy/diffusion_policy.h"
#include "runtime/task/task.h"
#include "runtime/train/training_data.h"
#include "tests/fuzz/fuzz_util.h"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  using namespace loom;
  static const models::PolicyConfig policy = models::policy_preset("cpu", "state");
  const fuzz::ScratchDir            dir;
  const auto                        path = dir.write("in.h5", fuzz::as_text(data, size));
  fuzz::expect_loom_errors_only([&] {
    const auto reader = envs::DatasetReader::open(path);
    for (const auto& name : reader.subset_names()) (void)reader.subset(name);
    for (const auto& demo : reader.demos()) (void)reader.demo_info(demo);
    (void)reader.read_all();
    (void)runtime::load_training_data(runtime::task("pusht"), path, reader.demos(), policy);
  });
  return 0;
}
