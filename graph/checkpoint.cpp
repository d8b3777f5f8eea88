#include "graph/checkpoint.h"

#include <charconv>
#include <cstring>
#include <set>

#include "graph/safetensors.h"

namespace loom::graph {

namespace {

constexpr const char* kFormat = "loom-checkpoint-v1";

std::span<const float> values(const ParamStore::Entry& e) {
  return {e.value.data(), static_cast<std::size_t>(e.value.size())};
}

// (file name, destination entry) for everything the checkpoint holds
std::vector<std::pair<std::string, ParamStore::Entry*>> layout(const Checkpoint& ck) {
  std::vector<std::pair<std::string, ParamStore::Entry*>> out;
  for (ParamStore::Entry& e : *ck.params) out.emplace_back(e.name, &e);
  if (ck.opt) {
    for (ParamStore::Entry& e : ck.opt->exp_avg()) out.emplace_back("optimizer.exp_avg." + e.name, &e);
    for (ParamStore::Entry& e : ck.opt->exp_avg_sq()) out.emplace_back("optimizer.exp_avg_sq." + e.name, &e);
  }
  if (ck.ema)
    for (ParamStore::Entry& e : ck.ema->weights()) out.emplace_back("ema." + e.name, &e);
  return out;
}

}  // namespace

std::int64_t checkpoint_counter(const std::string& file, const std::map<std::string, std::string>& md,
                                const std::string& key) {
  auto it = md.find(key);
  if (it == md.end()) fail("{}: checkpoint metadata lacks '{}'", file, key);
  const std::string& text = it->second;
  std::int64_t       v    = 0;
  const auto [end, ec]    = std::from_chars(text.data(), text.data() + text.size(), v);
  if (text.empty() || text[0] == '-' || ec != std::errc() || end != text.data() + text.size())
    fail("{}: checkpoint metadata '{}' = '{}' is not a non-negative integer", file, key, echo(text));
  return v;
}

void save_checkpoint(const std::filesystem::path& path, const Checkpoint& ck) {
  LOOM_CHECK(ck.params != nullptr, "save_checkpoint without parameters");
  std::vector<SafeTensor> tensors;
  for (const auto& [name, e] : layout(ck)) tensors.push_back({name, e->shape, values(*e)});
  std::map<std::string, std::string> md{{"format", kFormat}, {"step", std::to_string(ck.step)}, {"config", ck.config}};
  if (ck.opt) md["optimizer_steps"] = std::to_string(ck.opt->steps());
  if (ck.ema) md["ema_updates"] = std::to_string(ck.ema->updates());
  write_safetensors(path, tensors, md);
}

void load_checkpoint(const std::filesystem::path& path, Checkpoint& ck) {
  LOOM_CHECK(ck.params != nullptr, "load_checkpoint without parameters");
  const std::string     file = path.string();
  const SafetensorsFile f    = read_safetensors(path);
  auto                  fmt  = f.metadata.find("format");
  if (fmt == f.metadata.end() || fmt->second != kFormat)
    fail("{}: not a loom checkpoint (metadata format is '{}', expected '{}')", file,
         fmt == f.metadata.end() ? "" : echo(fmt->second), kFormat);

  // validate everything first, then copy: a bad file leaves the stores untouched
  const auto            want = layout(ck);
  std::set<std::string> wanted;
  for (const auto& [name, e] : want) {
    wanted.insert(name);
    const SafeTensor* t = f.find(name);
    if (t == nullptr) fail("{}: checkpoint lacks tensor '{}' {}", file, name, e->shape.str());
    if (!(t->shape == e->shape)) fail("{}: tensor '{}' has shape {}, the model expects {}", file, name, t->shape.str(), e->shape.str());
  }
  for (const SafeTensor& t : f.tensors)
    if (!wanted.count(t.name)) fail("{}: unexpected tensor '{}' {} (a different model or optimizer?)", file, echo(t.name), t.shape.str());
  const std::int64_t step   = checkpoint_counter(file, f.metadata, "step");
  const std::int64_t osteps = ck.opt ? checkpoint_counter(file, f.metadata, "optimizer_steps") : 0;
  const std::int64_t eupd   = ck.ema ? checkpoint_counter(file, f.metadata, "ema_updates") : 0;

  for (const auto& [name, e] : want) {
    const SafeTensor* t = f.find(name);
    std::memcpy(e->value.data(), t->data.data(), t->data.size() * 4);
  }
  ck.step   = step;
  ck.config = f.metadata.count("config") ? f.metadata.at("config") : "{}";
  if (ck.opt) ck.opt->set_steps(osteps);
  if (ck.ema) ck.ema->set_updates(eupd);
}

}  // namespace loom::graph
