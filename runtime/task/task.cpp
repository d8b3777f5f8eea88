#include "runtime/task/task.h"

#include <algorithm>
#include <map>

#include "common/error.h"
#include "envs/batch_env.h"
#include "envs/dataset/hdf5_dataset.h"

namespace loom::runtime {

Task pusht_task(const nlohmann::json& record);      // task_pusht.cpp
Task clothfold_task(const nlohmann::json& record);  // task_clothfold.cpp

namespace {

struct TaskEntry {
  const char* name;
  Task (*make)(const nlohmann::json& record);
};
constexpr TaskEntry kTasks[] = {{"pusht", pusht_task}, {"clothfold", clothfold_task}};

const TaskEntry& entry(const std::string& name) {
  for (const auto& t : kTasks)
    if (t.name == name) return t;
  std::string known;
  for (const auto& t : kTasks) known += (known.empty() ? "" : ", ") + std::string(t.name);
  fail("unknown task '{}' (known: {})", name, known);
}

const std::vector<Task>& registry() {
  static const std::vector<Task> tasks = [] {
    std::vector<Task> v;
    for (const auto& t : kTasks) v.push_back(t.make(nullptr));
    return v;
  }();
  return tasks;
}

std::int64_t slice_count(const FieldSlice& s, std::int64_t row, const std::string& task) {
  const std::int64_t n = s.count < 0 ? row - s.begin : s.count;
  if (s.begin < 0 || n < 1 || s.begin + n > row)
    fail("task {}: slice [{}, {}) of '{}' is outside its {} values per row", task, s.begin, s.begin + n, s.key, row);
  return n;
}

}  // namespace

std::pair<std::uint64_t, int> EvalProtocol::test_group(int k) const {
  if (seed_groups.empty()) return {test_seed0 + static_cast<std::uint64_t>(k), 0};
  LOOM_CHECK(episodes_per_group >= 1, "evaluation: episodes_per_group must be >= 1, got {}", episodes_per_group);
  const auto g = static_cast<std::size_t>(k / episodes_per_group);
  if (g >= seed_groups.size())
    fail("evaluation: {} test episodes but {} seeds x {} episodes per seed hold {}", test_episodes, seed_groups.size(),
         episodes_per_group, seed_groups.size() * static_cast<std::size_t>(episodes_per_group));
  return {seed_groups[g], k % episodes_per_group};
}

std::vector<std::uint64_t> EvalProtocol::seeds() const {
  std::vector<std::uint64_t> s;
  for (int i = 0; i < test_episodes; ++i) {
    const auto [seed, j] = test_group(i);
    s.push_back(envs::episode_seed(seed, static_cast<std::uint64_t>(j)));
  }
  for (int i = 0; i < train_episodes; ++i) s.push_back(train_seed0 + static_cast<std::uint64_t>(i));
  return s;
}

const PolicyInput& Task::input(const std::string& n) const {
  for (const auto& in : inputs)
    if (in.name == n) return in;
  std::string known;
  for (const auto& in : inputs) known += (known.empty() ? "" : ", ") + in.name;
  fail("task {} has no policy input '{}' (it has: {})", name, n, known);
}

bool Task::has_input(const std::string& n) const {
  return std::any_of(inputs.begin(), inputs.end(), [&](const PolicyInput& in) { return in.name == n; });
}

const Task& task(const std::string& name) {
  entry(name);  // the error listing the tasks
  for (const auto& t : registry())
    if (t.name == name) return t;
  fail("task {} is not in the registry", name);
}

Task task(const std::string& name, const nlohmann::json& record) { return entry(name).make(record); }

Task task_for_dataset(const std::string& name, const std::filesystem::path& dataset) {
  const Task& t = task(name);
  if (!t.record_of) return t;
  return task(name, t.record_of(envs::DatasetReader::open(dataset).info(), dataset.string()));
}

std::vector<std::string> task_names() {
  std::vector<std::string> n;
  for (const auto& t : kTasks) n.emplace_back(t.name);
  return n;
}

Task policy_task(const Task& t, const models::PolicyConfig& policy) {
  if (policy.state_input == "state") return t;
  if (!t.has_input(policy.state_input) || policy.state_input == "action") {
    std::string known;
    for (const auto& in : t.inputs)
      if (in.name != "action") known += (known.empty() ? "" : ", ") + in.name;
    fail("policy.state_input: task {} has no input '{}' (it has: {})", t.name, policy.state_input, known);
  }
  Task        out = t;
  const auto& src = t.input(policy.state_input);
  for (auto& in : out.inputs)
    if (in.name == "state") {
      in.dataset = src.dataset;
      in.env     = src.env;
    }
  return out;
}

std::vector<std::string> dataset_keys(const Task& t, const std::vector<std::string>& inputs) {
  std::vector<std::string> keys;
  for (const auto& name : inputs)
    for (const auto& s : t.input(name).dataset)
      if (std::find(keys.begin(), keys.end(), s.key) == keys.end()) keys.push_back(s.key);
  return keys;
}

std::vector<std::string> env_fields(const Task& t, const std::vector<std::string>& inputs) {
  std::vector<std::string> fields;
  for (const auto& name : inputs) {
    const auto& in = t.input(name);
    if (in.env.empty()) fail("task {}: policy input '{}' is not observed by its env", t.name, name);
    for (const auto& s : in.env)
      if (std::find(fields.begin(), fields.end(), s.key) == fields.end()) fields.push_back(s.key);
  }
  return fields;
}

FieldBatch dataset_fields(const Task& t, const envs::Dataset& ds, const std::vector<std::string>& inputs) {
  std::map<std::string, envs::Array> joined;  // each dataset array concatenated once, however many inputs slice it
  auto concat = [&](const std::string& key) -> const envs::Array& {
    auto it = joined.find(key);
    if (it == joined.end()) it = joined.emplace(key, ds.concat(key)).first;
    return it->second;
  };
  FieldBatch out;
  for (const auto& name : inputs) {
    const auto& in = t.input(name);
    if (in.dataset.empty()) fail("task {}: policy input '{}' has no dataset source", t.name, name);
    const auto& first = in.dataset.front();
    if (in.dataset.size() == 1 && first.begin == 0 && first.count < 0) {  // the whole array (images): no copy
      out.set(name, ds.concat(first.key));
      continue;
    }
    // A vector input: float32 slices of each row, concatenated.
    struct Part {
      const envs::Array* array;
      std::size_t        row, begin, count;
    };
    std::vector<Part> parts;
    std::size_t       width = 0;
    for (const auto& s : in.dataset) {
      const envs::Array& a = concat(s.key);
      if (a.dtype() != envs::DType::f32)
        fail("task {}: input '{}' slices '{}', which is {} (only float32 arrays are sliced)", t.name, name, s.key,
             envs::dtype_name(a.dtype()));
      if (a.rows() != concat(first.key).rows())
        fail("task {}: input '{}' joins '{}' ({} rows) and '{}' ({} rows)", t.name, name, first.key,
             concat(first.key).rows(), s.key, a.rows());
      const auto n = static_cast<std::size_t>(slice_count(s, static_cast<std::int64_t>(a.row_elements()), t.name));
      parts.push_back({&a, a.row_elements(), static_cast<std::size_t>(s.begin), n});
      width += n;
    }
    const auto         rows = static_cast<std::size_t>(concat(first.key).rows());
    std::vector<float> v(rows * width);
    std::size_t        at = 0;
    for (const Part& p : parts) {
      const auto src = p.array->f32();
      for (std::size_t r = 0; r < rows; ++r)
        std::copy_n(src.begin() + static_cast<std::ptrdiff_t>(r * p.row + p.begin), p.count,
                    v.begin() + static_cast<std::ptrdiff_t>(r * width + at));
      at += p.count;
    }
    out.set(name, envs::Array::f32({static_cast<std::int64_t>(rows), static_cast<std::int64_t>(width)}, std::move(v)));
  }
  return out;
}

}  // namespace loom::runtime
