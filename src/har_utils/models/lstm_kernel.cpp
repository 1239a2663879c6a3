// Training forward and backward of a one-layer LSTM of which only the last hidden state is used
// (the thesis's LSTM streams: LSTM -> last h -> Dense), for har_utils/models/lstm_kernel.py.
//
// Same equations as torch.nn.LSTM (gate order i, f, g, o; zero initial state). What it saves
// over nn.LSTM's oneDNN kernel on the thesis's small shapes (B 512, w 3-15, F = H 5-59):
//  * the first step's recurrent product and its gradient (the initial state is zero);
//  * the input gradient when the input needs none (training data);
//  * gradients of every step's h and c output (only h_last has one);
//  * per-operation overhead: each step's gates are activated in one pass, and the batch is split
//    once per call over torch's threads (each thread runs its rows' recurrent products itself)
//    instead of every tiny product and elementwise operation being split and synchronised.
// Built with -O3 -march=native -ffast-math -fopenmp (compile only, never at link time: linking
// with -ffast-math would switch the whole process's float unit to flush denormals to zero).
// -ffast-math is what lets gcc call glibc's vector expf; nothing here compares floats or relies
// on the signs of zeros, so inf and NaN flow through as in nn.LSTM.
#include <ATen/ATen.h>
#include <ATen/Parallel.h>
#include <torch/library.h>
#include <math.h>
#include <vector>

