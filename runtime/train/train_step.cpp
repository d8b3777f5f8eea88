#include "runtime/train/train_step.h"

#include <memory>

#include "common/error.h"
#include "ops/ops.h"

namespace loom::runtime {

namespace {

std::vector<graph::Tensor> selected_params(graph::Graph& g, graph::ParamStore& store, const TrainStepConfig& cfg,
                                           std::uint64_t init_seed) {
  store.init_from(g, init_seed);
  std::vector<graph::Tensor> out;
  for (const graph::Tensor& p : g.params())
    if (!cfg.trainable || cfg.trainable(p.node().name)) out.push_back(p);
  if (out.empty()) fail("TrainStep: no trainable parameter in the graph");
  return out;
}

std::vector<std::string> names_of(const std::vector<graph::Tensor>& params) {
  std::vector<std::string> n;
  for (const auto& p : params) n.push_back(p.node().name);
  return n;
}

}  // namespace

TrainStep::TrainStep(graph::Graph& g, graph::Tensor loss, graph::ParamStore& store, const TrainStepConfig& cfg,
                     std::uint64_t init_seed)
    : TrainStep(g, loss, store, cfg, selected_params(g, store, cfg, init_seed)) {}

TrainStep::TrainStep(graph::Graph& g, graph::Tensor loss, graph::ParamStore& store, const TrainStepConfig& cfg,
                     std::vector<graph::Tensor> params)
    : store_(store), loss_(loss), names_(names_of(params)), grad_tensors_(ops::gradients(loss, params)),
      opt_(store, cfg.adamw, names_) {
  std::vector<graph::Tensor> outs{loss};
  outs.insert(outs.end(), grad_tensors_.begin(), grad_tensors_.end());
  outs.insert(outs.end(), cfg.extra_outputs.begin(), cfg.extra_outputs.end());
  prog_ = std::make_unique<graph::Program>(g, outs, store, graph::CompileOptions{.workers = cfg.workers});
  for (const auto& [name, wd] : cfg.weight_decay)
    if (!cfg.trainable || cfg.trainable(name)) opt_.set_weight_decay(name, wd);
  for (const auto& t : grad_tensors_) {
    grads_.push_back(prog_->output(t));
    const_grads_.push_back(grads_.back());
  }
}

float TrainStep::forward_backward(const graph::Parallel& par, bool reference) {
  prog_->run(par, reference);
  return prog_->value(loss_)[0];
}

void TrainStep::apply(const graph::Parallel& par, double lr) { opt_.step(const_grads_, par, lr); }

std::function<bool(const std::string&)> name_prefix(std::string prefix) {
  return [p = std::move(prefix)](const std::string& name) { return name.rfind(p, 0) == 0; };
}

}  // namespace loom::runtime
