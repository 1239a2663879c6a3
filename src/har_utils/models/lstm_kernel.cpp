// Training forward and backward of a one-layer LSTM of which only the last hidden state is used
// (the thesis's LSTM streams: LSTM -> last h -> Dense), for har_utils/models/lstm_kernel.py.
//
// Same equations as torch.nn.LSTM (gate order i, f, g, o; zero initial state). What it saves
// over nn.LSTM's oneDNN kernel on the thesis's small shapes (B 512, w 3-15, F = H 5-59):
//  * the first step's recurrent product and its gradient (the initial state is zero);
//  * the input gradient when the input needs none (training data);
//  * gradients of every step's h and c output (only h_last has one);
//  * per-operation overhead: each step's gates get their bias and activations in one pass, and
//    the batch is split once per call over torch's threads (each thread runs its rows' recurrent
//    products itself) instead of every tiny product and elementwise operation being split and
//    synchronised.
// `head_loss` adds the 1S-LSTM's dropout, Dense head and cross-entropy to the same call,
// `streams_loss` the 3S-LSTM's streams, their heads, the sum of their probabilities, its Dense and
// cross-entropy.
// Built with -O3 -march=native -ffast-math -fopenmp (compile only, never at link time: linking
// with -ffast-math would switch the whole process's float unit to flush denormals to zero).
// -ffast-math is what lets gcc call glibc's vector expf; it also lets it divide by a reciprocal
// estimate, so no division here may see an infinite divisor (see sigmoid). The float comparisons
// (sigmoid's sign, dropout mask, argmax) pick between values that are NaN together, or compare
// values that are never NaN, so a NaN flows through as in nn.LSTM.
#include <ATen/ATen.h>
#include <ATen/Parallel.h>
#include <torch/library.h>
#include <math.h>
#include <cmath>
#include <vector>

