// The LSTM recurrence of models/lstm.py with each step's element-wise work fused into one pass.
//
// Why: at our sizes (hidden 64 over ~1,000 sequences in the encoder, 128 over 128 in the decoder)
// a training step spends as much time in the dozen small element-wise ops per recurrent step, and in
// dispatching them, as in the matrix products. Here each step is one addmm plus one loop over the
// (H, N) state (forward), or two addmm plus one loop (backward). Same layout and math as
// models/lstm.py's Python path (state transposed (H, N), gate order i, f, g, o, float32), which the
// tests check it against. Compiled on first use by torch.utils.cpp_extension (models/lstm.py); where
// no compiler is found the Python path runs instead.
#include <torch/extension.h>
#include <ATen/Parallel.h>

#include <atomic>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <vector>

namespace {

constexpr int64_t kGrain = 4096;  // elements per parallel chunk

// Built with -ffast-math (so that exp vectorises): no inf or NaN may arise inside, hence the clamps
// (σ(±88) and tanh(±44) are ±1 or 0 in float32 anyway), and a non-finite input is detected from its
// bits (which fast-math cannot assume away) and reported, for the caller to rerun the exact path.
inline float sigmoid(float x) { return 1.0f / (1.0f + std::exp(-std::fmin(std::fmax(x, -88.0f), 88.0f))); }
inline float tanh_fast(float x) { return 1.0f - 2.0f / (std::exp(2.0f * std::fmin(std::fmax(x, -44.0f), 44.0f)) + 1.0f); }
inline uint32_t non_finite(float x) {
  uint32_t bits;
  std::memcpy(&bits, &x, sizeof bits);
  return (bits & 0x7f800000u) == 0x7f800000u;
}

// One chunk [lo, hi) of a forward step. A plain function of raw pointers rather than the body of the
// parallel_for lambda: inside the lambda GCC 12 left this loop scalar (the built kernel called libm's
// scalar expf), here it vectorises with the vector expf of glibc's libmvec (-ffast-math, omp simd).
uint32_t forward_chunk(float* __restrict ai, float* __restrict af, float* __restrict ag, float* __restrict ao,
                       const float* __restrict c_prev, float* __restrict c, float* __restrict tc,
                       float* __restrict h, int64_t lo, int64_t hi) {
  uint32_t chunk_bad = 0;
#pragma omp simd reduction(| : chunk_bad)
  for (int64_t k = lo; k < hi; ++k) {
    chunk_bad |= non_finite(ai[k]) | non_finite(af[k]) | non_finite(ag[k]) | non_finite(ao[k]);
    const float i = sigmoid(ai[k]), f = sigmoid(af[k]), g = tanh_fast(ag[k]), o = sigmoid(ao[k]);
    ai[k] = i;
    af[k] = f;
    ag[k] = g;
    ao[k] = o;
    const float cc = (c_prev ? f * c_prev[k] : 0.0f) + i * g;
    const float t = tanh_fast(cc);
    c[k] = cc;
    tc[k] = t;
    h[k] = o * t;
  }
  return chunk_bad;
}

// a (4H·N, pre-activations in, activations out), c_prev (H·N or null at t = 0) → c, tanh(c), h;
// true where a pre-activation was inf or NaN
bool step_forward(float* a, const float* c_prev, float* c, float* tc, float* h, int64_t hn) {
  std::atomic<uint32_t> bad{0};
  at::parallel_for(0, hn, kGrain, [&](int64_t lo, int64_t hi) {
    bad |= forward_chunk(a, a + hn, a + 2 * hn, a + 3 * hn, c_prev, c, tc, h, lo, hi);
  });
  return bad.load() != 0;
}

// one step back: dh (H·N) and dc (H·N, updated to the gradient w.r.t. c_{t-1}) → d (4H·N)
void step_backward(const float* a, const float* tc, const float* c_prev, const float* dh, float* dc, float* d,
                   int64_t hn) {
  at::parallel_for(0, hn, kGrain, [&](int64_t lo, int64_t hi) {
#pragma omp simd
    for (int64_t k = lo; k < hi; ++k) {
      const float i = a[k], f = a[hn + k], g = a[2 * hn + k], o = a[3 * hn + k], t = tc[k], dhk = dh[k];
      const float dct = dc[k] + dhk * o * (1.0f - t * t);
      d[k] = dct * g * i * (1.0f - i);
      d[2 * hn + k] = dct * i * (1.0f - g * g);
      d[3 * hn + k] = dhk * t * o * (1.0f - o);
      if (c_prev) {
        d[hn + k] = dct * c_prev[k] * f * (1.0f - f);
        dc[k] = dct * f;
      } else {
        d[hn + k] = 0.0f;
        dc[k] = 0.0f;
      }
    }
  });
}

}  // namespace

