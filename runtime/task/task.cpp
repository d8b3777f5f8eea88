#include "runtime/task/task.h"

#include <algorithm>

#include "common/error.h"

namespace loom::runtime {

Task pusht_task();  // task_pusht.cpp

namespace {

const std::vector<Task>& registry() {
  static const std::vector<Task> tasks = {pusht_task()};
  return tasks;
}

std::int64_t slice_count(const FieldSlice& s, std::int64_t row, const std::string& task) {
  const std::int64_t n = s.count < 0 ? row - s.begin : s.count;
  if (s.begin < 0 || n < 1 || s.begin + n > row)
    fail("task {}: slice [{}, {}) of '{}' is outside its {} values per row", task, s.begin, s.begin + n, s.key, row);
  return n;
}

}  // namespace

std::vector<std::uint64_t> EvalProtocol::seeds() const {
  std::vector<std::uint64_t> s;
  for (int i = 0; i < test_episodes; ++i) s.push_back(test_seed0 + static_cast<std::uint64_t>(i));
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
  for (const auto& t : registry())
    if (t.name == name) return t;
  std::string known;
  for (const auto& t : registry()) known += (known.empty() ? "" : ", ") + t.name;
  fail("unknown task '{}' (known: {})", name, known);
}

std::vector<std::string> task_names() {
  std::vector<std::string> n;
  for (const auto& t : registry()) n.push_back(t.name);
  return n;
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
  FieldBatch out;
  for (const auto& name : inputs) {
    const auto& in = t.input(name);
    if (in.dataset.empty()) fail("task {}: policy input '{}' has no dataset source", t.name, name);
    std::vector<envs::Array> parts;
    for (const auto& s : in.dataset) parts.push_back(ds.concat(s.key));
    const auto& first = in.dataset.front();
    if (in.dataset.size() == 1 && first.begin == 0 && first.count < 0) {  // the whole array (images)
      out.set(name, std::move(parts.front()));
      continue;
    }
    // A vector input: float32 slices of each row, concatenated.
    std::int64_t width = 0;
    for (std::size_t k = 0; k < parts.size(); ++k) {
      if (parts[k].dtype() != envs::DType::f32)
        fail("task {}: input '{}' slices '{}', which is {} (only float32 arrays are sliced)", t.name, name,
             in.dataset[k].key, envs::dtype_name(parts[k].dtype()));
      width += slice_count(in.dataset[k], static_cast<std::int64_t>(parts[k].row_elements()), t.name);
    }
    const auto rows = static_cast<std::size_t>(parts.front().rows());
    for (std::size_t k = 1; k < parts.size(); ++k)
      if (parts[k].rows() != parts.front().rows())
        fail("task {}: input '{}' joins '{}' ({} rows) and '{}' ({} rows)", t.name, name, in.dataset[0].key,
             parts.front().rows(), in.dataset[k].key, parts[k].rows());
    std::vector<float> v(rows * static_cast<std::size_t>(width));
    std::size_t        at = 0;
    for (std::size_t k = 0; k < parts.size(); ++k) {
      const auto& s   = in.dataset[k];
      const auto  row = parts[k].row_elements();
      const auto  n   = static_cast<std::size_t>(slice_count(s, static_cast<std::int64_t>(row), t.name));
      const auto  src = parts[k].f32();
      for (std::size_t r = 0; r < rows; ++r)
        std::copy_n(src.begin() + static_cast<std::ptrdiff_t>(r * row + static_cast<std::size_t>(s.begin)), n,
                    v.begin() + static_cast<std::ptrdiff_t>(r * static_cast<std::size_t>(width) + at));
      at += n;
    }
    out.set(name, envs::Array::f32({static_cast<std::int64_t>(rows), width}, std::move(v)));
  }
  return out;
}

}  // namespace loom::runtime
