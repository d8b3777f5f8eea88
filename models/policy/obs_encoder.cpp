#include "models/policy/obs_encoder.h"

#include "common/error.h"
#include "graph/scope.h"
#include "models/policy/encoders.h"
#include "ops/ops.h"

namespace loom::models {

namespace {

using graph::Scope;
using graph::Tensor;
using Fields = std::map<std::string, Tensor>;

// A modality of the fusion block: the fields it reads and its encoder to [B * To, d_model].
struct ModalityEncoder {
  const char* name;
  std::vector<ObsFieldSpec> (*fields)(const PolicyConfig&);
  Tensor (*build)(const Scope&, const Fields&, const PolicyConfig&, std::int64_t batch);
};

// agent_dim 0: images only (DMfD's image actor), no agent_pos field.
std::vector<ObsFieldSpec> image_fields(const PolicyConfig& c) {
  std::vector<ObsFieldSpec> f = {{"image", ObsFieldSpec::Kind::image, c.image.crop}};
  if (c.agent_dim > 0) f.push_back({"agent_pos", ObsFieldSpec::Kind::vector, c.agent_dim});
  return f;
}
std::vector<ObsFieldSpec> state_fields(const PolicyConfig& c) {
  return {{"state", ObsFieldSpec::Kind::vector, c.obs_dim}};
}

// [B * To, feature_dim + agent_dim]: DP's per-step image feature, then the agent position.
Tensor image_and_agent(const Fields& f, const PolicyConfig& c, std::int64_t batch) {
  const std::int64_t bt = batch * c.n_obs_steps;
  Tensor feat  = image_features(Scope(f.at("obs.image").graph(), "obs_encoder.obs_nets.image"), f.at("obs.image"),
                                c.image);                                          // [B*To, F]
  if (c.agent_dim == 0) return feat;
  Tensor agent = ops::reshape(f.at("obs.agent_pos"), {bt, c.agent_dim});           // [B*To, 2]
  return ops::concat({feat, agent}, 1);                                            // [B*To, F + 2]
}

Tensor image_modality(const Scope& s, const Fields& f, const PolicyConfig& c, std::int64_t batch) {
  return ops::linear(s / "proj", image_and_agent(f, c, batch), c.fusion.d_model);  // [B*To, d]
}

Tensor state_modality(const Scope& s, const Fields& f, const PolicyConfig& c, std::int64_t batch) {
  const std::int64_t bt = batch * c.n_obs_steps;
  std::vector<int>   widths = c.fusion.state_mlp;
  widths.push_back(c.fusion.d_model);
  return state_mlp(s / "mlp", ops::reshape(f.at("obs.state"), {bt, c.obs_dim}), widths);  // [B*To, d]
}

constexpr ModalityEncoder kModalities[] = {
    {"image", image_fields, image_modality},
    {"state", state_fields, state_modality},
};

const ModalityEncoder& modality_encoder(const std::string& name) {
  for (const auto& m : kModalities)
    if (name == m.name) return m;
  fail("unknown observation modality \"{}\"", name);
}

void add_fields(std::vector<ObsFieldSpec>& out, const std::vector<ObsFieldSpec>& more) {
  for (const auto& f : more) {
    bool seen = false;
    for (const auto& o : out) seen |= o.name == f.name;
    if (!seen) out.push_back(f);
  }
}

// The fusion block: masked modality features + modality and step embeddings -> shared encoder.
Tensor fusion_condition(graph::Graph& g, ObsEncoderGraph& enc, const PolicyConfig& c, std::int64_t batch) {
  const Scope        s(g, "fusion");
  const auto&        fc = c.fusion;
  const std::int64_t to = c.n_obs_steps, d = fc.d_model;
  const auto         m  = static_cast<std::int64_t>(fc.modalities.size());
  const auto         masks = keep_masks(c);
  // Learned embeddings, N(0, 0.02) as DP's transformer position embeddings.
  Tensor modality_emb = s.param("modality_emb", {m, 1, d}, graph::ParamInit::normal(0.02f));   // [M, 1, d]
  Tensor step_emb     = s.param("step_emb", {1, to, d}, graph::ParamInit::normal(0.02f));      // [1, To, d]
  std::vector<Tensor> tokens;
  for (std::int64_t i = 0; i < m; ++i) {
    const auto& mc   = fc.modalities[static_cast<std::size_t>(i)];
    Tensor      feat = modality_encoder(mc.name).build(s / "modalities" / mc.name, enc.inputs, c, batch);
    feat             = ops::reshape(feat, {batch, to, d});                                    // [B, To, d]
    for (const auto& k : masks)
      if (k.name == mc.name) feat = ops::mul(feat, enc.inputs.at("keep." + k.name));          // dropout / absent
    Tensor emb = ops::add(ops::slice(modality_emb, 0, i, 1), step_emb);                        // [1, To, d]
    tokens.push_back(ops::add(feat, emb));                                                     // [B, To, d]
  }
  Tensor x = ops::concat(tokens, 1);                                                           // [B, M*To, d]
  x        = fusion_encoder(s / "encoder", x, fc);                                             // [B, M*To, d]
  if (c.backbone == "transformer") {
    // One condition token per step: step s gathers its M modality tokens (step-major).
    x = ops::transpose(ops::reshape(x, {batch, m, to, d}), {0, 2, 1, 3});                      // [B, To, M, d]
  }
  return ops::reshape(x, {batch, m * to * d});                                                 // [B, M*To*d]
}

}  // namespace

std::vector<ObsFieldSpec> obs_fields(const PolicyConfig& c) {
  std::vector<ObsFieldSpec> out;
  if (c.regime == "state") return state_fields(c);
  if (c.regime == "image") return image_fields(c);
  for (const auto& mc : c.fusion.modalities) add_fields(out, modality_encoder(mc.name).fields(c));
  return out;
}

std::vector<KeepMaskSpec> keep_masks(const PolicyConfig& c) {
  std::vector<KeepMaskSpec> out;
  if (c.regime != "privileged") return out;
  for (const auto& mc : c.fusion.modalities)
    if (mc.dropout > 0.0 || mc.absent_at_inference) out.push_back({mc.name, mc, mc.dropout_mode == "element"});
  return out;
}

ObsEncoderGraph build_obs_encoder(graph::Graph& g, const PolicyConfig& c, std::int64_t batch) {
  ObsEncoderGraph enc;
  const std::int64_t to = c.n_obs_steps;
  for (const auto& f : obs_fields(c)) {
    const std::string name = "obs." + f.name;
    enc.inputs[name] = f.kind == ObsFieldSpec::Kind::image ? g.input(name, {batch * to, 3, f.dim, f.dim})
                                                           : g.input(name, {batch, to, f.dim});
  }
  for (const auto& k : keep_masks(c)) {
    const std::string name = "keep." + k.name;
    enc.inputs[name] = k.per_element ? g.input(name, {batch, to, c.fusion.d_model}) : g.input(name, {batch, 1, 1});
  }
  if (c.regime == "state") {
    enc.cond = ops::reshape(enc.inputs.at("obs.state"), {batch, to * c.obs_dim});  // [B, To*20]
  } else if (c.regime == "image") {
    Tensor per_step = image_and_agent(enc.inputs, c, batch);                        // [B*To, 66]
    enc.cond = ops::reshape(per_step, {batch, to * (c.image.feature_dim + c.agent_dim)});  // [B, 132]
  } else {
    enc.cond = fusion_condition(g, enc, c, batch);
  }
  LOOM_CHECK(enc.cond.dim(1) == c.global_cond_dim(), "observation encoder gives {} condition values, config says {}",
             enc.cond.dim(1), c.global_cond_dim());
  return enc;
}

}  // namespace loom::models
