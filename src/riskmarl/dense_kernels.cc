// Dense layers of the training program as native CPU kernels, called through XLA's FFI.
//
// The layer is y = act(x) @ w + b, act the identity or a ReLU of the input. Applying the
// ReLU to the input, not the output, lets every elementwise step ride on a product: the
// forward pass adds the bias and takes the ReLU while the tile is in registers, and the
// backward pass masks the input gradient by x > 0 as it stores it. XLA:CPU runs these as a
// product and then a separate pass over memory; here there is no such pass (README,
// Performance). Built at first use by riskmarl.kernels; AVX-512 only, else XLA is used.
//
// Shapes (the Python side checks them): x (xb..., rows..., K), w (wb..., K, N), b (wb..., N),
// with the leading batch dims of x and w broadcasting against each other to (ob...); the
// output y is (ob..., rows..., N). The backward pass takes g = dL/dy and returns
// dx (ob..., rows..., K) when asked, dw (ob..., K, N) and db (ob..., N). The forward pass may
// add an addend c (y's shape), the rest of a pre-activation formed in parts. mlp_forward runs a
// whole MLP for a few rows.

#include <immintrin.h>

#include <algorithm>
#include <cstdint>
#include <cstring>
#include <functional>
#include <vector>

#include "parallel.h"
#include "xla/ffi/api/ffi.h"

namespace ffi = xla::ffi;

#define RISKMARL_AVX512 __attribute__((target("avx512f,avx512vl,fma")))

extern "C" int riskmarl_dense_supported() {
  __builtin_cpu_init();
  return __builtin_cpu_supports("avx512f") ? 1 : 0;
}

