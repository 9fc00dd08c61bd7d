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
// dx (ob..., rows..., K) when asked, dw (ob..., K, N) and db (ob..., N).

#include <immintrin.h>

#include <algorithm>
#include <atomic>
#include <cstdint>
#include <cstring>
#include <functional>
#include <memory>
#include <vector>

#include "xla/ffi/api/ffi.h"

namespace ffi = xla::ffi;

#define RISKMARL_AVX512 __attribute__((target("avx512f,avx512vl,fma")))

extern "C" int riskmarl_dense_supported() {
  __builtin_cpu_init();
  return __builtin_cpu_supports("avx512f") ? 1 : 0;
}

namespace {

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
// Epilogue: + bias (bias != null), or * (mask_src[i, :] > 0) (mask_src != null), or none.
template <int NV, int R>
RISKMARL_AVX512 inline void rows_kernel(const float* a, int64_t lda, const float* m, int64_t ldm, int64_t kdim,
                                        const float* bias, const float* mask_src, int64_t ldmask, float* out,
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
      if (mask_src) {
        __mmask16 pos = _mm512_cmp_ps_mask(load(mask_src + i * ldmask, j, NV, tail), zero, _CMP_GT_OQ);
        v = _mm512_maskz_mov_ps(pos, v);
      }
      store(out + i * ldo, j, NV, tail, v);
    }
  }
}

