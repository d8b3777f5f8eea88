#include "ops/conv2d_dnnl.h"

#include <omp.h>

#include <array>
#include <cstring>
#include <dnnl.hpp>
#include <map>
#include <memory>
#include <mutex>
#include <optional>

#include "common/error.h"
#include "ops/kernel.h"

namespace loom::ops::dnnl_conv {

namespace {

using dnnl::memory;
using tag = memory::format_tag;

// Never destroyed: TBB workers' thread_local streams (below) refer to it and are destroyed at
// thread exit, which can come after static destruction.
dnnl::engine& cpu_engine() {
  static dnnl::engine* e = new dnnl::engine(dnnl::engine::kind::cpu, 0);
  return *e;
}

// oneDNN here is the OpenMP build: without this, each call would start a team of all cores
// inside a loom work item. The team size is per thread (OpenMP's nthreads-var ICV).
void single_threaded() {
  thread_local bool set = false;
  if (!set) omp_set_num_threads(1), set = true;
}

dnnl::stream& thread_stream() {
  thread_local dnnl::stream s(cpu_engine());
  return s;
}

constexpr std::size_t kAlign = 64;
std::size_t           align_up(std::size_t bytes) { return (bytes + kAlign - 1) / kAlign * kAlign; }

// The pass's three tensors in a uniform order: A and B are inputs, OUT the output.
//   forward:          A = x (src),        B = w (weights),  OUT = y (dst)
//   backward_data:    A = dy (diff_dst),  B = w (weights),  OUT = dx (diff_src)
//   backward_weights: A = dy (diff_dst),  B = x (src),      OUT = dw (diff_weights)
// Per chunk of images: A always; B only for backward_weights (weights are whole tensors); OUT
// for forward and backward_data (backward_weights writes one whole partial dw per chunk).
bool b_per_chunk(Pass pass) { return pass == Pass::backward_weights; }
int  arg_a(Pass pass) { return pass == Pass::forward ? DNNL_ARG_SRC : DNNL_ARG_DIFF_DST; }
int  arg_b(Pass pass) { return pass == Pass::backward_weights ? DNNL_ARG_SRC : DNNL_ARG_WEIGHTS; }
int  arg_out(Pass pass) {
  return pass == Pass::forward ? DNNL_ARG_DST : pass == Pass::backward_data ? DNNL_ARG_DIFF_SRC : DNNL_ARG_DIFF_WEIGHTS;
}

// a reorder between a plain and a blocked layout, or nothing when oneDNN chose the plain one
struct Relayout {
  std::optional<dnnl::reorder> prim;
  std::size_t                  scratchpad = 0;
};
Relayout relayout(const memory::desc& from, const memory::desc& to) {
  if (from == to) return {};
  dnnl::primitive_attr attr;
  attr.set_scratchpad_mode(dnnl::scratchpad_mode::user);
  const dnnl::reorder::primitive_desc pd(cpu_engine(), from, cpu_engine(), to, attr);
  return {dnnl::reorder(pd), pd.scratchpad_desc().get_size()};
}

// one chunk size's primitive and layouts
struct ChunkPrims {
  dnnl::primitive conv;
  memory::desc    a_plain, a_blk, b_plain, b_blk, out_plain, out_blk;
  Relayout        a_in, b_in, out_back;
  std::size_t     scratchpad = 0;  // the largest of the conv's and the reorders'
};

struct Plan {
  std::int64_t chunk = 0, n_chunks = 0;
  ChunkPrims   full, last;  // `last` serves the final chunk (fewer images when chunk does not divide b)
  // per-worker scratch: [A blocked | B blocked | OUT blocked | scratchpad], bytes
  std::size_t a_off = 0, b_off = 0, out_off = 0, pad_off = 0, worker_bytes = 0;
  // shared scratch: blocked weights (forward, backward_data) or n_chunks partial dw
  std::size_t partial_bytes = 0, shared_bytes = 0;
};

memory::desc plain(const memory::dims& d, tag t) { return memory::desc(d, memory::data_type::f32, t); }
memory::desc any(const memory::dims& d) { return memory::desc(d, memory::data_type::f32, tag::any); }

// the primitive for chunks of n images; `weights` fixes the (diff) weights layout so that every
// chunk size of one plan agrees on it (nullptr: oneDNN's choice)
ChunkPrims make_chunk(Pass pass, const ConvGeometry& g, std::int64_t n, const memory::desc* weights) {
  const memory::dims x_d{n, g.ci, g.h, g.w}, w_d{g.co, g.ci, g.kh, g.kw}, y_d{n, g.co, g.ho, g.wo};
  const memory::dims stride{g.sh, g.sw}, pad{g.ph, g.pw};
  const memory::desc w_choice = weights ? *weights : any(w_d);
  dnnl::primitive_attr attr;
  attr.set_scratchpad_mode(dnnl::scratchpad_mode::user);
  const auto fwd_desc = dnnl::convolution_forward::desc(dnnl::prop_kind::forward_training, dnnl::algorithm::convolution_direct,
                                                        any(x_d), w_choice, any(y_d), stride, pad, pad);
  const dnnl::convolution_forward::primitive_desc fwd(fwd_desc, attr, cpu_engine());
  ChunkPrims                                      p;
  std::size_t                                     conv_pad = 0;
  switch (pass) {
    case Pass::forward:
      p.conv     = dnnl::convolution_forward(fwd);
      p.a_plain  = plain(x_d, tag::nchw), p.a_blk = fwd.src_desc();
      p.b_plain  = plain(w_d, tag::oihw), p.b_blk = fwd.weights_desc();
      p.out_plain = plain(y_d, tag::nchw), p.out_blk = fwd.dst_desc();
      conv_pad   = fwd.scratchpad_desc().get_size();
      break;
    case Pass::backward_data: {
      const auto d = dnnl::convolution_backward_data::desc(dnnl::algorithm::convolution_direct, any(x_d), w_choice, any(y_d),
                                                           stride, pad, pad);
      const dnnl::convolution_backward_data::primitive_desc pd(d, attr, cpu_engine(), fwd);
      p.conv      = dnnl::convolution_backward_data(pd);
      p.a_plain   = plain(y_d, tag::nchw), p.a_blk = pd.diff_dst_desc();
      p.b_plain   = plain(w_d, tag::oihw), p.b_blk = pd.weights_desc();
      p.out_plain = plain(x_d, tag::nchw), p.out_blk = pd.diff_src_desc();
      conv_pad    = pd.scratchpad_desc().get_size();
      break;
    }
    case Pass::backward_weights: {
      const auto d = dnnl::convolution_backward_weights::desc(dnnl::algorithm::convolution_direct, any(x_d), w_choice, any(y_d),
                                                              stride, pad, pad);
      const dnnl::convolution_backward_weights::primitive_desc pd(d, attr, cpu_engine(), fwd);
      p.conv      = dnnl::convolution_backward_weights(pd);
      p.a_plain   = plain(y_d, tag::nchw), p.a_blk = pd.diff_dst_desc();
      p.b_plain   = plain(x_d, tag::nchw), p.b_blk = pd.src_desc();
      p.out_plain = plain(w_d, tag::oihw), p.out_blk = pd.diff_weights_desc();
      conv_pad    = pd.scratchpad_desc().get_size();
      break;
    }
  }
  p.a_in       = relayout(p.a_plain, p.a_blk);
  p.b_in       = relayout(p.b_plain, p.b_blk);
  p.out_back   = relayout(p.out_blk, p.out_plain);
  p.scratchpad = std::max({conv_pad, p.a_in.scratchpad, p.b_in.scratchpad, p.out_back.scratchpad});
  return p;
}

const memory::desc& weights_layout(Pass pass, const ChunkPrims& p) { return pass == Pass::backward_weights ? p.out_blk : p.b_blk; }

std::unique_ptr<Plan> make_plan(Pass pass, const ConvGeometry& g) {
  auto plan      = std::make_unique<Plan>();
  Plan& P        = *plan;
  P.chunk        = chunk_images(g.b);
  P.n_chunks     = (g.b + P.chunk - 1) / P.chunk;
  P.full         = make_chunk(pass, g, P.chunk, nullptr);
  const std::int64_t tail = g.b - (P.n_chunks - 1) * P.chunk;
  P.last         = tail == P.chunk ? P.full : make_chunk(pass, g, tail, &weights_layout(pass, P.full));
  auto size_of   = [&](auto member) {  // the larger of the two chunk sizes' buffers, if blocked
    std::size_t s = 0;
    for (const ChunkPrims* c : {&P.full, &P.last}) s = std::max(s, align_up((c->*member).get_size()));
    return s;
  };
  auto blocked = [&](Relayout ChunkPrims::*r) { return (P.full.*r).prim.has_value() || (P.last.*r).prim.has_value(); };
  const bool b_chunk = b_per_chunk(pass);
  P.a_off            = 0;
  P.b_off            = P.a_off + (blocked(&ChunkPrims::a_in) ? size_of(&ChunkPrims::a_blk) : 0);
  P.out_off          = P.b_off + (b_chunk && blocked(&ChunkPrims::b_in) ? size_of(&ChunkPrims::b_blk) : 0);
  P.pad_off          = P.out_off + (!b_chunk && blocked(&ChunkPrims::out_back) ? size_of(&ChunkPrims::out_blk) : 0);
  P.worker_bytes     = P.pad_off + align_up(std::max(P.full.scratchpad, P.last.scratchpad));
  if (b_chunk) {
    P.partial_bytes = align_up(P.full.out_blk.get_size());
    P.shared_bytes  = P.partial_bytes * static_cast<std::size_t>(P.n_chunks);
  } else {
    P.shared_bytes = P.full.b_in.prim ? align_up(P.full.b_blk.get_size()) : 0;
  }
  return plan;
}

// primitives are created once per (pass, geometry) and shared by all graphs of the process
const Plan& plan_for(Pass pass, const ConvGeometry& g) {
  using Key = std::array<std::int64_t, 14>;
  static std::mutex                            mu;
  static std::map<Key, std::unique_ptr<Plan>> plans;
  const Key key{static_cast<std::int64_t>(pass), g.b, g.ci, g.h, g.w, g.co, g.ho, g.wo, g.kh, g.kw, g.sh, g.sw, g.ph, g.pw};
  std::lock_guard<std::mutex> lock(mu);
  auto&                       slot = plans[key];
  if (!slot) {
    single_threaded();  // the team size at creation decides the kernels' own thread split
    try {
      slot = make_plan(pass, g);
    } catch (const dnnl::error& e) {
      plans.erase(key);
      throw Error(fmt::format("convolution via oneDNN: no kernel for x [{}, {}, {}, {}], w [{}, {}, {}, {}], stride {}x{}, pad {}x{}: {}",
                              g.b, g.ci, g.h, g.w, g.co, g.ci, g.kh, g.kw, g.sh, g.sw, g.ph, g.pw, e.what()));
    }
  }
  return *slot;
}

std::size_t bytes_to_floats(std::size_t b) { return (b + sizeof(float) - 1) / sizeof(float); }

}  // namespace

std::int64_t chunk_images(std::int64_t b) {
  if (b <= 64) return std::max<std::int64_t>(1, (b + 1) / 2);
  return std::max<std::int64_t>(32, (b + 7) / 8);
}

std::int64_t worker_scratch_floats(Pass pass, const ConvGeometry& g) {
  return static_cast<std::int64_t>(bytes_to_floats(plan_for(pass, g).worker_bytes + kAlign));
}
std::int64_t shared_scratch_floats(Pass pass, const ConvGeometry& g) {
  return static_cast<std::int64_t>(bytes_to_floats(plan_for(pass, g).shared_bytes + kAlign));
}

void run(Pass pass, const ConvGeometry& g, const float* a, const float* b, float* out, const graph::KernelCtx& c) {
  const Plan& P = plan_for(pass, g);
  single_threaded();
  auto aligned = [](void* p) {
    return reinterpret_cast<char*>((reinterpret_cast<std::uintptr_t>(p) + kAlign - 1) / kAlign * kAlign);
  };
  char*              shared  = P.shared_bytes ? aligned(c.shared) : nullptr;
  const bool         b_chunk = b_per_chunk(pass);
  const std::int64_t a_img   = pass == Pass::forward ? g.ci * g.h * g.w : g.co * g.ho * g.wo;  // floats per image
  const std::int64_t b_img = g.ci * g.h * g.w, out_img = pass == Pass::forward ? g.co * g.ho * g.wo : g.ci * g.h * g.w;
  dnnl::engine&      eng = cpu_engine();

  // scratchpad for a reorder made outside the work items (worker 0's scratch is free then)
  auto outside_pad = [&](const Relayout& r) {
    return memory(memory::desc({static_cast<memory::dim>(std::max<std::size_t>(r.scratchpad, 1))}, memory::data_type::u8, tag::x),
                  eng, aligned(c.scratch) + P.pad_off);
  };
  // the whole weights into the kernels' layout, once (forward, backward_data)
  const void* b_ready = b;
  if (!b_chunk && P.full.b_in.prim) {
    memory from(P.full.b_plain, eng, const_cast<float*>(b)), to(P.full.b_blk, eng, shared);
    P.full.b_in.prim->execute(thread_stream(), {{DNNL_ARG_FROM, from}, {DNNL_ARG_TO, to}, {DNNL_ARG_SCRATCHPAD, outside_pad(P.full.b_in)}});
    b_ready = shared;
  }

  c.par.for_range(P.n_chunks, 1, [&](std::int64_t lo, std::int64_t hi, int worker) {
    single_threaded();
    dnnl::stream& s  = thread_stream();
    char*         wk = aligned(c.scratch + worker * c.scratch_floats);
    for (std::int64_t chunk = lo; chunk < hi; ++chunk) {
      const ChunkPrims&  cp = chunk == P.n_chunks - 1 ? P.last : P.full;
      const std::int64_t b0 = chunk * P.chunk;
      memory             pad(memory::desc({static_cast<memory::dim>(std::max<std::size_t>(cp.scratchpad, 1))},
                                          memory::data_type::u8, tag::x),
                             eng, wk + P.pad_off);
      auto into = [&](const Relayout& r, const memory::desc& from_d, const memory::desc& to_d, const float* src, char* buf) {
        memory from(from_d, eng, const_cast<float*>(src));
        if (!r.prim) return from;
        memory to(to_d, eng, buf);
        r.prim->execute(s, {{DNNL_ARG_FROM, from}, {DNNL_ARG_TO, to}, {DNNL_ARG_SCRATCHPAD, pad}});
        return to;
      };
      const memory a_mem = into(cp.a_in, cp.a_plain, cp.a_blk, a + b0 * a_img, wk + P.a_off);
      const memory b_mem = b_chunk ? into(cp.b_in, cp.b_plain, cp.b_blk, b + b0 * b_img, wk + P.b_off)
                                   : memory(cp.b_blk, eng, const_cast<void*>(b_ready));
      memory out_plain, out_mem;
      if (b_chunk) out_mem = memory(cp.out_blk, eng, shared + static_cast<std::size_t>(chunk) * P.partial_bytes);
      else {
        out_plain = memory(cp.out_plain, eng, out + b0 * out_img);
        out_mem   = cp.out_back.prim ? memory(cp.out_blk, eng, wk + P.out_off) : out_plain;
      }
      cp.conv.execute(s, {{arg_a(pass), a_mem}, {arg_b(pass), b_mem}, {arg_out(pass), out_mem}, {DNNL_ARG_SCRATCHPAD, pad}});
      if (!b_chunk && cp.out_back.prim)
        cp.out_back.prim->execute(s, {{DNNL_ARG_FROM, out_mem}, {DNNL_ARG_TO, out_plain}, {DNNL_ARG_SCRATCHPAD, pad}});
    }
  });
  if (!b_chunk) return;

  // dw = the chunks' partial gradients summed in chunk order (padding lanes stay zero), then to OIHW
  auto*              p0 = reinterpret_cast<float*>(shared);
  const std::int64_t n  = static_cast<std::int64_t>(P.full.out_blk.get_size() / sizeof(float));
  const std::int64_t stride = static_cast<std::int64_t>(P.partial_bytes / sizeof(float));
  for_blocks(c.par, n, 4096, [&](std::int64_t lo, std::int64_t hi) {
    for (std::int64_t k = 1; k < P.n_chunks; ++k) {
      const float* pk = p0 + k * stride;
      for (std::int64_t i = lo; i < hi; ++i) p0[i] += pk[i];
    }
  });
  memory sum(P.full.out_blk, eng, p0), dw(P.full.out_plain, eng, out);
  if (P.full.out_back.prim) {
    P.full.out_back.prim->execute(thread_stream(),
                                  {{DNNL_ARG_FROM, sum}, {DNNL_ARG_TO, dw}, {DNNL_ARG_SCRATCHPAD, outside_pad(P.full.out_back)}});
  } else {
    std::memcpy(out, p0, static_cast<std::size_t>(n) * sizeof(float));
  }
}

}  // namespace loom::ops::dnnl_conv