namespace {

using riskmarl::parallel_for;

constexpr int64_t kPanel = 64;      // output columns per panel: four 16-float vectors
constexpr int64_t kRowChunk = 256;  // rows per parallel task when one batch element is split

// ------------------------------------------------------------------ micro-kernels

RISKMARL_AVX512 inline __m512 load(const float* p, int j, int nv, __mmask16 tail) {
  return j == nv - 1 ? _mm512_maskz_loadu_ps(tail, p + 16 * j) : _mm512_loadu_ps(p + 16 * j);
}

RISKMARL_AVX512 inline void store(float* p, int j, int nv, __mmask16 tail, __m512 v) {
  if (j == nv - 1) {
    _mm512_mask_storeu_ps(p + 16 * j, tail, v);
  } else {
    _mm512_storeu_ps(p + 16 * j, v);
  }
}

// The micro-kernel of every product: acc[i][:] += s[i * si + t * st] * v[t * vt + 0:n] for
// t < steps, n = 16 (NV - 1) + popcount(tail), R * NV accumulators held in registers.
template <int NV, int R>
RISKMARL_AVX512 inline void outer_accumulate(__m512 (&acc)[R][NV], const float* s, int64_t si, int64_t st,
                                             const float* v, int64_t vt, int64_t steps, __mmask16 tail) {
  for (int64_t t = 0; t < steps; ++t) {
    __m512 vv[NV];
    _Pragma("GCC unroll 32") for (int j = 0; j < NV; ++j) vv[j] = load(v + t * vt, j, NV, tail);
    _Pragma("GCC unroll 32") for (int i = 0; i < R; ++i) {
      __m512 sb = _mm512_set1_ps(s[i * si + t * st]);
      _Pragma("GCC unroll 32") for (int j = 0; j < NV; ++j) acc[i][j] = _mm512_fmadd_ps(sb, vv[j], acc[i][j]);
    }
  }
}

// out[i, 0:n] = epilogue(sum_k a[i, k] * m[k, 0:n]) for R rows; n = 16 (NV - 1) + popcount(tail).
// Epilogue: + bias (bias != null); then, with src != null, * (src[i, :] > 0) if src_masks (the
// ReLU's derivative) else + src[i, :] (an addend), src with the leading dim of out.
template <int NV, int R>
RISKMARL_AVX512 inline void rows_kernel(const float* a, int64_t lda, const float* m, int64_t ldm, int64_t kdim,
                                        const float* bias, const float* src, bool src_masks, float* out,
                                        int64_t ldo, __mmask16 tail) {
  __m512 acc[R][NV];
  _Pragma("GCC unroll 32") for (int j = 0; j < NV; ++j) {
    __m512 init = bias ? load(bias, j, NV, tail) : _mm512_setzero_ps();
    _Pragma("GCC unroll 32") for (int i = 0; i < R; ++i) acc[i][j] = init;
  }
  outer_accumulate<NV, R>(acc, a, lda, 1, m, ldm, kdim, tail);
  const __m512 zero = _mm512_setzero_ps();
  _Pragma("GCC unroll 32") for (int i = 0; i < R; ++i) {
    _Pragma("GCC unroll 32") for (int j = 0; j < NV; ++j) {
      __m512 v = acc[i][j];
      if (src) {
        const __m512 sv = load(src + i * ldo, j, NV, tail);
        v = src_masks ? _mm512_maskz_mov_ps(_mm512_cmp_ps_mask(sv, zero, _CMP_GT_OQ), v) : _mm512_add_ps(v, sv);
      }
      store(out + i * ldo, j, NV, tail, v);
    }
  }
}

// n floats as nv vectors, the last masked to ``tail``: a panel of n <= 64 output columns, or a
// row of a narrow layer's inputs.
struct Panel {
  int nv;
  __mmask16 tail;
};

Panel panel_of(int64_t n) {
  const int nv = static_cast<int>((n + 15) / 16);
  return {nv, static_cast<__mmask16>((1u << (n - 16 * (nv - 1))) - 1u)};
}

// Op<NV>::run(args...) for the panel's width; each kernel holds 24 accumulators, so it takes
// 24 / NV rows (or weight rows) at a time.
template <template <int> class Op, class... Args>
RISKMARL_AVX512 void by_width(int nv, Args... args) {
  switch (nv) {
    case 1: Op<1>::run(args...); break;
    case 2: Op<2>::run(args...); break;
    case 3: Op<3>::run(args...); break;
    default: Op<4>::run(args...); break;
  }
}

// Rows [0, rows) of out = epilogue(a @ m) for one panel.
template <int NV>
struct RowsPanel {
  RISKMARL_AVX512 static void run(const float* a, int64_t lda, const float* m, int64_t ldm, int64_t kdim,
                                  const float* bias, const float* src, bool src_masks, float* out, int64_t ldo,
                                  int64_t rows, __mmask16 tail) {
    constexpr int R = 24 / NV;
    int64_t i = 0;
    for (; i + R <= rows; i += R)
      rows_kernel<NV, R>(a + i * lda, lda, m, ldm, kdim, bias, src ? src + i * ldo : nullptr, src_masks,
                         out + i * ldo, ldo, tail);
    for (; i < rows; ++i)
      rows_kernel<NV, 1>(a + i * lda, lda, m, ldm, kdim, bias, src ? src + i * ldo : nullptr, src_masks,
                         out + i * ldo, ldo, tail);
  }
};

// relu(a) for rows x kdim (leading dim lda) into out (leading dim kdim): one vector pass over
// a tile that is in cache, cheaper than taking the ReLU of every broadcast element.
RISKMARL_AVX512 void relu_copy(const float* a, int64_t lda, int64_t rows, int64_t kdim, float* out) {
  const __m512 zero = _mm512_setzero_ps();
  for (int64_t r = 0; r < rows; ++r) {
    int64_t k = 0;
    for (; k + 16 <= kdim; k += 16) _mm512_storeu_ps(out + r * kdim + k, _mm512_max_ps(_mm512_loadu_ps(a + r * lda + k), zero));
    const __mmask16 tail = static_cast<__mmask16>((1u << (kdim - k)) - 1u);
    if (k < kdim)
      _mm512_mask_storeu_ps(out + r * kdim + k, tail, _mm512_max_ps(_mm512_maskz_loadu_ps(tail, a + r * lda + k), zero));
  }
}

// out (rows x n) = epilogue(a (rows x kdim) @ m (kdim x n)), n split into panels of 64; src, if
// any, (rows x n) as out.
RISKMARL_AVX512 void product(const float* a, int64_t lda, const float* m, int64_t kdim, int64_t n, const float* bias,
                             const float* src, bool src_masks, float* out, int64_t rows) {
  for (int64_t c = 0; c < n; c += kPanel) {
    const Panel p = panel_of(std::min(kPanel, n - c));
    by_width<RowsPanel>(p.nv, a, lda, m + c, n, kdim, bias ? bias + c : nullptr, src ? src + c : nullptr, src_masks,
                        out + c, n, rows, p.tail);
  }
}

// dw[k0:k0+KR, 0:n] += sum_r x[r, k0:k0+KR]^T g[r, 0:n] over rows r, one panel of n <= 64.
template <int NV, int KR>
RISKMARL_AVX512 inline void dw_kernel(const float* x, int64_t ldx, const float* g, int64_t ldg, int64_t rows,
                                      float* dw, int64_t lddw, __mmask16 tail) {
  __m512 acc[KR][NV];
  _Pragma("GCC unroll 32") for (int i = 0; i < KR; ++i)
    _Pragma("GCC unroll 32") for (int j = 0; j < NV; ++j) acc[i][j] = _mm512_setzero_ps();
  outer_accumulate<NV, KR>(acc, x, 1, ldx, g, ldg, rows, tail);
  _Pragma("GCC unroll 32") for (int i = 0; i < KR; ++i)
    _Pragma("GCC unroll 32") for (int j = 0; j < NV; ++j) store(dw + i * lddw, j, NV, tail, _mm512_add_ps(load(dw + i * lddw, j, NV, tail), acc[i][j]));
}

// dw[:, panel] += x^T g[:, panel] over all k, KR = 24 / NV weight rows at a time.
template <int NV>
struct WeightGradPanel {
  RISKMARL_AVX512 static void run(const float* x, int64_t kdim, const float* g, int64_t ldg, int64_t rows, float* dw,
                                  __mmask16 tail) {
    constexpr int KR = 24 / NV;
    int64_t k = 0;
    for (; k + KR <= kdim; k += KR) dw_kernel<NV, KR>(x + k, kdim, g, ldg, rows, dw + k * ldg, ldg, tail);
    for (; k < kdim; ++k) dw_kernel<NV, 1>(x + k, kdim, g, ldg, rows, dw + k * ldg, ldg, tail);
  }
};

RISKMARL_AVX512 void weight_grad(const float* x, int64_t kdim, const float* g, int64_t n, int64_t rows, float* dw) {
  for (int64_t c = 0; c < n; c += kPanel) {
    const Panel p = panel_of(std::min(kPanel, n - c));
    by_width<WeightGradPanel>(p.nv, x, kdim, g + c, n, rows, dw + c, p.tail);
  }
}

RISKMARL_AVX512 void bias_grad(const float* g, int64_t n, int64_t rows, float* db) {
  for (int64_t r = 0; r < rows; ++r)
    for (int64_t c = 0; c < n; ++c) db[c] += g[r * n + c];
}

// ------------------------------------------------------------------ narrow layers
// A layer with n < 16 outputs (an actor's 5 logits, a critic's 1 value) fills less than one
// vector of the kernels above; these vectorise over k instead, each thread reading x once.

constexpr int64_t kNarrow = 16;

// y[r, :] = act(x[r, :]) @ w + b (+ addend[r, :] if any) for R rows from r, w given transposed (N, kdim).
template <int N, int R, bool RELU>
RISKMARL_AVX512 inline void narrow_forward_rows(const float* x, const float* wt, const float* bias,
                                                const float* addend, int64_t kdim, float* y) {
  const Panel row = panel_of(kdim);  // the k-chunks of 16
  const __m512 zero = _mm512_setzero_ps();
  __m512 acc[R][N];
  _Pragma("GCC unroll 16") for (int i = 0; i < R; ++i)
    _Pragma("GCC unroll 16") for (int j = 0; j < N; ++j) acc[i][j] = zero;
  for (int c = 0; c < row.nv; ++c) {
    __m512 wv[N];
    _Pragma("GCC unroll 16") for (int j = 0; j < N; ++j) wv[j] = load(wt + j * kdim, c, row.nv, row.tail);
    _Pragma("GCC unroll 16") for (int i = 0; i < R; ++i) {
      __m512 xv = load(x + i * kdim, c, row.nv, row.tail);
      if (RELU) xv = _mm512_max_ps(xv, zero);
      _Pragma("GCC unroll 16") for (int j = 0; j < N; ++j) acc[i][j] = _mm512_fmadd_ps(xv, wv[j], acc[i][j]);
    }
  }
  _Pragma("GCC unroll 16") for (int i = 0; i < R; ++i)
    _Pragma("GCC unroll 16") for (int j = 0; j < N; ++j)
      y[i * N + j] = _mm512_reduce_add_ps(acc[i][j]) + bias[j] + (addend ? addend[i * N + j] : 0.0f);
}

// Rows of a narrow layer's forward pass, a few at a time so that the row's vector chains overlap.
template <int N, bool RELU>
struct NarrowForward {
  RISKMARL_AVX512 static void run(const float* x, const float* wt, const float* bias, const float* addend,
                                  int64_t kdim, float* y, int64_t rows) {
    constexpr int R = N == 1 ? 4 : N <= 3 ? 2 : 1;
    int64_t r = 0;
    for (; r + R <= rows; r += R)
      narrow_forward_rows<N, R, RELU>(x + r * kdim, wt, bias, addend ? addend + r * N : nullptr, kdim, y + r * N);
    for (; r < rows; ++r)
      narrow_forward_rows<N, 1, RELU>(x + r * kdim, wt, bias, addend ? addend + r * N : nullptr, kdim, y + r * N);
  }
};

// dx[r, :] = (g[r, :] @ w^T) masked by x > 0 for rows of a narrow layer, w given transposed (N, kdim).
template <int N, bool RELU>
struct NarrowInputGrad {
  RISKMARL_AVX512 static void run(const float* x, const float* wt, const float* g, int64_t kdim, float* dx,
                                  int64_t rows) {
    const Panel row = panel_of(kdim);  // the k-chunks of 16
    const __m512 zero = _mm512_setzero_ps();
    for (int64_t r = 0; r < rows; ++r) {
      __m512 gb[N];
      _Pragma("GCC unroll 16") for (int j = 0; j < N; ++j) gb[j] = _mm512_set1_ps(g[r * N + j]);
      for (int c = 0; c < row.nv; ++c) {
        __m512 d = zero;
        _Pragma("GCC unroll 16") for (int j = 0; j < N; ++j) d = _mm512_fmadd_ps(gb[j], load(wt + j * kdim, c, row.nv, row.tail), d);
        if (RELU) d = _mm512_maskz_mov_ps(_mm512_cmp_ps_mask(load(x + r * kdim, c, row.nv, row.tail), zero, _CMP_GT_OQ), d);
        store(dx + r * kdim, c, row.nv, row.tail, d);
      }
    }
  }
};

// dw[chunk c, :] = act(x)[:, chunk c]^T g over all rows, for the k-chunk c of a narrow layer.
// Chunks are independent, so a task per chunk needs no partial sums.
template <int N, bool RELU>
struct NarrowWeightGrad {
  RISKMARL_AVX512 static void run(const float* x, const float* g, int64_t kdim, int64_t rows, int64_t c, float* dw) {
    const Panel row = panel_of(kdim);  // the k-chunks of 16
    const int64_t cols = c + 1 < row.nv ? 16 : __builtin_popcount(row.tail), k0 = 16 * c;
    const __m512 zero = _mm512_setzero_ps();
    __m512 acc[N];
    _Pragma("GCC unroll 16") for (int j = 0; j < N; ++j) acc[j] = zero;
    for (int64_t r = 0; r < rows; ++r) {
      __m512 a = load(x + r * kdim, static_cast<int>(c), row.nv, row.tail);
      if (RELU) a = _mm512_max_ps(a, zero);
      _Pragma("GCC unroll 16") for (int j = 0; j < N; ++j) acc[j] = _mm512_fmadd_ps(a, _mm512_set1_ps(g[r * N + j]), acc[j]);
    }
    alignas(64) float lanes[16];
    _Pragma("GCC unroll 16") for (int j = 0; j < N; ++j) {
      _mm512_store_ps(lanes, acc[j]);
      for (int64_t l = 0; l < cols; ++l) dw[(k0 + l) * N + j] = lanes[l];
    }
  }
};

// w^T (N, K) of a weight w (K, N).
std::vector<float> transposed(const float* w, int64_t k, int64_t n) {
  std::vector<float> wt(static_cast<size_t>(k * n));
  for (int64_t i = 0; i < k; ++i)
    for (int64_t j = 0; j < n; ++j) wt[j * k + i] = w[i * n + j];
  return wt;
}

// Op<N, RELU>::run(args...) for the layer's width n < 16.
template <template <int, bool> class Op, bool RELU, class... Args>
RISKMARL_AVX512 void by_narrow_width(int64_t n, Args... args) {
  switch (n) {
#define RISKMARL_CASE(W) case W: Op<W, RELU>::run(args...); break;
    RISKMARL_CASE(1) RISKMARL_CASE(2) RISKMARL_CASE(3) RISKMARL_CASE(4) RISKMARL_CASE(5)
    RISKMARL_CASE(6) RISKMARL_CASE(7) RISKMARL_CASE(8) RISKMARL_CASE(9) RISKMARL_CASE(10)
    RISKMARL_CASE(11) RISKMARL_CASE(12) RISKMARL_CASE(13) RISKMARL_CASE(14) RISKMARL_CASE(15)
#undef RISKMARL_CASE
  }
}

// ------------------------------------------------------------------ batching and threads

// The broadcast batch (ob...) of some operands' leading nb dims: for its element e, the index of
// each operand's own batch element (a size-1 dim of an operand broadcasts). Computed when asked,
// with nothing allocated: a frame's small calls would otherwise spend more on the allocator
// than on their arithmetic.
class Batch {
 public:
  static constexpr size_t kMaxDims = 8, kMaxOperands = 2 * 8 + 1;