// A panel of n <= 64 output columns: NV vectors per row, the last masked to ``tail``.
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
                                  const float* bias, const float* mask_src, int64_t ldmask, float* out, int64_t ldo,
                                  int64_t rows, __mmask16 tail) {
    constexpr int R = 24 / NV;
    int64_t i = 0;
    for (; i + R <= rows; i += R)
      rows_kernel<NV, R>(a + i * lda, lda, m, ldm, kdim, bias, mask_src ? mask_src + i * ldmask : nullptr, ldmask,
                         out + i * ldo, ldo, tail);
    for (; i < rows; ++i)
      rows_kernel<NV, 1>(a + i * lda, lda, m, ldm, kdim, bias, mask_src ? mask_src + i * ldmask : nullptr, ldmask,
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

// out (rows x n) = epilogue(a (rows x kdim) @ m (kdim x n)), n split into panels of 64.
RISKMARL_AVX512 void product(const float* a, int64_t lda, const float* m, int64_t kdim, int64_t n, const float* bias,
                             const float* mask_src, float* out, int64_t rows) {
  for (int64_t c = 0; c < n; c += kPanel) {
    const Panel p = panel_of(std::min(kPanel, n - c));
    by_width<RowsPanel>(p.nv, a, lda, m + c, n, kdim, bias ? bias + c : nullptr, mask_src ? mask_src + c : nullptr, n,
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

// ------------------------------------------------------------------ batching and threads

// For every element of the broadcast batch (ob...) of some operands, the index of each
// operand's own batch element (a size-1 dim of an operand broadcasts).
std::vector<std::vector<int64_t>> broadcast_batch(std::initializer_list<ffi::Span<const int64_t>> operands,
                                                  size_t nb) {
  std::vector<int64_t> sizes(nb, 1);
  for (auto dims : operands)
    for (size_t d = 0; d < nb; ++d) sizes[d] = std::max(sizes[d], dims[d]);
  int64_t count = 1;
  for (int64_t size : sizes) count *= size;
  std::vector<std::vector<int64_t>> out;
  for (auto dims : operands) {
    std::vector<int64_t> index(count);
    for (int64_t e = 0; e < count; ++e) {
      int64_t rest = e, offset = 0, stride = 1;
      for (size_t d = nb; d-- > 0;) {  // row-major: the last batch dim varies fastest
        const int64_t i = rest % sizes[d];
        rest /= sizes[d];
        offset += (dims[d] == 1 ? 0 : i) * stride;
        stride *= dims[d];
      }
      index[e] = offset;
    }
    out.push_back(std::move(index));
  }
  return out;
}

struct Tasks {
  std::atomic<int64_t> next{0};
  std::atomic<int64_t> done{0};
  int64_t count = 0;
  const std::function<void(int64_t)>* body = nullptr;
};

void drain(Tasks* t) {
  for (int64_t i; (i = t->next.fetch_add(1, std::memory_order_relaxed)) < t->count;) {
    (*t->body)(i);
    t->done.fetch_add(1, std::memory_order_release);
  }
}

// Runs body(0..count-1) on this thread and the pool's. Helpers claim tasks one at a time, so
// the caller never waits on a helper that has not started (it would take the task itself);
// a helper that starts after the call returned finds nothing left and touches nothing else.
void parallel_for(ffi::ThreadPool& pool, int64_t count, const std::function<void(int64_t)>& body) {
  auto tasks = std::make_shared<Tasks>();
  tasks->count = count;
  tasks->body = &body;
  const int64_t helpers = std::min<int64_t>(pool.num_threads(), count) - 1;
  for (int64_t h = 0; h < helpers; ++h) pool.Schedule([tasks] { drain(tasks.get()); });
  drain(tasks.get());
  while (tasks->done.load(std::memory_order_acquire) < count) _mm_pause();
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

template <bool RELU>
ffi::Error forward(ffi::ThreadPool pool, ffi::Buffer<ffi::F32> x, ffi::Buffer<ffi::F32> w, ffi::Buffer<ffi::F32> b,
                   ffi::ResultBuffer<ffi::F32> y) {
  Dims d;
  if (!dims_of(x.dimensions(), w.dimensions(), &d)) return ffi::Error::InvalidArgument("riskmarl dense: bad shapes");
  const auto batch = broadcast_batch({x.dimensions(), w.dimensions(), b.dimensions()}, d.nb);
  const int64_t elems = static_cast<int64_t>(batch[0].size());
  const int64_t chunks = (d.rows + kRowChunk - 1) / kRowChunk;
  const float *xp = x.typed_data(), *wp = w.typed_data(), *bp = b.typed_data();
  float* yp = y->typed_data();
  std::function<void(int64_t)> body = [&](int64_t t) {
    const int64_t e = t / chunks, r0 = (t % chunks) * kRowChunk, rows = std::min(kRowChunk, d.rows - r0);
    const float* xe = xp + (batch[0][e] * d.rows + r0) * d.k;
    std::vector<float> act;
    if (RELU) {
      act.resize(static_cast<size_t>(rows * d.k));
      relu_copy(xe, d.k, rows, d.k, act.data());
      xe = act.data();
    }
    product(xe, d.k, wp + batch[1][e] * d.k * d.n, d.k, d.n, bp + batch[2][e] * d.n, nullptr,
            yp + (e * d.rows + r0) * d.n, rows);
  };
  parallel_for(pool, elems * chunks, body);
  return ffi::Error::Success();
}

// The gradients asked for (dx if dxp, dw and db if dwp). With dw, one task per batch element
// when there are enough of them, else per chunk of rows with partial sums added in chunk order:
// the split depends on the shapes only, so results do not depend on the number of threads.
template <bool RELU>
ffi::Error backward(ffi::ThreadPool& pool, ffi::Buffer<ffi::F32>& x, ffi::Buffer<ffi::F32>& w,
                    ffi::Buffer<ffi::F32>& g, float* dxp, float* dwp, float* dbp) {
  Dims d;
  if (!dims_of(x.dimensions(), w.dimensions(), &d)) return ffi::Error::InvalidArgument("riskmarl dense: bad shapes");
  const auto batch = broadcast_batch({x.dimensions(), w.dimensions(), g.dimensions()}, d.nb);
  const int64_t elems = static_cast<int64_t>(batch[0].size());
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
    const float* xe = xp + (batch[0][e] * d.rows + r0) * d.k;
    const float* we = wp + batch[1][e] * kn;
    const float* ge = gp + (batch[2][e] * d.rows + r0) * d.n;
    if (dxp) {
      std::vector<float> wt(static_cast<size_t>(kn));  // w^T, (N, K)
      for (int64_t i = 0; i < d.k; ++i)
        for (int64_t j = 0; j < d.n; ++j) wt[j * d.k + i] = we[i * d.n + j];
      // relu's derivative: dx = 0 where x <= 0
      product(ge, d.n, wt.data(), d.n, d.k, nullptr, RELU ? xe : nullptr, dxp + (e * d.rows + r0) * d.k, rows);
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

#define RISKMARL_ARGS                   \
  ffi::Ffi::Bind()                      \
      .Ctx<ffi::ThreadPool>()           \
      .Arg<ffi::Buffer<ffi::F32>>()     \
      .Arg<ffi::Buffer<ffi::F32>>()     \
      .Arg<ffi::Buffer<ffi::F32>>()     \
      .Ret<ffi::Buffer<ffi::F32>>()

#define RISKMARL_FORWARD(NAME, RELU) XLA_FFI_DEFINE_HANDLER_SYMBOL(NAME, forward<RELU>, RISKMARL_ARGS);

RISKMARL_FORWARD(riskmarl_dense_forward, false)
RISKMARL_FORWARD(riskmarl_dense_forward_relu, true)

#define RISKMARL_BACKWARD(NAME, FN, RETS) XLA_FFI_DEFINE_HANDLER_SYMBOL(NAME, FN, RISKMARL_ARGS RETS);
#define RISKMARL_RET .Ret<ffi::Buffer<ffi::F32>>()

RISKMARL_BACKWARD(riskmarl_dense_backward, backward_all<false>, RISKMARL_RET RISKMARL_RET)
RISKMARL_BACKWARD(riskmarl_dense_backward_relu, backward_all<true>, RISKMARL_RET RISKMARL_RET)
RISKMARL_BACKWARD(riskmarl_dense_backward_params, backward_params<false>, RISKMARL_RET)
RISKMARL_BACKWARD(riskmarl_dense_backward_relu_params, backward_params<true>, RISKMARL_RET)
RISKMARL_BACKWARD(riskmarl_dense_backward_input, backward_input<false>, )
RISKMARL_BACKWARD(riskmarl_dense_backward_relu_input, backward_input<true>, )