// gx (T, 4H, N) or (4H, N) for a constant input, w_hh (4H, H) → [h (T, H, N), acts, cells, tanh(c)];
// without ``save`` one buffer of acts and tanh(c) and two of cells are reused (inference). An empty
// list where a pre-activation was inf or NaN (the caller reruns the exact Python path).
std::vector<at::Tensor> forward(const at::Tensor& gx, const at::Tensor& w_hh, int64_t steps, bool save) {
  TORCH_CHECK(gx.scalar_type() == at::kFloat && w_hh.scalar_type() == at::kFloat, "float32 only");
  TORCH_CHECK(gx.is_contiguous() && w_hh.is_contiguous(), "contiguous inputs only");
  const bool constant = gx.dim() == 2;
  const int64_t hid = w_hh.size(1), n = gx.size(-1), hn = hid * n;
  const int64_t k = save ? steps : 1, kc = save ? steps : 2;
  at::Tensor acts = at::empty({k, 4 * hid, n}, gx.options());
  at::Tensor cells = at::empty({kc, hid, n}, gx.options());
  at::Tensor tanh_c = at::empty({k, hid, n}, gx.options());
  at::Tensor hs = at::empty({steps, hid, n}, gx.options());
  for (int64_t t = 0; t < steps; ++t) {
    at::Tensor a = acts[t % k];
    const at::Tensor g_in = constant ? gx : gx[t];
    if (t == 0) {
      a.copy_(g_in);
    } else {
      at::addmm_out(a, g_in, w_hh, hs[t - 1]);
    }
    float* c_prev = t > 0 ? cells[(t - 1) % kc].data_ptr<float>() : nullptr;
    if (step_forward(a.data_ptr<float>(), c_prev, cells[t % kc].data_ptr<float>(), tanh_c[t % k].data_ptr<float>(),
                     hs[t].data_ptr<float>(), hn)) {
      return {};
    }
  }
  return {hs, acts, cells, tanh_c};
}

// the gradients (gx, w_hh) of ``forward(save=true)`` given grad_h (T, H, N)
std::vector<at::Tensor> backward(const at::Tensor& grad_h_in, const at::Tensor& w_hh, const at::Tensor& acts,
                                 const at::Tensor& cells, const at::Tensor& tanh_c, const at::Tensor& hs,
                                 bool constant) {
  const at::Tensor grad_h = grad_h_in.contiguous();
  const int64_t steps = hs.size(0), hid = hs.size(1), n = hs.size(2), hn = hid * n;
  at::Tensor d_gates = at::empty({steps, 4 * hid, n}, hs.options());
  at::Tensor grad_w = at::zeros_like(w_hh);
  const at::Tensor w_t = w_hh.t();
  at::Tensor dh = grad_h[steps - 1].clone();
  at::Tensor dc = at::zeros({hid, n}, hs.options());
  for (int64_t t = steps - 1; t >= 0; --t) {
    at::Tensor d = d_gates[t];
    const float* c_prev = t > 0 ? cells[t - 1].data_ptr<float>() : nullptr;
    step_backward(acts[t].data_ptr<float>(), tanh_c[t].data_ptr<float>(), c_prev, dh.data_ptr<float>(),
                  dc.data_ptr<float>(), d.data_ptr<float>(), hn);
    if (t > 0) {
      grad_w.addmm_(d, hs[t - 1].t());
      at::addmm_out(dh, grad_h[t - 1], w_t, d);
    }
  }
  return {constant ? d_gates.sum(0) : d_gates, grad_w};
}

PYBIND11_MODULE(TORCH_EXTENSION_NAME, m) {
  m.def("forward", &forward, "fused LSTM recurrence, forward");
  m.def("backward", &backward, "fused LSTM recurrence, backward");
}
