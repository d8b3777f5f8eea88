// Observation encoders: the normalized observations of the last To steps -> the denoiser's global
// condition, one per regime (diffusion_policy.h). The graph reads named observation fields, so the
// training loop and the policy runner fill inputs by name and never by regime:
//   "obs.state"      [B, To, obs_dim]        low-dim state (keypoints + agent), limits-normalized
//   "obs.agent_pos"  [B, To, agent_dim]      agent position, limits-normalized
//   "obs.image"      [B * To, 3, crop, crop] RGB crop in [-1, 1] (sample-major, then step)
//   "keep.<name>"    [B, 1, 1] (modality dropout) or [B, To, d_model] (element dropout):
//                    a 0/1 mask multiplied into modality <name>'s features (fusion block only)
//
// The fusion block (privileged regime) is general: each configured modality is a registered
// encoder that maps its fields to one d_model feature vector per step; features are masked (dropout
// while training, zero when absent at inference), get a learned modality embedding and step
// embedding, and the tokens [B, M * To, d_model] pass through a shared transformer encoder whose
// output, flattened, is the condition. A new modality is one encoder in obs_encoder.cpp's table and
// one config entry.
#pragma once

#include <cstdint>
#include <map>
#include <string>
#include <vector>

#include "graph/graph.h"
#include "models/policy/diffusion_policy.h"

namespace loom::models {

struct ObsFieldSpec {
  enum class Kind { vector, image };
  std::string name;  // "state", "agent_pos", "image": the input is "obs.<name>"
  Kind        kind = Kind::vector;
  int         dim  = 0;  // vector: values per step; image: crop side (px)
};

// The fields the regime's encoder reads, in a fixed order.
std::vector<ObsFieldSpec> obs_fields(const PolicyConfig& cfg);

// The dropout / absence masks of the fusion block ("keep.<modality>"), one per modality that has a
// dropout rate or is absent at inference.
struct KeepMaskSpec {
  std::string    name;  // modality name
  ModalityConfig modality;
  bool           per_element = false;  // [B, To, d_model] instead of [B, 1, 1]
};
std::vector<KeepMaskSpec> keep_masks(const PolicyConfig& cfg);

struct ObsEncoderGraph {
  std::map<std::string, graph::Tensor> inputs;  // "obs.<field>" and "keep.<modality>"
  // [B, global_cond_dim]; step-major ([B, To, F] flattened) for the state and image regimes, and
  // for the privileged one with the transformer backbone (the U-Net's is modality-major).
  graph::Tensor                        cond;
};

// Records the encoder for `batch` samples. The state regime's condition is the flattened state.
ObsEncoderGraph build_obs_encoder(graph::Graph& g, const PolicyConfig& cfg, std::int64_t batch);

}  // namespace loom::models