  explicit Batch(size_t nb) : nb_(nb) { std::fill(sizes_, sizes_ + kMaxDims, 1); }

  // False if there are too many operands or batch dims (riskmarl.kernels keeps within them).
  bool add(ffi::Span<const int64_t> dims) {
    if (operands_ == kMaxOperands || nb_ > kMaxDims || dims.size() < nb_) return false;
    dims_[operands_++] = dims.begin();
    for (size_t d = 0; d < nb_; ++d) sizes_[d] = std::max(sizes_[d], dims[d]);
    return true;
  }

  int64_t count() const {
    int64_t count = 1;
    for (size_t d = 0; d < nb_; ++d) count *= sizes_[d];
    return count;
  }

  int64_t operator()(size_t operand, int64_t e) const {
    const int64_t* dims = dims_[operand];
    int64_t offset = 0, stride = 1;
    for (size_t d = nb_; d-- > 0;) {  // row-major: the last batch dim varies fastest
      const int64_t i = e % sizes_[d];
      e /= sizes_[d];
      offset += (dims[d] == 1 ? 0 : i) * stride;
      stride *= dims[d];
    }
    return offset;
  }

 private:
  size_t nb_, operands_ = 0;
  int64_t sizes_[kMaxDims];
  const int64_t* dims_[kMaxOperands];
};

// A Batch of these operands, or false.
bool batch_of(std::initializer_list<ffi::Span<const int64_t>> operands, Batch* batch) {
  for (auto dims : operands)
    if (!batch->add(dims)) return false;
  return true;
}

struct Dims {
  size_t nb;
  int64_t rows, k, n;
};

// False if the shapes do not fit the contract at the top (riskmarl.kernels checks them first).
bool dims_of(ffi::Span<const int64_t> xd, ffi::Span<const int64_t> wd, Dims* d) {
  if (wd.size() < 2 || xd.size() + 1 < wd.size() || xd.back() != wd[wd.size() - 2]) return false;
  *d = Dims{wd.size() - 2, 1, wd[wd.size() - 2], wd.back()};
  for (size_t i = d->nb; i + 1 < xd.size(); ++i) d->rows *= xd[i];
  return true;
}

// ------------------------------------------------------------------ handlers

// y = act(x) @ w + b, plus the addend c (y's shape, batch axes broadcasting) if c is given.
template <bool RELU>
ffi::Error forward_impl(ffi::ThreadPool& pool, ffi::Buffer<ffi::F32>& x, ffi::Buffer<ffi::F32>& w,
                        ffi::Buffer<ffi::F32>& b, ffi::Buffer<ffi::F32>* c, ffi::ResultBuffer<ffi::F32>& y) {
  Dims d;
  if (!dims_of(x.dimensions(), w.dimensions(), &d)) return ffi::Error::InvalidArgument("riskmarl dense: bad shapes");
  Batch batch(d.nb);
  if (!batch_of({x.dimensions(), w.dimensions(), b.dimensions()}, &batch) || (c && !batch.add(c->dimensions())))
    return ffi::Error::InvalidArgument("riskmarl dense: bad batch shapes");
  const int64_t elems = batch.count();
  const int64_t chunks = (d.rows + kRowChunk - 1) / kRowChunk;
  const float *xp = x.typed_data(), *wp = w.typed_data(), *bp = b.typed_data();
  const float* cp = c ? c->typed_data() : nullptr;
  float* yp = y->typed_data();
  std::function<void(int64_t)> body = [&](int64_t t) {
    const int64_t e = t / chunks, r0 = (t % chunks) * kRowChunk, rows = std::min(kRowChunk, d.rows - r0);
    const float* xe = xp + (batch(0, e) * d.rows + r0) * d.k;
    const float* we = wp + batch(1, e) * d.k * d.n;
    const float* ce = cp ? cp + (batch(3, e) * d.rows + r0) * d.n : nullptr;
    if (d.n < kNarrow) {
      const std::vector<float> wt = transposed(we, d.k, d.n);
      by_narrow_width<NarrowForward, RELU>(d.n, xe, wt.data(), bp + batch(2, e) * d.n, ce, d.k,
                                           yp + (e * d.rows + r0) * d.n, rows);
      return;
    }
    std::vector<float> act;
    if (RELU) {
      act.resize(static_cast<size_t>(rows * d.k));
      relu_copy(xe, d.k, rows, d.k, act.data());
      xe = act.data();
    }
    product(xe, d.k, we, d.k, d.n, bp + batch(2, e) * d.n, ce, false, yp + (e * d.rows + r0) * d.n, rows);
  };
  parallel_for(pool, elems * chunks, body);
  return ffi::Error::Success();
}

template <bool RELU>
ffi::Error forward(ffi::ThreadPool pool, ffi::Buffer<ffi::F32> x, ffi::Buffer<ffi::F32> w, ffi::Buffer<ffi::F32> b,
                   ffi::ResultBuffer<ffi::F32> y) {
  return forward_impl<RELU>(pool, x, w, b, nullptr, y);
}

template <bool RELU>
ffi::Error forward_add(ffi::ThreadPool pool, ffi::Buffer<ffi::F32> x, ffi::Buffer<ffi::F32> w,
                       ffi::Buffer<ffi::F32> b, ffi::Buffer<ffi::F32> c, ffi::ResultBuffer<ffi::F32> y) {
  return forward_impl<RELU>(pool, x, w, b, &c, y);
}

// backward() for a narrow layer: dx by tasks of rows, dw by tasks of k-chunks (db with chunk 0).
template <bool RELU>
void narrow_backward(ffi::ThreadPool& pool, const Dims& d, const Batch& batch,
                     const float* xp, const float* wp, const float* gp, float* dxp, float* dwp, float* dbp) {
  const int64_t elems = batch.count(), nk = (d.k + 15) / 16;
  const int64_t chunks = (d.rows + kRowChunk - 1) / kRowChunk;
  const int64_t dx_tasks = dxp ? elems * chunks : 0;
  std::function<void(int64_t)> body = [&](int64_t t) {
    const bool dx_task = t < dx_tasks;
    const int64_t e = dx_task ? t / chunks : (t - dx_tasks) / nk;
    const float* xe = xp + batch(0, e) * d.rows * d.k;
    const float* ge = gp + batch(2, e) * d.rows * d.n;
    if (dx_task) {
      const int64_t r0 = (t % chunks) * kRowChunk, rows = std::min(kRowChunk, d.rows - r0);
      const std::vector<float> wt = transposed(wp + batch(1, e) * d.k * d.n, d.k, d.n);
      by_narrow_width<NarrowInputGrad, RELU>(d.n, xe + r0 * d.k, wt.data(), ge + r0 * d.n, d.k,
                                             dxp + (e * d.rows + r0) * d.k, rows);
      return;
    }
    const int64_t c = (t - dx_tasks) % nk;
    by_narrow_width<NarrowWeightGrad, RELU>(d.n, xe, ge, d.k, d.rows, c, dwp + e * d.k * d.n);
    if (c == 0) {
      float* db = dbp + e * d.n;
      std::memset(db, 0, sizeof(float) * d.n);
      bias_grad(ge, d.n, d.rows, db);
    }
  };
  parallel_for(pool, dx_tasks + (dwp ? elems * nk : 0), body);
}

// The gradients asked for (dx if dxp, dw and db if dwp). With dw, one task per batch element
// when there are enough of them, else per chunk of rows with partial sums added in chunk order:
// the split depends on the shapes only, so results do not depend on the number of threads.
template <bool RELU>
ffi::Error backward(ffi::ThreadPool& pool, ffi::Buffer<ffi::F32>& x, ffi::Buffer<ffi::F32>& w,
                    ffi::Buffer<ffi::F32>& g, float* dxp, float* dwp, float* dbp) {
  Dims d;
  if (!dims_of(x.dimensions(), w.dimensions(), &d)) return ffi::Error::InvalidArgument("riskmarl dense: bad shapes");
  Batch batch(d.nb);
  if (!batch_of({x.dimensions(), w.dimensions(), g.dimensions()}, &batch))
    return ffi::Error::InvalidArgument("riskmarl dense: bad batch shapes");
  if (d.n < kNarrow) {
    narrow_backward<RELU>(pool, d, batch, x.typed_data(), w.typed_data(), g.typed_data(), dxp, dwp, dbp);
    return ffi::Error::Success();
  }
  const int64_t elems = batch.count();
  const bool whole = dwp && elems >= 4;
  const int64_t chunk_rows = whole ? d.rows : kRowChunk;
  const int64_t chunks = (d.rows + chunk_rows - 1) / chunk_rows;
  const bool partials = dwp && chunks > 1;
  const float *xp = x.typed_data(), *wp = w.typed_data(), *gp = g.typed_data();
  const int64_t kn = d.k * d.n;
  std::vector<float> partial(partials ? static_cast<size_t>(elems * chunks * (kn + d.n)) : 0, 0.0f);
  std::function<void(int64_t)> body = [&](int64_t t) {
    const int64_t e = t / chunks, r0 = (t % chunks) * chunk_rows;
    const int64_t rows = std::min(chunk_rows, d.rows - r0);
    const float* xe = xp + (batch(0, e) * d.rows + r0) * d.k;
    const float* we = wp + batch(1, e) * kn;
    const float* ge = gp + (batch(2, e) * d.rows + r0) * d.n;
    if (dxp) {
      const std::vector<float> wt = transposed(we, d.k, d.n);
      // relu's derivative: dx = 0 where x <= 0
      product(ge, d.n, wt.data(), d.n, d.k, nullptr, RELU ? xe : nullptr, true, dxp + (e * d.rows + r0) * d.k, rows);
    }
    if (!dwp) return;
    float* dw = partials ? partial.data() + t * (kn + d.n) : dwp + e * kn;
    float* db = partials ? dw + kn : dbp + e * d.n;
    if (!partials) {
      std::memset(dw, 0, sizeof(float) * kn);
      std::memset(db, 0, sizeof(float) * d.n);
    }
    std::vector<float> act;
    if (RELU) {
      act.resize(static_cast<size_t>(rows * d.k));
      relu_copy(xe, d.k, rows, d.k, act.data());
      xe = act.data();
    }
    weight_grad(xe, d.k, ge, d.n, rows, dw);
    bias_grad(ge, d.n, rows, db);
  };
  parallel_for(pool, elems * chunks, body);
  if (partials) {
    for (int64_t e = 0; e < elems; ++e) {
      float* dw = dwp + e * kn;
      float* db = dbp + e * d.n;
      std::memset(dw, 0, sizeof(float) * kn);
      std::memset(db, 0, sizeof(float) * d.n);
      for (int64_t c = 0; c < chunks; ++c) {
        const float* p = partial.data() + (e * chunks + c) * (kn + d.n);
        for (int64_t i = 0; i < kn; ++i) dw[i] += p[i];
        for (int64_t i = 0; i < d.n; ++i) db[i] += p[kn + i];
      }
    }
  }
  return ffi::Error::Success();
}

// out[0:n] = a[0:kdim] @ m[:, 0:n] + bias for one row and a panel of n <= 64 columns (leading dim
// ldm), with two partial sums over k: one row's product would otherwise be NV chains of kdim
// dependent multiply-adds, too few to keep the FMA units busy.
template <int NV>
struct RowPanel {
  RISKMARL_AVX512 static void run(const float* a, const float* m, int64_t ldm, int64_t kdim, const float* bias,
                                  float* out, __mmask16 tail) {
    __m512 acc[2][NV];
    _Pragma("GCC unroll 8") for (int j = 0; j < NV; ++j) acc[0][j] = acc[1][j] = _mm512_setzero_ps();
    int64_t k = 0;
    for (; k + 2 <= kdim; k += 2)
      _Pragma("GCC unroll 2") for (int p = 0; p < 2; ++p) {
        const __m512 s = _mm512_set1_ps(a[k + p]);
        _Pragma("GCC unroll 8") for (int j = 0; j < NV; ++j)
          acc[p][j] = _mm512_fmadd_ps(s, load(m + (k + p) * ldm, j, NV, tail), acc[p][j]);
      }
    if (k < kdim) {
      const __m512 s = _mm512_set1_ps(a[k]);
      _Pragma("GCC unroll 8") for (int j = 0; j < NV; ++j) acc[0][j] = _mm512_fmadd_ps(s, load(m + k * ldm, j, NV, tail), acc[0][j]);
    }
    _Pragma("GCC unroll 8") for (int j = 0; j < NV; ++j)
      store(out, j, NV, tail, _mm512_add_ps(_mm512_add_ps(acc[0][j], acc[1][j]), load(bias, j, NV, tail)));
  }
};

// A whole MLP for a few rows (an environment frame's actions): y = L_n(...L_1(x)), L_l(h) =
// act(h) @ w_l + b_l with act the ReLU for l > 1, layer by layer through a small buffer on the
// calling thread. One call in place of XLA's several small kernels per layer, whose fixed cost
// is most of a frame's. Operands: x, then w_1, b_1, ..., w_n, b_n.
ffi::Error mlp_forward(ffi::Buffer<ffi::F32> x, ffi::RemainingArgs params, ffi::ResultBuffer<ffi::F32> y) {
  constexpr size_t kMaxLayers = (Batch::kMaxOperands - 1) / 2;
  const size_t layers = params.size() / 2;
  if (layers == 0 || layers > kMaxLayers || params.size() % 2)
    return ffi::Error::InvalidArgument("riskmarl mlp: bad operands");
  const float* data[2 * kMaxLayers];
  int64_t width[kMaxLayers];
  Dims d;
  Batch batch(0);
  for (size_t i = 0; i < 2 * layers; ++i) {
    auto buffer = params.get<ffi::Buffer<ffi::F32>>(i);
    if (!buffer.has_value()) return ffi::Error::InvalidArgument("riskmarl mlp: bad operand");
    auto dims = buffer->dimensions();
    if (i == 0) {
      if (!dims_of(x.dimensions(), dims, &d)) return ffi::Error::InvalidArgument("riskmarl mlp: bad shapes");
      batch = Batch(d.nb);
      if (!batch.add(x.dimensions())) return ffi::Error::InvalidArgument("riskmarl mlp: bad batch shapes");
    }
    const bool weight = i % 2 == 0;
    if (weight && (dims.size() != d.nb + 2 || dims[d.nb] != (i == 0 ? d.k : width[i / 2 - 1])))
      return ffi::Error::InvalidArgument("riskmarl mlp: bad shapes");
    if (weight) width[i / 2] = dims.back();
    if (!batch.add(dims)) return ffi::Error::InvalidArgument("riskmarl mlp: bad batch shapes");
    data[i] = buffer->typed_data();
  }
  const int64_t widest = *std::max_element(width, width + layers);
  thread_local std::vector<float> h;  // the hidden activations, kept for the next call
  h.resize(std::max(h.size(), static_cast<size_t>(2 * d.rows * widest)));
  for (int64_t e = 0; e < batch.count(); ++e) {
    const float* in = x.typed_data() + batch(0, e) * d.rows * d.k;
    int64_t k = d.k;
    for (size_t l = 0; l < layers; ++l) {
      const int64_t n = width[l];
      float* out = l + 1 == layers ? y->typed_data() + e * d.rows * n : h.data() + (l % 2) * d.rows * widest;
      const float* w = data[2 * l] + batch(1 + 2 * l, e) * k * n;
      const float* b = data[2 * l + 1] + batch(2 + 2 * l, e) * n;
      for (int64_t r = 0; r < d.rows; ++r)
        for (int64_t c = 0; c < n; c += kPanel) {
          const Panel panel = panel_of(std::min(kPanel, n - c));
          by_width<RowPanel>(panel.nv, in + r * k, w + c, n, k, b + c, out + r * n + c, panel.tail);
        }
      if (l + 1 < layers) relu_copy(out, n, d.rows, n, out);  // the next layer's act, in place
      in = out;
      k = n;
    }
  }
  return ffi::Error::Success();
}

using In = ffi::Buffer<ffi::F32>;
using Out = ffi::ResultBuffer<ffi::F32>;

template <bool RELU>
ffi::Error backward_all(ffi::ThreadPool pool, In x, In w, In g, Out dx, Out dw, Out db) {
  return backward<RELU>(pool, x, w, g, dx->typed_data(), dw->typed_data(), db->typed_data());
}

template <bool RELU>
ffi::Error backward_params(ffi::ThreadPool pool, In x, In w, In g, Out dw, Out db) {
  return backward<RELU>(pool, x, w, g, nullptr, dw->typed_data(), db->typed_data());
}

template <bool RELU>
ffi::Error backward_input(ffi::ThreadPool pool, In x, In w, In g, Out dx) {
  return backward<RELU>(pool, x, w, g, dx->typed_data(), nullptr, nullptr);
}

}  // namespace

