// Gumbel noise for the training program as a native CPU kernel, called through XLA's FFI.
//
// riskmarl.prng.gumbel's values: word i of a key's stream is the first word of Threefry-2x32-20
// on the counter block (i, 0) (bit for bit prng.threefry_bits), its high 23 bits the mantissa of
// u in [tiny, 1) (prng.uniform), and the noise -log(-log u). XLA:CPU runs this as one fused
// elementwise loop on one thread, the largest elementwise kernel of an update (README,
// Performance). Here the draws are split between the calling thread and XLA's pool, the rounds
// use AVX-512's rotate, and the logarithm is Cephes' logf (the noise within 5e-7 of XLA's).
//
// Operands: keys (kb..., 2) uint32; result (kb..., n) float32, each key's n draws.

#include <immintrin.h>

#include <cstdint>
#include <functional>

#include "parallel.h"
#include "xla/ffi/api/ffi.h"

namespace ffi = xla::ffi;

#define RISKMARL_AVX512 __attribute__((target("avx512f,avx512vl,fma")))

namespace {

constexpr int64_t kDrawChunk = 4096;  // draws per parallel task
constexpr uint32_t kKeyParity = 0x1BD11BDA;

constexpr int kVectors = 4;  // vectors of draws in flight: the rounds are one long dependency chain

template <int R>
RISKMARL_AVX512 inline void mix(__m512i (&x0)[kVectors], __m512i (&x1)[kVectors]) {
  for (int v = 0; v < kVectors; ++v) {
    x0[v] = _mm512_add_epi32(x0[v], x1[v]);
    x1[v] = _mm512_xor_si512(_mm512_rol_epi32(x1[v], R), x0[v]);
  }
}

// The first word of Threefry-2x32-20 of key (k0, k1) on the blocks (x0, 0) (prng.threefry_2x32).
RISKMARL_AVX512 inline void threefry_first_word(uint32_t k0, uint32_t k1, __m512i (&x0)[kVectors]) {
  const __m512i ks[3] = {_mm512_set1_epi32(static_cast<int>(k0)), _mm512_set1_epi32(static_cast<int>(k1)),
                         _mm512_set1_epi32(static_cast<int>(k0 ^ k1 ^ kKeyParity))};
  __m512i x1[kVectors];
  for (int v = 0; v < kVectors; ++v) x0[v] = _mm512_add_epi32(x0[v], ks[0]), x1[v] = ks[1];
  for (int i = 0; i < 5; ++i) {
    if (i % 2 == 0) {
      mix<13>(x0, x1), mix<15>(x0, x1), mix<26>(x0, x1), mix<6>(x0, x1);
    } else {
      mix<17>(x0, x1), mix<29>(x0, x1), mix<16>(x0, x1), mix<24>(x0, x1);
    }
    const __m512i add1 = _mm512_add_epi32(ks[(i + 2) % 3], _mm512_set1_epi32(i + 1));
    for (int v = 0; v < kVectors; ++v)
      x0[v] = _mm512_add_epi32(x0[v], ks[(i + 1) % 3]), x1[v] = _mm512_add_epi32(x1[v], add1);
  }
}

// log x for positive, normal, finite x: Cephes' logf (frexp, a degree-9 polynomial on
// [sqrt(1/2) - 1, sqrt(2) - 1], the exponent's ln 2 in two parts).
RISKMARL_AVX512 inline __m512 log_positive(__m512 x) {
  const __m512i bits = _mm512_castps_si512(x);
  __m512 e = _mm512_cvtepi32_ps(_mm512_sub_epi32(_mm512_srli_epi32(bits, 23), _mm512_set1_epi32(126)));
  __m512 m = _mm512_castsi512_ps(_mm512_or_si512(_mm512_and_si512(bits, _mm512_set1_epi32(0x007fffff)),
                                                 _mm512_set1_epi32(0x3f000000)));  // [0.5, 1)
  const __m512 one = _mm512_set1_ps(1.0f);
  const __mmask16 low = _mm512_cmp_ps_mask(m, _mm512_set1_ps(0.707106781186547524f), _CMP_LT_OQ);
  e = _mm512_mask_sub_ps(e, low, e, one);
  m = _mm512_sub_ps(_mm512_mask_add_ps(m, low, m, m), one);
  const __m512 z = _mm512_mul_ps(m, m);
  __m512 y = _mm512_set1_ps(7.0376836292E-2f);
  for (float c : {-1.1514610310E-1f, 1.1676998740E-1f, -1.2420140846E-1f, 1.4249322787E-1f, -1.6668057665E-1f,
                  2.0000714765E-1f, -2.4999993993E-1f, 3.3333331174E-1f})
    y = _mm512_fmadd_ps(y, m, _mm512_set1_ps(c));
  y = _mm512_mul_ps(_mm512_mul_ps(y, m), z);
  y = _mm512_fmadd_ps(e, _mm512_set1_ps(-2.12194440e-4f), y);
  y = _mm512_fmadd_ps(z, _mm512_set1_ps(-0.5f), y);
  return _mm512_fmadd_ps(e, _mm512_set1_ps(0.693359375f), _mm512_add_ps(m, y));
}

// The noise of 16 words: their high 23 bits the mantissa of u in [tiny, 1), then -log(-log u).
RISKMARL_AVX512 inline __m512 gumbel_of_words(__m512i w) {
  const __m512 u = _mm512_max_ps(
      _mm512_sub_ps(_mm512_castsi512_ps(_mm512_or_si512(_mm512_srli_epi32(w, 9), _mm512_castps_si512(_mm512_set1_ps(1.0f)))),
                    _mm512_set1_ps(1.0f)),
      _mm512_set1_ps(1.17549435e-38f));
  const __m512 zero = _mm512_setzero_ps();
  return _mm512_sub_ps(zero, log_positive(_mm512_sub_ps(zero, log_positive(u))));
}

RISKMARL_AVX512 inline void store_first(float* out, int64_t left, __m512 v) {
  if (left >= 16) {
    _mm512_storeu_ps(out, v);
  } else if (left > 0) {
    _mm512_mask_storeu_ps(out, static_cast<__mmask16>((1u << left) - 1), v);
  }
}

// Draws [i0, i0 + count) of key (k0, k1) into out.
RISKMARL_AVX512 void gumbel_draws(uint32_t k0, uint32_t k1, int64_t i0, int64_t count, float* out) {
  const __m512i lanes = _mm512_set_epi32(15, 14, 13, 12, 11, 10, 9, 8, 7, 6, 5, 4, 3, 2, 1, 0);
  for (int64_t i = 0; i < count; i += 16 * kVectors) {
    __m512i w[kVectors];
    for (int v = 0; v < kVectors; ++v)
      w[v] = _mm512_add_epi32(lanes, _mm512_set1_epi32(static_cast<int>(i0 + i + 16 * v)));
    threefry_first_word(k0, k1, w);
    for (int v = 0; v < kVectors; ++v) store_first(out + i + 16 * v, count - i - 16 * v, gumbel_of_words(w[v]));
  }
}

ffi::Error gumbel(ffi::ThreadPool pool, ffi::Buffer<ffi::U32> keys, ffi::ResultBuffer<ffi::F32> out) {
  const auto kd = keys.dimensions();
  if (kd.size() == 0 || kd.back() != 2 || out->dimensions().size() != kd.size())
    return ffi::Error::InvalidArgument("riskmarl gumbel: bad shapes");
  const int64_t n_keys = keys.element_count() / 2;
  const int64_t n = out->dimensions().back();
  if (n_keys * n != out->element_count()) return ffi::Error::InvalidArgument("riskmarl gumbel: bad shapes");
  const int64_t chunks = (n + kDrawChunk - 1) / kDrawChunk;
  const uint32_t* kp = keys.typed_data();
  float* op = out->typed_data();
  std::function<void(int64_t)> body = [&](int64_t t) {
    const int64_t e = t / chunks, i0 = (t % chunks) * kDrawChunk;
    gumbel_draws(kp[2 * e], kp[2 * e + 1], i0, std::min(kDrawChunk, n - i0), op + e * n + i0);
  };
  riskmarl::parallel_for(pool, n_keys * chunks, body);
  return ffi::Error::Success();
}

}  // namespace

// The noise of given words, for tests of the mapping and the logarithm at their extremes.
extern "C" RISKMARL_AVX512 void riskmarl_gumbel_of_words(const uint32_t* words, int64_t n, float* out) {
  for (int64_t i = 0; i < n; i += 16) {
    const int64_t left = n - i;
    const __mmask16 keep = left >= 16 ? 0xffff : static_cast<__mmask16>((1u << left) - 1);
    store_first(out + i, left, gumbel_of_words(_mm512_maskz_loadu_epi32(keep, words + i)));
  }
}

XLA_FFI_DEFINE_HANDLER_SYMBOL(riskmarl_gumbel, gumbel,
                              ffi::Ffi::Bind().Ctx<ffi::ThreadPool>().Arg<ffi::Buffer<ffi::U32>>().Ret<ffi::Buffer<ffi::F32>>());
