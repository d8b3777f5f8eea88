#include "ops/conv2d_winograd.h"

#include <algorithm>

#include "ops/gemm.h"
#include "ops/winograd_transforms.h"

namespace loom::ops::winograd2d {

namespace {

using winograd::transform_rows;

// F(2, 3): 2 outputs, 3 taps, 4 points; 2-D: 16 points pq = p * 4 + q
constexpr int M = 2, K = 3, N = 4, P = N * N;
constexpr float at(int i, int p) { return winograd::at_<M, K>(i, p); }
constexpr float gm(int p, int j) { return winograd::g_<M, K>(p, j); }
constexpr float bt(int p, int j) { return winograd::bt_<M, K>(p, j); }

// Layouts (channels contiguous):
//   Ut [16][ci][co]   Vt [16][cols][ci]   Mt [16][cols][co]   dMt [16][cols][co]   dU [16][co][ci]
// with column = image * tiles + ty * tw + tx. Per image, x is transposed to xt [2th + 2][2tw + 2][ci]
// (zero outside the padded input), and y computed as yt [2th][2tw][co] then transposed back.

constexpr std::int64_t kChunkCols = 128;  // forward: tiles per work item (about)
constexpr std::int64_t kMinItems  = 4;    // forward: work items per call (at least, batch allowing)
constexpr std::int64_t kOBlock    = 16;   // weight transform: output channels per step

std::int64_t span_h(const Conv2dGeo& g) { return 2 * g.th() + 2; }
std::int64_t span_w(const Conv2dGeo& g) { return 2 * g.tw() + 2; }

// xt [span_h][span_w][ci] = x_b transposed, zero where the padded window leaves the image
void transpose_padded(const Conv2dGeo& g, const float* xb, float* xt) {
  const std::int64_t sh = span_h(g), sw = span_w(g), ci = g.ci;
  std::fill(xt, xt + sh * sw * ci, 0.0f);
  const std::int64_t r1 = std::min(sh, g.h + g.p), q1 = std::min(sw, g.w + g.p);
  for (std::int64_t c = 0; c < ci; ++c)
    for (std::int64_t r = g.p; r < r1; ++r) {
      const float* src = xb + (c * g.h + (r - g.p)) * g.w - g.p;
      float*       dst = xt + (r * sw) * ci + c;
      for (std::int64_t q = g.p; q < q1; ++q) dst[q * ci] = src[q];
    }
}

// one image's tiles into columns [col0, col0 + tiles) of vt [16][cols][ci]: V = B^T d B;
// r: 16 * ci floats of temporary
void input_transform(const Conv2dGeo& g, const float* xt, std::int64_t col0, std::int64_t cols, float* vt, float* r) {
  const std::int64_t sw = span_w(g), ci = g.ci;
  for (std::int64_t ty = 0; ty < g.th(); ++ty)
    for (std::int64_t tx = 0; tx < g.tw(); ++tx) {
      const std::int64_t col = col0 + ty * g.tw() + tx;
      for (int i = 0; i < N; ++i) {  // rows of the 4x4 patch: r[i][q] = sum_j B^T[q][j] d[i][j]
        const float* in[N];
        float*       out[N];
        for (int j = 0; j < N; ++j) in[j] = xt + ((2 * ty + i) * sw + 2 * tx + j) * ci;
        for (int q = 0; q < N; ++q) out[q] = r + (i * N + q) * ci;
        transform_rows<N, N>(out, in, ci, [](int q, int j) constexpr { return bt(q, j); });
      }
      for (int q = 0; q < N; ++q) {  // then columns: V[p][q] = sum_i B^T[p][i] r[i][q]
        const float* in[N];
        float*       out[N];
        for (int i = 0; i < N; ++i) in[i] = r + (i * N + q) * ci;
        for (int p = 0; p < N; ++p) out[p] = vt + ((p * N + q) * cols + col) * ci;
        transform_rows<N, N>(out, in, ci, [](int p, int i) constexpr { return bt(p, i); });
      }
    }
}

// Ut[pq][i][o0, o0 + no) = (G w G^T)[p][q] for a block of output channels; taps gathered per input
// channel (w's 9 taps are contiguous, its channels are not)
void weight_transform(const Conv2dGeo& g, const float* w, bool flipped, std::int64_t o0, float* ut) {
  const std::int64_t co = g.co, ci = g.ci, no = std::min(kOBlock, co - o0);
  float              taps[9][kOBlock], t[N * K][kOBlock];
  for (std::int64_t i = 0; i < ci; ++i) {
    if (flipped)  // w is [ci][co][3][3] (the adjoint's), rotated by 180 degrees
      for (std::int64_t l = 0; l < no; ++l)
        for (int e = 0; e < 9; ++e) taps[e][l] = w[(i * co + o0 + l) * 9 + (8 - e)];
    else
      for (std::int64_t l = 0; l < no; ++l)
        for (int e = 0; e < 9; ++e) taps[e][l] = w[((o0 + l) * ci + i) * 9 + e];
    for (int c = 0; c < K; ++c) {  // t[p][c] = sum_r G[p][r] w[r][c]
      const float* in[K];
      float*       out[N];
      for (int r = 0; r < K; ++r) in[r] = taps[r * K + c];
      for (int p = 0; p < N; ++p) out[p] = t[p * K + c];
      transform_rows<N, K>(out, in, no, [](int p, int r) constexpr { return gm(p, r); });
    }
    for (int p = 0; p < N; ++p) {  // U[p][q] = sum_c G[q][c] t[p][c]
      const float* in[K];
      float*       out[N];
      for (int c = 0; c < K; ++c) in[c] = t[p * K + c];
      for (int q = 0; q < N; ++q) out[q] = ut + ((p * N + q) * ci + i) * co + o0;
      transform_rows<N, K>(out, in, no, [](int q, int c) constexpr { return gm(q, c); });
    }
  }
}

std::int64_t chunk_images(const Conv2dGeo& g) {
  const std::int64_t by_cols = (kChunkCols + g.tiles() - 1) / g.tiles(), by_items = (g.b + kMinItems - 1) / kMinItems;
  return std::max<std::int64_t>(1, std::min(by_cols, by_items));
}

// per worker: xt / yt, the transforms' temporary (16 rows), one chunk's Vt and Mt
std::int64_t image_floats(const Conv2dGeo& g) {
  return std::max(span_h(g) * span_w(g) * g.ci, 4 * g.th() * g.tw() * g.co);
}

}  // namespace

bool applies(std::int64_t b, std::int64_t ho, std::int64_t wo, std::int64_t kh, std::int64_t kw, int stride, int p) {
  return stride == 1 && kh == 3 && kw == 3 && p >= 0 && p <= 2 && b * ((ho + 1) / 2) * ((wo + 1) / 2) >= kMinCols;
}

std::int64_t forward_shared(const Conv2dGeo& g) { return P * g.ci * g.co; }
std::int64_t forward_worker_floats(const Conv2dGeo& g) {
  return image_floats(g) + P * std::max(g.ci, g.co) + P * chunk_images(g) * g.tiles() * (g.ci + g.co);
}
std::int64_t weight_grad_shared(const Conv2dGeo& g) { return P * (g.co * g.ci + (g.ci + g.co) * g.cols()); }
std::int64_t weight_grad_worker_floats(const Conv2dGeo& g) {
  return image_floats(g) + P * std::max(g.ci, g.co) + 21 * g.ci;
}

void forward(const Conv2dGeo& g, const float* x, const float* w, bool flipped, float* y, const Scratch& s) {
  const std::int64_t tiles = g.tiles(), co = g.co, ci = g.ci, imgs = chunk_images(g), yw = 2 * g.tw();
  float*             ut = s.shared;  // [16][ci][co]
  if (!s.weights_ready)
    s.par.for_range((co + kOBlock - 1) / kOBlock, 1, [&](std::int64_t lo, std::int64_t hi, int) {
      for (std::int64_t blk = lo; blk < hi; ++blk) weight_transform(g, w, flipped, blk * kOBlock, ut);
    });
  s.par.for_range((g.b + imgs - 1) / imgs, 1, [&](std::int64_t lo, std::int64_t hi, int worker) {
    float* buf = s.worker + worker * s.worker_floats;  // xt or yt
    float* tmp = buf + image_floats(g);                 // [16][max(ci, co)]
    float* vt  = tmp + P * std::max(ci, co);            // [16][cc][ci]
    for (std::int64_t chunk = lo; chunk < hi; ++chunk) {
      const std::int64_t b0 = chunk * imgs, nb = std::min(imgs, g.b - b0), cc = nb * tiles;
      float*             mt = vt + P * cc * ci;  // [16][cc][co]
      for (std::int64_t j = 0; j < nb; ++j) {
        transpose_padded(g, x + (b0 + j) * ci * g.h * g.w, buf);
        input_transform(g, buf, j * tiles, cc, vt, tmp);
      }
      for (int pq = 0; pq < P; ++pq)
        sgemm(false, false, cc, co, ci, 1.0f, vt + pq * cc * ci, ci, ut + pq * ci * co, co, 0.0f, mt + pq * cc * co, co);
      for (std::int64_t j = 0; j < nb; ++j) {
        for (std::int64_t ty = 0; ty < g.th(); ++ty)
          for (std::int64_t tx = 0; tx < g.tw(); ++tx) {
            const std::int64_t col = j * tiles + ty * g.tw() + tx;
            for (int p = 0; p < N; ++p) {  // s[p][jj] = sum_q A^T[jj][q] M[p][q]
              const float* in[N];
              float*       out[M];
              for (int q = 0; q < N; ++q) in[q] = mt + ((p * N + q) * cc + col) * co;
              for (int jj = 0; jj < M; ++jj) out[jj] = tmp + (p * M + jj) * co;
              transform_rows<M, N>(out, in, co, [](int jj, int q) constexpr { return at(jj, q); });
            }
            for (int jj = 0; jj < M; ++jj) {  // y[i][jj] = sum_p A^T[i][p] s[p][jj], into yt
              const float* in[N];
              float*       out[M];
              for (int p = 0; p < N; ++p) in[p] = tmp + (p * M + jj) * co;
              for (int i = 0; i < M; ++i) out[i] = buf + ((2 * ty + i) * yw + 2 * tx + jj) * co;
              transform_rows<M, N>(out, in, co, [](int i, int p) constexpr { return at(i, p); });
            }
          }
        float* yb = y + (b0 + j) * co * g.ho * g.wo;
        for (std::int64_t o = 0; o < co; ++o)
          for (std::int64_t oh = 0; oh < g.ho; ++oh)
            for (std::int64_t ow = 0; ow < g.wo; ++ow) yb[(o * g.ho + oh) * g.wo + ow] = buf[(oh * yw + ow) * co + o];
      }
    }
  });
}

void weight_grad(const Conv2dGeo& g, const float* dy, const float* x, float* dw, const Scratch& s) {
  const std::int64_t tiles = g.tiles(), cols = g.cols(), co = g.co, ci = g.ci, yw = 2 * g.tw();
  float*             vt  = s.shared;             // [16][cols][ci]
  float*             dmt = vt + P * cols * ci;   // [16][cols][co]
  float*             du  = dmt + P * cols * co;  // [16][co][ci]
  s.par.for_range(g.b, 1, [&](std::int64_t lo, std::int64_t hi, int worker) {
    float* buf = s.worker + worker * s.worker_floats;                      // xt, then dyt
    float* tmp = buf + image_floats(g);                 // [16][max(ci, co)]
    for (std::int64_t b = lo; b < hi; ++b) {
      transpose_padded(g, x + b * ci * g.h * g.w, buf);
      input_transform(g, buf, b * tiles, cols, vt, tmp);
      // dyt [2th][2tw][co], zero past ho, wo; dM = A dy A^T per tile
      std::fill(buf, buf + 4 * g.th() * g.tw() * co, 0.0f);
      const float* dyb = dy + b * co * g.ho * g.wo;
      for (std::int64_t o = 0; o < co; ++o)
        for (std::int64_t oh = 0; oh < g.ho; ++oh)
          for (std::int64_t ow = 0; ow < g.wo; ++ow) buf[(oh * yw + ow) * co + o] = dyb[(o * g.ho + oh) * g.wo + ow];
      for (std::int64_t ty = 0; ty < g.th(); ++ty)
        for (std::int64_t tx = 0; tx < g.tw(); ++tx) {
          const std::int64_t col = b * tiles + ty * g.tw() + tx;
          for (int i = 0; i < M; ++i) {  // r[i][q] = sum_jj A^T[jj][q] dy[i][jj]
            const float* in[M];
            float*       out[N];
            for (int jj = 0; jj < M; ++jj) in[jj] = buf + ((2 * ty + i) * yw + 2 * tx + jj) * co;
            for (int q = 0; q < N; ++q) out[q] = tmp + (i * N + q) * co;
            transform_rows<N, M>(out, in, co, [](int q, int jj) constexpr { return at(jj, q); });
          }
          for (int q = 0; q < N; ++q) {  // dM[p][q] = sum_i A^T[i][p] r[i][q]
            const float* in[M];
            float*       out[N];
            for (int i = 0; i < M; ++i) in[i] = tmp + (i * N + q) * co;
            for (int p = 0; p < N; ++p) out[p] = dmt + ((p * N + q) * cols + col) * co;
            transform_rows<N, M>(out, in, co, [](int p, int i) constexpr { return at(i, p); });
          }
        }
    }
  });
  winograd::point_weight_grads(P, co, ci, cols, dmt, vt, du, s.par);  // dU_pq = dMt_pq^T Vt_pq
  // dw[o][i][r][c] = (G^T dU G)[r][c], via t [4][3][ci] and tmp [9][ci]
  s.par.for_range(co, 1, [&](std::int64_t lo, std::int64_t hi, int worker) {
    float* t   = s.worker + worker * s.worker_floats;
    float* tmp = t + N * K * ci;
    for (std::int64_t o = lo; o < hi; ++o) {
      for (int p = 0; p < N; ++p) {  // t[p][c] = sum_q G[q][c] dU[p][q]
        const float* in[N];
        float*       out[K];
        for (int q = 0; q < N; ++q) in[q] = du + ((p * N + q) * co + o) * ci;
        for (int c = 0; c < K; ++c) out[c] = t + (p * K + c) * ci;
        transform_rows<K, N>(out, in, ci, [](int c, int q) constexpr { return gm(q, c); });
      }
      for (int c = 0; c < K; ++c) {  // dw[r][c] = sum_p G[p][r] t[p][c]
        const float* in[N];
        float*       out[K];
        for (int p = 0; p < N; ++p) in[p] = t + (p * K + c) * ci;
        for (int r = 0; r < K; ++r) out[r] = tmp + (r * K + c) * ci;
        transform_rows<K, N>(out, in, ci, [](int r, int p) constexpr { return gm(p, r); });
      }
      for (std::int64_t i = 0; i < ci; ++i)
        for (int e = 0; e < 9; ++e) dw[(o * ci + i) * 9 + e] = tmp[e * ci + i];
    }
  });
}

}  // namespace loom::ops::winograd2d
