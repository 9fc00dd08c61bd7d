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
// dx (ob..., rows..., K) when asked, dw (ob..., K, N) and db (ob..., N). The forward pass is a
// chain of one layer: the chain kernels ("whole MLPs", below) run every layer of an MLP in one
// call per pass, take their input in parts side by side (windows of arrays XLA need not
// concatenate), and may add an addend to the first layer's output, the rest of a
// pre-activation formed in parts.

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

// The rows of a product's left operand, in parts side by side as if concatenated (the chain's
// first layer takes its input so, and XLA need not form the concatenation): part p is columns
// [0, k_p) from x_p of rows of leading dimension ld_p (a window of wider rows, x_p at its start).
constexpr int kMaxParts = 8;

struct Input {
  int n = 0;
  const float* x[kMaxParts];
  int64_t ld[kMaxParts], k[kMaxParts];

  static Input whole(const float* x, int64_t k) {
    Input in;
    in.n = 1;
    in.x[0] = x;
    in.ld[0] = in.k[0] = k;
    return in;
  }
  bool contiguous() const { return n == 1 && ld[0] == k[0]; }
  Input from_row(int64_t r) const {
    Input in = *this;
    for (int p = 0; p < n; ++p) in.x[p] += r * ld[p];
    return in;
  }
};

// out[i, 0:n] = epilogue(sum_k a[i, k] * m[k, 0:n]) for R rows of a; n = 16 (NV - 1) + popcount(tail).
// The parts' columns are taken in order, so a concatenation's sums come out as they would.
// Epilogue: + bias (bias != null); then, with src != null, * (src[i, :] > 0) if src_masks (the
// ReLU's derivative) else + src[i, :] (an addend), src with the leading dim of out.
template <int NV, int R>
RISKMARL_AVX512 inline void rows_kernel(const Input& a, int64_t i0, const float* m, int64_t ldm,
                                        const float* bias, const float* src, bool src_masks, float* out,
                                        int64_t ldo, __mmask16 tail) {
  __m512 acc[R][NV];
  _Pragma("GCC unroll 32") for (int j = 0; j < NV; ++j) {
    __m512 init = bias ? load(bias, j, NV, tail) : _mm512_setzero_ps();
    _Pragma("GCC unroll 32") for (int i = 0; i < R; ++i) acc[i][j] = init;
  }
  for (int p = 0; p < a.n; ++p) {
    outer_accumulate<NV, R>(acc, a.x[p] + i0 * a.ld[p], a.ld[p], 1, m, ldm, a.k[p], tail);
    m += a.k[p] * ldm;
  }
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
  RISKMARL_AVX512 static void run(const Input* a, const float* m, int64_t ldm, const float* bias, const float* src,
                                  bool src_masks, float* out, int64_t ldo, int64_t rows, __mmask16 tail) {
    constexpr int R = 24 / NV;
    int64_t i = 0;
    for (; i + R <= rows; i += R)
      rows_kernel<NV, R>(*a, i, m, ldm, bias, src ? src + i * ldo : nullptr, src_masks, out + i * ldo, ldo, tail);
    for (; i < rows; ++i)
      rows_kernel<NV, 1>(*a, i, m, ldm, bias, src ? src + i * ldo : nullptr, src_masks, out + i * ldo, ldo, tail);
  }
};

// relu(a) for rows x kdim (leading dim lda) into out (leading dim ldo): one vector pass over
// a tile that is in cache, cheaper than taking the ReLU of every broadcast element. max(0, v) is
// v where v is NaN, so a NaN passes through as in XLA's ReLU.
RISKMARL_AVX512 void relu_copy(const float* a, int64_t lda, int64_t rows, int64_t kdim, float* out, int64_t ldo) {
  const __m512 zero = _mm512_setzero_ps();
  for (int64_t r = 0; r < rows; ++r) {
    int64_t k = 0;
    for (; k + 16 <= kdim; k += 16) _mm512_storeu_ps(out + r * ldo + k, _mm512_max_ps(zero, _mm512_loadu_ps(a + r * lda + k)));
    const __mmask16 tail = static_cast<__mmask16>((1u << (kdim - k)) - 1u);
    if (k < kdim)
      _mm512_mask_storeu_ps(out + r * ldo + k, tail, _mm512_max_ps(zero, _mm512_maskz_loadu_ps(tail, a + r * lda + k)));
  }
}

