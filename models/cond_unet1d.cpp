#include "models/cond_unet1d.h"

#include <fmt/format.h>

#include <cmath>
#include <functional>

#include "common/error.h"
#include "graph/program.h"
#include "ops/ops.h"

namespace loom::models {

using graph::Scope;
using graph::Tensor;

CondUnet1dConfig unet_lowdim_pusht() { return {}; }

CondUnet1dConfig unet_image_pusht() {
  CondUnet1dConfig c;
  c.global_cond_dim = 132;
  c.step_embed_dim  = 128;
  c.down_dims       = {512, 1024, 2048};
  return c;
}

Tensor conv1d_block(const Scope& s, Tensor x, int out, int k, int groups) {
  auto   guard = s.enter();
  Tensor h     = ops::conv1d(s / "block" / 0, x, out, k);   // [B, out, T]
  h            = ops::group_norm(s / "block" / 1, h, groups);  // [B, out, T]
  return ops::mish(h);
}

namespace {

// A block's FiLM vector [B, film] (scale and bias, or bias only), given the block's scope and width.
using FilmOf = std::function<Tensor(const Scope& block, int out)>;

int film_width_of(int out, const CondUnet1dConfig& cfg) { return cfg.cond_predict_scale ? 2 * out : out; }

Tensor res_block(const Scope& s, Tensor x, int out, const CondUnet1dConfig& cfg, const FilmOf& film_of) {
  auto               guard = s.enter();
  const std::int64_t b = x.dim(0), t = x.dim(2);

  Tensor h = conv1d_block(s / "blocks" / 0, x, out, cfg.kernel_size, cfg.n_groups);  // [B, out, T]
  Tensor e = ops::unsqueeze(film_of(s, out), -1);                                     // [B, film, 1]
  if (cfg.cond_predict_scale) {
    auto sb = ops::chunk(e, 2, 1);  // [B, out, 1] each: first half scale, second bias
    h       = sb[0] * h + sb[1];    // broadcast over T
  } else {
    h = h + e;
  }
  h = conv1d_block(s / "blocks" / 1, h, out, cfg.kernel_size, cfg.n_groups);  // [B, out, T]

  const Tensor skip = x.dim(1) == out ? x : ops::conv1d(s / "residual_conv", x, out, 1);  // [B, out, T]
  Tensor       y    = h + skip;
  graph::check_shape(y, {b, out, t}, "ConditionalResidualBlock1D output");
  return y;
}

void check_sample(graph::Graph& g, Tensor sample, const CondUnet1dConfig& cfg) {
  if (sample.rank() != 3 || sample.dim(2) != cfg.input_dim)
    g.fail("cond_unet1d", "sample must be [B, T, {}], got {}", cfg.input_dim, sample.shape().str());
  if (sample.dim(1) % 4 != 0) g.fail("cond_unet1d", "horizon {} must be divisible by 4 (two down/up-samplings)", sample.dim(1));
  if (cfg.down_dims.size() != 3) g.fail("cond_unet1d", "this structure has 3 levels, got {} down_dims", cfg.down_dims.size());
}

// Every residual block's scope (under the U-Net's) and width, in the order unet_body records them.
std::vector<std::pair<std::string, int>> res_blocks(const CondUnet1dConfig& cfg) {
  std::vector<std::pair<std::string, int>> out;
  const int levels = static_cast<int>(cfg.down_dims.size());
  for (int i = 0; i < levels; ++i)
    for (int j = 0; j < 2; ++j) out.emplace_back(fmt::format("down_modules.{}.{}", i, j), cfg.down_dims[static_cast<std::size_t>(i)]);
  for (int i = 0; i < 2; ++i) out.emplace_back(fmt::format("mid_modules.{}", i), cfg.down_dims.back());
  for (int i = 0; i < levels - 1; ++i)
    for (int j = 0; j < 2; ++j) out.emplace_back(fmt::format("up_modules.{}.{}", i, j), cfg.down_dims[static_cast<std::size_t>(levels - 2 - i)]);
  return out;
}

// sample [B, T, input_dim] -> [B, T, input_dim], the blocks' FiLM vectors from film_of
Tensor unet_body(const Scope& s, Tensor sample, const CondUnet1dConfig& cfg, const FilmOf& film_of) {
  Tensor x = ops::transpose(sample, {0, 2, 1});  // [B, input_dim, T]
  std::vector<Tensor> skips;
  const int           levels = static_cast<int>(cfg.down_dims.size());
  for (int i = 0; i < levels; ++i) {
    const Scope lvl = s / "down_modules" / i;
    const int   c   = cfg.down_dims[static_cast<std::size_t>(i)];
    x = res_block(lvl / 0, x, c, cfg, film_of);  // [B, d_i, T_i]
    x = res_block(lvl / 1, x, c, cfg, film_of);
    skips.push_back(x);
    if (i < levels - 1) x = ops::conv1d(lvl / 2 / "conv", x, c, 3, {.stride = 2, .pad = 1});  // [B, d_i, T_i / 2]
  }
  for (int i = 0; i < 2; ++i) x = res_block(s / "mid_modules" / i, x, cfg.down_dims.back(), cfg, film_of);

  for (int i = 0; i < levels - 1; ++i) {  // up over (d1, d2), then (d0, d1); consumes the last two skips
    const Scope lvl  = s / "up_modules" / i;
    const int   d_in = cfg.down_dims[static_cast<std::size_t>(levels - 2 - i)];
    x = ops::concat({x, skips.back()}, 1);  // [B, 2 d_out, T_i]
    skips.pop_back();
    x = res_block(lvl / 0, x, d_in, cfg, film_of);  // [B, d_in, T_i]
    x = res_block(lvl / 1, x, d_in, cfg, film_of);
    x = ops::conv_transpose1d(lvl / 2 / "conv", x, d_in, 4, {.stride = 2, .pad = 1});  // [B, d_in, 2 T_i]
  }

  x = conv1d_block(s / "final_conv" / 0, x, cfg.down_dims[0], cfg.kernel_size, cfg.n_groups);  // [B, d0, T]
  x = ops::conv1d(s / "final_conv" / 1, x, cfg.input_dim, 1);                                   // [B, input_dim, T]
  Tensor y = ops::transpose(x, {0, 2, 1});                                                        // [B, T, input_dim]
  graph::check_shape(y, sample.shape(), "ConditionalUnet1D output");
  return y;
}

// diffusion_step_encoder: sin/cos(D) -> Linear(D, 4D) -> Mish -> Linear(4D, D).  [N] -> [N, D]
Tensor step_embedding(const Scope& s, Tensor timestep, int d) {
  Tensor emb = ops::sinusoidal_embedding(timestep, d);                            // [N, D]
  emb        = ops::linear(s / "diffusion_step_encoder" / 1, emb, 4 * d);         // [N, 4D]
  return ops::linear(s / "diffusion_step_encoder" / 3, ops::mish(emb), d);        // [N, D]
}

// One block's cond_encoder.1 weight [film, D + G] and bias [film], as ops::linear creates them.
std::pair<Tensor, Tensor> cond_encoder_params(const Scope& block, int film, std::int64_t in) {
  const Scope lin   = block / "cond_encoder" / 1;
  const float bound = 1.0f / std::sqrt(static_cast<float>(in));
  return {lin.param("weight", {film, in}, graph::ParamInit::uniform(bound)), lin.param("bias", {film}, graph::ParamInit::uniform(bound))};
}

// DP's cond_encoder on the whole condition [B, D + G]: Mish -> Linear -> [B, film]
FilmOf film_of_cond(Tensor cond, const CondUnet1dConfig& cfg) {
  return [cond, &cfg](const Scope& block, int out) {
    return ops::linear(block / "cond_encoder" / 1, ops::mish(cond), film_width_of(out, cfg));
  };
}

// Every block's cond_encoder weights times in [N, D + G] (+ its bias), concatenated: [N, film_width]
Tensor film_terms(const Scope& s, Tensor in, const CondUnet1dConfig& cfg, bool with_bias) {
  std::vector<Tensor> parts;
  for (const FilmBlock& fb : film_blocks(cfg)) {
    const auto [w, bias] = cond_encoder_params(Scope(s.graph(), s.name(fb.path)), fb.width, in.dim(1));
    const Tensor t       = ops::matmul(in, w, false, true);  // [N, film]
    parts.push_back(with_bias ? ops::add(t, bias) : t);
  }
  return ops::concat(parts, 1);
}

}  // namespace

Tensor cond_res_block(const Scope& s, Tensor x, Tensor cond, int out, const CondUnet1dConfig& cfg) {
  return res_block(s, x, out, cfg, film_of_cond(cond, cfg));
}

Tensor cond_unet1d(const Scope& s, Tensor sample, Tensor timestep, Tensor global_cond, const CondUnet1dConfig& cfg) {
  auto          guard = s.enter();
  graph::Graph& g     = sample.graph();
  check_sample(g, sample, cfg);
  const std::int64_t b = sample.dim(0);
  if (!(timestep.shape() == graph::Shape{b})) g.fail("cond_unet1d", "timestep must be [{}], got {}", b, timestep.shape().str());
  if (!(global_cond.shape() == graph::Shape{b, cfg.global_cond_dim}))
    g.fail("cond_unet1d", "global_cond must be [{}, {}], got {}", b, cfg.global_cond_dim, global_cond.shape().str());
  const Tensor cond = ops::concat({step_embedding(s, timestep, cfg.step_embed_dim), global_cond}, 1);  // [B, D + G]
  return unet_body(s, sample, cfg, film_of_cond(cond, cfg));
}

std::vector<FilmBlock> film_blocks(const CondUnet1dConfig& cfg) {
  std::vector<FilmBlock> out;
  std::int64_t           offset = 0;
  for (const auto& [path, width] : res_blocks(cfg)) {
    out.push_back({path, film_width_of(width, cfg), offset});
    offset += out.back().width;
  }
  return out;
}

std::int64_t film_width(const CondUnet1dConfig& cfg) {
  const auto blocks = film_blocks(cfg);
  return blocks.back().offset + blocks.back().width;
}

Tensor cond_unet1d_step_film(const Scope& s, Tensor timestep, const CondUnet1dConfig& cfg) {
  auto          guard = s.enter();
  graph::Graph& g     = timestep.graph();
  if (timestep.rank() != 1) g.fail("cond_unet1d_step_film", "timestep must be [N], got {}", timestep.shape().str());
  // [Mish(emb), 0]: W [Mish(emb), 0] = W_t Mish(emb) with no copy of W's columns (0 * w adds
  // exact zeros)
  const int    d   = cfg.step_embed_dim;
  const Tensor emb = ops::concat({ops::mish(step_embedding(s, timestep, d)), ops::full(g, {timestep.dim(0), cfg.global_cond_dim}, 0.0f)}, 1);  // [N, D + G]
  return film_terms(s, emb, cfg, /*with_bias=*/false);  // [N, film_width]
}

Tensor cond_unet1d_obs_film(const Scope& s, Tensor global_cond, const CondUnet1dConfig& cfg) {
  auto          guard = s.enter();
  graph::Graph& g     = global_cond.graph();
  if (global_cond.rank() != 2 || global_cond.dim(1) != cfg.global_cond_dim)
    g.fail("cond_unet1d_obs_film", "global_cond must be [B, {}], got {}", cfg.global_cond_dim, global_cond.shape().str());
  const int    d    = cfg.step_embed_dim;
  const Tensor cond = ops::concat({ops::full(g, {global_cond.dim(0), d}, 0.0f), ops::mish(global_cond)}, 1);  // [0, Mish(g)]: [B, D + G]
  return film_terms(s, cond, cfg, /*with_bias=*/true);  // [B, film_width]
}

std::vector<float> step_film_table(const CondUnet1dConfig& cfg, int n, const LoadParams& load, const graph::Parallel& par) {
  graph::Graph        g;
  graph::ParamStore   ps;
  const Tensor        t = g.input("timestep", {n});
  const Tensor        f = cond_unet1d_step_film(Scope(g), t, cfg);  // [n, W]
  load(ps, g);
  graph::Program      p(g, {f}, ps, graph::CompileOptions{.workers = par.workers()});
  const auto          ts = p.input(t);
  for (int i = 0; i < n; ++i) ts[static_cast<std::size_t>(i)] = static_cast<float>(i);
  p.run(par);
  return {p.value(f).begin(), p.value(f).end()};
}

void sum_film(std::span<const float> table, std::int64_t width, int t, std::span<const float> obs, std::span<float> film) {
  const auto w = static_cast<std::size_t>(width);
  LOOM_CHECK(w > 0 && obs.size() == film.size() && film.size() % w == 0, "sum_film: {} observation terms for {} FiLM values of width {}",
             obs.size(), film.size(), width);
  LOOM_CHECK(t >= 0 && static_cast<std::size_t>(t) < table.size() / w, "sum_film: timestep {} outside the table's [0, {})", t, table.size() / w);
  const float* st = table.data() + static_cast<std::size_t>(t) * w;
  for (std::size_t e = 0; e < film.size(); ++e) film[e] = st[e % w] + obs[e];
}

Tensor cond_unet1d_trunk(const Scope& s, Tensor sample, Tensor film, const CondUnet1dConfig& cfg) {
  auto          guard = s.enter();
  graph::Graph& g     = sample.graph();
  check_sample(g, sample, cfg);
  const std::int64_t width = film_width(cfg);
  if (!(film.shape() == graph::Shape{sample.dim(0), width}))
    g.fail("cond_unet1d_trunk", "film must be [{}, {}], got {}", sample.dim(0), width, film.shape().str());
  const std::vector<FilmBlock> blocks = film_blocks(cfg);
  std::size_t                  next   = 0;
  return unet_body(s, sample, cfg, [&](const Scope& block, int out) {
    const FilmBlock& fb = blocks.at(next++);
    if (block.path() != s.name(fb.path) || fb.width != film_width_of(out, cfg))
      g.fail("cond_unet1d_trunk", "block {} does not match the FiLM layout's {}", block.path(), fb.path);
    return ops::slice(film, 1, fb.offset, fb.width);  // [B, film]
  });
}

}  // namespace loom::models
