// oneDNN's convolutions (forward, backward data, backward weights) on the ResNet-18 shapes of
// loom's image model (N images of 84x84), one OpenMP thread per call, the batch in chunks of
// `chunk` images (partial weight gradients summed in order), as ops/conv2d_dnnl.cpp runs them.
// Layouts: "plain" (NCHW/OIHW as loom stores them: oneDNN then falls back to its GEMM kernels)
// or "any" (oneDNN's blocked layouts, the reorders in and out timed in). Best of 3 per shape.
//   loom_bench_conv_dnnl [N=128] [chunk=8] [plain|any] [resnet|unet]
// "unet": the small U-Net's 1-D convolutions (down dims 64/128/256, kernel 5, T = 16) as 2-D
// ones of height 1, N = the batch.
// Results and the decision they led to: docs/results.md, "oneDNN convolutions".
#include <dnnl.hpp>
#include <omp.h>

#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <string>
#include <vector>

using namespace dnnl;
using tag = memory::format_tag;
using dt  = memory::data_type;

// 2-D convolution ci -> co on h x w, kernel kh x kw, stride 1 x s (1-D) or s x s, padding ph x pw
struct Shape { int ci, co, h, w, kh, kw, sh, sw, ph, pw, reps; };
Shape square(int ci, int co, int h, int k, int s, int p, int reps) { return {ci, co, h, h, k, k, s, s, p, p, reps}; }
Shape line(int ci, int co, int t, int k, int s, int p, int reps) { return {ci, co, 1, t, 1, k, 1, s, 0, p, reps}; }

double now() { return std::chrono::duration<double>(std::chrono::steady_clock::now().time_since_epoch()).count(); }