#define RISKMARL_INPUTS                 \
  ffi::Ffi::Bind()                      \
      .Ctx<ffi::ThreadPool>()           \
      .Arg<ffi::Buffer<ffi::F32>>()     \
      .Arg<ffi::Buffer<ffi::F32>>()     \
      .Arg<ffi::Buffer<ffi::F32>>()
#define RISKMARL_ARGS RISKMARL_INPUTS.Ret<ffi::Buffer<ffi::F32>>()

#define RISKMARL_FORWARD(NAME, RELU) XLA_FFI_DEFINE_HANDLER_SYMBOL(NAME, forward<RELU>, RISKMARL_ARGS);

RISKMARL_FORWARD(riskmarl_dense_forward, false)
RISKMARL_FORWARD(riskmarl_dense_forward_relu, true)

#define RISKMARL_FORWARD_ADD(NAME, RELU) \
  XLA_FFI_DEFINE_HANDLER_SYMBOL(NAME, forward_add<RELU>, \
                                RISKMARL_INPUTS.Arg<ffi::Buffer<ffi::F32>>().Ret<ffi::Buffer<ffi::F32>>());

RISKMARL_FORWARD_ADD(riskmarl_dense_forward_add, false)
RISKMARL_FORWARD_ADD(riskmarl_dense_forward_relu_add, true)