namespace {

// Never 1 / (1 + expf(-x)): with -ffast-math gcc vectorises that division as a reciprocal
// estimate plus a Newton step, which gives 0 * (2 - inf * 0) = NaN where expf(-x) overflows
// (x < -88, or c < -44 in tanh c = 2 sigmoid(2c) - 1), the NaN the 1S-LSTM met in its 30th epoch
// on real skeletons (issue 25). e = expf(-|x|) is in (0, 1], so 1 + e is in [1, 2]; a NaN x
// stays NaN (no clamp that a max instruction could turn into a finite value).
inline float sigmoid(float x) {
  const float e = expf(-fabsf(x));
  const float s = 1.0f / (1.0f + e);
  return x >= 0.0f ? s : e * s;
}

// Rows [b0, b1) of one step. gates (B, 4H), gate order i, f, g, o (nn.LSTM's): pre-activations
// in, activations out. c_prev nullptr = zero state. Writes c, tanh(c), h = o * tanh(c).
// The transcendental work runs in flat loops over contiguous rows (tanh x = 2 sigmoid(2x) - 1),
// which gcc turns into calls of glibc's vector expf: loops of H (59) per row would leave a
// scalar remainder per row that costs more than all the vector work.
void cell_forward(int64_t b0, int64_t b1, int64_t H, const float* __restrict__ bias, const float* __restrict__ mult,
                  float* __restrict__ gates, const float* __restrict__ c_prev, float* __restrict__ c,
                  float* __restrict__ tanh_c, float* __restrict__ h) {
  const int64_t G = 4 * H;
  for (int64_t b = b0; b < b1; b++)
    for (int64_t j = 0; j < G; j++) gates[b * G + j] = (gates[b * G + j] + bias[j]) * mult[j];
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

// One row of cell_backward; HAS_PREV false = the first step (zero c_prev, no forget-gate gradient).
template <bool HAS_PREV>
inline void cell_backward_row(int64_t H, const float* __restrict__ ai, const float* __restrict__ cp,
                              const float* __restrict__ tb, const float* __restrict__ db, float* __restrict__ dcb,
                              float* __restrict__ di) {
  const float* __restrict__ af = ai + H;
  const float* __restrict__ ag = ai + 2 * H;
  const float* __restrict__ ao = ai + 3 * H;
  float* __restrict__ df = di + H;
  float* __restrict__ dg = di + 2 * H;
  float* __restrict__ dout = di + 3 * H;
  for (int64_t j = 0; j < H; j++) {
    const float i = ai[j], f = af[j], g = ag[j], o = ao[j], t = tb[j], d = db[j];
    const float dcc = dcb[j] + d * o * (1.0f - t * t);
    dout[j] = d * t * o * (1.0f - o);
    di[j] = dcc * g * i * (1.0f - i);
    dg[j] = dcc * i * (1.0f - g * g);
    df[j] = HAS_PREV ? dcc * cp[j] * f * (1.0f - f) : 0.0f;
    dcb[j] = dcc * f;
  }
}

// Back through rows [b0, b1) of one step: act = that step's activations, dh = gradient of its h,
// dc = gradient of its c from later steps in, of the previous step's c out; writes the
// pre-activation gradients dgates (B, 4H).
void cell_backward(int64_t b0, int64_t b1, int64_t H, const float* act, const float* c_prev,
                   const float* tanh_c, const float* dh, float* dc, float* dgates) {
  const int64_t G = 4 * H;
  for (int64_t b = b0; b < b1; b++) {
    if (c_prev)
      cell_backward_row<true>(H, act + b * G, c_prev + b * H, tanh_c + b * H, dh + b * H, dc + b * H, dgates + b * G);
    else
      cell_backward_row<false>(H, act + b * G, nullptr, tanh_c + b * H, dh + b * H, dc + b * H, dgates + b * G);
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
  // the bias is added in the activation pass, where the gates are in cache anyway (addmm would
  // first copy the broadcast bias into all w * B rows)
  at::Tensor gates = at::mm(x.view({w * B, F}), w_ih.t()).view({w, B, 4 * H});
  at::Tensor bias = b_ih + b_hh, mult = at::ones({4 * H}, x.options());
  mult.narrow(0, 2 * H, H).fill_(2.0f);       // the g gate's tanh x = 2 sigmoid(2x) - 1
  // h of steps 0 .. w-2 (the recurrent weights' gradient needs them) and h_last, the output
  at::Tensor hs = at::empty({w - 1, B, H}, x.options()), h_last = at::empty({B, H}, x.options());
  at::Tensor cs = at::empty({w, B, H}, x.options()), tcs = at::empty_like(cs);
  const at::Tensor w_hh_t = w_hh.t();
  at::parallel_for(0, B, grain(B), [&](int64_t b0, int64_t b1) {
    at::NoGradGuard no_grad;   // worker threads start with grad mode on
    for (int64_t t = 0; t < w; t++) {
      at::Tensor g = gates[t];
      if (t) g.narrow(0, b0, b1 - b0).addmm_(hs[t - 1].narrow(0, b0, b1 - b0), w_hh_t);
      cell_forward(b0, b1, H, bias.data_ptr<float>(), mult.data_ptr<float>(), g.data_ptr<float>(),
                   t ? cs[t - 1].data_ptr<float>() : nullptr, cs[t].data_ptr<float>(), tcs[t].data_ptr<float>(),
                   t < w - 1 ? hs[t].data_ptr<float>() : h_last.data_ptr<float>());
    }
  });
  return {h_last, gates, hs, cs, tcs};
}

// Gradients of x (if wanted, else an empty tensor), w_ih, w_hh and the bias (both biases get it).
// dh: the gradient of h_last, a contiguous float32 (B, H) tensor of the caller's that is overwritten.
std::vector<at::Tensor> backward_consuming(at::Tensor dh, const at::Tensor& x, const at::Tensor& w_ih,
                                           const at::Tensor& w_hh, const at::Tensor& gates, const at::Tensor& hs,
                                           const at::Tensor& cs, const at::Tensor& tcs, bool need_dx) {
  const int64_t w = x.size(0), B = x.size(1), F = x.size(2), H = w_hh.size(1);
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
  // the transposed result is then copied into the weights' layout (a few microseconds).
  const at::Tensor G = dgates.view({w * B, 4 * H});
  at::Tensor dw_ih = x.view({w * B, F}).t().mm(G).t().contiguous();
  at::Tensor dw_hh = w > 1 ? hs.view({-1, H}).t().mm(dgates.narrow(0, 1, w - 1).reshape({-1, 4 * H})).t().contiguous()
                           : at::zeros_like(w_hh);
  at::Tensor db = G.sum(0);
  at::Tensor dx = need_dx ? G.mm(w_ih).view({w, B, F}) : at::Tensor();
  return {dx, dw_ih, dw_hh, db};
}

std::vector<at::Tensor> backward(const at::Tensor& dh_last, const at::Tensor& x, const at::Tensor& w_ih,
                                 const at::Tensor& w_hh, const at::Tensor& gates, const at::Tensor& hs,
                                 const at::Tensor& cs, const at::Tensor& tcs, bool need_dx) {
  return backward_consuming(dh_last.to(x.options(), /*non_blocking=*/false, /*copy=*/true, at::MemoryFormat::Contiguous),
                            x, w_ih, w_hh, gates, hs, cs, tcs, need_dx);
}


// The pieces of the fused training losses below (head_loss: nets.LSTM1S, streams_loss: nets.LSTM3S).
// Their dropout masks are drawn as nets.MaskDropout draws them (one rand_like from torch's
// generator right after each stream's LSTM, unit kept where rand >= p, kept units scaled by
// 1/(1-p)): a seed gives the same masks through these and through the modules. Their float
// comparisons never see a NaN: rand's values, and logits, which are finite unless inputs or
// weights are not (the loss is then NaN anyway).

struct Stream {                    // one LSTM -> h_last -> dropout -> Dense, forward state kept
  std::vector<at::Tensor> lstm;    // forward(): h_last, gates, hs, cs, tcs
  at::Tensor h, scale;             // h_last after dropout; the mask's scale (undefined: p = 0)
};

Stream stream_forward(const at::Tensor& x, const at::Tensor& w_ih, const at::Tensor& w_hh, const at::Tensor& b_ih,
                      const at::Tensor& b_hh, double p) {
  TORCH_CHECK(p >= 0.0 && p < 1.0, "har_lstm: dropout must be in [0, 1), got ", p);
  Stream s{forward(x, w_ih, w_hh, b_ih, b_hh), {}, {}};
  s.h = s.lstm[0];
  if (p > 0.0) {
    s.scale = at::rand_like(s.h);
    at::Tensor dropped = at::empty_like(s.h);
    float* m = s.scale.data_ptr<float>();
    float* d = dropped.data_ptr<float>();
    const float* hl = s.h.data_ptr<float>();
    const float p_f = static_cast<float>(p), keep = static_cast<float>(1.0 / (1.0 - p));
    for (int64_t k = 0; k < s.h.numel(); k++) { m[k] = m[k] >= p_f ? keep : 0.0f; d[k] = hl[k] * m[k]; }
    s.h = dropped;
  }
  return s;
}

// Gradients {w_ih, w_hh, bias} of a stream from dh, the gradient of its h after dropout (consumed).
std::vector<at::Tensor> stream_backward(Stream& s, at::Tensor dh, const at::Tensor& x, const at::Tensor& w_ih,
                                        const at::Tensor& w_hh) {
  if (s.scale.defined()) dh.mul_(s.scale);
  std::vector<at::Tensor> g = backward_consuming(dh, x, w_ih, w_hh, s.lstm[1], s.lstm[2], s.lstm[3], s.lstm[4], false);
  return {g[1], g[2], g[3]};
}

// Softmax of each row of (B, C) logits, times `scale`, into out, as one loop (torch.softmax costs
// ~50 us on a (512, 8) tensor, most of it per-operation overhead); each row's log-sum-exp to lse.
void softmax_rows(const at::Tensor& logits, at::Tensor& out, std::vector<double>* lse = nullptr, float scale = 1.0f) {
  const int64_t B = logits.size(0), C = logits.size(1);
  const float* lg = logits.data_ptr<float>();
  float* o = out.data_ptr<float>();
  if (lse) lse->resize(B);
  for (int64_t b = 0; b < B; b++) {
    const float* row = lg + b * C;
    float* orow = o + b * C;
    float top = row[0];
    for (int64_t c = 1; c < C; c++) top = row[c] > top ? row[c] : top;
    float sum = 0.0f;
    for (int64_t c = 0; c < C; c++) { orow[c] = expf(row[c] - top); sum += orow[c]; }
    const float inv = scale / sum;
    for (int64_t c = 0; c < C; c++) orow[c] *= inv;
    if (lse) (*lse)[b] = static_cast<double>(top) + std::log(static_cast<double>(sum));
  }
}

// Mean cross-entropy of (B, C) logits against labels y (nn.CrossEntropyLoss), the number of rows
// whose first maximum (torch.argmax) is the label, and d loss / d logits = (softmax - one-hot) / B.
std::vector<at::Tensor> cross_entropy(const at::Tensor& logits, const at::Tensor& y) {
  const int64_t B = logits.size(0), C = logits.size(1);
  TORCH_CHECK(y.dim() == 1 && y.size(0) == B && y.scalar_type() == at::kLong && y.is_contiguous(),
              "har_lstm: y must be contiguous int64 labels, one per window");
  at::Tensor dlogits = at::empty_like(logits);
  std::vector<double> lse;
  softmax_rows(logits, dlogits, &lse, 1.0f / static_cast<float>(B));
  const float* lg = logits.data_ptr<float>();
  const int64_t* lab = y.data_ptr<int64_t>();
  float* dl = dlogits.data_ptr<float>();
  double total = 0.0;
  int64_t right = 0;
  for (int64_t b = 0; b < B; b++) {
    const float* row = lg + b * C;
    float* drow = dl + b * C;
    const int64_t label = lab[b];
    TORCH_CHECK(label >= 0 && label < C, "har_lstm: label ", label, " of window ", b, " is not a class in [0, ", C, ")");
    int64_t arg = 0;
    for (int64_t c = 1; c < C; c++) if (row[c] > row[arg]) arg = c;
    right += arg == label;
    total += lse[b] - row[label];
    drow[label] -= 1.0f / static_cast<float>(B);
  }
  return {at::scalar_tensor(total / B, logits.options()), at::scalar_tensor(right, y.options()), dlogits};
}

// One training step's loss of the thesis's LSTM stream with its head (nets.LSTM1S):
// LSTM -> h_last -> inverted dropout (p) -> Linear(w_out, b_out) -> mean cross-entropy over the
// batch. Returns the loss, the number of windows whose argmax is their label, and the loss's
// gradients of w_ih, w_hh, the bias, w_out and b_out: the whole step in one call, so it pays the
// dispatcher and autograd once instead of for a dozen small operations around the kernel.
std::vector<at::Tensor> head_loss(const at::Tensor& x, const at::Tensor& y, const at::Tensor& w_ih,
                                  const at::Tensor& w_hh, const at::Tensor& b_ih, const at::Tensor& b_hh,
                                  const at::Tensor& w_out, const at::Tensor& b_out, double p) {
  check(w_out, "w_out", 2); check(b_out, "b_out", 1);
  TORCH_CHECK(w_out.size(1) == w_hh.size(1) && b_out.size(0) == w_out.size(0), "har_lstm: head shapes do not match");
  Stream s = stream_forward(x, w_ih, w_hh, b_ih, b_hh, p);
  std::vector<at::Tensor> ce = cross_entropy(at::addmm(b_out, s.h, w_out.t()), y);
  const at::Tensor& dlogits = ce[2];
  at::Tensor dw_out = dlogits.t().mm(s.h), db_out = dlogits.sum(0);
  std::vector<at::Tensor> g = stream_backward(s, dlogits.mm(w_out), x, w_ih, w_hh);
  return {ce[0], ce[1], g[0], g[1], g[2], dw_out, db_out};
}

// The same for nets.LSTM3S: per stream k (input xs[k], its feature group, time-major; LSTM weights
// lstm[4k .. 4k+3] = w_ih, w_hh, b_ih, b_hh; Dense heads[2k], heads[2k+1]), the probabilities
// softmax(Dense_k(dropout(h_last_k))) are summed over the streams, then Dense(w_out, b_out) and the
// mean cross-entropy. Returns the loss, the hits, per stream its gradients of w_ih, w_hh, the bias,
// its Dense weight and bias, then those of w_out and b_out.
std::vector<at::Tensor> streams_loss(at::TensorList xs, const at::Tensor& y, at::TensorList lstm, at::TensorList heads,
                                     const at::Tensor& w_out, const at::Tensor& b_out, double p) {
  const int64_t n = static_cast<int64_t>(xs.size());
  TORCH_CHECK(n >= 1 && lstm.size() == static_cast<size_t>(4 * n) && heads.size() == static_cast<size_t>(2 * n),
              "har_lstm: streams_loss needs 4 LSTM and 2 head tensors per stream");
  check(w_out, "w_out", 2); check(b_out, "b_out", 1);
  std::vector<Stream> streams;
  std::vector<at::Tensor> probs;
  at::Tensor summed;
  for (int64_t k = 0; k < n; k++) {            // in the modules' order: the same dropout draws
    const at::Tensor &w = heads[2 * k], &b = heads[2 * k + 1];
    check(w, "stream head weight", 2); check(b, "stream head bias", 1);
    TORCH_CHECK(w.size(1) == lstm[4 * k + 1].size(1) && w.size(0) == w_out.size(1),
                "har_lstm: stream ", k, "'s head shapes do not match");
    streams.push_back(stream_forward(xs[k], lstm[4 * k], lstm[4 * k + 1], lstm[4 * k + 2], lstm[4 * k + 3], p));
    at::Tensor z = at::addmm(b, streams.back().h, w.t()), pk = at::empty_like(z);
    softmax_rows(z, pk);
    summed = k ? summed.add_(pk) : pk.clone();
    probs.push_back(pk);
  }
  std::vector<at::Tensor> ce = cross_entropy(at::addmm(b_out, summed, w_out.t()), y);
  const at::Tensor& dlogits = ce[2];
  std::vector<at::Tensor> out = {ce[0], ce[1]};
  at::Tensor dsummed = dlogits.mm(w_out);                   // (B, C), the same for every stream
  for (int64_t k = 0; k < n; k++) {
    // softmax backward: dz = p * (dsummed - sum_c p * dsummed)
    at::Tensor dz = probs[k] * dsummed;
    dz.sub_(probs[k] * dz.sum(1, /*keepdim=*/true));
    const at::Tensor& w = heads[2 * k];
    std::vector<at::Tensor> g = stream_backward(streams[k], dz.mm(w), xs[k], lstm[4 * k], lstm[4 * k + 1]);
    out.insert(out.end(), {g[0], g[1], g[2], dz.t().mm(streams[k].h), dz.sum(0)});
  }
  out.push_back(dlogits.t().mm(summed));
  out.push_back(dlogits.sum(0));
  return out;
}

}  // namespace

TORCH_LIBRARY(har_lstm, m) {
  m.def("forward(Tensor x, Tensor w_ih, Tensor w_hh, Tensor b_ih, Tensor b_hh) -> Tensor[]");
  m.def("head_loss(Tensor x, Tensor y, Tensor w_ih, Tensor w_hh, Tensor b_ih, Tensor b_hh, Tensor w_out, Tensor b_out, float p) -> Tensor[]");
  m.def("streams_loss(Tensor[] xs, Tensor y, Tensor[] lstm, Tensor[] heads, Tensor w_out, Tensor b_out, float p) -> Tensor[]");
  m.def("backward(Tensor dh, Tensor x, Tensor w_ih, Tensor w_hh, Tensor gates, Tensor hs, Tensor cs, Tensor tcs, bool need_dx) -> Tensor[]");
}
TORCH_LIBRARY_IMPL(har_lstm, CPU, m) {
  m.impl("forward", &forward);
  m.impl("backward", &backward);
  m.impl("head_loss", &head_loss);
  m.impl("streams_loss", &streams_loss);
}