namespace {

inline float sigmoid(float x) { return 1.0f / (1.0f + expf(-x)); }

// Rows [b0, b1) of one step. gates (B, 4H), gate order i, f, g, o (nn.LSTM's): pre-activations
// in, activations out. c_prev nullptr = zero state. Writes c, tanh(c), h = o * tanh(c).
// The transcendental work runs in flat loops over contiguous rows (tanh x = 2 sigmoid(2x) - 1),
// which gcc turns into calls of glibc's vector expf: loops of H (59) per row would leave a
// scalar remainder per row that costs more than all the vector work.
void cell_forward(int64_t b0, int64_t b1, int64_t H, float* gates, const float* c_prev, float* c,
                  float* tanh_c, float* h) {
  const int64_t G = 4 * H;
  for (int64_t b = b0; b < b1; b++)
    for (int64_t j = 2 * H; j < 3 * H; j++) gates[b * G + j] *= 2.0f;
  for (int64_t k = b0 * G; k < b1 * G; k++) gates[k] = sigmoid(gates[k]);
  for (int64_t b = b0; b < b1; b++) {
    const float* gi = gates + b * G;
    const float* gf = gi + H;
    float* gg = gates + b * G + 2 * H;
    float* cb = c + b * H;
    if (c_prev) {
      const float* cp = c_prev + b * H;
      for (int64_t j = 0; j < H; j++) { const float g = 2.0f * gg[j] - 1.0f; gg[j] = g; cb[j] = gf[j] * cp[j] + gi[j] * g; }
    } else {
      for (int64_t j = 0; j < H; j++) { const float g = 2.0f * gg[j] - 1.0f; gg[j] = g; cb[j] = gi[j] * g; }
    }
  }
  for (int64_t k = b0 * H; k < b1 * H; k++) tanh_c[k] = 2.0f * sigmoid(2.0f * c[k]) - 1.0f;
  for (int64_t b = b0; b < b1; b++) {
    const float* go = gates + b * G + 3 * H;
    const float* tb = tanh_c + b * H;
    float* hb = h + b * H;
    for (int64_t j = 0; j < H; j++) hb[j] = go[j] * tb[j];
  }
}

// Back through rows [b0, b1) of one step: act = that step's activations, dh = gradient of its h,
// dc = gradient of its c from later steps in, of the previous step's c out; writes the
// pre-activation gradients dgates (B, 4H).
void cell_backward(int64_t b0, int64_t b1, int64_t H, const float* act, const float* c_prev,
                   const float* tanh_c, const float* dh, float* dc, float* dgates) {
  const int64_t G = 4 * H;
  for (int64_t b = b0; b < b1; b++) {
    const float* ai = act + b * G;
    const float* af = ai + H;
    const float* ag = ai + 2 * H;
    const float* ao = ai + 3 * H;
    const float* tb = tanh_c + b * H;
    const float* db = dh + b * H;
    float* dcb = dc + b * H;
    float* di = dgates + b * G;
    float* df = di + H;
    float* dg = di + 2 * H;
    float* dout = di + 3 * H;
    const float* cp = c_prev ? c_prev + b * H : nullptr;
    for (int64_t j = 0; j < H; j++) {
      const float i = ai[j], f = af[j], g = ag[j], o = ao[j], t = tb[j], d = db[j];
      const float dcc = dcb[j] + d * o * (1.0f - t * t);
      dout[j] = d * t * o * (1.0f - o);
      di[j] = dcc * g * i * (1.0f - i);
      dg[j] = dcc * i * (1.0f - g * g);
      df[j] = cp ? dcc * cp[j] * f * (1.0f - f) : 0.0f;
      dcb[j] = dcc * f;
    }
  }
}

void check(const at::Tensor& t, const char* name, int64_t dim) {
  TORCH_CHECK(t.device().is_cpu() && t.scalar_type() == at::kFloat && t.is_contiguous() && t.dim() == dim,
              "har_lstm: ", name, " must be a contiguous float32 CPU tensor of ", dim, " dimensions");
}

// Rows per thread: one chunk per torch thread (the recurrent products then run one per thread,
// single-threaded, instead of every tiny product split over both threads and synchronised).
int64_t grain(int64_t B) {
  const int64_t threads = at::get_num_threads();
  return B < 64 || threads < 2 ? B : (B + threads - 1) / threads;
}

// x (w, B, F) time-major. Returns h_last (B, H) and what backward needs: activations (w, B, 4H),
// h, c and tanh(c) per step (w, B, H).
std::vector<at::Tensor> forward(const at::Tensor& x, const at::Tensor& w_ih, const at::Tensor& w_hh,
                                const at::Tensor& b_ih, const at::Tensor& b_hh) {
  check(x, "x", 3); check(w_ih, "w_ih", 2); check(w_hh, "w_hh", 2); check(b_ih, "b_ih", 1); check(b_hh, "b_hh", 1);
  const int64_t w = x.size(0), B = x.size(1), F = x.size(2), H = w_hh.size(1);
  TORCH_CHECK(w >= 1 && B >= 1 && w_ih.size(0) == 4 * H && w_ih.size(1) == F && w_hh.size(0) == 4 * H &&
              b_ih.size(0) == 4 * H && b_hh.size(0) == 4 * H, "har_lstm: shapes do not match");
  at::Tensor gates = at::addmm(b_ih + b_hh, x.view({w * B, F}), w_ih.t()).view({w, B, 4 * H});
  at::Tensor hs = at::empty({w, B, H}, x.options()), cs = at::empty_like(hs), tcs = at::empty_like(hs);
  const at::Tensor w_hh_t = w_hh.t();
  at::parallel_for(0, B, grain(B), [&](int64_t b0, int64_t b1) {
    at::NoGradGuard no_grad;   // worker threads start with grad mode on
    for (int64_t t = 0; t < w; t++) {
      at::Tensor g = gates[t];
      if (t) g.narrow(0, b0, b1 - b0).addmm_(hs[t - 1].narrow(0, b0, b1 - b0), w_hh_t);
      cell_forward(b0, b1, H, g.data_ptr<float>(), t ? cs[t - 1].data_ptr<float>() : nullptr,
                   cs[t].data_ptr<float>(), tcs[t].data_ptr<float>(), hs[t].data_ptr<float>());
    }
  });
  return {hs[w - 1].clone(), gates, hs, cs, tcs};
}

// Gradients of x (if wanted, else an empty tensor), w_ih, w_hh and the bias (both biases get it).
std::vector<at::Tensor> backward(const at::Tensor& dh_last, const at::Tensor& x, const at::Tensor& w_ih,
                                 const at::Tensor& w_hh, const at::Tensor& gates, const at::Tensor& hs,
                                 const at::Tensor& cs, const at::Tensor& tcs, bool need_dx) {
  const int64_t w = x.size(0), B = x.size(1), F = x.size(2), H = w_hh.size(1);
  at::Tensor dh = dh_last.to(x.options(), /*non_blocking=*/false, /*copy=*/true,   // one copy, overwritten
                             at::MemoryFormat::Contiguous);                       // step by step
  at::Tensor dc = at::zeros({B, H}, x.options());
  at::Tensor dgates = at::empty({w, B, 4 * H}, x.options());
  at::parallel_for(0, B, grain(B), [&](int64_t b0, int64_t b1) {
    at::NoGradGuard no_grad;   // worker threads start with grad mode on
    for (int64_t t = w - 1; t >= 0; t--) {
      at::Tensor dg = dgates[t];
      cell_backward(b0, b1, H, gates[t].data_ptr<float>(), t ? cs[t - 1].data_ptr<float>() : nullptr,
                    tcs[t].data_ptr<float>(), dh.data_ptr<float>(), dc.data_ptr<float>(), dg.data_ptr<float>());
      if (t) {
        at::Tensor rows = dh.narrow(0, b0, b1 - b0);
        at::mm_out(rows, dg.narrow(0, b0, b1 - b0), w_hh);
      }
    }
  });
  // Weight gradients as (X^T G)^T: MKL runs that product ~1.4x faster than G^T X on these shapes;
  // autograd copies the transposed result into the weights' layout (a few microseconds).
  const at::Tensor G = dgates.view({w * B, 4 * H});
  at::Tensor dw_ih = x.view({w * B, F}).t().mm(G).t().contiguous();
  at::Tensor dw_hh = w > 1 ? hs.narrow(0, 0, w - 1).reshape({-1, H}).t().mm(dgates.narrow(0, 1, w - 1).reshape({-1, 4 * H})).t().contiguous()
                           : at::zeros_like(w_hh);
  at::Tensor db = G.sum(0);
  at::Tensor dx = need_dx ? G.mm(w_ih).view({w, B, F}) : at::Tensor();
  return {dx, dw_ih, dw_hh, db};
}

}  // namespace

TORCH_LIBRARY(har_lstm, m) {
  m.def("forward(Tensor x, Tensor w_ih, Tensor w_hh, Tensor b_ih, Tensor b_hh) -> Tensor[]");
  m.def("backward(Tensor dh, Tensor x, Tensor w_ih, Tensor w_hh, Tensor gates, Tensor hs, Tensor cs, Tensor tcs, bool need_dx) -> Tensor[]");
}
TORCH_LIBRARY_IMPL(har_lstm, CPU, m) {
  m.impl("forward", &forward);
  m.impl("backward", &backward);
}
