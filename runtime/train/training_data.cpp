#include "runtime/train/training_data.h"

#include "common/error.h"
#include "envs/dataset/hdf5_dataset.h"
#include "models/policy/obs_encoder.h"

namespace loom::runtime {

std::vector<std::string> training_inputs(const models::PolicyConfig& policy) {
  std::vector<std::string> in;
  for (const auto& f : models::obs_fields(policy)) in.push_back(f.name);
  in.push_back("action");
  return in;
}

PolicyNormalizers fit_normalizers(const TrainingData& data) {
  const auto fit = [&](const std::string& name) {
    const auto& v = data.fields.at(name);
    return models::FieldNormalizer::fit_limits(v.f32(name), static_cast<int>(v.row_elements()));
  };
  PolicyNormalizers n{{}, fit("action")};
  for (const auto& name : data.fields.names())
    if (name != "action" && data.fields.at(name).dtype == envs::DType::f32) n.inputs.emplace(name, fit(name));
  return n;
}

TrainingData training_data(const Task& task_in, const envs::Dataset& ds, const models::PolicyConfig& policy) {
  const Task   task = policy_task(task_in, policy);
  TrainingData d;
  d.fields       = dataset_fields(task, ds, training_inputs(policy));
  d.episode_ends = ds.episode_ends();
  return d;
}

TrainingData load_training_data(const Task& task_in, const std::filesystem::path& dataset,
                                const std::vector<std::string>& demos, const models::PolicyConfig& policy,
                                bool normalize_on_all) {
  const Task   task   = policy_task(task_in, policy);  // "state" from policy.state_input's arrays
  const auto   reader = envs::DatasetReader::open(dataset);
  const auto   inputs = training_inputs(policy);
  TrainingData data   = training_data(task, reader.read(demos, dataset_keys(task, inputs)), policy);
  // An image size the encoder was not built for: named here, where the file is known (the
  // feeder would only see a size).
  // The same for a vector field of another width (a particle grid of another K than the config's).
  for (const auto& f : models::obs_fields(policy)) {
    const auto& key = task.input(f.name).dataset.front().key;
    if (f.kind == models::ObsFieldSpec::Kind::vector) {
      const auto n = data.fields.at(f.name).row_elements();
      if (n != static_cast<std::size_t>(f.dim))
        fail("{}: policy input '{}' ('{}') has {} values per step but the config's policy.{} is {}", dataset.string(),
             f.name, key, n, f.name == "state" ? "obs_dim" : "agent_dim", f.dim);
      continue;
    }
    const auto& shape = data.fields.at(f.name).row_shape;
    if (shape.size() != 3 || shape[0] != shape[1] || shape[2] != 3)
      fail("{}: field '{}' must be [rows, S, S, 3] RGB images", dataset.string(), key);
    if (shape[0] != policy.image.image_size)
      fail("{}: field '{}' holds {}x{} images but the config's policy.image.image_size is {}", dataset.string(), key,
           shape[0], shape[1], policy.image.image_size);
  }
  if (normalize_on_all) {  // the vector inputs of every demo
    std::vector<std::string> vec;
    for (const auto& name : inputs)
      if (data.fields.at(name).dtype == envs::DType::f32) vec.push_back(name);
    TrainingData all;
    all.fields       = dataset_fields(task, reader.read(reader.demos(), dataset_keys(task, vec)), vec);
    data.normalizers = fit_normalizers(all);
  }
  return data;
}

}  // namespace loom::runtime