// out (rows x n) = epilogue(a (rows x kdim, in parts) @ m (kdim x n)), n split into panels of 64;
// src, if any, (rows x n) as out.
RISKMARL_AVX512 void product(const Input& a, const float* m, int64_t n, const float* bias, const float* src,
                             bool src_masks, float* out, int64_t rows) {
  for (int64_t c = 0; c < n; c += kPanel) {
    const Panel p = panel_of(std::min(kPanel, n - c));
    by_width<RowsPanel>(p.nv, &a, m + c, n, bias ? bias + c : nullptr, src ? src + c : nullptr, src_masks, out + c, n,
                        rows, p.tail);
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

// dw[:, panel] += x^T g[:, panel] over all k of x (leading dim ldx), KR = 24 / NV weight rows at a time.
template <int NV>
struct WeightGradPanel {
  RISKMARL_AVX512 static void run(const float* x, int64_t ldx, int64_t kdim, const float* g, int64_t ldg, int64_t rows,
                                  float* dw, __mmask16 tail) {
    constexpr int KR = 24 / NV;
    int64_t k = 0;
    for (; k + KR <= kdim; k += KR) dw_kernel<NV, KR>(x + k, ldx, g, ldg, rows, dw + k * ldg, ldg, tail);
    for (; k < kdim; ++k) dw_kernel<NV, 1>(x + k, ldx, g, ldg, rows, dw + k * ldg, ldg, tail);
  }
};

// dw += x^T g, x in parts: part p's columns give dw's rows from the sum of the widths before it.
RISKMARL_AVX512 void weight_grad(const Input& x, const float* g, int64_t n, int64_t rows, float* dw) {
  for (int p = 0; p < x.n; dw += x.k[p++] * n) {
    for (int64_t c = 0; c < n; c += kPanel) {
      const Panel panel = panel_of(std::min(kPanel, n - c));
      by_width<WeightGradPanel>(panel.nv, x.x[p], x.ld[p], x.k[p], g + c, n, rows, dw + c, panel.tail);
    }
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
      if (RELU) xv = _mm512_max_ps(zero, xv);  // NaN passes, as in relu_copy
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

// dw[chunk c, :] += act(x)[:, chunk c]^T g over the rows, for the k-chunk c of a narrow layer.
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
      if (RELU) a = _mm512_max_ps(zero, a);  // NaN passes, as in relu_copy
      _Pragma("GCC unroll 16") for (int j = 0; j < N; ++j) acc[j] = _mm512_fmadd_ps(a, _mm512_set1_ps(g[r * N + j]), acc[j]);
    }
    alignas(64) float lanes[16];
    _Pragma("GCC unroll 16") for (int j = 0; j < N; ++j) {
      _mm512_store_ps(lanes, acc[j]);
      for (int64_t l = 0; l < cols; ++l) dw[(k0 + l) * N + j] += lanes[l];
    }
  }
};

// w^T (N, K) of a weight w (K, N), into wt.
void transpose_into(const float* w, int64_t k, int64_t n, float* wt) {
  for (int64_t i = 0; i < k; ++i)
    for (int64_t j = 0; j < n; ++j) wt[j * k + i] = w[i * n + j];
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

// ------------------------------------------------------------------ one layer on some rows

constexpr size_t kMaxLayers = 8;  // of a chain (riskmarl.kernels.MAX_LAYERS)
constexpr int64_t kMinRows = 64;  // rows in all from which a call's work pays for waking a thread

// A thread's working buffers, kept from call to call (a frame's small calls would otherwise spend
// more on the allocator than on their arithmetic), one per use so that those in use at once are
// distinct.
enum Slot { kActivated, kNarrowTransposed, kTransposed, kBiasSums, kPing, kPong, kOutput, kHidden,
            kSlots = kHidden + kMaxLayers };

float* scratch(int slot, int64_t floats) {
  thread_local std::vector<float> buffers[kSlots];
  std::vector<float>& b = buffers[slot];
  if (b.size() < static_cast<size_t>(floats)) b.resize(static_cast<size_t>(floats));
  return b.data();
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

// act(x) for rows of x (rows, k, in parts) as one array (rows, k): the part itself if x is one
// part and act the identity, else x's parts side by side (ReLU'd if relu) in this thread's scratch.
const float* activated(const Input& x, int64_t k, int64_t rows, bool relu) {
  if (!relu && x.contiguous()) return x.x[0];
  float* act = scratch(kActivated, rows * k);
  for (int p = 0, col = 0; p < x.n; col += x.k[p++]) {
    if (relu) {
      relu_copy(x.x[p], x.ld[p], rows, x.k[p], act + col, k);
      continue;
    }
    for (int64_t r = 0; r < rows; ++r) std::memcpy(act + r * k + col, x.x[p] + r * x.ld[p], sizeof(float) * x.k[p]);
  }
  return act;
}

// Op<N, RELU>::run(args...) for the layer's width n < 16, RELU given at run time.
template <template <int, bool> class Op, class... Args>
RISKMARL_AVX512 void by_narrow_width(int64_t n, bool relu, Args... args) {
  if (relu)
    by_narrow_width<Op, true>(n, args...);
  else
    by_narrow_width<Op, false>(n, args...);
}

// y = act(x) @ w + b (+ addend, y's shape, if given) for rows of x (rows, k, in parts), w (k, n);
// act the ReLU if relu.
RISKMARL_AVX512 void layer_forward(const Input& x, int64_t k, const float* w, const float* b, int64_t n, bool relu,
                                   const float* addend, float* y, int64_t rows) {
  if (rows == 1 && !addend) {  // an environment frame's row
    const float* a = activated(x, k, rows, relu);
    for (int64_t c = 0; c < n; c += kPanel) {
      const Panel p = panel_of(std::min(kPanel, n - c));
      by_width<RowPanel>(p.nv, a, w + c, n, k, b + c, y + c, p.tail);
    }
  } else if (n < kNarrow) {  // the narrow kernels take the ReLU as they read
    float* wt = scratch(kNarrowTransposed, k * n);
    transpose_into(w, k, n, wt);
    by_narrow_width<NarrowForward>(n, relu, activated(x, k, rows, false), wt, b, addend, k, y, rows);
  } else {
    product(relu ? Input::whole(activated(x, k, rows, true), k) : x, w, n, b, addend, false, y, rows);
  }
}

// dx = (g @ w^T), masked by x > 0 if relu (the ReLU's derivative), for rows of g (rows, n);
// wt = w^T (n, k), x (rows, k).
RISKMARL_AVX512 void layer_input_grad(const float* x, int64_t k, const float* wt, const float* g, int64_t n, bool relu,
                                      int64_t rows, float* dx) {
  if (n >= kNarrow)
    product(Input::whole(g, n), wt, k, nullptr, relu ? x : nullptr, true, dx, rows);
  else
    by_narrow_width<NarrowInputGrad>(n, relu, x, wt, g, k, dx, rows);
}

// dw += act(x)^T g and db += g's column sums, over rows of x (rows, k, in parts) and g (rows, n).
// The column sums are the rows' own, then added, so that gradients summed over chunks of rows do
// not depend on whether one task or several sum them.
RISKMARL_AVX512 void layer_weight_grad(const Input& x, int64_t k, const float* g, int64_t n, bool relu, int64_t rows,
                                       float* dw, float* db) {
  if (n < kNarrow) {
    const float* a = activated(x, k, rows, false);
    for (int64_t c = 0; c < (k + 15) / 16; ++c) by_narrow_width<NarrowWeightGrad>(n, relu, a, g, k, rows, c, dw);
  } else {
    weight_grad(relu ? Input::whole(activated(x, k, rows, true), k) : x, g, n, rows, dw);
  }
  float* sums = scratch(kBiasSums, n);
  std::memset(sums, 0, sizeof(float) * n);
  bias_grad(g, n, rows, sums);
  for (int64_t c = 0; c < n; ++c) db[c] += sums[c];
}

// ------------------------------------------------------------------ batching and threads

// The broadcast batch (ob...) of some operands' leading nb dims: for its element e, the index of
// each operand's own batch element (a size-1 dim of an operand broadcasts). Computed when asked,
// with nothing allocated: a frame's small calls would otherwise spend more on the allocator
// than on their arithmetic.
class Batch {
 public:
  static constexpr size_t kMaxDims = 8, kMaxOperands = kMaxParts + 2 * kMaxLayers + 1;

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

// body(0..count-1) for a call of ``rows`` rows in all: on this thread alone below kMinRows.
void run_tasks(ffi::ThreadPool& pool, int64_t count, int64_t rows, const std::function<void(int64_t)>& body) {
  if (rows >= kMinRows) {
    parallel_for(pool, count, body);
    return;
  }
  for (int64_t t = 0; t < count; ++t) body(t);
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
      float* wt = scratch(kTransposed, d.k * d.n);
      transpose_into(wp + batch(1, e) * d.k * d.n, d.k, d.n, wt);
      layer_input_grad(xe + r0 * d.k, d.k, wt, ge + r0 * d.n, d.n, RELU, rows, dxp + (e * d.rows + r0) * d.k);
      return;
    }
    const int64_t c = (t - dx_tasks) % nk;
    float* dw = dwp + e * d.k * d.n;
    std::memset(dw + 16 * c * d.n, 0, sizeof(float) * std::min<int64_t>(16, d.k - 16 * c) * d.n);
    by_narrow_width<NarrowWeightGrad, RELU>(d.n, xe, ge, d.k, d.rows, c, dw);
    if (c == 0) {
      float* db = dbp + e * d.n;
      std::memset(db, 0, sizeof(float) * d.n);
      bias_grad(ge, d.n, d.rows, db);
    }
  };
  parallel_for(pool, dx_tasks + (dwp ? elems * nk : 0), body);
}

// out_j[e] = sum over c of part_j of partial[(e, c)], in chunk order, for the parts (out_j,
// size_j) laid out one after another in each task's partial sums of ``size`` floats.
void sum_partials(const float* partial, int64_t elems, int64_t chunks, int64_t size,
                  std::initializer_list<std::pair<float*, int64_t>> parts) {
  int64_t offset = 0;
  for (auto [out, n] : parts) {
    for (int64_t e = 0; e < elems; ++e) {
      float* o = out + e * n;
      std::memset(o, 0, sizeof(float) * n);
      for (int64_t c = 0; c < chunks; ++c) {
        const float* p = partial + (e * chunks + c) * size + offset;
        for (int64_t i = 0; i < n; ++i) o[i] += p[i];
      }
    }
    offset += n;
  }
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
    const float* ge = gp + (batch(2, e) * d.rows + r0) * d.n;
    if (dxp) {
      float* wt = scratch(kTransposed, kn);
      transpose_into(wp + batch(1, e) * kn, d.k, d.n, wt);
      layer_input_grad(xe, d.k, wt, ge, d.n, RELU, rows, dxp + (e * d.rows + r0) * d.k);
    }
    if (!dwp) return;
    float* dw = partials ? partial.data() + t * (kn + d.n) : dwp + e * kn;
    float* db = partials ? dw + kn : dbp + e * d.n;
    if (!partials) {
      std::memset(dw, 0, sizeof(float) * kn);
      std::memset(db, 0, sizeof(float) * d.n);
    }
    layer_weight_grad(Input::whole(xe, d.k), d.k, ge, d.n, RELU, rows, dw, db);
  };
  parallel_for(pool, elems * chunks, body);
  if (partials) sum_partials(partial.data(), elems, chunks, kn + d.n, {{dwp, kn}, {dbp, d.n}});
  return ffi::Error::Success();
}

// ------------------------------------------------------------------ whole MLPs

// A chain y = L_n(...L_1(x)), L_l(h) = act_l(h) @ w_l + b_l, act_l the ReLU for l > 1 and for
// l = 1 if RELU_FIRST: an MLP, or (RELU_FIRST) its layers above the first from the first's
// pre-activation. A task takes a chunk of rows through every layer, so that its activations stay
// in cache from one layer to the next instead of going to memory and back between the calls of
// layer-by-layer kernels; the backward pass does the same from the output's gradient down.
// x comes in parts side by side, each a window of its operand's rows (the handlers' ``windows``
// attribute: each part's first column and width), so that an input XLA would otherwise
// concatenate, a critic's of every agent's observation and action, is read where it lies.
struct Chain {
  size_t n = 0;                     // layers
  size_t parts = 0;                 // of x: operands 0..parts-1, then w_1 and the rest
  Dims d{};                         // the batch dims, the rows, and x's width (the parts' summed)
  int64_t width[kMaxLayers + 1]{};  // width[0] = d.k, width[l + 1] the outputs of L_{l+1}
  const float* w[kMaxLayers]{};
  const float* part[kMaxParts]{};   // a part's first column in its operand
  int64_t ld[kMaxParts]{}, k[kMaxParts]{}, row[kMaxParts]{};  // its operand's width, its own, its first row of w_1
  int dx_part = -1;                 // the part whose gradient the backward pass forms (a whole operand), or none
  Batch batch{0};                   // operands: x's parts, then w_1..w_n, then the handler's others
  ffi::Span<const int64_t> dims[Batch::kMaxOperands];  // the operands' shapes, in batch order
  bool rows_of[Batch::kMaxOperands]{};                 // whether an operand holds rows (x's) or parameters
  size_t operands = 0;

  bool note(ffi::Span<const int64_t> shape, bool rows) {
    if (operands == Batch::kMaxOperands || !batch.add(shape)) return false;
    dims[operands] = shape;
    rows_of[operands++] = rows;
    return true;
  }

  // Reads x's parts and n weights, w_l = ops[parts + stride * (l - 1)], checking that the parts
  // have the same rows, their windows lie in them, and the shapes chain.
  bool read(const ffi::RemainingArgs& ops, ffi::Span<const int64_t> windows, size_t layers, size_t stride) {
    n = layers;
    parts = windows.size() / 2;
    if (n == 0 || n > kMaxLayers || parts == 0 || parts > kMaxParts || windows.size() % 2) return false;
    auto w1 = ops.get<ffi::Buffer<ffi::F32>>(parts);
    if (!w1.has_value() || w1->dimensions().size() < 2) return false;
    d = Dims{w1->dimensions().size() - 2, 1, 0, 0};
    batch = Batch(d.nb);
    ffi::Span<const int64_t> first;
    for (size_t p = 0; p < parts; ++p) {
      auto xp = ops.get<ffi::Buffer<ffi::F32>>(p);
      if (!xp.has_value()) return false;
      auto xd = xp->dimensions();
      if (p == 0) first = xd;
      const int64_t col = windows[2 * p], kp = windows[2 * p + 1];
      if (xd.size() != first.size() || xd.size() <= d.nb || col < 0 || kp < 1 || col + kp > xd.back()) return false;
      for (size_t i = d.nb; i + 1 < xd.size(); ++i)
        if (xd[i] != first[i]) return false;
      part[p] = xp->typed_data() + col;
      ld[p] = xd.back();
      k[p] = kp;
      row[p] = d.k;
      d.k += kp;
      if (!note(xd, true)) return false;
    }
    for (size_t i = d.nb; i + 1 < first.size(); ++i) d.rows *= first[i];
    width[0] = d.k;
    for (size_t l = 0; l < n; ++l) {
      auto wl = ops.get<ffi::Buffer<ffi::F32>>(parts + stride * l);
      if (!wl.has_value()) return false;
      auto wd = wl->dimensions();
      if (wd.size() != d.nb + 2 || wd[d.nb] != width[l] || !note(wd, false)) return false;
      width[l + 1] = wd.back();
      w[l] = wl->typed_data();
    }
    return true;
  }

  // Operand i of ops, of rows or of parameters, added to the batch (its data) or null; widths
  // checked by the caller.
  const float* add(const ffi::RemainingArgs& ops, size_t i, bool rows) {
    auto op = ops.get<ffi::Buffer<ffi::F32>>(i);
    return op.has_value() && note(op->dimensions(), rows) ? op->typed_data() : nullptr;
  }

  // Takes the last batch dims over which no parameter varies as more rows: under a vmap that
  // shares the parameters (a rollout's start states and samples, each one row, or the actor
  // loss's action samples), a task then takes many rows of the same weights, not one. Not for
  // parameter gradients, which are the batch's per element.
  void fold() {
    size_t nb = d.nb;
    for (; nb > 0; --nb) {
      int64_t size = 1;
      for (size_t i = 0; i < operands; ++i) size = std::max(size, dims[i][nb - 1]);
      bool shared = true;
      for (size_t i = 0; i < operands; ++i) shared = shared && dims[i][nb - 1] == (rows_of[i] ? size : 1);
      if (!shared) break;
      d.rows *= size;
    }
    if (nb == d.nb) return;
    d.nb = nb;
    batch = Batch(nb);
    for (size_t i = 0; i < operands; ++i) batch.add(dims[i]);
  }

  int64_t chunks() const { return (d.rows + kRowChunk - 1) / kRowChunk; }

  // x's rows from r0 of batch element e.
  Input input(int64_t e, int64_t r0) const {
    Input in;
    in.n = static_cast<int>(parts);
    for (size_t p = 0; p < parts; ++p) {
      in.x[p] = part[p] + (batch(p, e) * d.rows + r0) * ld[p];
      in.ld[p] = ld[p];
      in.k[p] = k[p];
    }
    return in;
  }

  // Operand i after x's parts: w_1 is after(0).
  size_t after(size_t i) const { return parts + i; }
};

// How many operands follow x's parts (``windows`` holds two numbers a part).
size_t after_parts(const ffi::RemainingArgs& ops, ffi::Span<const int64_t> windows) {
  return ops.size() > windows.size() / 2 ? ops.size() - windows.size() / 2 : 0;
}

// Result i of outs, or null.
float* result(const ffi::RemainingRets& outs, size_t i) {
  auto r = outs.get<ffi::Buffer<ffi::F32>>(i);
  return r.has_value() ? r.value()->typed_data() : nullptr;
}

// One chunk of batch element e (x its rows, rows of them) forward through every layer: L_{l+1}'s
// output into out(l, m) (m its width), the addend (the chunk's rows of it) added to L_1's if
// given; returns the last output.
template <class Out>
RISKMARL_AVX512 void chunk_forward(const Chain& c, bool relu_first, const float* const* b, int64_t e, const Input& x,
                                   const float* addend, int64_t rows, const Out& out) {
  Input in = x;
  for (size_t l = 0; l < c.n; ++l) {
    const int64_t k = c.width[l], m = c.width[l + 1];
    float* y = out(l, m);
    layer_forward(in, k, c.w[l] + c.batch(c.after(l), e) * k * m, b[l] + c.batch(c.after(c.n + l), e) * m, m,
                  relu_first || l > 0, l == 0 ? addend : nullptr, y, rows);
    in = Input::whole(y, m);
  }
}

// The chain's output y; with the hidden outputs h_1..h_{n-1} too (the pre-activations that the
// backward pass takes) when asked for them. Operands: x's parts, then w_1, b_1, ..., w_n, b_n,
// then an addend c of L_1's output if given (the rest of a first layer formed in parts); results:
// y, then h_1, ..., h_{n-1} if kept. Few rows in all (an environment frame's) run on the calling
// thread.
template <bool RELU_FIRST>
ffi::Error chain_forward(ffi::ThreadPool pool, ffi::RemainingArgs ops, ffi::RemainingRets outs,
                         ffi::Span<const int64_t> windows) {
  Chain c;
  const float* b[kMaxLayers];
  float* out[kMaxLayers];  // out[l]: the output of L_{l+1}, kept or not
  const size_t params = after_parts(ops, windows), n = params / 2;
  const float* addend = nullptr;
  bool ok = c.read(ops, windows, n, 2) && (outs.size() == 1 || outs.size() == n);
  for (size_t l = 0; ok && l < n; ++l) ok = (b[l] = c.add(ops, c.after(2 * l + 1), false)) != nullptr;
  if (ok && params % 2) ok = (addend = c.add(ops, c.after(2 * n), true)) != nullptr;
  for (size_t i = 0; ok && i < outs.size(); ++i) ok = (out[i == 0 ? n - 1 : i - 1] = result(outs, i)) != nullptr;
  if (!ok) return ffi::Error::InvalidArgument("riskmarl chain: bad operands");
  c.fold();
  const bool keep = outs.size() == n;
  const int64_t rows_all = c.d.rows, chunks = c.chunks(), elems = c.batch.count();
  std::function<void(int64_t)> body = [&](int64_t t) {
    const int64_t e = t / chunks, r0 = (t % chunks) * kRowChunk, rows = std::min(kRowChunk, rows_all - r0);
    chunk_forward(c, RELU_FIRST, b, e, c.input(e, r0),
                  addend ? addend + (c.batch(c.after(2 * n), e) * rows_all + r0) * c.width[1] : nullptr, rows,
                  [&](size_t l, int64_t m) {
                    return l + 1 == n || keep ? out[l] + (e * rows_all + r0) * m : scratch(l % 2 ? kPong : kPing, rows * m);
                  });
  };
  run_tasks(pool, elems * chunks, elems * rows_all, body);
  return ffi::Error::Success();
}

// One chunk's gradients, from d_out (the gradient of the chain's output, rows x width[n]) down
// through the layers: dw_l, db_l added into gw[l], gb[l] (gw null: not asked), and the gradient of
// x's part c.dx_part into dx (null: not asked). x is the chunk's input, in[l] for l > 0 its input
// of L_{l+1}; wt[l] the transposed w_{l+1} (of the rows of w_1 that part's columns meet, for l = 0).
RISKMARL_AVX512 void chunk_backward(const Chain& c, bool relu_first, const Input& x, const float* const* in,
                                    const float* const* wt, const float* d_out, int64_t rows, float* const* gw,
                                    float* const* gb, float* dx) {
  for (size_t l = c.n; l-- > 0;) {
    const int64_t k = c.width[l], m = c.width[l + 1];
    const bool relu = relu_first || l > 0;
    if (gw) layer_weight_grad(l == 0 ? x : Input::whole(in[l], k), k, d_out, m, relu, rows, gw[l], gb[l]);
    if (l == 0 && !dx) break;
    float* d_in = l == 0 ? dx : scratch(l % 2 ? kPong : kPing, rows * k);
    if (l == 0)
      layer_input_grad(x.x[c.dx_part], c.k[c.dx_part], wt[0], d_out, m, relu, rows, d_in);
    else
      layer_input_grad(in[l], k, wt[l], d_out, m, relu, rows, d_in);
    d_out = d_in;
  }
}

// Runs chunk(e, r0, wt, gw, gb) for every chunk of rows (from r0) of every batch element e, with
// the transposed weights of e (the first layer's only if a part's gradient is asked) and where its
// parameter gradients go (gw null if dw is): one task per batch element when there are 4 or more
// (its chunks summed in order into dw, db), else one per chunk into partial sums added in the same
// order after. So the result depends on the shapes only, not on the split or the threads.
template <class Chunk>
void gradient_tasks(ffi::ThreadPool& pool, const Chain& c, float* const* dw, float* const* db, const Chunk& chunk) {
  const int64_t rows_all = c.d.rows, chunks = c.chunks(), elems = c.batch.count();
  const bool per_element = elems >= 4, partials = dw && !per_element && chunks > 1;
  int64_t offset[kMaxLayers], size = 0, transposed = 0;  // of each layer's gradients in a task's partial sums
  for (size_t l = 0; l < c.n; ++l) {
    offset[l] = size;
    size += c.width[l] * c.width[l + 1] + c.width[l + 1];
    transposed += c.width[l] * c.width[l + 1];
  }
  std::vector<float> partial(partials ? static_cast<size_t>(elems * chunks * size) : 0, 0.0f);
  std::function<void(int64_t)> body = [&](int64_t t) {
    const int64_t e = per_element ? t : t / chunks;
    const float* wt[kMaxLayers];
    float* wt_all = scratch(kTransposed, transposed);
    for (size_t l = c.dx_part >= 0 ? 0 : 1; l < c.n; ++l) {
      const int64_t k = c.width[l], m = c.width[l + 1];
      const float* wl = c.w[l] + c.batch(c.after(l), e) * k * m;
      if (l == 0)
        transpose_into(wl + c.row[c.dx_part] * m, c.k[c.dx_part], m, wt_all);
      else
        transpose_into(wl, k, m, wt_all);
      wt[l] = wt_all;
      wt_all += k * m;
    }
    float *gw[kMaxLayers], *gb[kMaxLayers];
    for (size_t l = 0; dw && l < c.n; ++l) {
      const int64_t km = c.width[l] * c.width[l + 1], m = c.width[l + 1];
      gw[l] = partials ? partial.data() + t * size + offset[l] : dw[l] + e * km;
      gb[l] = partials ? gw[l] + km : db[l] + e * m;
      if (!partials) {
        std::memset(gw[l], 0, sizeof(float) * km);
        std::memset(gb[l], 0, sizeof(float) * m);
      }
    }
    for (int64_t ch = per_element ? 0 : t % chunks; ch < (per_element ? chunks : t % chunks + 1); ++ch)
      chunk(e, ch * kRowChunk, wt, dw ? gw : nullptr, gb);
  };
  run_tasks(pool, per_element ? elems : elems * chunks, elems * rows_all, body);
  for (size_t l = 0; partials && l < c.n; ++l)  // each layer's (dw, db) sits at offset[l] of a task's sums
    sum_partials(partial.data() + offset[l], elems, chunks, size,
                 {{dw[l], c.width[l] * c.width[l + 1]}, {db[l], c.width[l + 1]}});
}

// The chain's gradients for the output's gradient g: the gradient of x's part dx_part (a whole
// operand, not a window of one), and dw_l, db_l of every layer, or either. Operands: x's parts,
// then w_1, ..., w_n, h_1, ..., h_{n-1} (chain_forward's kept outputs), g; results: dx (if asked:
// then dx_part names the part), then dw_1, db_1, ..., dw_n, db_n (if asked).
template <bool RELU_FIRST>
ffi::Error chain_backward(ffi::ThreadPool pool, ffi::RemainingArgs ops, ffi::RemainingRets outs,
                          ffi::Span<const int64_t> windows, int64_t dx_part) {
  Chain c;
  const size_t rest = after_parts(ops, windows), n = rest / 2;
  const float* kept[kMaxLayers];  // kept[l]: the input of L_{l+1}, for l > 0
  const float* gp = nullptr;
  float *dxp = nullptr, *dw[kMaxLayers], *db[kMaxLayers];
  const bool want_dx = outs.size() % 2 == 1, want_params = outs.size() >= 2 * n;
  bool ok = rest % 2 == 0 && c.read(ops, windows, n, 1) && (outs.size() == 1 || want_params) &&
            outs.size() <= 2 * n + 1;
  if (ok && want_dx) {
    ok = dx_part >= 0 && static_cast<size_t>(dx_part) < c.parts && c.k[dx_part] == c.ld[dx_part];
    c.dx_part = static_cast<int>(dx_part);
  }
  for (size_t l = 1; ok && l < n; ++l) ok = (kept[l] = c.add(ops, c.after(n + l - 1), true)) != nullptr;
  ok = ok && (gp = c.add(ops, c.after(2 * n - 1), true)) != nullptr && (!want_dx || (dxp = result(outs, 0)) != nullptr);
  for (size_t l = 0; ok && want_params && l < n; ++l)
    ok = (dw[l] = result(outs, want_dx + 2 * l)) != nullptr && (db[l] = result(outs, want_dx + 2 * l + 1)) != nullptr;
  if (!ok) return ffi::Error::InvalidArgument("riskmarl chain: bad operands");
  if (!want_params) c.fold();
  const int64_t rows_all = c.d.rows;
  const int64_t dx_width = want_dx ? c.k[c.dx_part] : 0;
  gradient_tasks(pool, c, want_params ? dw : nullptr, db,
                 [&](int64_t e, int64_t r0, const float* const* wt, float* const* gw, float* const* gb) {
                   const float* in[kMaxLayers];
                   for (size_t l = 1; l < n; ++l) in[l] = kept[l] + (c.batch(c.after(n + l - 1), e) * rows_all + r0) * c.width[l];
                   chunk_backward(c, RELU_FIRST, c.input(e, r0), in, wt,
                                  gp + (c.batch(c.after(2 * n - 1), e) * rows_all + r0) * c.width[n],
                                  std::min(kRowChunk, rows_all - r0), gw, gb,
                                  dxp ? dxp + (e * rows_all + r0) * dx_width : nullptr);
                 });
  return ffi::Error::Success();
}

// An MLP's regression on targets y in one pass: its loss mean_r (f(x_r) - y_r)^2 for an MLP f of
// one output, and the loss's gradients dw_l, db_l, each chunk of rows taken forward and back
// while its activations are in cache (nothing is kept for a backward pass, which this is).
// Operands: x's parts, then w_1, b_1, ..., w_n, b_n, then y (x's rows); results: the loss (the
// batch's shape), then dw_1, db_1, ..., dw_n, db_n.
ffi::Error chain_regression(ffi::ThreadPool pool, ffi::RemainingArgs ops, ffi::RemainingRets outs,
                            ffi::Span<const int64_t> windows) {
  Chain c;
  const size_t rest = after_parts(ops, windows), n = rest / 2;
  const float* b[kMaxLayers];
  const float* yp = nullptr;
  float *loss = nullptr, *dw[kMaxLayers], *db[kMaxLayers];
  bool ok = rest % 2 == 1 && c.read(ops, windows, n, 2) && c.width[n] == 1 && outs.size() == 2 * n + 1;
  for (size_t l = 0; ok && l < n; ++l) ok = (b[l] = c.add(ops, c.after(2 * l + 1), false)) != nullptr;
  ok = ok && (yp = c.add(ops, c.after(2 * n), true)) != nullptr && (loss = result(outs, 0)) != nullptr;
  for (size_t l = 0; ok && l < n; ++l)
    ok = (dw[l] = result(outs, 1 + 2 * l)) != nullptr && (db[l] = result(outs, 2 + 2 * l)) != nullptr;
  if (!ok) return ffi::Error::InvalidArgument("riskmarl chain regression: bad operands");
  const int64_t rows_all = c.d.rows, chunks = c.chunks(), elems = c.batch.count();
  std::vector<double> squares(static_cast<size_t>(elems * chunks));  // each chunk's sum of squared errors
  gradient_tasks(pool, c, dw, db,
                 [&](int64_t e, int64_t r0, const float* const* wt, float* const* gw, float* const* gb) {
                   const int64_t rows = std::min(kRowChunk, rows_all - r0);
                   const Input x = c.input(e, r0);
                   const float* in[kMaxLayers];  // in[l]: the chunk's input of L_{l+1}, for l > 0
                   chunk_forward(c, false, b, e, x, nullptr, rows, [&](size_t l, int64_t m) {
                     float* out = scratch(l + 1 == n ? kOutput : kHidden + static_cast<int>(l), rows * m);
                     if (l + 1 < n) in[l + 1] = out;
                     return out;
                   });
                   float* d_out = scratch(kOutput, rows);  // the errors' gradient, in place of the outputs
                   const float* y = yp + c.batch(c.after(2 * n), e) * rows_all + r0;
                   double sum = 0.0;
                   for (int64_t r = 0; r < rows; ++r) {
                     const float err = d_out[r] - y[r];
                     sum += static_cast<double>(err) * err;
                     d_out[r] = 2.0f * err / static_cast<float>(rows_all);
                   }
                   squares[e * chunks + r0 / kRowChunk] = sum;
                   chunk_backward(c, false, x, in, wt, d_out, rows, gw, gb, nullptr);
                 });
  for (int64_t e = 0; e < elems; ++e) {
    double sum = 0.0;
    for (int64_t ch = 0; ch < chunks; ++ch) sum += squares[e * chunks + ch];
    loss[e] = static_cast<float>(sum / static_cast<double>(rows_all));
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

#define RISKMARL_BACKWARD(NAME, FN, RETS) XLA_FFI_DEFINE_HANDLER_SYMBOL(NAME, FN, RISKMARL_ARGS RETS);
#define RISKMARL_RET .Ret<ffi::Buffer<ffi::F32>>()

RISKMARL_BACKWARD(riskmarl_dense_backward, backward_all<false>, RISKMARL_RET RISKMARL_RET)
RISKMARL_BACKWARD(riskmarl_dense_backward_relu, backward_all<true>, RISKMARL_RET RISKMARL_RET)
RISKMARL_BACKWARD(riskmarl_dense_backward_params, backward_params<false>, RISKMARL_RET)
RISKMARL_BACKWARD(riskmarl_dense_backward_relu_params, backward_params<true>, RISKMARL_RET)
RISKMARL_BACKWARD(riskmarl_dense_backward_input, backward_input<false>, )
RISKMARL_BACKWARD(riskmarl_dense_backward_relu_input, backward_input<true>, )

#define RISKMARL_CHAIN_OPERANDS ffi::Ffi::Bind().Ctx<ffi::ThreadPool>().RemainingArgs().RemainingRets().Attr<ffi::Span<const int64_t>>("windows")
#define RISKMARL_CHAIN(NAME, FN) XLA_FFI_DEFINE_HANDLER_SYMBOL(NAME, FN, RISKMARL_CHAIN_OPERANDS);
#define RISKMARL_CHAIN_BACKWARD(NAME, FN) \
  XLA_FFI_DEFINE_HANDLER_SYMBOL(NAME, FN, RISKMARL_CHAIN_OPERANDS.Attr<int64_t>("dx_part"));

RISKMARL_CHAIN(riskmarl_chain_forward, chain_forward<false>)
RISKMARL_CHAIN(riskmarl_chain_forward_relu, chain_forward<true>)
RISKMARL_CHAIN_BACKWARD(riskmarl_chain_backward, chain_backward<false>)
RISKMARL_CHAIN_BACKWARD(riskmarl_chain_backward_relu, chain_backward<true>)
RISKMARL_CHAIN(riskmarl_chain_regression, chain_regression)
