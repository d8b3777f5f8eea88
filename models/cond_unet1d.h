// Diffusion Policy's ConditionalUnet1D (Chi et al. 2023; DP conditional_unet1d.py,
// conv1d_components.py, positional_embedding.py), recorded into a graph. Parameter names are DP's
// state_dict keys (../shared/reference/dp_keys/unet_*.txt) under the given scope.
//
//   sample [B, T, input_dim], timestep [B] (float), global_cond [B, global_cond_dim]
//     -> predicted noise [B, T, input_dim]
//
// Structure (pusht.md 3.6): time embedding sin/cos(D) -> Linear(D, 4D) -> Mish -> Linear(4D, D),
// condition = [embedding, global_cond]; down levels (in -> d_i) of two FiLM residual blocks, the
// output kept as a skip, then a stride-2 conv except on the last level; two middle blocks; up
// levels over the last two skips, each concat -> block(2 d_out -> d_in) -> block -> ConvTranspose
// (k4 s2 p1) on both levels; final Conv1dBlock and a 1x1 conv. T must be divisible by 4.
#pragma once

#include <cstdint>
#include <functional>
#include <span>
#include <string>
#include <vector>

#include "graph/graph.h"
#include "graph/parallel.h"
#include "graph/param_store.h"
#include "graph/scope.h"

namespace loom::models {

struct CondUnet1dConfig {
  int              input_dim          = 2;                 // action dimension
  int              global_cond_dim    = 40;                // observation features (2 steps x 20)
  int              step_embed_dim     = 256;               // diffusion_step_embed_dim
  std::vector<int> down_dims          = {256, 512, 1024};  // channels per level
  int              kernel_size        = 5;
  int              n_groups           = 8;                 // GroupNorm groups
  bool             cond_predict_scale = true;              // FiLM scale and bias (else bias only)
};

// The PushT configurations of pusht.md 3.3/3.4.
CondUnet1dConfig unet_lowdim_pusht();  // 256/512/1024, embed 256, cond 40: 65,783,298 parameters
CondUnet1dConfig unet_image_pusht();   // 512/1024/2048, embed 128, cond 132: 251,511,938 parameters

// Conv1dBlock: Conv1d(k, padding k/2) -> GroupNorm(G) -> Mish.  x [B, Ci, T] -> [B, out, T]
graph::Tensor conv1d_block(const graph::Scope& s, graph::Tensor x, int out, int k, int groups);

// ConditionalResidualBlock1D.  x [B, Ci, T], cond [B, Dc] -> [B, out, T]
graph::Tensor cond_res_block(const graph::Scope& s, graph::Tensor x, graph::Tensor cond, int out,
                             const CondUnet1dConfig& cfg);

graph::Tensor cond_unet1d(const graph::Scope& s, graph::Tensor sample, graph::Tensor timestep,
                          graph::Tensor global_cond, const CondUnet1dConfig& cfg);

// The same network split for sampling. A block's FiLM vector is Linear(Mish([emb(t), g])) =
// W_t Mish(emb(t)) + W_g Mish(g) + b (Mish is elementwise, so it splits over the concatenation):
// the first term depends only on the diffusion step, the second only on the observation. A
// sampler computes the step terms of every timestep once ([N, film_width]), the observation terms
// once per call ([B, film_width]), and runs only the trunk per denoising step on their sum, so the
// FiLM weights are not streamed at every step. Same parameters and names as cond_unet1d; the sums
// agree with it to rounding (two partial dot products instead of one).
struct FilmBlock {
  std::string  path;    // the residual block's scope under the U-Net's, e.g. "down_modules.1.0"
  int          width;   // 2 x out channels (scale, bias), or out without cond_predict_scale
  std::int64_t offset;  // into the concatenated FiLM vector
};
std::vector<FilmBlock> film_blocks(const CondUnet1dConfig& cfg);  // in the trunk's order
std::int64_t           film_width(const CondUnet1dConfig& cfg);   // sum of the blocks' widths

// timestep [N] -> W_t Mish(diffusion_step_encoder(t)) of every block, concatenated: [N, film_width]
graph::Tensor cond_unet1d_step_film(const graph::Scope& s, graph::Tensor timestep, const CondUnet1dConfig& cfg);
// global_cond [B, G] -> W_g Mish(g) + b of every block, concatenated: [B, film_width]
graph::Tensor cond_unet1d_obs_film(const graph::Scope& s, graph::Tensor global_cond, const CondUnet1dConfig& cfg);
// The step terms of timesteps 0 .. n-1, [n, W], in a program of their own; `load` fills the
// parameters of the graph it is given (from a checkpoint, or ParamStore::init_from).
using LoadParams = std::function<void(graph::ParamStore&, graph::Graph&)>;
std::vector<float> step_film_table(const CondUnet1dConfig& cfg, int n, const LoadParams& load, const graph::Parallel& par);
// A denoising step's FiLM input: film [B, W] = table[t] (the step terms) + obs [B, W] (the call's
// observation terms); a timestep outside the table or mismatched sizes are an error.
void sum_film(std::span<const float> table, std::int64_t width, int t, std::span<const float> obs, std::span<float> film);
// sample [B, T, input_dim], film [B, film_width] (step + observation terms) -> noise [B, T, input_dim]
graph::Tensor cond_unet1d_trunk(const graph::Scope& s, graph::Tensor sample, graph::Tensor film,
                                const CondUnet1dConfig& cfg);

}  // namespace loom::models
