#include "dem/integrate/drift.h"

#if defined(__x86_64__)
#include <immintrin.h>
#endif

namespace spreadlab::dem {

DriftArrays MakeDriftArrays(Particles& p, std::vector<Vec3>& x_at_build, const std::uint8_t* frozen,
                            const BoxImage& image, double dt) {
  DriftArrays a{.x = Flat(p.x),
                .v = Flat(p.v),
                .w = Flat(p.w),
                .f = Flat(p.f),
                .t = Flat(p.t),
                .xb = Flat(x_at_build),
                .inv_m = p.inv_m.data(),
                .inv_i = p.inv_i.data(),
                .frozen = frozen,
                .dt = dt,
                .lo = {},
                .hi = {},
                .len = {},
                .half = {},
                .periodic = {}};
  for (int k = 0; k < 3; ++k) {
    a.lo[k] = image.box.lo[k];
    a.hi[k] = image.box.hi[k];
    a.len[k] = image.len[k];
    a.half[k] = image.half[k];
    a.periodic[k] = image.box.periodic[k];
  }
  return a;
}

#if defined(__x86_64__)
namespace {
// Per pattern of moving particles among 8, the 24 components they own (bit k for component k
// of the 8 particles' 24 in memory order: particle k / 3).
constexpr std::array<std::uint32_t, 256> kComponentMasks = [] {
  std::array<std::uint32_t, 256> m{};
  for (std::uint32_t b = 0; b < 256; ++b) {
    for (std::uint32_t k = 0; k < 24; ++k) m[b] |= ((b >> (k / 3)) & 1u) << k;
  }
  return m;
}();
}  // namespace

// DriftRange eight particles at a time (AVX-512), with the same IEEE operations in the same
// order, so the same bits. The three vectors of a Vec3 array that hold 8 particles are used as
// they lie in memory (lane l of vector p is component (8p + l) % 3 of particle (8p + l) / 3),
// with the per-particle and per-axis values spread to match; only the squared displacements are
// regrouped by particle. A group with a position more than a period outside the box (the
// rarely taken branch of Wrap) is done by DriftRange, as are the last n % 8.
[[gnu::target("arch=x86-64-v4")]] void DriftRangeV4(const DriftArrays& a, std::size_t i_lo,
                                                    std::size_t i_hi, bool kick_first,
                                                    Top2& moved) {
  alignas(64) double lo_a[3][8], hi_a[3][8], len_a[3][8], half_a[3][8];
  alignas(64) long long part_a[3][8];
  __mmask8 periodic[3] = {0, 0, 0};
  for (int p = 0; p < 3; ++p) {
    for (int l = 0; l < 8; ++l) {
      const int k = (8 * p + l) % 3;
      lo_a[p][l] = a.lo[k];
      hi_a[p][l] = a.hi[k];
      len_a[p][l] = a.len[k];
      half_a[p][l] = a.half[k];
      part_a[p][l] = (8 * p + l) / 3;
      if (a.periodic[k]) periodic[p] = static_cast<__mmask8>(periodic[p] | (1u << l));
    }
  }
  __m512d lo[3], hi[3], len[3], half[3];
  __m512i part[3];
  for (int p = 0; p < 3; ++p) {
    lo[p] = _mm512_load_pd(lo_a[p]);
    hi[p] = _mm512_load_pd(hi_a[p]);
    len[p] = _mm512_load_pd(len_a[p]);
    half[p] = _mm512_load_pd(half_a[p]);
    part[p] = _mm512_load_si512(part_a[p]);
  }
  // The squares regrouped: x of the 8 particles, then y, then z (two permutes each).
  const __m512i gx1 = _mm512_setr_epi64(0, 3, 6, 9, 12, 15, 0, 0),
                gx2 = _mm512_setr_epi64(0, 1, 2, 3, 4, 5, 10, 13);
  const __m512i gy1 = _mm512_setr_epi64(1, 4, 7, 10, 13, 0, 0, 0),
                gy2 = _mm512_setr_epi64(0, 1, 2, 3, 4, 8, 11, 14);
  const __m512i gz1 = _mm512_setr_epi64(2, 5, 8, 11, 14, 0, 0, 0),
                gz2 = _mm512_setr_epi64(0, 1, 2, 3, 4, 9, 12, 15);
  const __m512d half_dt = _mm512_set1_pd(0.5 * a.dt), dt = _mm512_set1_pd(a.dt);
  const __m512d zero = _mm512_setzero_pd();
  __m512d first = zero, second = zero;  // per lane, as Top2
  Top2 rest = moved;
  std::size_t i = i_lo;
  for (; i + 8 <= i_hi; i += 8) {
    __mmask8 moving = 0xff;
    if (a.frozen) {
      const __m128i fb = _mm_loadl_epi64(reinterpret_cast<const __m128i*>(a.frozen + i));
      moving = static_cast<__mmask8>(~_mm_test_epi8_mask(fb, fb));
    }
    if (moving == 0) continue;
    const __m512d kv8 = _mm512_mul_pd(half_dt, _mm512_loadu_pd(a.inv_m + i));
    const __m512d kw8 = _mm512_mul_pd(half_dt, _mm512_loadu_pd(a.inv_i + i));
    const std::size_t c = 3 * i;
    __m512d xn[3], vn[3], wn[3], sq[3];
    __mmask8 rare = 0;
    for (int p = 0; p < 3; ++p) {
      const std::size_t o = c + 8 * static_cast<std::size_t>(p);
      const __m512d kv = _mm512_maskz_permutexvar_pd(0xff, part[p], kv8);
      const __m512d kw = _mm512_maskz_permutexvar_pd(0xff, part[p], kw8);
      const __m512d f = _mm512_loadu_pd(a.f + o), t = _mm512_loadu_pd(a.t + o);
      __m512d v = _mm512_loadu_pd(a.v + o), w = _mm512_loadu_pd(a.w + o);
      if (kick_first) {  // the last step's closing kick
        v = _mm512_add_pd(v, _mm512_mul_pd(kv, f));
        w = _mm512_add_pd(w, _mm512_mul_pd(kw, t));
      }
      v = _mm512_add_pd(v, _mm512_mul_pd(kv, f));
      w = _mm512_add_pd(w, _mm512_mul_pd(kw, t));
      __m512d x = _mm512_add_pd(_mm512_loadu_pd(a.x + o), _mm512_mul_pd(dt, v));
      // As Wrap, on the lanes of periodic axes.
      const __mmask8 below = periodic[p] & _mm512_cmp_pd_mask(x, lo[p], _CMP_LT_OQ);
      const __mmask8 above =
          periodic[p] & static_cast<__mmask8>(~below) & _mm512_cmp_pd_mask(x, hi[p], _CMP_GE_OQ);
      x = _mm512_mask_add_pd(x, below, x, len[p]);
      x = _mm512_mask_sub_pd(x, above, x, len[p]);
      rare |= periodic[p] &
              (_mm512_cmp_pd_mask(x, lo[p], _CMP_LT_OQ) | _mm512_cmp_pd_mask(x, hi[p], _CMP_GE_OQ));
      // As MinimumImage (half = ∞ on a closed axis).
      __m512d d = _mm512_sub_pd(x, _mm512_loadu_pd(a.xb + o));
      const __mmask8 far = _mm512_cmp_pd_mask(_mm512_abs_pd(d), half[p], _CMP_GT_OQ);
      const __mmask8 pos = _mm512_cmp_pd_mask(d, zero, _CMP_GT_OQ);
      d = _mm512_mask_sub_pd(d, far & pos, d, len[p]);
      d = _mm512_mask_add_pd(d, far & static_cast<__mmask8>(~pos), d, len[p]);
      sq[p] = _mm512_mul_pd(d, d);
      xn[p] = x;
      vn[p] = v;
      wn[p] = w;
    }
    if (__builtin_expect((rare & 0xff) != 0, 0)) {
      DriftRange(a, i, i + 8, kick_first, rest);
      continue;
    }
    const std::uint32_t own = kComponentMasks[moving];
    for (int p = 0; p < 3; ++p) {
      const std::size_t o = c + 8 * static_cast<std::size_t>(p);
      const auto m = static_cast<__mmask8>(own >> (8 * p));
      _mm512_mask_storeu_pd(a.v + o, m, vn[p]);
      _mm512_mask_storeu_pd(a.w + o, m, wn[p]);
      _mm512_mask_storeu_pd(a.x + o, m, xn[p]);
    }
    const __m512d sx =
        _mm512_permutex2var_pd(_mm512_permutex2var_pd(sq[0], gx1, sq[1]), gx2, sq[2]);
    const __m512d sy =
        _mm512_permutex2var_pd(_mm512_permutex2var_pd(sq[0], gy1, sq[1]), gy2, sq[2]);
    const __m512d sz =
        _mm512_permutex2var_pd(_mm512_permutex2var_pd(sq[0], gz1, sq[1]), gz2, sq[2]);
    const __m512d d2 = _mm512_add_pd(_mm512_add_pd(sx, sy), sz);  // as Vec3::squaredNorm sums
    const __mmask8 over1 = moving & _mm512_cmp_pd_mask(d2, first, _CMP_GT_OQ);
    const __mmask8 over2 =
        moving & static_cast<__mmask8>(~over1) & _mm512_cmp_pd_mask(d2, second, _CMP_GT_OQ);
    second = _mm512_mask_mov_pd(second, over1, first);
    first = _mm512_mask_mov_pd(first, over1, d2);
    second = _mm512_mask_mov_pd(second, over2, d2);
  }
  DriftRange(a, i, i_hi, kick_first, rest);
  alignas(64) double f8[8], s8[8];
  _mm512_store_pd(f8, first);
  _mm512_store_pd(s8, second);
  for (int l = 0; l < 8; ++l) {
    rest.Add(f8[l]);
    rest.Add(s8[l]);
  }
  moved = rest;
}
#else
void DriftRangeV4(const DriftArrays& a, std::size_t i_lo, std::size_t i_hi, bool kick_first,
                  Top2& moved) {
  DriftRange(a, i_lo, i_hi, kick_first, moved);
}
#endif

void HalfKickRange(Particles& p, const std::uint8_t* frozen, double dt, std::size_t i_lo,
                   std::size_t i_hi) {
  double* v = Flat(p.v);
  double* w = Flat(p.w);
  const double* f = Flat(p.f);
  const double* t = Flat(p.t);
  const double* inv_m = p.inv_m.data();
  const double* inv_i = p.inv_i.data();
  for (std::size_t i = i_lo; i < i_hi; ++i) {
    if (frozen && frozen[i]) continue;
    const double kv = 0.5 * dt * inv_m[i], kw = 0.5 * dt * inv_i[i];
    for (int a = 0; a < 3; ++a) {
      const std::size_t c = 3 * i + static_cast<std::size_t>(a);
      v[c] += kv * f[c];
      w[c] += kw * t[c];
    }
  }
}

}  // namespace spreadlab::dem
