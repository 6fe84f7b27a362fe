#include "dem/neighbor/scan.h"

#if defined(__x86_64__)
#include <immintrin.h>
#endif

namespace spreadlab::dem {

#if defined(__x86_64__)
// The same tests, eight candidates at a time (AVX-512): the same IEEE operations in the same
// order, so the same pairs. The kept pairs are packed in a register and stored whole, hence
// the 8 entries of room (a compressing store to memory was slower, bench/NOTES.md; and is slow on
// some CPUs).
[[gnu::target("arch=x86-64-v4")]] std::size_t ScanCandidatesV4(const ScanSource& src,
                                                               const ScanRange* ranges, int count,
                                                               const ScanParticle& p,
                                                               std::uint64_t* out,
                                                               std::size_t used) {
  const __m512d px = _mm512_set1_pd(p.x), py = _mm512_set1_pd(p.y), pz = _mm512_set1_pd(p.z);
  const __m512d pr = _mm512_set1_pd(p.r), extra = _mm512_set1_pd(p.extra);
  const __m512i pi = _mm512_set1_epi64(static_cast<long long>(p.i));
  // (Shifts as masked ones: GCC 12 warns of the plain shift's undefined pass-through operand.)
  const __m512i pi_hi = _mm512_maskz_slli_epi64(0xff, pi, 32);
  for (int k = 0; k < count; ++k) {
    const ScanRange& g = ranges[k];
    const __m512d shx = _mm512_set1_pd(g.shx), shy = _mm512_set1_pd(g.shy),
                  shz = _mm512_set1_pd(g.shz);
    for (std::size_t q = g.begin; q < g.end; q += 8) {
      const std::size_t left = g.end - q;
      const auto m = static_cast<__mmask8>(left >= 8 ? 0xff : (1u << left) - 1);
      const __m512d ex = _mm512_add_pd(_mm512_sub_pd(_mm512_maskz_loadu_pd(m, src.x + q), px), shx);
      const __m512d ey = _mm512_add_pd(_mm512_sub_pd(_mm512_maskz_loadu_pd(m, src.y + q), py), shy);
      const __m512d ez = _mm512_add_pd(_mm512_sub_pd(_mm512_maskz_loadu_pd(m, src.z + q), pz), shz);
      const __m512d rj = _mm512_maskz_loadu_pd(m, src.r + q);
      const __m512i j = _mm512_maskz_loadu_epi64(m, src.id + q);
      const __m512d d2 = _mm512_add_pd(_mm512_add_pd(_mm512_mul_pd(ex, ex), _mm512_mul_pd(ey, ey)),
                                       _mm512_mul_pd(ez, ez));
      const __m512d lim = _mm512_add_pd(_mm512_add_pd(pr, rj), extra);
      const __mmask8 near = _mm512_mask_cmp_pd_mask(m, d2, _mm512_mul_pd(lim, lim), _CMP_LT_OQ);
      const __mmask8 higher = _mm512_cmpgt_epi64_mask(j, pi);  // (indices below 2^32)
      const __mmask8 smaller = _mm512_cmp_pd_mask(rj, pr, _CMP_LT_OQ);
      const __mmask8 equal = _mm512_cmp_pd_mask(rj, pr, _CMP_EQ_OQ);
      const auto keep = static_cast<__mmask8>(near & (smaller | (equal & higher)));
      const __m512i key =
          _mm512_mask_blend_epi64(higher, _mm512_or_si512(_mm512_maskz_slli_epi64(0xff, j, 32), pi),
                                  _mm512_or_si512(pi_hi, j));
      _mm512_storeu_si512(out + used, _mm512_maskz_compress_epi64(keep, key));
      used += static_cast<std::size_t>(__builtin_popcount(keep));
    }
  }
  return used;
}
#else
std::size_t ScanCandidatesV4(const ScanSource& src, const ScanRange* ranges, int count,
                             const ScanParticle& p, std::uint64_t* out, std::size_t used) {
  return ScanCandidates(src, ranges, count, p, out, used);
}
#endif

}  // namespace spreadlab::dem
