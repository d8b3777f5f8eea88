#include "graph/param_store.h"

#include <cstdlib>
#include <cstring>

#include "common/rng.h"

namespace loom::graph {

AlignedBuffer::AlignedBuffer(std::int64_t floats) : size_(floats) {
  const std::size_t bytes = (static_cast<std::size_t>(floats) * 4 + 63) / 64 * 64;
  if (bytes == 0) return;
  void* p = std::aligned_alloc(64, bytes);
  if (p == nullptr) fail("out of memory allocating {} bytes", bytes);
  std::memset(p, 0, bytes);  // touch every page now, not during the first run
  data_.reset(static_cast<float*>(p));
}

void AlignedBuffer::Free::operator()(float* p) const { std::free(p); }

ParamStore::Entry& ParamStore::add(const std::string& name, const Shape& shape) {
  if (auto it = index_.find(name); it != index_.end()) {
    Entry& e = entries_[it->second];
    if (!(e.shape == shape)) fail("parameter '{}' exists with shape {}, requested {}", name, e.shape.str(), shape.str());
    return e;
  }
  index_.emplace(name, entries_.size());
  entries_.push_back({name, shape, AlignedBuffer(shape.numel())});
  return entries_.back();
}

ParamStore::Entry& ParamStore::at(const std::string& name) {
  auto it = index_.find(name);
  if (it == index_.end()) fail("no parameter named '{}'", name);
  return entries_[it->second];
}

const ParamStore::Entry& ParamStore::at(const std::string& name) const {
  auto it = index_.find(name);
  if (it == index_.end()) fail("no parameter named '{}'", name);
  return entries_[it->second];
}

std::int64_t ParamStore::numel() const {
  std::int64_t n = 0;
  for (const Entry& e : entries_) n += e.shape.numel();
  return n;
}

void ParamStore::init_from(const Graph& g, std::uint64_t seed) {
  const Rng root(seed);
  for (int i = 0; i < g.size(); ++i) {
    const Node& node = g.node(i);
    if (!node.is_param() || contains(node.name)) continue;
    Entry& e   = add(node.name, node.shape);
    Rng    rng = root.split("init/" + node.name);
    float* v   = e.value.data();
    for (std::int64_t k = 0; k < e.value.size(); ++k) {
      switch (node.init.kind) {
        case ParamInit::Kind::constant: v[k] = node.init.a; break;
        case ParamInit::Kind::uniform: v[k] = rng.uniform(-node.init.a, node.init.a); break;
        case ParamInit::Kind::normal: v[k] = node.init.a * rng.normal(); break;
      }
    }
  }
}

}  // namespace loom::graph