int main(int argc, char** argv) {
  const int  n     = argc > 1 ? std::atoi(argv[1]) : 128;
  const int  chunk = argc > 2 ? std::atoi(argv[2]) : 8;
  const bool any   = argc > 3 && std::string(argv[3]) == "any";
  omp_set_num_threads(1);
  engine eng(engine::kind::cpu, 0);
  stream st(eng);
  const bool unet = argc > 4 && std::string(argv[4]) == "unet";
  // ResNet-18 at 84x84: (ci, co, input h, k, s, p, how many such convs)
  std::vector<Shape> shapes = {square(3, 64, 84, 7, 2, 3, 1),    square(64, 64, 21, 3, 1, 1, 4),   square(64, 128, 21, 3, 2, 1, 1),
                               square(128, 128, 11, 3, 1, 1, 3), square(64, 128, 21, 1, 2, 0, 1),  square(128, 256, 11, 3, 2, 1, 1),
                               square(256, 256, 6, 3, 1, 1, 3),  square(128, 256, 11, 1, 2, 0, 1), square(256, 512, 6, 3, 2, 1, 1),
                               square(512, 512, 3, 3, 1, 1, 3),  square(256, 512, 6, 1, 2, 0, 1)};
  // the small U-Net's kernel-5 and downsampling convolutions (ci, co, T, k, s, p, how many, roughly)
  if (unet)
    shapes = {line(2, 64, 16, 5, 1, 2, 1),   line(64, 64, 16, 5, 1, 2, 6),   line(64, 128, 8, 5, 1, 2, 1), line(128, 128, 8, 5, 1, 2, 5),
              line(128, 256, 4, 5, 1, 2, 1), line(256, 256, 4, 5, 1, 2, 7),  line(512, 128, 4, 5, 1, 2, 1), line(256, 64, 8, 5, 1, 2, 1),
              line(64, 64, 16, 3, 2, 1, 1),  line(128, 128, 8, 3, 2, 1, 1)};
  double tot[3] = {0, 0, 0}, totf = 0;
  for (const Shape& sh : shapes) {
    const int ho = (sh.h + 2 * sh.ph - sh.kh) / sh.sh + 1, wo = (sh.w + 2 * sh.pw - sh.kw) / sh.sw + 1;
    memory::dims src_d = {chunk, sh.ci, sh.h, sh.w}, w_d = {sh.co, sh.ci, sh.kh, sh.kw}, dst_d = {chunk, sh.co, ho, wo};
    memory::dims strides = {sh.sh, sh.sw}, pads = {sh.ph, sh.pw};
    auto         src_p = memory::desc(src_d, dt::f32, tag::nchw), w_p = memory::desc(w_d, dt::f32, tag::oihw),
         dst_p = memory::desc(dst_d, dt::f32, tag::nchw);
    auto src_a = any ? memory::desc(src_d, dt::f32, tag::any) : src_p, w_a = any ? memory::desc(w_d, dt::f32, tag::any) : w_p,
         dst_a = any ? memory::desc(dst_d, dt::f32, tag::any) : dst_p;
    primitive_attr attr;
    attr.set_scratchpad_mode(scratchpad_mode::user);
    auto fd  = convolution_forward::desc(prop_kind::forward_training, algorithm::convolution_direct, src_a, w_a, dst_a, strides,
                                         pads, pads);
    auto fpd = convolution_forward::primitive_desc(fd, attr, eng);
    auto bdd = convolution_backward_data::desc(algorithm::convolution_direct, src_a, w_a, dst_a, strides, pads, pads);
    auto bdpd = convolution_backward_data::primitive_desc(bdd, attr, eng, fpd);
    auto bwd  = convolution_backward_weights::desc(algorithm::convolution_direct, src_a, w_a, dst_a, strides, pads, pads);
    auto bwpd = convolution_backward_weights::primitive_desc(bwd, attr, eng, fpd);
    std::vector<float> x(size_t(n) * sh.ci * sh.h * sh.w, 0.5f), w(size_t(sh.co) * sh.ci * sh.kh * sh.kw, 0.01f),
        y(size_t(n) * sh.co * ho * wo), dy(y.size(), 0.1f), dx(x.size()), dw(w.size()), dwp(w.size());
    size_t spad = std::max({fpd.scratchpad_desc().get_size(), bdpd.scratchpad_desc().get_size(), bwpd.scratchpad_desc().get_size()});
    std::vector<char> sp(spad + 64);
    memory            spm(memory::desc({static_cast<memory::dim>(spad)}, dt::u8, tag::x), eng, sp.data());
    // internal-format buffers
    auto mk = [&](const memory::desc& d) { return memory(d, eng); };
    memory fsrc = mk(fpd.src_desc()), fw = mk(fpd.weights_desc()), fdst = mk(fpd.dst_desc());
    memory bdsrc = mk(bdpd.diff_src_desc()), bdw = mk(bdpd.weights_desc()), bddst = mk(bdpd.diff_dst_desc());
    memory bwsrc = mk(bwpd.src_desc()), bwdw = mk(bwpd.diff_weights_desc()), bwddst = mk(bwpd.diff_dst_desc());
    convolution_forward        fwd(fpd);
    convolution_backward_data  bwdd(bdpd);
    convolution_backward_weights bwdw_p(bwpd);
    const double flops = 2.0 * n * sh.co * ho * wo * sh.ci * sh.kh * sh.kw * sh.reps;
    totf += flops;
    double t[3] = {1e30, 1e30, 1e30};
    for (int rep = 0; rep < 3; ++rep) {
      // forward
      double t0 = now();
      for (int b0 = 0; b0 < n; b0 += chunk) {
        memory xs(src_p, eng, x.data() + size_t(b0) * sh.ci * sh.h * sh.w), ws(w_p, eng, w.data()),
            ys(dst_p, eng, y.data() + size_t(b0) * sh.co * ho * wo);
        memory s = xs, ww = ws, d = ys;
        if (fsrc.get_desc() != src_p) reorder(xs, fsrc).execute(st, xs, fsrc), s = fsrc;
        if (fw.get_desc() != w_p) reorder(ws, fw).execute(st, ws, fw), ww = fw;
        if (fdst.get_desc() != dst_p) d = fdst;
        fwd.execute(st, {{DNNL_ARG_SRC, s}, {DNNL_ARG_WEIGHTS, ww}, {DNNL_ARG_DST, d}, {DNNL_ARG_SCRATCHPAD, spm}});
        if (d != ys) reorder(d, ys).execute(st, d, ys);
      }
      t[0] = std::min(t[0], (now() - t0) * sh.reps);
      // backward data
      t0 = now();
      for (int b0 = 0; b0 < n; b0 += chunk) {
        memory dxs(src_p, eng, dx.data() + size_t(b0) * sh.ci * sh.h * sh.w), ws(w_p, eng, w.data()),
            dys(dst_p, eng, dy.data() + size_t(b0) * sh.co * ho * wo);
        memory s = dxs, ww = ws, d = dys;
        if (bddst.get_desc() != dst_p) reorder(dys, bddst).execute(st, dys, bddst), d = bddst;
        if (bdw.get_desc() != w_p) reorder(ws, bdw).execute(st, ws, bdw), ww = bdw;
        if (bdsrc.get_desc() != src_p) s = bdsrc;
        bwdd.execute(st, {{DNNL_ARG_DIFF_SRC, s}, {DNNL_ARG_WEIGHTS, ww}, {DNNL_ARG_DIFF_DST, d}, {DNNL_ARG_SCRATCHPAD, spm}});
        if (s != dxs) reorder(s, dxs).execute(st, s, dxs);
      }
      t[1] = std::min(t[1], (now() - t0) * sh.reps);
      // backward weights (per chunk partial dw, summed in order)
      t0 = now();
      for (int b0 = 0; b0 < n; b0 += chunk) {
        memory xs(src_p, eng, x.data() + size_t(b0) * sh.ci * sh.h * sh.w), dws(w_p, eng, dwp.data()),
            dys(dst_p, eng, dy.data() + size_t(b0) * sh.co * ho * wo);
        memory s = xs, ww = dws, d = dys;
        if (bwsrc.get_desc() != src_p) reorder(xs, bwsrc).execute(st, xs, bwsrc), s = bwsrc;
        if (bwddst.get_desc() != dst_p) reorder(dys, bwddst).execute(st, dys, bwddst), d = bwddst;
        if (bwdw.get_desc() != w_p) ww = bwdw;
        bwdw_p.execute(st, {{DNNL_ARG_SRC, s}, {DNNL_ARG_DIFF_WEIGHTS, ww}, {DNNL_ARG_DIFF_DST, d}, {DNNL_ARG_SCRATCHPAD, spm}});
        if (ww != dws) reorder(ww, dws).execute(st, ww, dws);
        for (size_t i = 0; i < dw.size(); ++i) dw[i] = b0 == 0 ? dwp[i] : dw[i] + dwp[i];
      }
      t[2] = std::min(t[2], (now() - t0) * sh.reps);
    }
    std::printf("ci %3d co %3d %2dx%-2d k %dx%d s %d x%d: fwd %7.2f ms (%5.1f GF/s) bwd_d %7.2f (%5.1f) bwd_w %7.2f (%5.1f)  [%s | %s]\n",
                sh.ci, sh.co, sh.h, sh.w, sh.kh, sh.kw, sh.sw, sh.reps, t[0] * 1e3, flops / t[0] / 1e9, t[1] * 1e3, flops / t[1] / 1e9,
                t[2] * 1e3, flops / t[2] / 1e9, fpd.impl_info_str(), bwpd.impl_info_str());
    for (int i = 0; i < 3; ++i) tot[i] += t[i];
  }
  std::printf("total (%s, 1 thread, N=%d, chunk %d, %s): fwd %.1f ms bwd_d %.1f bwd_w %.1f = %.1f ms; %.1f GFLOP each pass\n", unet ? "unet" : "resnet", n, chunk,
              any ? "any" : "plain", tot[0] * 1e3, tot[1] * 1e3, tot[2] * 1e3, (tot[0] + tot[1] + tot[2]) * 1e3, totf / 1e9);
}