#define RISKMARL_BACKWARD(NAME, FN, RETS) XLA_FFI_DEFINE_HANDLER_SYMBOL(NAME, FN, RISKMARL_ARGS RETS);
#define RISKMARL_RET .Ret<ffi::Buffer<ffi::F32>>()

RISKMARL_BACKWARD(riskmarl_dense_backward, backward_all<false>, RISKMARL_RET RISKMARL_RET)
RISKMARL_BACKWARD(riskmarl_dense_backward_relu, backward_all<true>, RISKMARL_RET RISKMARL_RET)
RISKMARL_BACKWARD(riskmarl_dense_backward_params, backward_params<false>, RISKMARL_RET)
RISKMARL_BACKWARD(riskmarl_dense_backward_relu_params, backward_params<true>, RISKMARL_RET)
RISKMARL_BACKWARD(riskmarl_dense_backward_input, backward_input<false>, )
RISKMARL_BACKWARD(riskmarl_dense_backward_relu_input, backward_input<true>, )

XLA_FFI_DEFINE_HANDLER_SYMBOL(riskmarl_mlp_forward, mlp_forward,
                              ffi::Ffi::Bind().Arg<ffi::Buffer<ffi::F32>>().RemainingArgs().Ret<ffi::Buffer<ffi::F32>>());
