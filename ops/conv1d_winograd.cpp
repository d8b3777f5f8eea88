#include "ops/conv1d_winograd.h"

#include <algorithm>

#include "ops/gemm.h"
#include "ops/winograd_transforms.h"

namespace loom::ops::winograd {

namespace {

// ---- layouts -------------------------------------------------------------------------------------
// Inside, channels are the contiguous axis, so every transform is a loop over channels that
// the compiler vectorizes:
//   Ut [n][ci][co]  transformed weights        Vt [n][cols][ci]  transformed input tiles
//   Mt [n][cols][co] = Vt_p Ut_p (forward)      dMt [n][cols][co] = A dy per tile (weight grad)
//   dU [n][co][ci]  = dMt_p^T Vt_p (weight grad)
// Per batch row, x (or dy) is first transposed to [t][c] in the worker's scratch, and y from
// [t][c] back to [c][t].

constexpr std::int64_t kChunkCols = 128;  // forward: tiles per work item (about)
constexpr std::int64_t kMinItems  = 4;    // forward: work items per call (at least, batch allowing)
constexpr std::int64_t kOBlock   = 16;   // output channels per step of the weight transform

// xt [tiles*4 + k - 1][ci] = x[b] transposed, zero where the padded window leaves [0, ti)
void transpose_padded(const Conv1dGeo& g, const float* xb, float* xt) {
  const std::int64_t span = g.tiles() * kTile + g.k - 1;
  const std::int64_t q0 = g.p, q1 = std::min(span, g.ti + g.p);
  std::fill(xt, xt + q0 * g.ci, 0.0f);
  std::fill(xt + q1 * g.ci, xt + span * g.ci, 0.0f);
  for (std::int64_t c = 0; c < g.ci; ++c)
    for (std::int64_t q = q0; q < q1; ++q) xt[q * g.ci + c] = xb[c * g.ti + (q - g.p)];
}

// One batch row's tiles into columns [col0, col0 + tiles) of vt [n][cols][ci]:
// Vt[p][col0 + tile][:] = sum_j B^T[p][j] xt[tile*4 + j][:]
template <int K>
void input_transform(const Conv1dGeo& g, const float* xt, std::int64_t col0, std::int64_t cols, float* vt) {
  constexpr int      N     = kTile + K - 1;
  const std::int64_t tiles = g.tiles(), ci = g.ci;
  for (std::int64_t tile = 0; tile < tiles; ++tile) {
    const float* src[N];
    float*       dst[N];
    for (int j = 0; j < N; ++j) src[j] = xt + (tile * kTile + j) * ci;
    for (int p = 0; p < N; ++p) dst[p] = vt + (p * cols + col0 + tile) * ci;
    transform_rows<N, N>(dst, src, ci, [](int p, int j) constexpr { return bt_<kTile, K>(p, j); });
  }
}

// Ut[p][i][o0, o0 + no) for a block of output channels, from taps [k][kOBlock] gathered per input
// channel (w's k taps are contiguous, its channels are not)
template <int K>
void weight_transform(const Conv1dGeo& g, const float* w, bool flipped, std::int64_t o0, float* ut) {
  constexpr int      N  = kTile + K - 1;
  const std::int64_t co = g.co, ci = g.ci, no = std::min(kOBlock, co - o0);
  float              taps[K][kOBlock];
  const float*       src[K];
  for (int j = 0; j < K; ++j) src[j] = taps[j];
  for (std::int64_t i = 0; i < ci; ++i) {
    if (flipped)  // w is [ci][co][k] (the adjoint's), read reversed in time
      for (std::int64_t l = 0; l < no; ++l)
        for (int j = 0; j < K; ++j) taps[j][l] = w[(i * co + o0 + l) * K + (K - 1 - j)];
    else
      for (std::int64_t l = 0; l < no; ++l)
        for (int j = 0; j < K; ++j) taps[j][l] = w[((o0 + l) * ci + i) * K + j];
    float* dst[N];
    for (int p = 0; p < N; ++p) dst[p] = ut + (p * ci + i) * co + o0;
    transform_rows<N, K>(dst, src, no, [](int p, int j) constexpr { return g_<kTile, K>(p, j); });
  }
}

// Batch rows per work item of the forward: about kChunkCols tiles, and at least kMinItems items
// (a function of the shapes only)
std::int64_t chunk_rows(const Conv1dGeo& g) {
  const std::int64_t by_cols = (kChunkCols + g.tiles() - 1) / g.tiles(), by_items = (g.b + kMinItems - 1) / kMinItems;
  return std::max<std::int64_t>(1, std::min(by_cols, by_items));
}

// Two phases: Ut (shared), then per chunk of batch rows, in the worker's scratch and so in cache:
// transpose + input transform -> n GEMMs Mt_p [tiles, co] = Vt_p [tiles, ci] Ut_p [ci, co] ->
// output transform + transpose into y.
template <int K>
void forward_k(const Conv1dGeo& g, const float* x, const float* w, bool flipped, const float* bias, float* y,
               const Scratch& s) {
  constexpr int      N     = kTile + K - 1;
  const std::int64_t tiles = g.tiles(), co = g.co, ci = g.ci, rows = chunk_rows(g), span = tiles * kTile + g.k - 1;
  float*             ut    = s.shared;  // [n][ci][co]
  if (!s.weights_ready)
    s.par.for_range((co + kOBlock - 1) / kOBlock, 1, [&](std::int64_t lo, std::int64_t hi, int) {
      for (std::int64_t blk = lo; blk < hi; ++blk) weight_transform<K>(g, w, flipped, blk * kOBlock, ut);
    });
  s.par.for_range((g.b + rows - 1) / rows, 1, [&](std::int64_t lo, std::int64_t hi, int worker) {
    float* buf = s.worker + worker * s.worker_floats;   // xt [span][ci] or yt [tiles*4][co]
    float* vt  = buf + span * std::max(ci, co);         // [n][cc][ci]
    for (std::int64_t chunk = lo; chunk < hi; ++chunk) {
      const std::int64_t b0 = chunk * rows, nb = std::min(rows, g.b - b0), cc = nb * tiles;
      float*             mt = vt + N * cc * ci;  // [n][cc][co]
      for (std::int64_t j = 0; j < nb; ++j) {
        transpose_padded(g, x + (b0 + j) * ci * g.ti, buf);
        input_transform<K>(g, buf, j * tiles, cc, vt);
      }
      for (int p = 0; p < N; ++p)
        sgemm(false, false, cc, co, ci, 1.0f, vt + p * cc * ci, ci, ut + p * ci * co, co, 0.0f, mt + p * cc * co, co);
      // y = A^T Mt per tile (+ bias, after the sum as a separate broadcast add would), via yt [t][co]
      for (std::int64_t j = 0; j < nb; ++j) {
        for (std::int64_t tile = 0; tile < tiles; ++tile) {
          const float* src[N];
          for (int p = 0; p < N; ++p) src[p] = mt + (p * cc + j * tiles + tile) * co;
          float* dst[kTile];  // yt has tiles*4 rows: a last partial tile's extra rows are never read
          for (int i = 0; i < kTile; ++i) dst[i] = buf + (tile * kTile + i) * co;
          transform_rows<kTile, N>(dst, src, co, [](int i, int p) constexpr { return at_<kTile, K>(i, p); });
        }
        if (bias != nullptr)
          for (std::int64_t t = 0; t < g.to; ++t)
            for (std::int64_t o = 0; o < co; ++o) buf[t * co + o] += bias[o];
        float* yb = y + (b0 + j) * co * g.to;
        for (std::int64_t o = 0; o < co; ++o)
          for (std::int64_t t = 0; t < g.to; ++t) yb[o * g.to + t] = buf[t * co + o];
      }
    }
  });
}

template <int K>
void weight_grad_k(const Conv1dGeo& g, const float* dy, const float* x, float* dw, const Scratch& s) {
  constexpr int      N     = kTile + K - 1;
  const std::int64_t tiles = g.tiles(), cols = g.cols(), co = g.co, ci = g.ci;
  float*             vt    = s.shared;             // [n][cols][ci]
  float*             dmt   = vt + N * cols * ci;   // [n][cols][co]
  float*             du    = dmt + N * cols * co;  // [n][co][ci]
  s.par.for_range(g.b, 1, [&](std::int64_t lo, std::int64_t hi, int worker) {
    float* buf = s.worker + worker * s.worker_floats;
    for (std::int64_t b = lo; b < hi; ++b) {
      transpose_padded(g, x + b * ci * g.ti, buf);
      input_transform<K>(g, buf, b * tiles, cols, vt);
      // dyt [tiles*4][co], zero past to; dMt_p = sum_i A^T[i][p] dyt[tile*4 + i]
      std::fill(buf + g.to * co, buf + tiles * kTile * co, 0.0f);
      for (std::int64_t o = 0; o < co; ++o)
        for (std::int64_t t = 0; t < g.to; ++t) buf[t * co + o] = dy[(b * co + o) * g.to + t];
      for (std::int64_t tile = 0; tile < tiles; ++tile) {
        const float* src[kTile];
        float*       dst[N];
        for (int i = 0; i < kTile; ++i) src[i] = buf + (tile * kTile + i) * co;
        for (int p = 0; p < N; ++p) dst[p] = dmt + (p * cols + b * tiles + tile) * co;
        transform_rows<N, kTile>(dst, src, co, [](int p, int i) constexpr { return at_<kTile, K>(i, p); });
      }
    }
  });
  point_weight_grads(N, co, ci, cols, dmt, vt, du, s.par);  // dU_p = dMt_p^T Vt_p
  // dw[o][i][j] = sum_p G[p][j] dU_p[o][i], via tmp [k][ci]
  s.par.for_range(co, 1, [&](std::int64_t lo, std::int64_t hi, int worker) {
    float* tmp = s.worker + worker * s.worker_floats;
    for (std::int64_t o = lo; o < hi; ++o) {
      const float* src[N];
      for (int p = 0; p < N; ++p) src[p] = du + (p * co + o) * ci;
      float* dst[K];
      for (int j = 0; j < K; ++j) dst[j] = tmp + j * ci;
      transform_rows<K, N>(dst, src, ci, [](int j, int p) constexpr { return g_<kTile, K>(p, j); });
      for (std::int64_t i = 0; i < ci; ++i)
        for (int j = 0; j < K; ++j) dw[(o * ci + i) * K + j] = tmp[j * ci + i];
    }
  });
}

}  // namespace

bool applies(std::int64_t b, std::int64_t to, int k, int stride, int p) {
  return stride == 1 && (k == 3 || k == 5) && p >= 0 && p <= k - 1 && b * ((to + kTile - 1) / kTile) >= kMinCols;
}

// forward: Ut shared; per worker the transposed row and one chunk's Vt and Mt.
// weight grad: Vt + dMt + dU shared; per worker the transposed rows and dw's [k][ci].
std::int64_t forward_shared(const Conv1dGeo& g) { return g.points() * g.co * g.ci; }
std::int64_t forward_worker_floats(const Conv1dGeo& g) {
  const std::int64_t span = g.tiles() * kTile + g.k - 1, cc = chunk_rows(g) * g.tiles();
  return span * std::max(g.ci, g.co) + g.points() * cc * (g.ci + g.co);
}
std::int64_t weight_grad_shared(const Conv1dGeo& g) { return g.points() * (g.co * g.ci + (g.ci + g.co) * g.cols()); }
std::int64_t weight_grad_worker_floats(const Conv1dGeo& g) {
  const std::int64_t span = g.tiles() * kTile + g.k - 1;
  return std::max({span * g.ci, span * g.co, g.k * g.ci});
}

void forward(const Conv1dGeo& g, const float* x, const float* w, bool flipped, const float* bias, float* y,
             const Scratch& s) {
  if (g.k == 3) forward_k<3>(g, x, w, flipped, bias, y, s);
  else forward_k<5>(g, x, w, flipped, bias, y, s);
}

void weight_grad(const Conv1dGeo& g, const float* dy, const float* x, float* dw, const Scratch& s) {
  if (g.k == 3) weight_grad_k<3>(g, dy, x, dw, s);
  else weight_grad_k<5>(g, dy, x, dw, s);
}

}  // namespace loom::ops::winograd
