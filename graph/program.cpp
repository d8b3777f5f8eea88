#include "graph/program.h"

#include <algorithm>

namespace loom::graph {

Program::Program(Graph& g, const std::vector<Tensor>& outputs, ParamStore& params, const CompileOptions& opt)
    : g_(g), workers_(opt.workers) {
  LOOM_CHECK(opt.workers >= 1, "CompileOptions::workers must be >= 1, got {}", opt.workers);
  const int n = g.size();

  // keep what the outputs depend on (inputs always precede their consumers)
  std::vector<bool> live(static_cast<std::size_t>(n), false);
  output_.assign(static_cast<std::size_t>(n), false);
  for (int i = 0; i < n; ++i)
    if (g.node(i).flags & kOutput) output_[static_cast<std::size_t>(i)] = live[static_cast<std::size_t>(i)] = true;
  for (const Tensor& t : outputs) {
    LOOM_CHECK(t.valid() && &t.graph() == &g, "Program: output of another graph");
    output_[static_cast<std::size_t>(t.id())] = live[static_cast<std::size_t>(t.id())] = true;
  }
  for (int i = n - 1; i >= 0; --i)
    if (live[static_cast<std::size_t>(i)])
      for (int in : g.node(i).inputs) live[static_cast<std::size_t>(in)] = true;

  plan_  = plan_memory(g, live, output_, workers_);
  arena_ = AlignedBuffer(plan_.arena_floats);

  data_.assign(static_cast<std::size_t>(n), nullptr);
  for (int i = 0; i < n; ++i) {
    if (!live[static_cast<std::size_t>(i)]) continue;
    const Node& node = g.node(i);
    if (node.is_param()) {
      if (!params.contains(node.name)) fail("program needs parameter '{}' {}, which the store lacks", node.name, node.shape.str());
      ParamStore::Entry& e = params.at(node.name);
      if (!(e.shape == node.shape))
        fail("parameter '{}' has shape {} in the store, the graph wants {}", node.name, e.shape.str(), node.shape.str());
      data_[static_cast<std::size_t>(i)] = e.value.data();
    } else if (plan_.alias_root[static_cast<std::size_t>(i)] != i) {
      data_[static_cast<std::size_t>(i)] = data_[static_cast<std::size_t>(plan_.alias_root[static_cast<std::size_t>(i)])];
    } else {
      data_[static_cast<std::size_t>(i)] = arena_.data() + plan_.offset[static_cast<std::size_t>(i)];
    }
  }

  std::vector<std::int64_t> cache_offset(static_cast<std::size_t>(n), -1);
  std::int64_t              cache_floats = 0;
  for (int i = 0; opt.frozen_params && i < n; ++i) {
    const Node& node = g.node(i);
    if (!live[static_cast<std::size_t>(i)] || node.is_leaf() || node.op->cache == nullptr) continue;
    const std::int64_t f = node.op->cache(g, node);
    if (f <= 0) continue;
    cache_offset[static_cast<std::size_t>(i)] = cache_floats;
    cache_floats += (f + 15) / 16 * 16;  // 64-byte aligned
  }
  if (cache_floats > 0) cache_ = AlignedBuffer(cache_floats);

  for (int i = 0; i < n; ++i) {
    const Node& node = g.node(i);
    if (!live[static_cast<std::size_t>(i)] || node.is_leaf() || node.op->view) continue;
    Step s{i, static_cast<std::int64_t>(in_ptr_.size()), data_[static_cast<std::size_t>(i)], nullptr,
           plan_.scratch_floats[static_cast<std::size_t>(i)], nullptr,
           cache_offset[static_cast<std::size_t>(i)] >= 0 ? cache_.data() + cache_offset[static_cast<std::size_t>(i)] : nullptr};
    if (plan_.scratch_offset[static_cast<std::size_t>(i)] != MemoryPlan::kNone) {
      s.scratch = arena_.data() + plan_.scratch_offset[static_cast<std::size_t>(i)];
      s.shared  = s.scratch + s.scratch_floats * workers_;
    }
    for (int in : node.inputs) {
      in_ptr_.push_back(data_[static_cast<std::size_t>(in)]);
      in_shape_.push_back(&g.node(in).shape);
    }
    steps_.push_back(s);
  }
  cache_valid_.assign(steps_.size(), false);
}

float* Program::data_of(int node) const {
  float* p = data_[static_cast<std::size_t>(node)];
  if (p == nullptr) fail("tensor {} ({}) is not part of this program", node, g_.node(node).op_name());
  return p;
}

std::span<float> Program::input(Tensor t) {
  LOOM_CHECK(&t.graph() == &g_, "Program::input: tensor of another graph");
  if (!t.node().is_input()) fail("Program::input: node {} ({}) is not an input", t.id(), t.node().op_name());
  return {data_of(t.id()), static_cast<std::size_t>(t.numel())};
}

std::span<float> Program::input(const std::string& name) {
  const Tensor t = g_.find(name);
  if (!t.valid()) fail("the graph has no input named '{}'", name);
  return input(t);
}

std::span<const float> Program::value(Tensor t) const {
  LOOM_CHECK(&t.graph() == &g_, "Program::value: tensor of another graph");
  const Node& node = t.node();
  if (!output_[static_cast<std::size_t>(t.id())] && !(node.flags & (kInput | kParam)))
    fail("Program::value: node {} ({}) is not an output; its memory is reused", t.id(), node.op_name());
  return {data_of(t.id()), static_cast<std::size_t>(t.numel())};
}

std::span<float> Program::output(Tensor t) {
  LOOM_CHECK(&t.graph() == &g_, "Program::output: tensor of another graph");
  if (!output_[static_cast<std::size_t>(t.id())])
    fail("Program::output: node {} ({}) is not an output of this program", t.id(), t.node().op_name());
  return {data_of(t.id()), static_cast<std::size_t>(t.numel())};
}

void Program::run(const Parallel& par, bool reference) {
  LOOM_CHECK(par.workers() <= workers_, "program compiled for {} workers, run with {}", workers_, par.workers());
  static const SerialParallel serial;
  if (profiling_ && step_seconds_.empty()) step_seconds_.assign(steps_.size(), 0.0);
  for (std::size_t k = 0; k < steps_.size(); ++k) {
    const Step& s    = steps_[k];
    const Node& node = g_.node(s.node);
    const bool  cached = !reference && s.cache != nullptr;  // reference kernels keep nothing
    KernelCtx   ctx{node,    in_ptr_.data() + s.in_begin, in_shape_.data() + s.in_begin, s.out, s.scratch,
                  s.scratch_floats, s.shared, reference ? static_cast<const Parallel&>(serial) : par,
                  cached ? s.cache : nullptr, cached && cache_valid_[k]};
    if (!profiling_) {
      (reference ? node.op->forward_ref : node.op->forward)(ctx);
    } else {
      const auto t0 = std::chrono::steady_clock::now();
      (reference ? node.op->forward_ref : node.op->forward)(ctx);
      step_seconds_[k] += std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    }
    if (cached) cache_valid_[k] = true;
  }
  if (profiling_) ++profiled_runs_;
}

std::vector<int> Program::step_nodes() const {
  std::vector<int> out;
  for (const Step& s : steps_) out.push_back(s.node);
  return out;
}

std::vector<Program::OpTime> Program::op_times() const {
  std::vector<OpTime> out;
  for (std::size_t k = 0; k < step_seconds_.size(); ++k) {
    const char* name = g_.node(steps_[k].node).op_name();
    auto it = std::find_if(out.begin(), out.end(), [&](const OpTime& t) { return t.op == name; });
    if (it == out.end()) it = out.insert(out.end(), OpTime{name});
    it->seconds += step_seconds_[k];
    it->calls += profiled_runs_;
  }
  std::sort(out.begin(), out.end(), [](const OpTime& a, const OpTime& b) { return a.seconds > b.seconds; });
  return out;
}

}  // namespace loom::graph
