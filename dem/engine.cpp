#include "dem/engine.h"

#include <omp.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <numbers>
#include <type_traits>

#if defined(__x86_64__)
#include <immintrin.h>
#endif

#include "dem/contact/adhesion.h"
#include "dem/contact/batch.h"
#include "dem/contact/normal.h"
#include "dem/contact/tangential.h"
#include "layer/error.h"
#include "layer/hdf5_util.h"

namespace spreadlab::dem {

// Below this many particles a step is too short for threads to pay off (parallel regions
// would cost more than they save), so the loops run on one thread.
constexpr std::size_t kParallelMin = 256;

namespace {

// The doubles of an array of vectors (3 per vector, contiguous), or null for an empty one.
static_assert(sizeof(Vec3) == 3 * sizeof(double), "Vec3 holds its 3 doubles and nothing else");
double* Flat(std::vector<Vec3>& a) { return a.empty() ? nullptr : a.data()->data(); }

// Exactly Vec3::isZero(0) (−0 is zero, NaN is not), without its general-precision machinery.
[[gnu::always_inline]] inline bool AllZero(const Vec3& v) {
  return v.x() == 0 && v.y() == 0 && v.z() == 0;
}

// The two largest of a set of values (NaN ignored), merged in any order to the same result.
struct Top2 {
  double first = 0, second = 0;
  void Add(double v) {
    if (v > first) {
      second = first;
      first = v;
    } else if (v > second) {
      second = v;
    }
  }
  void Merge(const Top2& o) {
    Add(o.first);
    Add(o.second);
  }
};
#pragma omp declare reduction(top2:Top2 : omp_out.Merge(omp_in)) initializer(omp_priv = Top2{})

// The arrays and box of the drift loop, as raw pointers and values (see DriftRange).
struct DriftArrays {
  double *x, *v, *w;
  const double *f, *t, *xb, *inv_m, *inv_i;
  const std::uint8_t* frozen;  // null if none is
  double dt, lo[3], hi[3], len[3], half[3];
  bool periodic[3];
};

// Particles [i_lo, i_hi) that move: the last step's closing half kick if kick_first, the half
// kick and the drift of this one, and their displacements since the last rebuild into moved.
// The same operations as Vec3 arithmetic, Wrap and MinimumImage. Everything into locals first,
// and a particle's values all loaded before any store: through the pointers the compiler must
// assume each store may change any array and any of a's fields, and reloaded after each (a
// quarter more drift time on the quick 45° scene, 1 thread).
[[gnu::always_inline]] inline void DriftRange(const DriftArrays& a, std::size_t i_lo,
                                              std::size_t i_hi, bool kick_first, Top2& moved) {
  double* const x = a.x;
  double* const v = a.v;
  double* const w = a.w;
  const double* const f = a.f;
  const double* const t = a.t;
  const double* const xb = a.xb;
  const double* const inv_m = a.inv_m;
  const double* const inv_i = a.inv_i;
  const std::uint8_t* const frozen = a.frozen;
  const double dt = a.dt;
  const double lo[3] = {a.lo[0], a.lo[1], a.lo[2]}, hi[3] = {a.hi[0], a.hi[1], a.hi[2]};
  const double len[3] = {a.len[0], a.len[1], a.len[2]};
  const double half[3] = {a.half[0], a.half[1], a.half[2]};
  const bool periodic[3] = {a.periodic[0], a.periodic[1], a.periodic[2]};
  Top2 top = moved;
  for (std::size_t i = i_lo; i < i_hi; ++i) {
    if (frozen && frozen[i]) continue;
    const double kv = 0.5 * dt * inv_m[i], kw = 0.5 * dt * inv_i[i];
    const std::size_t c = 3 * i;
    double vi[3] = {v[c], v[c + 1], v[c + 2]}, wi[3] = {w[c], w[c + 1], w[c + 2]};
    const double fi[3] = {f[c], f[c + 1], f[c + 2]}, ti[3] = {t[c], t[c + 1], t[c + 2]};
    const double xo[3] = {x[c], x[c + 1], x[c + 2]}, xbi[3] = {xb[c], xb[c + 1], xb[c + 2]};
    double xn[3], d[3];
    for (int k = 0; k < 3; ++k) {
      if (kick_first) {  // the last step's closing kick
        vi[k] += kv * fi[k];
        wi[k] += kw * ti[k];
      }
      vi[k] += kv * fi[k];
      wi[k] += kw * ti[k];
      double xk = xo[k] + dt * vi[k];
      if (periodic[k]) {  // as Wrap
        if (xk < lo[k])
          xk += len[k];
        else if (xk >= hi[k])
          xk -= len[k];
        if (__builtin_expect(xk < lo[k] || xk >= hi[k], 0))
          xk -= len[k] * std::floor((xk - lo[k]) / len[k]);
      }
      xn[k] = xk;
      double dk = xk - xbi[k];  // as MinimumImage
      if (__builtin_expect(std::fabs(dk) > half[k], 0)) dk = dk > 0 ? dk - len[k] : dk + len[k];
      d[k] = dk;
    }
    for (int k = 0; k < 3; ++k) {
      v[c + k] = vi[k];
      w[c + k] = wi[k];
      x[c + k] = xn[k];
    }
    top.Add((d[0] * d[0] + d[1] * d[1]) + d[2] * d[2]);  // as Vec3::squaredNorm sums
  }
  moved = top;
}

#if defined(__x86_64__)
// Per pattern of moving particles among 8, the 24 components they own (bit k for component k
// of the 8 particles' 24 in memory order: particle k / 3).
constexpr std::array<std::uint32_t, 256> kComponentMasks = [] {
  std::array<std::uint32_t, 256> m{};
  for (std::uint32_t b = 0; b < 256; ++b) {
    for (std::uint32_t k = 0; k < 24; ++k) m[b] |= ((b >> (k / 3)) & 1u) << k;
  }
  return m;
}();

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

DriftArrays MakeDriftArrays(Particles& p, std::vector<Vec3>& x_at_build, const std::uint8_t* frozen,
                            const Box& box, const std::array<double, 3>& len,
                            const std::array<double, 3>& half, double dt) {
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
    a.lo[k] = box.lo[k];
    a.hi[k] = box.hi[k];
    a.len[k] = len[k];
    a.half[k] = half[k];
    a.periodic[k] = box.periodic[k];
  }
  return a;
}

// The cell-sorted copies the neighbour search reads, and one contiguous range of them to test
// against particle i, shifted by the range's periodic image.
struct ScanSource {
  const double *x, *y, *z, *r;
  const std::int64_t* id;  // the particle at each place
};
struct ScanRange {
  std::size_t begin, end;
  double shx, shy, shz;
};
struct ScanParticle {
  std::uint64_t i;
  double x, y, z, r, extra;    // its centre, radius and the reach beyond contact
  const std::uint8_t* frozen;  // if i is frozen (its partners must move), else null
};

// Appends to out[used ..] the pairs of particle p with the candidates of ranges[0, count) that
// are no larger (by the higher index between equal radii) and within r_i + r_j + extra, as
// (lower index << 32 | higher); returns the new count. Without branches on the outcome (most
// candidates are larger or out of reach): each pair is written and kept only if it passes.
// Room: out must hold used + the ranges' candidates + 8.
std::size_t ScanCandidates(const ScanSource& src, const ScanRange* ranges, int count,
                           const ScanParticle& p, std::uint64_t* out, std::size_t used) {
  for (int k = 0; k < count; ++k) {
    const ScanRange& g = ranges[k];
    for (std::size_t q = g.begin; q < g.end; ++q) {
      const auto j = static_cast<std::uint64_t>(src.id[q]);
      const double ex = src.x[q] - p.x + g.shx, ey = src.y[q] - p.y + g.shy,
                   ez = src.z[q] - p.z + g.shz;
      const double rj = src.r[q];
      const double lim = p.r + rj + p.extra;
      bool keep =
          ((rj < p.r) | ((rj == p.r) & (j > p.i))) & (ex * ex + ey * ey + ez * ez < lim * lim);
      if (p.frozen) keep = keep && !p.frozen[j];  // neither moves nor feels the other
      out[used] = j > p.i ? (p.i << 32 | j) : (j << 32 | p.i);
      used += keep ? 1 : 0;
    }
  }
  return used;
}

#if defined(__x86_64__)
// The same tests, eight candidates at a time (AVX-512): the same IEEE operations in the same
// order, so the same pairs. The kept pairs are packed in a register and stored whole, hence
// the 8 entries of room (a compressing store to memory was 1.5 % slower here, and is slow on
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

}  // namespace

void Particles::Add(const Vec3& position, const Vec3& velocity, double radius, double density) {
  const double mass = 4.0 / 3.0 * std::numbers::pi * radius * radius * radius * density;
  x.push_back(position);
  v.push_back(velocity);
  w.push_back(Vec3::Zero());
  f.push_back(Vec3::Zero());
  t.push_back(Vec3::Zero());
  f_ext.push_back(Vec3::Zero());
  r.push_back(radius);
  m.push_back(mass);
  inv_m.push_back(1.0 / mass);
  inv_i.push_back(1.0 / (0.4 * mass * radius * radius));
  id.push_back(static_cast<std::int64_t>(id.size()));
}

Engine::Engine(const DemOptions& options, Box box, std::vector<Plane> walls, Particles particles)
    : o_(options), box_(box), walls_(std::move(walls)), p_(std::move(particles)) {
  o_.Check();
  if (p_.size() == 0) throw InputError("the scene has no particles");
  for (int a = 0; a < 3; ++a) {
    if (!(box_.hi[a] > box_.lo[a])) throw InputError("the domain box is empty along an axis");
  }
  double r_min = p_.r[0];
  for (double r : p_.r) r_min = std::min(r_min, r);
  dt_ = ChooseTimeStep(o_, r_min);
  zeta_ = DampingRatio(o_);
  k_t_ = o_.stiffness_n_m * contact::TangentialStiffnessRatio(o_.poisson);
  k_r_ = o_.rolling_stiffness_ratio * k_t_;
  search_extra_ = (o_.surface_energy_j_m2 > 0 ? o_.adhesion_cutoff_m : 0.0) + o_.skin_m;
  SetImageLengths();
  for (Plane& w : walls_) w.normal.normalize();
  for (Vec3& x : p_.x) Wrap(x);
  wall_hist_t_.assign(p_.size() * walls_.size(), Vec3::Zero());
  wall_hist_r_.assign(p_.size() * walls_.size(), Vec3::Zero());
  MarkContactsLive();
  BuildNeighbors();
  ComputeForcesDispatch();
}

void Engine::MarkContactsLive() {
  wall_live_.assign(p_.size() * walls_.size(), 1);
  tool_live_.assign(tool_ ? p_.size() : 0, 1);
}

bool Engine::LiveMarksFit(std::size_t n) const {
  return wall_live_.size() == n * walls_.size() && tool_live_.size() == (tool_ ? n : 0);
}

void Engine::SetImageLengths() {
  for (int a = 0; a < 3; ++a) {
    box_len_[a] = box_.hi[a] - box_.lo[a];
    half_len_[a] = box_.periodic[a] ? 0.5 * box_len_[a] : std::numeric_limits<double>::infinity();
  }
}

[[gnu::always_inline]] inline Vec3 Engine::MinimumImage(Vec3 d) const {
  for (int a = 0; a < 3; ++a) {
    // Positions are kept inside the box, so one shift suffices (no library rounding call);
    // half_len_ is ∞ on a closed axis.
    if (d[a] > half_len_[a])
      d[a] -= box_len_[a];
    else if (d[a] < -half_len_[a])
      d[a] += box_len_[a];
  }
  return d;
}

[[gnu::always_inline]] inline void Engine::Wrap(Vec3& x) const {
  for (int a = 0; a < 3; ++a) {
    if (!box_.periodic[a]) continue;
    const double len = box_len_[a];
    // A step moves a particle by far less than the box: one shift, no library call; a position
    // further out (an initial position, or a runaway caught later by CheckState) is folded back.
    if (x[a] < box_.lo[a])
      x[a] += len;
    else if (x[a] >= box_.hi[a])
      x[a] -= len;
    if (x[a] < box_.lo[a] || x[a] >= box_.hi[a])
      x[a] -= len * std::floor((x[a] - box_.lo[a]) / len);
  }
}

void Engine::BuildNeighbors() {
  const std::size_t n = p_.size();
  if (n == 0) {  // every particle removed
    start_.assign(1, 0);
    nbr_.clear();
    hist_t_.clear();
    hist_r_.clear();
    moved_history_.clear();
    PrepareSlots();
    x_at_build_.clear();
    ++rebuilds_;
    cross_blocks_ = 0;
    return;
  }
  if (n > 0xffffffffu) {  // (before anything changes)
    throw InputError(
        "the scene has more than 2^32 particles, the most the neighbour list can index (it "
        "packs a pair's two indices into 64 bits): use fewer particles");
  }
  double r_max = 0;
  for (double r : p_.r) r_max = std::max(r_max, r);
  // Cells of 1.3 × (r_90 + r_max + extra), each particle searching as many cells around its own
  // as its reach (2 r_i + extra, below) needs. With a wide size distribution (r_max ≈ 2.6 ×
  // median here) smaller cells would mean fewer candidates per partner, but more cells and rows
  // to visit per particle; with the candidates tested eight at a time (AVX-512) the visits cost
  // more than the candidates. Rebuild time on the 21 000-particle bed and the quick 45°
  // spreading scene (1 thread), against 0.85 ×: 0.7 +14 % (bed), 1.0 −9/−10 %, 1.2 −13/−15 %, 1.3
  // −14/−16 %, 1.4 −13/−16 %, 1.7 −11/−14 %, 2.0 −10/−10 %; tested one by one, 0.85 and 1.3
  // took the same time. The grid is kept to at most 16 cells per particle. Work arrays are
  // members reused from rebuild to rebuild: no fresh pages to fault in.
  RebuildScratch& z = scratch_;
  std::vector<double>& radii = z.radii;
  radii.assign(p_.r.begin(), p_.r.end());
  const auto q90 = radii.begin() + static_cast<std::ptrdiff_t>((n - 1) * 9 / 10);
  std::nth_element(radii.begin(), q90, radii.end());
  double h = 1.3 * (*q90 + r_max + search_extra_);
  // The grid spans the box along a periodic axis and the particles' extent along a closed one
  // (a spreading domain is mostly empty space above the plate and past the pile): fewer cells
  // to clear and count, and cells nearer the size asked for within the cap below.
  std::array<double, 3> grid_lo, grid_len;
  {
    Vec3 lo = Vec3::Constant(std::numeric_limits<double>::infinity()), hi = -lo;
    for (const Vec3& x : p_.x) {
      lo = lo.cwiseMin(x);
      hi = hi.cwiseMax(x);
    }
    for (int a = 0; a < 3; ++a) {
      const bool whole = box_.periodic[a] || !(lo[a] <= hi[a]);  // (NaN: CheckState reports it)
      grid_lo[a] = whole ? box_.lo[a] : lo[a];
      grid_len[a] = whole ? box_.hi[a] - box_.lo[a] : std::max(hi[a] - lo[a], h);
    }
  }
  std::array<int, 3> nc;
  std::array<double, 3> cell;
  for (;;) {
    std::size_t total = 1;
    for (int a = 0; a < 3; ++a) {
      const double len = grid_len[a];
      nc[a] = std::max(1, std::min(1024, static_cast<int>(len / h)));
      cell[a] = len / nc[a];
      total *= static_cast<std::size_t>(nc[a]);
    }
    if (total <= std::max<std::size_t>(64, 16 * n)) break;
    h *= 1.25;
  }
  // Truncation is the floor here (u ≥ 0) and needs no library call; outside the grid (and for
  // NaN, which CheckState reports) the nearest edge cell.
  auto cell_of = [&](const Vec3& x, int a) {
    const double u = (x[a] - grid_lo[a]) / cell[a];
    return u >= 0 ? (u < nc[a] ? static_cast<int>(u) : nc[a] - 1) : 0;
  };
  const std::size_t ncell = static_cast<std::size_t>(nc[0]) * nc[1] * nc[2];
  std::vector<std::int64_t>& cstart = z.cstart;
  std::vector<std::int64_t>& cpart = z.cpart;
  std::vector<std::size_t>& pcell = z.pcell;
  cstart.assign(ncell + 1, 0);
  cpart.resize(n);
  pcell.resize(n);
  for (std::size_t i = 0; i < n; ++i) {
    pcell[i] =
        (static_cast<std::size_t>(cell_of(p_.x[i], 2)) * nc[1] + cell_of(p_.x[i], 1)) * nc[0] +
        cell_of(p_.x[i], 0);
    ++cstart[pcell[i] + 1];
  }
  for (std::size_t c = 0; c < ncell; ++c) cstart[c + 1] += cstart[c];
  // With particles frozen, the same count of those that move: a frozen particle's row holds
  // only partners that move, so it skips the cells where none does (most of a settled layer).
  std::vector<std::int64_t>& astart = z.astart;
  if (frozen_count_ > 0) {
    astart.assign(ncell + 1, 0);
    for (std::size_t i = 0; i < n; ++i) astart[pcell[i] + 1] += frozen_[i] ? 0 : 1;
    for (std::size_t c = 0; c < ncell; ++c) astart[c + 1] += astart[c];
  }
  // The largest radius in each cell (0 if empty): a cell farther from x_i than r_i + its largest
  // radius + extra holds no partner, and is not scanned.
  std::vector<double>& cmax = z.cmax;
  cmax.assign(ncell, 0.0);
  for (std::size_t i = 0; i < n; ++i) cmax[pcell[i]] = std::max(cmax[pcell[i]], p_.r[i]);
  {
    std::vector<std::int64_t>& fill = z.fill;
    fill.assign(cstart.begin(), cstart.end() - 1);
    for (std::size_t i = 0; i < n; ++i)
      cpart[static_cast<std::size_t>(fill[pcell[i]]++)] = static_cast<std::int64_t>(i);
  }
  // Positions and radii in cell order, for the scan below.
  std::vector<double>&sx = z.sx, &sy = z.sy, &sz = z.sz, &sr = z.sr;
  sx.resize(n);
  sy.resize(n);
  sz.resize(n);
  sr.resize(n);
  for (std::size_t q = 0; q < n; ++q) {
    const auto j = static_cast<std::size_t>(cpart[q]);
    sx[q] = p_.x[j].x();
    sy[q] = p_.x[j].y();
    sz[q] = p_.x[j].z();
    sr[q] = p_.r[j];
  }
  // Each pair is found once, by its larger particle (by the higher index between equal radii):
  // a particle searches only as far as a partner no larger than itself can reach, 2 r_i +
  // extra instead of r_i + r_max + extra, a small fraction of the cells for most particles of a
  // wide size distribution. The pairs (lower index, higher index) are collected per part of
  // the particles, then sorted into the CSR rows of their lower particle, each row ascending: the
  // same list as a search from every particle for higher indices, whatever the thread count or
  // the parts each thread scanned.
  std::vector<std::int64_t>& start = z.start;
  near_.resize(n);
  const double contact_extra = search_extra_ - o_.skin_m;  // the adhesion range, or 0
  std::vector<std::vector<std::uint64_t>>& part_pairs = z.part_pairs;
  std::vector<std::size_t>& part_begin = z.part_begin;
  const ScanSource src{sx.data(), sy.data(), sz.data(), sr.data(), cpart.data()};
  const bool wide = isa_ == contact::BatchIsa::kV4;
  // One part: the pairs its particles find, appended to its own buffer.
  auto scan_part = [&](std::size_t t) {
    std::vector<std::uint64_t>& buf = part_pairs[t];
    std::size_t used = 0;  // entries of buf in use (buf.size() is its room)
    if (buf.size() < 8 * (part_begin[t + 1] - part_begin[t]))
      buf.resize(8 * (part_begin[t + 1] - part_begin[t]));
    for (std::size_t i = part_begin[t]; i < part_begin[t + 1]; ++i) {
      const Vec3& xi = p_.x[i];
      const int ci[3] = {cell_of(xi, 0), cell_of(xi, 1), cell_of(xi, 2)};
      const double ri = p_.r[i];
      const double reach_i = 2 * ri + search_extra_;  // (partners no larger)
      const bool frozen_i = !frozen_.empty() && frozen_[i] != 0;
      // The ranges of candidates are collected, then tested in one call (eight at a time where
      // the CPU has AVX-512; a frozen particle's partners must also move, tested one by one).
      const ScanParticle sp{
          i, xi.x(), xi.y(), xi.z(), ri, search_extra_, frozen_i ? frozen_.data() : nullptr};
      constexpr int kRanges = 32;
      ScanRange ranges[kRanges];
      int pending = 0;
      std::size_t waiting = 0;  // their candidates
      auto flush = [&] {
        used = wide && !frozen_i ? ScanCandidatesV4(src, ranges, pending, sp, buf.data(), used)
                                 : ScanCandidates(src, ranges, pending, sp, buf.data(), used);
        pending = 0;
        waiting = 0;
      };
      // Per axis and offset, the distance from x_i to the nearest face of that cell: cells
      // farther than the reach are not visited (about half of the cube of cells).
      constexpr int kMaxSpan = 8;
      int span[3];
      double gap2[3][2 * kMaxSpan + 1];
      for (int a = 0; a < 3; ++a) {
        span[a] = std::min(kMaxSpan, static_cast<int>(std::ceil(reach_i / cell[a])));
        const double u = (xi[a] - grid_lo[a]) / cell[a] - ci[a];
        for (int o = -span[a]; o <= span[a]; ++o) {
          const double g = std::max(0.0, (o > 0 ? o - u : o < 0 ? u - o - 1 : 0.0) * cell[a]);
          gap2[a][o + kMaxSpan] = g * g;
        }
      }
      const double reach2 = reach_i * reach_i;
      // Per axis and offset, the cell in range and its image (the number of periods it was
      // shifted by), once per particle rather than once per row of cells; `usable` is false for
      // an image along a closed axis. No division: the offset is at most a few periods out.
      int cell_at[3][2 * kMaxSpan + 1], image_at[3][2 * kMaxSpan + 1];
      bool usable[3][2 * kMaxSpan + 1];
      for (int a = 0; a < 3; ++a) {
        for (int o = -span[a]; o <= span[a]; ++o) {
          int c = ci[a] + o, k = 0;
          while (c < 0) {
            c += nc[a];
            --k;
          }
          while (c >= nc[a]) {
            c -= nc[a];
            ++k;
          }
          cell_at[a][o + kMaxSpan] = c;
          image_at[a][o + kMaxSpan] = k;
          usable[a][o + kMaxSpan] = k == 0 || box_.periodic[a];
        }
      }
      // The cells of one (y, z) row within reach are consecutive in x, and so are their members
      // in the cell-sorted copies: each row is scanned as one or a few (across the periodic
      // seam) contiguous ranges, with the image shift of the range added to the difference.
      for (int dz = -span[2]; dz <= span[2]; ++dz) {
        const double gz = gap2[2][dz + kMaxSpan];
        if (gz > reach2 || !usable[2][dz + kMaxSpan]) continue;
        const int cz = cell_at[2][dz + kMaxSpan];
        const double shz = image_at[2][dz + kMaxSpan] * (box_.hi[2] - box_.lo[2]);
        for (int dy = -span[1]; dy <= span[1]; ++dy) {
          const double gyz = gz + gap2[1][dy + kMaxSpan];
          if (gyz > reach2 || !usable[1][dy + kMaxSpan]) continue;
          const int cy = cell_at[1][dy + kMaxSpan];
          const double shy = image_at[1][dy + kMaxSpan] * (box_.hi[1] - box_.lo[1]);
          int dx_lo = -span[0], dx_hi = span[0];
          while (dx_lo <= dx_hi && gyz + gap2[0][dx_lo + kMaxSpan] > reach2) ++dx_lo;
          while (dx_hi >= dx_lo && gyz + gap2[0][dx_hi + kMaxSpan] > reach2) --dx_hi;
          if (dx_lo > dx_hi) continue;
          const std::size_t row = (static_cast<std::size_t>(cz) * nc[1] + cy) * nc[0];
          auto cell_reach2 = [&](int dx) {
            const double rr =
                ri + std::min(ri, cmax[row + static_cast<std::size_t>(cell_at[0][dx + kMaxSpan])]) +
                search_extra_;
            return rr * rr;
          };
          while (dx_lo <= dx_hi && gyz + gap2[0][dx_lo + kMaxSpan] > cell_reach2(dx_lo)) ++dx_lo;
          while (dx_hi >= dx_lo && gyz + gap2[0][dx_hi + kMaxSpan] > cell_reach2(dx_hi)) --dx_hi;
          if (dx_lo > dx_hi) continue;
          const int k_lo = image_at[0][dx_lo + kMaxSpan], k_hi = image_at[0][dx_hi + kMaxSpan];
          for (int kx = k_lo; kx <= k_hi; ++kx) {
            if (kx != 0 && !box_.periodic[0]) continue;
            const int a = std::max(ci[0] + dx_lo, kx * nc[0]) - kx * nc[0];
            const int b = std::min(ci[0] + dx_hi, kx * nc[0] + nc[0] - 1) - kx * nc[0];
            const double shx = kx * (box_.hi[0] - box_.lo[0]);
            const std::size_t c_lo = row + static_cast<std::size_t>(a);
            const std::size_t c_hi = row + static_cast<std::size_t>(b) + 1;
            if (frozen_i && astart[c_hi] == astart[c_lo]) continue;
            const auto q_begin = static_cast<std::size_t>(cstart[c_lo]);
            const auto q_end = static_cast<std::size_t>(cstart[c_hi]);
            if (q_begin == q_end) continue;
            if (pending == kRanges) flush();
            ranges[pending++] = {q_begin, q_end, shx, shy, shz};
            waiting += q_end - q_begin;
            if (used + waiting + 8 > buf.size()) buf.resize(2 * (used + waiting + 8));
          }
        }
      }
      flush();
    }
    buf.resize(used);
  };
#pragma omp parallel if (p_.size() >= kParallelMin)
  {
#pragma omp single
    {
      // Parts handed out to threads as they come free: a particle's scan costs from a few cell
      // visits (a frozen one among frozen ones) to hundreds of candidates, so equal counts of
      // particles are not equal work.
      const auto threads = static_cast<std::size_t>(omp_get_num_threads());
      const std::size_t parts = threads == 1 ? 1 : std::min<std::size_t>(16 * threads, n);
      part_pairs.resize(parts);
      part_begin.resize(parts + 1);
      for (std::size_t t = 0; t <= parts; ++t) part_begin[t] = n * t / parts;
    }  // implicit barrier
#pragma omp for schedule(dynamic, 1)
    for (std::size_t t = 0; t < part_pairs.size(); ++t) scan_part(t);
  }
  // The pairs into the rows of their lower particle (a counting sort by it) ...
  start.assign(n + 1, 0);
  for (const std::vector<std::uint64_t>& buf : part_pairs) {
    for (const std::uint64_t key : buf) ++start[(key >> 32) + 1];
  }
  for (std::size_t i = 0; i < n; ++i) start[i + 1] += start[i];
  std::vector<std::int64_t>& nbr = z.nbr;
  nbr.resize(static_cast<std::size_t>(start[n]));
  {
    std::vector<std::int64_t>& fill = z.fill;
    fill.assign(start.begin(), start.end() - 1);
    for (const std::vector<std::uint64_t>& buf : part_pairs) {
      for (const std::uint64_t key : buf)
        nbr[static_cast<std::size_t>(fill[key >> 32]++)] =
            static_cast<std::int64_t>(key & 0xffffffffu);
    }
  }
  // ... each row ascending, without repeats (with fewer cells along a periodic axis than the span
  // covers, offsets repeat cells), and how many of its partners are within reach now: the row's
  // contacts to come, for CutBlocks.
  std::vector<std::int64_t>& row_end = z.row_end;
  row_end.resize(n);
  bool repeats = false;
#pragma omp parallel for schedule(dynamic, 512) reduction(|| : repeats) if (n >= kParallelMin)
  for (std::size_t i = 0; i < n; ++i) {
    const auto first = nbr.begin() + start[i], last = nbr.begin() + start[i + 1];
    std::sort(first, last);
    const auto end = std::unique(first, last);
    repeats = repeats || end != last;
    row_end[i] = end - nbr.begin();
    const Vec3& xi = p_.x[i];
    const double ri = p_.r[i];
    std::uint32_t near = 0;
    for (auto it = first; it != end; ++it) {
      const auto j = static_cast<std::size_t>(*it);
      const double lim = ri + p_.r[j] + contact_extra;
      near += MinimumImage(p_.x[j] - xi).squaredNorm() < lim * lim ? 1 : 0;
    }
    near_[i] = near;
  }
  if (repeats) {  // the rows closed up
    std::int64_t out = 0;
    for (std::size_t i = 0; i < n; ++i) {
      const std::int64_t b = start[i];
      start[i] = out;
      for (std::int64_t k = b; k < row_end[i]; ++k)
        nbr[static_cast<std::size_t>(out++)] = nbr[static_cast<std::size_t>(k)];
    }
    start[n] = out;
    nbr.resize(static_cast<std::size_t>(out));
  }
  // Contact history carried over from the old list (same particle indices, both rows sorted),
  // or from the ids of the pairs after a reordering.
  std::vector<Vec3>& ht = z.hist_t;
  std::vector<Vec3>& hr = z.hist_r;
  ht.resize(nbr.size());  // every slot is written below, once
  hr.resize(nbr.size());
#pragma omp parallel for schedule(dynamic, 512) if (p_.size() >= kParallelMin)
  for (std::size_t i = 0; i < n; ++i) {
    if (!moved_history_.empty()) {
      for (std::int64_t k = start[i]; k < start[i + 1]; ++k) {
        const auto s = static_cast<std::size_t>(k);
        const std::uint64_t a = static_cast<std::uint64_t>(p_.id[i]);
        const std::uint64_t b = static_cast<std::uint64_t>(p_.id[static_cast<std::size_t>(nbr[s])]);
        const auto it = moved_history_.find(a < b ? (a << 32 | b) : (b << 32 | a));
        const bool found = it != moved_history_.end();
        ht[s] = found ? it->second.first : Vec3::Zero();
        hr[s] = found ? it->second.second : Vec3::Zero();
      }
    } else if (!start_.empty()) {
      std::int64_t o = start_[i];
      const std::int64_t o_end = start_[i + 1];
      for (std::int64_t k = start[i]; k < start[i + 1]; ++k) {
        const auto s = static_cast<std::size_t>(k);
        const std::int64_t j = nbr[s];
        while (o < o_end && nbr_[static_cast<std::size_t>(o)] < j) ++o;
        if (o < o_end && nbr_[static_cast<std::size_t>(o)] == j) {
          ht[s] = hist_t_[static_cast<std::size_t>(o)];
          hr[s] = hist_r_[static_cast<std::size_t>(o)];
        } else {
          ht[s].setZero();
          hr[s].setZero();
        }
      }
    } else {
      for (std::int64_t k = start[i]; k < start[i + 1]; ++k) {
        ht[static_cast<std::size_t>(k)].setZero();
        hr[static_cast<std::size_t>(k)].setZero();
      }
    }
  }
  moved_history_.clear();
  // Swapped, so the old arrays keep their capacity for the next rebuild.
  start_.swap(start);
  nbr_.swap(nbr);
  hist_t_.swap(ht);
  hist_r_.swap(hr);
  PrepareSlots();
  x_at_build_ = p_.x;
  ++rebuilds_;
  cross_blocks_ = 0;  // the list of contacts across thread blocks is stale
  rebuild_due_ = false;
}

void Engine::PrepareSlots() {
  const std::size_t n = p_.size();
  // A slot's force and torques are read only when its state says so: no zeroing.
  pair_f_.resize(nbr_.size());
  pair_ti_.resize(nbr_.size());
  pair_tj_.resize(nbr_.size());
  pair_state_.assign(nbr_.size(), kStale);  // may hold a carried-over history
  // The pair's reduced radius and √(reduced mass), once per list instead of once per step.
  slot_pair_.resize(nbr_.size());
#pragma omp parallel for schedule(dynamic, 512) if (p_.size() >= kParallelMin)
  for (std::size_t i = 0; i < n; ++i) {
    for (std::int64_t k = start_[i]; k < start_[i + 1]; ++k) {
      const auto s = static_cast<std::size_t>(k);
      const auto j = static_cast<std::size_t>(nbr_[s]);
      slot_pair_[s] = {p_.r[i] * p_.r[j] / (p_.r[i] + p_.r[j]),
                       std::sqrt(p_.m[i] * p_.m[j] / (p_.m[i] + p_.m[j]))};
    }
  }
}

void Engine::SortByCell() {
  const std::size_t n = p_.size();
  double r_max = 0;
  for (double r : p_.r) r_max = std::max(r_max, r);
  const double cell = 2 * r_max + search_extra_;
  // Morton (Z-order) key of the cell: neighbouring cells stay close in memory whatever the shape
  // of the domain (a row-major key puts the cells above a particle in a wide, flat bed a whole
  // layer of cells away). Cell coordinates are clamped to 21 bits per axis.
  auto spread_bits = [](std::uint64_t v) {  // bit b of v → bit 3b
    v &= 0x1fffff;
    v = (v | v << 32) & 0x1f00000000ffffULL;
    v = (v | v << 16) & 0x1f0000ff0000ffULL;
    v = (v | v << 8) & 0x100f00f00f00f00fULL;
    v = (v | v << 4) & 0x10c30c30c30c30c3ULL;
    v = (v | v << 2) & 0x1249249249249249ULL;
    return v;
  };
  std::vector<std::uint64_t> key(n);
  for (std::size_t i = 0; i < n; ++i) {
    std::uint64_t k = 0;
    for (int a = 0; a < 3; ++a) {
      const double c = std::floor((p_.x[i][a] - box_.lo[a]) / cell);
      k |= spread_bits(static_cast<std::uint64_t>(std::clamp(c + 1.0, 0.0, 2097151.0))) << a;
    }
    key[i] = k;
  }
  std::vector<std::size_t> perm(n);
  for (std::size_t i = 0; i < n; ++i) perm[i] = i;
  std::sort(perm.begin(), perm.end(), [&](std::size_t a, std::size_t b) {
    return key[a] != key[b] ? key[a] < key[b] : p_.id[a] < p_.id[b];
  });
  bool identity = true;
  for (std::size_t i = 0; i < n && identity; ++i) identity = perm[i] == i;
  if (identity) return;
  StashHistory();
  auto apply = [&](auto& v, std::size_t stride) {
    auto old = v;
    for (std::size_t i = 0; i < n; ++i) {
      for (std::size_t c = 0; c < stride; ++c) v[i * stride + c] = old[perm[i] * stride + c];
    }
  };
  p_.ForEachArray([&](auto& a) { apply(a, 1); });
  apply(x_at_build_, 1);
  if (!walls_.empty()) {
    apply(wall_hist_t_, walls_.size());
    apply(wall_hist_r_, walls_.size());
  }
  if (tool_) {
    apply(tool_hist_t_, 1);
    apply(tool_hist_r_, 1);
  }
  if (!frozen_.empty()) apply(frozen_, 1);
  if (LiveMarksFit(n)) {  // the marks go with their particles
    apply(wall_live_, walls_.size());
    if (tool_) apply(tool_live_, 1);
  } else {
    MarkContactsLive();
  }
}

void Engine::StashHistory() {
  if (start_.empty()) return;  // already stashed
  for (std::size_t i = 0; i + 1 < start_.size(); ++i) {
    for (std::int64_t k = start_[i]; k < start_[i + 1]; ++k) {
      const auto s = static_cast<std::size_t>(k);
      if (AllZero(hist_t_[s]) && AllZero(hist_r_[s])) continue;
      const std::uint64_t a = static_cast<std::uint64_t>(p_.id[i]);
      const std::uint64_t b = static_cast<std::uint64_t>(p_.id[static_cast<std::size_t>(nbr_[s])]);
      moved_history_[a < b ? (a << 32 | b) : (b << 32 | a)] = {hist_t_[s], hist_r_[s]};
    }
  }
  start_.clear();
  nbr_.clear();
}

bool Engine::RemoveSunk() {
  const std::size_t n = p_.size();
  auto gone = [&](std::size_t i) { return p_.x[i].x() > sink_x_ || p_.x[i].z() > ceiling_z_; };
  bool any = false;
  for (std::size_t i = 0; i < n && !any; ++i) any = gone(i);
  if (!any) return false;
  std::vector<std::size_t> keep;
  keep.reserve(n);
  std::int64_t up = 0;
  for (std::size_t i = 0; i < n; ++i) {
    up += p_.x[i].z() > ceiling_z_;
    if (!gone(i)) keep.push_back(i);
  }
  ejected_ += up;
  // The list keeps the pairs of particles that stay, renumbered: the numbering keeps its order,
  // so rows stay ascending and the next BuildNeighbors carries their histories over by merging
  // (no stash by ids).
  if (!start_.empty()) {
    std::vector<std::int64_t> renumber(n, -1);
    for (std::size_t k = 0; k < keep.size(); ++k) renumber[keep[k]] = static_cast<std::int64_t>(k);
    std::size_t out = 0;
    for (std::size_t k = 0; k < keep.size(); ++k) {
      const std::size_t i = keep[k];
      const auto b = static_cast<std::size_t>(start_[i]),
                 e = static_cast<std::size_t>(start_[i + 1]);
      start_[k] = static_cast<std::int64_t>(out);
      for (std::size_t q = b; q < e; ++q) {
        const std::int64_t j = renumber[static_cast<std::size_t>(nbr_[q])];
        if (j < 0) continue;
        nbr_[out] = j;
        hist_t_[out] = hist_t_[q];
        hist_r_[out] = hist_r_[q];
        ++out;
      }
    }
    start_[keep.size()] = static_cast<std::int64_t>(out);
    start_.resize(keep.size() + 1);
    nbr_.resize(out);
    hist_t_.resize(out);
    hist_r_.resize(out);
  }
  // Every per-particle array (stride values per particle) keeps the rows in `keep`, in order.
  auto compact = [&](auto& v, std::size_t stride) {
    for (std::size_t k = 0; k < keep.size(); ++k) {
      for (std::size_t c = 0; c < stride; ++c) v[k * stride + c] = v[keep[k] * stride + c];
    }
    v.resize(keep.size() * stride);
  };
  p_.ForEachArray([&](auto& a) { compact(a, 1); });
  compact(x_at_build_, 1);
  compact(wall_hist_t_, walls_.size());
  compact(wall_hist_r_, walls_.size());
  if (tool_) {
    compact(tool_hist_t_, 1);
    compact(tool_hist_r_, 1);
  }
  if (!frozen_.empty()) {
    compact(frozen_, 1);
    frozen_count_ = 0;
    for (std::uint8_t f : frozen_) frozen_count_ += f != 0 ? 1 : 0;
  }
  if (LiveMarksFit(n)) {  // the marks go with their particles
    compact(wall_live_, walls_.size());
    if (tool_) compact(tool_live_, 1);
  } else {
    MarkContactsLive();
  }
  removed_ += static_cast<std::int64_t>(n - keep.size());
  return true;
}

void Engine::RemoveWall(std::size_t k) {
  const std::size_t nw = walls_.size();
  if (k >= nw) throw InputError("no wall " + std::to_string(k) + " to remove");
  std::vector<Vec3> ht, hr;
  ht.reserve(p_.size() * (nw - 1));
  hr.reserve(p_.size() * (nw - 1));
  for (std::size_t i = 0; i < p_.size(); ++i) {
    for (std::size_t w = 0; w < nw; ++w) {
      if (w == k) continue;
      ht.push_back(wall_hist_t_[i * nw + w]);
      hr.push_back(wall_hist_r_[i * nw + w]);
    }
  }
  wall_hist_t_.swap(ht);
  wall_hist_r_.swap(hr);
  walls_.erase(walls_.begin() + static_cast<std::ptrdiff_t>(k));
  MarkContactsLive();
}

void Engine::SetFrozen(std::size_t i, std::uint8_t kind) {
  if (frozen_.empty()) {
    if (kind == 0) return;
    frozen_.assign(p_.size(), 0);
  }
  if ((frozen_[i] != 0) == (kind != 0)) {
    frozen_[i] = kind;
    return;
  }
  frozen_[i] = kind;
  cross_blocks_ = 0;  // the thread blocks' work has changed
  if (kind != 0) {
    ++frozen_count_;
    p_.v[i].setZero();
    p_.w[i].setZero();
  } else {
    --frozen_count_;
    rebuild_due_ = true;
  }
}

std::vector<std::uint32_t> Engine::TouchCounts() const {
  std::vector<std::uint32_t> n(p_.size(), 0);
  for (std::size_t i = 0; i + 1 < start_.size(); ++i) {
    for (std::int64_t k = start_[i]; k < start_[i + 1]; ++k) {
      const auto s = static_cast<std::size_t>(k);
      if (pair_state_[s] != kTouching) continue;
      ++n[i];
      ++n[static_cast<std::size_t>(nbr_[s])];
    }
  }
  return n;
}

void Engine::SetTool(Tool tool) {
  tool.CheckStep(dt_.dt_s);
  tool_ = std::move(tool);
  tool_hist_t_.assign(p_.size(), Vec3::Zero());
  tool_hist_r_.assign(p_.size(), Vec3::Zero());
  MarkContactsLive();
}

std::pair<std::size_t, std::size_t> Engine::ThreadRange(std::size_t n) const {
  const auto threads = static_cast<std::size_t>(omp_get_num_threads());
  const auto t = static_cast<std::size_t>(omp_get_thread_num());
  if (move_block_.size() == threads + 1 && move_block_.back() == n)
    return {move_block_[t], move_block_[t + 1]};
  return {n * t / threads, n * (t + 1) / threads};
}

namespace {

// Cuts [0, n) into share.size() contiguous ranges, block b holding about share[b] of the total
// work(i): out[b] is the first particle of block b, out[blocks] = n.
template <typename Work>
void CutByWork(std::size_t n, const std::vector<double>& share, Work&& work,
               std::vector<std::size_t>& out) {
  const std::size_t blocks = share.size();
  std::int64_t total = 0;
  for (std::size_t i = 0; i < n; ++i) total += work(i);
  out.assign(blocks + 1, n);
  out[0] = 0;
  std::size_t b = 1;
  std::int64_t sum = 0;
  double until = share[0] * static_cast<double>(total);  // the work before block b
  for (std::size_t i = 0; i < n && b < blocks; ++i) {
    // Block b starts at the first particle at or past its blocks' shares of the total.
    while (b < blocks && static_cast<double>(sum) >= until) {
      out[b] = i;
      until += share[b++] * static_cast<double>(total);
    }
    sum += work(i);
  }
}

// New shares for threads that took busy(t) seconds for share[t] of the work: each thread's
// speed is share / busy, and the shares move halfway towards those that equal the times (halfway
// against the noise of one interval). Kept above a tenth of an even share.
template <typename Busy>
void FollowSpeeds(std::vector<double>& share, Busy&& busy) {
  const std::size_t n = share.size();
  double sum = 0;
  for (std::size_t t = 0; t < n; ++t) {
    if (!(busy(t) > 0)) return;  // nothing measured
    sum += share[t] / busy(t);
  }
  double total = 0;
  for (std::size_t t = 0; t < n; ++t) {
    share[t] =
        std::max(0.1 / static_cast<double>(n), 0.5 * share[t] + 0.5 * share[t] / busy(t) / sum);
    total += share[t];
  }
  for (double& x : share) x /= total;
}

}  // namespace

void Engine::FixThreadShares(std::vector<double> shares) {
  shares_fixed_ = !shares.empty();
  force_share_ = shares;
  drift_share_ = std::move(shares);
  cross_blocks_ = 0;
}

void Engine::CutBlocks(std::size_t blocks) {
  const std::size_t n = p_.size();
  if (force_share_.size() != blocks || drift_share_.size() != blocks) {
    force_share_.assign(blocks, 1.0 / static_cast<double>(blocks));
    drift_share_ = force_share_;
  } else if (!shares_fixed_ && blocks > 1) {
    FollowSpeeds(force_share_, [&](std::size_t t) { return work_[t].force_s; });
    FollowSpeeds(drift_share_, [&](std::size_t t) { return work_[t].drift_s; });
  }
  for (std::size_t t = 0; t < blocks; ++t) work_[t].force_s = work_[t].drift_s = 0;
  // A particle's work in units of one slot of its row out of reach (a distance test): each
  // slot, several more for one within reach at the last rebuild (a lane: its fill, the
  // contact law and the scatter of its results), and a few for a particle that moves (its
  // start values, walls, tool and integration).
  // A moving particle's contacts with walls and the tool at the last step are lanes too (after
  // a reordering or a removal the marks go with their particles; set all, as after a restart,
  // they add the same to every moving particle).
  constexpr std::int64_t kMoving = 3, kNear = 8;
  const bool any_frozen = frozen_count_ > 0;
  const bool have_near = near_.size() == n;  // (not after reading a restart)
  const std::size_t nw = walls_.size();
  const bool have_tool = tool_live_.size() == n;
  CutByWork(
      n, force_share_,
      [&](std::size_t i) {
        const std::int64_t slots = start_[i + 1] - start_[i] + (have_near ? kNear * near_[i] : 0);
        if (any_frozen && frozen_[i]) return slots;
        std::int64_t lanes = have_tool ? tool_live_[i] : 0;
        for (std::size_t k = 0; k < nw; ++k) lanes += wall_live_[i * nw + k];
        return slots + kMoving + kNear * lanes;
      },
      block_);
  // Integration: the particles that move (a frozen one costs a byte test).
  CutByWork(
      n, drift_share_,
      [&](std::size_t i) -> std::int64_t { return any_frozen && frozen_[i] ? 1 : 16; },
      move_block_);
}

void Engine::ComputeForcesDispatch(bool drift_next) {
  const bool adhesion = o_.surface_energy_j_m2 > 0, rolling = o_.rolling_friction > 0;
  if (adhesion && rolling)
    ComputeForces<true, true>(drift_next);
  else if (adhesion)
    ComputeForces<true, false>(drift_next);
  else if (rolling)
    ComputeForces<false, true>(drift_next);
  else
    ComputeForces<false, false>(drift_next);
}

template <bool kAdhesion, bool kRolling>
void Engine::ComputeForces(bool drift_next) {
  const std::size_t n = p_.size();
  const double two_zeta = 2.0 * zeta_;
  const double gamma = o_.surface_energy_j_m2;
  const contact::BatchLaw law{
      .k_n = o_.stiffness_n_m,
      .k_t = k_t_,
      .k_r = k_r_,
      .dt = dt_.dt_s,
      .damp_n = two_zeta * std::sqrt(o_.stiffness_n_m),
      .damp_t = o_.tangential_damping ? two_zeta * std::sqrt(k_t_) : 0.0,
      .damp_r = two_zeta * std::sqrt(k_r_),
      .friction = o_.friction,
      .rolling_friction = o_.rolling_friction,
      .pull_off_per_r = contact::PullOffForce(gamma, 1.0),
      .join_gap = gamma > 0 ? contact::AdhesionJoinGap(o_.hamaker_j, gamma) : 0.0,
      .hamaker_over_6 = o_.hamaker_j / 6.0,
      .cutoff = o_.adhesion_cutoff_m};
  const double cutoff = kAdhesion ? o_.adhesion_cutoff_m : 0.0;
  const std::size_t nw = walls_.size();
  // The sums are those of one thread walking the rows in order and adding each contact to
  // both particles at once: for every particle, gravity and applied force, then the contacts
  // where it is the partner (ascending row), then its own row (ascending partner), then the
  // walls. With T threads each takes a contiguous block of particles; a contact whose partner
  // lies in a later block is computed first into its slot (phase A), and after a barrier each
  // block adds those from earlier blocks before walking its rows (phase B): the same additions
  // in the same order, so the result does not depend on the thread count. Contacts are
  // evaluated in batches (contact::Evaluate), their results added in the order they came.
  const auto threads = static_cast<std::size_t>(n >= kParallelMin ? omp_get_max_threads() : 1);
  if (work_.size() < threads) work_.resize(threads);
  if (shares_fixed_ && force_share_.size() != threads) {
    throw InputError("fixed thread shares are for " + std::to_string(force_share_.size()) +
                     " threads; the run has " + std::to_string(threads));
  }
  Tool* tool = tool_ && tool_->active ? &*tool_ : nullptr;
  const bool any_frozen = frozen_count_ > 0;
  for (BatchWork& w : work_) w.tool_hits.clear();
  fused_moved_ = {0.0, 0.0};
  if (n == 0) {
    if (tool_) tool_->force.setZero();
    return;
  }
  const DriftArrays drift = MakeDriftArrays(p_, x_at_build_, any_frozen ? frozen_.data() : nullptr,
                                            box_, box_len_, half_len_, dt_.dt_s);
  std::size_t used_blocks = 1;
  const bool wide_drift = isa_ == contact::BatchIsa::kV4;
#pragma omp parallel if (n >= kParallelMin)
  {
    const auto blocks = static_cast<std::size_t>(omp_get_num_threads());
    const auto blk = static_cast<std::size_t>(omp_get_thread_num());
    BatchWork& w = work_[blk];
    contact::Batch& bt = w.batch;
    bt.count = 0;
    w.entries = 0;
    w.mixed = 0;
    // The minimum image of one component, as MinimumImage (half = ∞ on a closed axis): a pair
    // across the seam is rare, so one well-predicted branch; the lengths in locals, kept in
    // registers instead of reloaded after every store.
    const double half[3] = {half_len_[0], half_len_[1], half_len_[2]};
    const double len[3] = {box_len_[0], box_len_[1], box_len_[2]};
    auto image = [&half, &len](double d, int a) {
      if (__builtin_expect(std::fabs(d) > half[a], 0)) d = d > 0 ? d - len[a] : d + len[a];
      return d;
    };
    // A pair's state from its lane's touching flag, kAttracting + 1 = kTouching by a conversion:
    // a branch here is mispredicted for a third of a cohesive bed's contacts.
    auto state_of = [](std::uint8_t touching) {
      return static_cast<PairState>(kAttracting + static_cast<int>(touching));
    };
    auto scatter = [&] {
      contact::Evaluate(isa_, kAdhesion, kRolling, law, bt);
      if (w.mixed == 0) {
        // Pairs within the block only (all of one thread's batches but those at the block's
        // edges): entry l is lane l. Plain double arithmetic through pointers held in locals:
        // Eigen's vector stores may alias anything, and after each the compiler would reload
        // every array's address.
        const std::size_t* const ei = w.ei;
        const std::size_t* const ej = w.ej;
        const std::size_t* const es = w.es;
        double* const pf = Flat(p_.f);
        double* const pt = Flat(p_.t);
        double* const hts = Flat(hist_t_);
        double* const hrs = Flat(hist_r_);
        PairState* const state = pair_state_.data();
        const int count = bt.count;
        for (int l = 0; l < count; ++l) {
          const std::size_t i = 3 * ei[l], j = 3 * ej[l], s = es[l];
          double* const ht = hts + 3 * s;
          ht[0] = bt.htx[l];
          ht[1] = bt.hty[l];
          ht[2] = bt.htz[l];
          if (kRolling) {
            double* const hr = hrs + 3 * s;
            hr[0] = bt.hrx[l];
            hr[1] = bt.hry[l];
            hr[2] = bt.hrz[l];
          }
          state[s] = state_of(bt.touching[l]);
          const double fx = bt.fx[l], fy = bt.fy[l], fz = bt.fz[l];
          pf[i] += fx;
          pf[i + 1] += fy;
          pf[i + 2] += fz;
          pt[i] += bt.tix[l];
          pt[i + 1] += bt.tiy[l];
          pt[i + 2] += bt.tiz[l];
          pf[j] -= fx;
          pf[j + 1] -= fy;
          pf[j + 2] -= fz;
          pt[j] += bt.tjx[l];
          pt[j + 1] += bt.tjy[l];
          pt[j + 2] += bt.tjz[l];
        }
        bt.count = 0;
        w.entries = 0;
        return;
      }
      for (int e = 0; e < w.entries; ++e) {
        const EntryKind kind = w.ekind[e];
        const std::size_t i = w.ei[e], s = w.es[e];
        const int l = w.elane[e];
        if (kind == kFromSlot) {
          p_.f[i] += pair_f_[s];
          p_.t[i] += pair_ti_[s];
          continue;
        }
        const Vec3 f(bt.fx[l], bt.fy[l], bt.fz[l]), ti(bt.tix[l], bt.tiy[l], bt.tiz[l]);
        Vec3& ht = kind == kWall ? wall_hist_t_[s] : kind == kTool ? tool_hist_t_[s] : hist_t_[s];
        ht = Vec3(bt.htx[l], bt.hty[l], bt.htz[l]);
        if (kRolling) {
          Vec3& hr = kind == kWall ? wall_hist_r_[s] : kind == kTool ? tool_hist_r_[s] : hist_r_[s];
          hr = Vec3(bt.hrx[l], bt.hry[l], bt.hrz[l]);
        }
        if (kind == kWall || kind == kTool) {
          p_.f[i] += f;
          p_.t[i] += ti;
          if (kind == kTool) w.tool_hits.push_back({i, w.ej[e], f});
          continue;
        }
        pair_state_[s] = state_of(bt.touching[l]);
        const Vec3 tj(bt.tjx[l], bt.tjy[l], bt.tjz[l]);
        if (kind == kToSlot) {
          pair_f_[s] = f;
          pair_ti_[s] = ti;
          pair_tj_[s] = tj;
        } else {
          const std::size_t j = w.ej[e];
          p_.f[i] += f;
          p_.t[i] += ti;
          p_.f[j] -= f;
          p_.t[j] += tj;
        }
      }
      bt.count = 0;
      w.entries = 0;
      w.mixed = 0;
    };
    // Lane l for contact (i, j) along d (see contact::ContactBatch); `ht`, `hr` the slot's or
    // the wall's histories.
    auto fill = [&](int l, double ri, const Vec3& vi, const Vec3& wi, const Vec3& d, double dist2,
                    double rsum, double gap_add, double rj, double reff, double sqm, const Vec3& vj,
                    const Vec3& wj, const Vec3& ht, const Vec3& hr) {
      bt.dx[l] = d.x();
      bt.dy[l] = d.y();
      bt.dz[l] = d.z();
      bt.dist2[l] = dist2;
      bt.rsum[l] = rsum;
      bt.gap_add[l] = gap_add;
      bt.ri[l] = ri;
      bt.rj[l] = rj;
      bt.reff[l] = reff;
      bt.sqm[l] = sqm;
      const Vec3 v = vi - vj;
      bt.vx[l] = v.x();
      bt.vy[l] = v.y();
      bt.vz[l] = v.z();
      bt.wix[l] = wi.x();
      bt.wiy[l] = wi.y();
      bt.wiz[l] = wi.z();
      bt.wjx[l] = wj.x();
      bt.wjy[l] = wj.y();
      bt.wjz[l] = wj.z();
      bt.htx[l] = ht.x();
      bt.hty[l] = ht.y();
      bt.htz[l] = ht.z();
      if (kRolling) {
        bt.hrx[l] = hr.x();
        bt.hry[l] = hr.y();
        bt.hrz[l] = hr.z();
      }
    };
    // The next lane, for particle i's contact with a wall or the tool.
    auto lane = [&](std::size_t i, const Vec3& d, double dist2, double rsum, double gap_add,
                    double rj, double reff, double sqm, const Vec3& vj, const Vec3& wj,
                    const Vec3& ht, const Vec3& hr) {
      const int l = bt.count++;
      fill(l, p_.r[i], p_.v[i], p_.w[i], d, dist2, rsum, gap_add, rj, reff, sqm, vj, wj, ht, hr);
      return l;
    };
    // Entry e: its particles, slot (or particle × wall), lane and kind.
    auto entry = [&](int e, EntryKind kind, std::size_t i, std::size_t j, std::size_t s, int l) {
      w.ei[e] = i;
      w.ej[e] = j;
      w.es[e] = s;
      w.elane[e] = l;
      w.ekind[e] = kind;
    };
    auto push = [&](EntryKind kind, std::size_t i, std::size_t j, std::size_t s, int l) {
      entry(w.entries++, kind, i, j, s, l);
      ++w.mixed;  // (never kWithin)
      if (bt.count == contact::Batch::kSize || w.entries == kEntries) scatter();
    };
    // A pair slot s = (i, j): a lane when in reach; otherwise only its state (and a history,
    // if it had one at the last step) is touched. The row's particle i comes loaded. Forced
    // inline: GCC kept it a function, called per slot with nine arguments, while most slots
    // (out of reach, without adhesion) end after a few instructions; inlined, the 21 000-particle
    // bed without cohesion took 13 % less time (1 thread), with cohesion the same.
    auto pair = [&](std::size_t i, const double* xi, double ri, const Vec3& vi, const Vec3& wi,
                    bool frozen_i, std::size_t s, std::size_t j, EntryKind kind)
        __attribute__((always_inline)) {
      if (frozen_i && frozen_[j]) {  // frozen since the list was built
        pair_state_[s] = kNoForce;   // (the history is kept as it was)
        return;
      }
      const double* xj = p_.x[j].data();
      const double dx = image(xj[0] - xi[0], 0), dy = image(xj[1] - xi[1], 1),
                   dz = image(xj[2] - xi[2], 2);
      const double dist2 = (dx * dx + dy * dy) + dz * dz;  // as Vec3::squaredNorm sums
      const double rj = p_.r[j];
      const double rsum = ri + rj;
      const double reach = rsum + cutoff;
      const bool in_reach = dist2 < reach * reach;
      // Left reach (rare): the slot's state and histories are cleared. With adhesion this is one
      // branch on both conditions together, nearly never taken. GCC compiled `!in_reach & live`
      // as a branch on the state first, unpredictable with about 60 % of a cohesive bed's slots
      // live (21 000-particle bed, 1 thread: 10 % less time with the one branch).
      // Without adhesion the split form is kept: the branch on being in reach follows below
      // anyway, and with the one branch that bed took 17 % longer.
      bool leaving;
      if constexpr (kAdhesion) {
        static_assert(kNoForce == 0, "every other state is live");
        leaving = ((static_cast<unsigned>(in_reach) - 1u) & pair_state_[s]) != 0;
      } else {
        leaving = !in_reach & (pair_state_[s] != kNoForce);
      }
      if (kAdhesion ? __builtin_expect(leaving, 0) : leaving) {
        pair_state_[s] = kNoForce;
        hist_t_[s].setZero();
        if (kRolling) hist_r_[s].setZero();
      }
      // Without adhesion about a third of the slots are in reach, and a branch on it costs less
      // than the stores below. With adhesion's reach most are, too many for a predictable
      // branch (a third or more of its outcomes would be mispredicted): the lane and entry are
      // written either way, and kept only if in reach.
      if constexpr (!kAdhesion) {
        if (!in_reach) return;
      }
      const SlotPair& sp = slot_pair_[s];
      const int l = bt.count;
      fill(l, ri, vi, wi, Vec3(dx, dy, dz), dist2, rsum, 0.0, rj, sp.r_eff, sp.sqrt_m_eff, p_.v[j],
           p_.w[j], hist_t_[s], hist_r_[s]);
      entry(w.entries, kind, i, j, s, l);
      bt.count += in_reach;
      w.entries += in_reach;
      if (kind != kWithin) w.mixed += in_reach;
      if (bt.count == contact::Batch::kSize || w.entries == kEntries) scatter();
    };
#pragma omp single
    // Phase A: the contacts across blocks, into their slots, handed out in chunks to threads as
    // they come free (the list of them is kept until the next rebuild or a change of thread
    // count).
    if (cross_blocks_ != blocks) {
      CutBlocks(blocks);
      cross_.clear();
      for (std::size_t b = 0; b + 1 < blocks; ++b) {
        const std::size_t b_hi = block_[b + 1];
        for (std::size_t i = block_[b]; i < b_hi; ++i) {
          for (std::int64_t k = start_[i]; k < start_[i + 1]; ++k) {
            if (static_cast<std::size_t>(nbr_[static_cast<std::size_t>(k)]) >= b_hi)
              cross_.push_back({i, static_cast<std::size_t>(k)});
          }
        }
      }
      // The same slots by partner (from block 1 on), ascending slot for each: cross_ is in slot
      // order, and a counting sort keeps it.
      const std::size_t m0 = blocks > 1 ? block_[1] : n;
      cross_in_start_.assign(n - m0 + 1, 0);
      for (const auto& c : cross_)
        ++cross_in_start_[static_cast<std::size_t>(nbr_[c.second]) - m0 + 1];
      for (std::size_t m = 0; m + m0 < n; ++m) cross_in_start_[m + 1] += cross_in_start_[m];
      cross_in_.resize(cross_.size());
      std::vector<std::int64_t>& next = scratch_.fill;  // per partner, its next place
      next.assign(cross_in_start_.begin(), cross_in_start_.end() - 1);
      for (const auto& c : cross_) {
        cross_in_[static_cast<std::size_t>(next[static_cast<std::size_t>(nbr_[c.second]) - m0]++)] =
            c.second;
      }
      cross_blocks_ = blocks;
    }  // implicit barrier
    const std::size_t lo = block_[blk], hi = block_[blk + 1];
#pragma omp for schedule(dynamic, 256) nowait
    for (std::size_t c = 0; c < cross_.size(); ++c) {
      const auto [i, slot] = cross_[c];
      pair(i, p_.x[i].data(), p_.r[i], p_.v[i], p_.w[i], any_frozen && frozen_[i], slot,
           static_cast<std::size_t>(nbr_[slot]), kToSlot);
    }
    scatter();
#pragma omp barrier
    using Clock = std::chrono::steady_clock;
    const Clock::time_point b_start = blocks > 1 ? Clock::now() : Clock::time_point();
    // Phase B: start values and the contacts from earlier blocks (none for the first), ...
    for (std::size_t m = lo; m < hi; ++m) {
      Vec3 f = any_frozen && frozen_[m] ? Vec3::Zero() : Vec3(p_.m[m] * o_.gravity + p_.f_ext[m]);
      Vec3 t = Vec3::Zero();
      if (blk > 0) {
        const std::size_t k = m - block_[1];
        for (std::int64_t q = cross_in_start_[k]; q < cross_in_start_[k + 1]; ++q) {
          const std::size_t s = cross_in_[static_cast<std::size_t>(q)];
          if (pair_state_[s] == kNoForce) continue;
          f -= pair_f_[s];
          t += pair_tj_[s];
        }
      }
      p_.f[m] = f;
      p_.t[m] = t;
    }
    // ... the rows of this block in order, each contact added to both ends at once ...
    for (std::size_t i = lo; i < hi; ++i) {
      const auto k_begin = static_cast<std::size_t>(start_[i]);
      const auto k_end = static_cast<std::size_t>(start_[i + 1]);
      if (k_begin == k_end) continue;
      const double xi[3] = {p_.x[i].x(), p_.x[i].y(), p_.x[i].z()};
      const double ri = p_.r[i];
      const Vec3 vi = p_.v[i], wi = p_.w[i];
      const bool frozen_i = any_frozen && frozen_[i];
      for (std::size_t s = k_begin; s < k_end; ++s) {
        const auto j = static_cast<std::size_t>(nbr_[s]);
        if (j < hi) {
          pair(i, xi, ri, vi, wi, frozen_i, s, j, kWithin);
        } else if (pair_state_[s] != kNoForce) {  // computed in phase A
          push(kFromSlot, i, 0, s, -1);
        }
      }
    }
    scatter();
    // ... and the walls (j with r_j = 0, ω_j = 0, infinite mass: r_eff = r_i, m_eff = m_i).
    for (std::size_t i = lo; i < hi && nw > 0; ++i) {
      if (any_frozen && frozen_[i]) continue;
      for (std::size_t wi = 0; wi < nw; ++wi) {
        const Plane& wall = walls_[wi];
        const double gap = wall.normal.dot(p_.x[i]) - wall.offset - p_.r[i];
        const std::size_t s = i * nw + wi;
        if (gap >= cutoff) {
          if (wall_live_[s]) {
            wall_live_[s] = 0;
            wall_hist_t_[s].setZero();
            if (kRolling) wall_hist_r_[s].setZero();
          }
          continue;
        }
        wall_live_[s] = 1;
        const int l = lane(i, -wall.normal, 1.0, 1.0, gap, 0.0, p_.r[i], std::sqrt(p_.m[i]),
                           wall.velocity, Vec3::Zero(), wall_hist_t_[s], wall_hist_r_[s]);
        push(kWall, i, i, s, l);
      }
    }
    // ... and the tool: one contact per particle from the signed distance of its solid, r_eff
    // = r or r·R/(r + R) on a rounded edge (a wall of infinite mass with the surface velocity).
    for (std::size_t i = lo; i < hi && tool; ++i) {
      if (any_frozen && frozen_[i]) continue;
      const Vec3& x = p_.x[i];
      const bool compliant = !tool->u.empty();
      // A rigid tool's slice is needed only where it touches (below).
      std::size_t slice = compliant ? tool->Slice(x.y()) : 0;
      double px = x.x() - tool->x_m, pz = x.z();
      if (compliant) {
        const Eigen::Vector2d b = Tool::BendDirection();
        px -= tool->u[slice] * b.x();
        pz -= tool->u[slice] * b.y();
      }
      const double ri = p_.r[i];
      double gap = tool->profile.BoxBound(px, pz) - ri;
      if (gap < cutoff) gap = tool->profile.LowerBound(px, pz) - ri;
      ProfilePoint pp;
      if (gap < cutoff) {
        pp = tool->profile.Distance(px, pz);
        gap = pp.distance - ri;
      }
      if (gap >= cutoff) {
        if (tool_live_[i]) {
          tool_live_[i] = 0;
          tool_hist_t_[i].setZero();
          if (kRolling) tool_hist_r_[i].setZero();
        }
        continue;
      }
      tool_live_[i] = 1;
      if (!compliant) slice = tool->Slice(x.y());
      const double reff = pp.radius_m > 0 ? ri * pp.radius_m / (ri + pp.radius_m) : ri;
      const int l =
          lane(i, Vec3(-pp.nx, 0, -pp.nz), 1.0, 1.0, gap, 0.0, reff, std::sqrt(p_.m[i]),
               tool->SurfaceVelocity(slice), Vec3::Zero(), tool_hist_t_[i], tool_hist_r_[i]);
      push(kTool, i, slice, i, l);
    }
    scatter();
    if (drift_next) {
      // The next step's kicks and drift of this block: its forces are final (a row adds to its
      // particle and to later ones of the block only), and no other thread reads its particles
      // after the barrier above (phase A's contacts across blocks were computed before it).
      const Clock::time_point d_start = blk == 0 ? Clock::now() : Clock::time_point();
      Top2 top;
      if (wide_drift)
        DriftRangeV4(drift, lo, hi, true, top);
      else
        DriftRange(drift, lo, hi, true, top);
      w.moved_first = top.first;
      w.moved_second = top.second;
      if (blk == 0) w.fused_drift_s = std::chrono::duration<double>(Clock::now() - d_start).count();
    }
    if (blk == 0) used_blocks = blocks;
    if (blocks > 1) w.force_s += std::chrono::duration<double>(Clock::now() - b_start).count();
  }
  if (drift_next) {
    Top2 moved;
    for (std::size_t t = 0; t < used_blocks; ++t) {
      moved.Add(work_[t].moved_first);
      moved.Add(work_[t].moved_second);
    }
    fused_moved_ = {moved.first, moved.second};
  }
  if (tool) {
    // The force on the tool, summed in particle order (the blocks' lists concatenated), so
    // that it does not depend on the thread count either.
    tool->force.setZero();
    std::fill(tool->f_b.begin(), tool->f_b.end(), 0.0);
    const Eigen::Vector2d b = Tool::BendDirection();
    for (std::size_t t = 0; t < threads; ++t) {
      for (const ToolHit& h : work_[t].tool_hits) {
        tool->force -= h.f;
        if (!tool->f_b.empty()) tool->f_b[h.slice] -= h.f.x() * b.x() + h.f.z() * b.y();
      }
    }
    tool->force_sum += tool->force;
    ++tool->force_steps;
  } else if (tool_) {
    tool_->force.setZero();
  }
}

void RefuseOverlapBeyondRadius(const Diagnostics& d, const std::string& what) {
  if (!(d.max_overlap_ratio > 1.0)) return;
  char buf[256];
  std::snprintf(buf, sizeof buf,
                "%s: an overlap reached %.2f radii at step %lld: the contacts are too soft for "
                "the speeds or the adhesion (raise dem.stiffness_n_m, or lower the speeds or "
                "dem.surface_energy)",
                what.c_str(), d.max_overlap_ratio, static_cast<long long>(d.step));
  throw InputError(buf);
}

void Engine::CheckState() const {
  for (std::size_t i = 0; i < p_.size(); ++i) {
    if (!p_.x[i].allFinite() || !p_.v[i].allFinite() || !p_.w[i].allFinite()) {
      throw InputError("particle " + std::to_string(p_.id[i]) +
                       " has a non-finite position or velocity at step " + std::to_string(step_) +
                       " (time step too large or contacts too stiff?)");
    }
    for (int a = 0; a < 3; ++a) {
      if (box_.periodic[a]) continue;
      const double len = box_.hi[a] - box_.lo[a];
      if (p_.x[i][a] < box_.lo[a] - len || p_.x[i][a] > box_.hi[a] + len) {
        throw InputError("particle " + std::to_string(p_.id[i]) + " left the domain along axis " +
                         std::string(1, "xyz"[a]) + " at step " + std::to_string(step_));
      }
    }
  }
}

void Engine::Run(std::int64_t steps) {
  const double dt = dt_.dt_s;
  using Clock = std::chrono::steady_clock;
  auto lap = [](Clock::time_point& mark, double& into) {  // the time since mark, into
    const Clock::time_point now = Clock::now();
    into += std::chrono::duration<double>(now - mark).count();
    mark = now;
  };
  // The closing half kick of a step is put off into the next step's drift loop when that step
  // follows in this call (one pass over the particles instead of two; the same operations in the
  // same order, so the same bits). Not before a state check, nor after the last step. That drift
  // is then done in the force loop, each thread drifting its block once its forces are final
  // (no second parallel region, and the block's values still in its core's cache).
  bool kick_pending = false, drift_done = false;
  const bool wide_drift = isa_ == contact::BatchIsa::kV4;
  for (std::int64_t s = 0; s < steps; ++s) {
    Clock::time_point mark = Clock::now();
    const std::size_t n = p_.size();
    const bool any_frozen = frozen_count_ > 0;
    const bool kick_first = kick_pending;
    // Drift, and the two largest displacements since the last rebuild (order-independent);
    // done at the end of the last step's force loop if that step fused it (see ComputeForces).
    Top2 moved;
    if (drift_done) {
      moved.first = fused_moved_[0];
      moved.second = fused_moved_[1];
    } else {
      const DriftArrays da = MakeDriftArrays(p_, x_at_build_, any_frozen ? frozen_.data() : nullptr,
                                             box_, box_len_, half_len_, dt);
#pragma omp parallel reduction(top2 : moved) if (n >= kParallelMin)
      {
        const bool timed = omp_get_num_threads() > 1 &&
                           work_.size() >= static_cast<std::size_t>(omp_get_num_threads());
        const Clock::time_point d_start = timed ? Clock::now() : Clock::time_point();
        const auto [i_lo, i_hi] = ThreadRange(n);
        if (wide_drift)
          DriftRangeV4(da, i_lo, i_hi, kick_first, moved);
        else
          DriftRange(da, i_lo, i_hi, kick_first, moved);
        if (timed) {
          work_[static_cast<std::size_t>(omp_get_thread_num())].drift_s +=
              std::chrono::duration<double>(Clock::now() - d_start).count();
        }
      }
    }
    for (Plane& w : walls_) w.offset += dt * w.normal.dot(w.velocity);
    if (tool_) {
      tool_->HalfKick(dt);
      const bool was_active = tool_->active;
      tool_->Drift(dt);
      if (was_active && !tool_->active) {  // withdrawn: its contacts end
        std::fill(tool_hist_t_.begin(), tool_hist_t_.end(), Vec3::Zero());
        std::fill(tool_hist_r_.begin(), tool_hist_r_.end(), Vec3::Zero());
      }
    }
    // Two particles have closed their gap by at most the sum of their displacements, so the list
    // (built with the skin) stays complete until the two largest add up to the skin.
    lap(mark, timings_.drift_s);
    if (rebuild_due_ || std::sqrt(moved.first) + std::sqrt(moved.second) > o_.skin_m) {
      RemoveSunk();
      if (o_.sort_interval > 0 && rebuilds_ % o_.sort_interval == 0) {
        lap(mark, timings_.rebuild_s);  // the removal is part of the rebuild
        SortByCell();
        ++timings_.sorts;
        lap(mark, timings_.sort_s);
      }
      BuildNeighbors();
      ++timings_.rebuilds;
      lap(mark, timings_.rebuild_s);
    }
    kick_pending = s + 1 < steps && (step_ + 1) % 1000 != 0;
    drift_done = kick_pending;
    ComputeForcesDispatch(drift_done);
    lap(mark, timings_.forces_s);
    if (drift_done) {  // (the fused drift's time, as thread 0 took it, counted as drift)
      timings_.forces_s -= work_[0].fused_drift_s;
      timings_.drift_s += work_[0].fused_drift_s;
    }
    const std::size_t n_now = p_.size();
    if (!kick_pending) {
      double* v = Flat(p_.v);
      double* w = Flat(p_.w);
      const double* f = Flat(p_.f);
      const double* t = Flat(p_.t);
      const double* inv_m = p_.inv_m.data();
      const double* inv_i = p_.inv_i.data();
      const std::uint8_t* frozen = any_frozen ? frozen_.data() : nullptr;
#pragma omp parallel if (n_now >= kParallelMin)
      {
        const auto [i_lo, i_hi] = ThreadRange(n_now);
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
    }
    if (tool_) tool_->HalfKick(dt);
    lap(mark, timings_.kick_s);
    ++step_;
    time_s_ += dt;
    if (step_ % 1000 == 0) CheckState();
  }
  CheckState();
}

Diagnostics Engine::Diagnose() const {
  Diagnostics d;
  d.step = step_;
  d.time_s = time_s_;
  d.rebuilds = rebuilds_;
  d.list_pairs = static_cast<std::int64_t>(nbr_.size());
  for (std::size_t i = 0; i < p_.size(); ++i) {
    const double translational = 0.5 * p_.m[i] * p_.v[i].squaredNorm();
    d.translational_j += translational;
    d.kinetic_j += translational + 0.5 / p_.inv_i[i] * p_.w[i].squaredNorm();
  }
  for (std::size_t i = 0; i < p_.size(); ++i) {
    for (std::int64_t k = start_[i]; k < start_[i + 1]; ++k) {
      const auto s = static_cast<std::size_t>(k);
      if (pair_state_[s] != kTouching) continue;
      ++d.contacts;
      // The positions are those of the last force evaluation.
      const auto j = static_cast<std::size_t>(nbr_[s]);
      const double overlap = p_.r[i] + p_.r[j] - MinimumImage(p_.x[j] - p_.x[i]).norm();
      d.elastic_j += 0.5 * o_.stiffness_n_m * overlap * overlap;
      d.max_overlap_ratio = std::max(d.max_overlap_ratio, overlap / std::min(p_.r[i], p_.r[j]));
    }
    for (const Plane& w : walls_) {
      const double gap = w.normal.dot(p_.x[i]) - w.offset - p_.r[i];
      if (gap < 0) {
        ++d.contacts;
        d.elastic_j += 0.5 * o_.stiffness_n_m * gap * gap;
        d.max_overlap_ratio = std::max(d.max_overlap_ratio, -gap / p_.r[i]);
      }
    }
  }
  return d;
}

namespace {

void PutVec3(H5::H5File& f, const std::string& name, const std::vector<Vec3>& v) {
  std::vector<double> flat(3 * v.size());
  for (std::size_t i = 0; i < v.size(); ++i) {
    for (int a = 0; a < 3; ++a) flat[3 * i + static_cast<std::size_t>(a)] = v[i][a];
  }
  hsize_t dims[1] = {flat.size()};
  f.createDataSet(name, H5::PredType::IEEE_F64LE, H5::DataSpace(1, dims), h5::Untimed())
      .write(flat.data(), H5::PredType::NATIVE_DOUBLE);
}
template <typename T>
void PutArray(H5::H5File& f, const std::string& name, const std::vector<T>& v) {
  const H5::PredType& disk =
      std::is_same_v<T, double> ? H5::PredType::IEEE_F64LE : H5::PredType::STD_I64LE;
  const H5::PredType& mem =
      std::is_same_v<T, double> ? H5::PredType::NATIVE_DOUBLE : H5::PredType::NATIVE_INT64;
  hsize_t dims[1] = {v.size()};
  f.createDataSet(name, disk, H5::DataSpace(1, dims), h5::Untimed()).write(v.data(), mem);
}
template <typename T>
std::vector<T> GetArray(const H5::H5File& f, const std::string& name, const std::string& what) {
  if (!f.nameExists(name))
    throw InputError(what + ": no dataset /" + name + " (not a spreadlab restart file)");
  H5::DataSet ds = f.openDataSet(name);
  std::vector<T> v(static_cast<std::size_t>(ds.getSpace().getSimpleExtentNpoints()));
  if (!v.empty()) {
    ds.read(v.data(),
            std::is_same_v<T, double> ? H5::PredType::NATIVE_DOUBLE : H5::PredType::NATIVE_INT64);
  }
  return v;
}
std::vector<Vec3> GetVec3(const H5::H5File& f, const std::string& name, const std::string& what) {
  const std::vector<double> flat = GetArray<double>(f, name, what);
  if (flat.size() % 3) throw InputError(what + ": /" + name + " is not a list of 3-vectors");
  std::vector<Vec3> v(flat.size() / 3);
  for (std::size_t i = 0; i < v.size(); ++i)
    v[i] = Vec3(flat[3 * i], flat[3 * i + 1], flat[3 * i + 2]);
  return v;
}

}  // namespace

void Engine::WriteRestart(const std::string& path) const {
  if (tool_ || std::isfinite(sink_x_) || std::isfinite(ceiling_z_)) {
    throw InputError(
        "restart files of a scene with a tool or a sink are not supported (write "
        "the restart before the tool is set)");
  }
  h5::WriteAtomically(path, [&](H5::H5File& f) {
    PutVec3(f, "x", p_.x);
    PutVec3(f, "v", p_.v);
    PutVec3(f, "w", p_.w);
    PutVec3(f, "f", p_.f);
    PutVec3(f, "t", p_.t);
    PutVec3(f, "f_ext", p_.f_ext);
    PutArray(f, "r", p_.r);
    PutArray(f, "m", p_.m);
    PutArray(f, "inv_m", p_.inv_m);
    PutArray(f, "inv_i", p_.inv_i);
    PutArray(f, "id", p_.id);
    std::vector<double> walls;
    for (const Plane& w : walls_) {
      for (int a = 0; a < 3; ++a) walls.push_back(w.normal[a]);
      walls.push_back(w.offset);
      for (int a = 0; a < 3; ++a) walls.push_back(w.velocity[a]);
    }
    PutArray(f, "walls", walls);
    std::vector<double> box = {box_.lo[0],
                               box_.lo[1],
                               box_.lo[2],
                               box_.hi[0],
                               box_.hi[1],
                               box_.hi[2],
                               double(box_.periodic[0]),
                               double(box_.periodic[1]),
                               double(box_.periodic[2])};
    PutArray(f, "box", box);
    PutArray(f, "nbr_start", start_);
    PutArray(f, "nbr", nbr_);
    PutVec3(f, "hist_t", hist_t_);
    PutVec3(f, "hist_r", hist_r_);
    PutVec3(f, "wall_hist_t", wall_hist_t_);
    PutVec3(f, "wall_hist_r", wall_hist_r_);
    PutVec3(f, "x_at_build", x_at_build_);
    PutArray(f, "clock", std::vector<double>{time_s_, dt_.dt_s});
    PutArray(f, "counters", std::vector<std::int64_t>{step_, rebuilds_});
    PutArray(f, "list_reach", std::vector<double>{search_extra_});
  });
}

Engine Engine::ReadRestart(const std::string& path, const DemOptions& options) {
  const std::string what = "restart '" + path + "'";
  H5::H5File f = h5::OpenForRead(path);
  Engine e;
  std::vector<double> list_reach;
  try {
    e.o_ = options;
    e.o_.Check();
    Particles& p = e.p_;
    p.x = GetVec3(f, "x", what);
    p.v = GetVec3(f, "v", what);
    p.w = GetVec3(f, "w", what);
    p.f = GetVec3(f, "f", what);
    p.t = GetVec3(f, "t", what);
    p.f_ext = GetVec3(f, "f_ext", what);
    p.r = GetArray<double>(f, "r", what);
    p.m = GetArray<double>(f, "m", what);
    p.inv_m = GetArray<double>(f, "inv_m", what);
    p.inv_i = GetArray<double>(f, "inv_i", what);
    p.id = GetArray<std::int64_t>(f, "id", what);
    const std::size_t n = p.r.size();
    if (n == 0 || p.x.size() != n || p.v.size() != n || p.w.size() != n || p.f.size() != n ||
        p.t.size() != n || p.f_ext.size() != n || p.m.size() != n || p.inv_m.size() != n ||
        p.inv_i.size() != n || p.id.size() != n) {
      throw InputError(what + ": particle arrays differ in length (damaged file)");
    }
    // Every value the next step reads is finite, every radius and mass positive.
    for (std::size_t i = 0; i < n; ++i) {
      const bool finite = p.x[i].allFinite() && p.v[i].allFinite() && p.w[i].allFinite() &&
                          p.f[i].allFinite() && p.t[i].allFinite() && p.f_ext[i].allFinite() &&
                          std::isfinite(p.inv_m[i]) && std::isfinite(p.inv_i[i]);
      if (!finite || !(p.r[i] > 0 && p.r[i] < 1) || !(p.m[i] > 0 && std::isfinite(p.m[i]))) {
        throw InputError(what + ": particle " + std::to_string(i) +
                         " has a non-finite or non-positive value (damaged file)");
      }
    }
    const std::vector<double> walls = GetArray<double>(f, "walls", what);
    if (walls.size() % 7) throw InputError(what + ": /walls has the wrong size (damaged file)");
    for (std::size_t k = 0; k + 7 <= walls.size(); k += 7) {
      e.walls_.push_back({Vec3(walls[k], walls[k + 1], walls[k + 2]), walls[k + 3],
                          Vec3(walls[k + 4], walls[k + 5], walls[k + 6])});
    }
    for (double v : walls) {
      if (!std::isfinite(v)) throw InputError(what + ": /walls is not finite (damaged file)");
    }
    const std::vector<double> box = GetArray<double>(f, "box", what);
    if (box.size() != 9) throw InputError(what + ": /box has the wrong size");
    e.box_.lo = Vec3(box[0], box[1], box[2]);
    e.box_.hi = Vec3(box[3], box[4], box[5]);
    if (!e.box_.lo.allFinite() || !e.box_.hi.allFinite() ||
        !((e.box_.hi - e.box_.lo).minCoeff() > 0) || (e.box_.hi - e.box_.lo).maxCoeff() > 1e3) {
      throw InputError(what + ": /box is not a finite box of positive size (damaged file)");
    }
    for (std::size_t i = 0; i < n; ++i) {
      for (int a = 0; a < 3; ++a) {
        const double len = e.box_.hi[a] - e.box_.lo[a];
        if (p.x[i][a] < e.box_.lo[a] - len || p.x[i][a] > e.box_.hi[a] + len) {
          throw InputError(what + ": particle " + std::to_string(i) +
                           " lies outside the box (damaged file)");
        }
      }
    }
    e.box_.periodic = {box[6] != 0, box[7] != 0, box[8] != 0};
    e.SetImageLengths();
    e.start_ = GetArray<std::int64_t>(f, "nbr_start", what);
    e.nbr_ = GetArray<std::int64_t>(f, "nbr", what);
    e.hist_t_ = GetVec3(f, "hist_t", what);
    e.hist_r_ = GetVec3(f, "hist_r", what);
    e.wall_hist_t_ = GetVec3(f, "wall_hist_t", what);
    e.wall_hist_r_ = GetVec3(f, "wall_hist_r", what);
    e.x_at_build_ = GetVec3(f, "x_at_build", what);
    if (e.start_.size() != n + 1 || e.hist_t_.size() != e.nbr_.size() ||
        e.hist_r_.size() != e.nbr_.size() || e.x_at_build_.size() != n ||
        e.wall_hist_t_.size() != n * e.walls_.size() ||
        e.wall_hist_r_.size() != n * e.walls_.size()) {
      throw InputError(what + ": neighbour list or history has the wrong size (damaged file)");
    }
    // The list: offsets rising from 0 to its length, each entry another particle.
    bool list_ok =
        e.start_.front() == 0 && e.start_.back() == static_cast<std::int64_t>(e.nbr_.size());
    for (std::size_t i = 0; list_ok && i < n; ++i) list_ok = e.start_[i] <= e.start_[i + 1];
    for (std::int64_t j : e.nbr_) list_ok = list_ok && j >= 0 && j < static_cast<std::int64_t>(n);
    for (const Vec3& h : e.hist_t_) list_ok = list_ok && h.allFinite();
    for (const Vec3& h : e.hist_r_) list_ok = list_ok && h.allFinite();
    for (const Vec3& h : e.wall_hist_t_) list_ok = list_ok && h.allFinite();
    for (const Vec3& h : e.wall_hist_r_) list_ok = list_ok && h.allFinite();
    for (const Vec3& x : e.x_at_build_) list_ok = list_ok && x.allFinite();
    if (!list_ok) throw InputError(what + ": neighbour list or history is damaged");
    const std::vector<double> clock = GetArray<double>(f, "clock", what);
    const std::vector<std::int64_t> counters = GetArray<std::int64_t>(f, "counters", what);
    if (clock.size() != 2 || counters.size() != 2) throw InputError(what + ": damaged clock");
    if (!std::isfinite(clock[0]) || !(clock[1] > 0) || counters[0] < 0 || counters[1] < 0)
      throw InputError(what + ": damaged clock");
    {  // ids: the keys of the contact histories, each below 2³¹ and used once
      std::vector<std::int64_t> ids = p.id;
      std::sort(ids.begin(), ids.end());
      if (ids.front() < 0 || ids.back() >= (std::int64_t{1} << 31) ||
          std::adjacent_find(ids.begin(), ids.end()) != ids.end())
        throw InputError(what + ": particle ids are not distinct non-negative ids (damaged file)");
    }
    e.time_s_ = clock[0];
    e.step_ = counters[0];
    e.rebuilds_ = counters[1];
    if (f.nameExists("list_reach")) list_reach = GetArray<double>(f, "list_reach", what);
    double r_min = p.r[0];
    for (double r : p.r) r_min = std::min(r_min, r);
    e.dt_ = ChooseTimeStep(e.o_, r_min);
    if (e.dt_.dt_s != clock[1]) {
      throw InputError(what + ": written with a time step of " + std::to_string(clock[1]) +
                       " s, the options give " + std::to_string(e.dt_.dt_s) +
                       " s (use the run's config)");
    }
  } catch (const H5::Exception& ex) {
    throw InputError(what + ": " + ex.getDetailMsg() + " (damaged file)");
  }
  e.zeta_ = DampingRatio(e.o_);
  e.k_t_ = e.o_.stiffness_n_m * contact::TangentialStiffnessRatio(e.o_.poisson);
  e.k_r_ = e.o_.rolling_stiffness_ratio * e.k_t_;
  e.search_extra_ = (e.o_.surface_energy_j_m2 > 0 ? e.o_.adhesion_cutoff_m : 0.0) + e.o_.skin_m;
  // A list built for a shorter reach (the run that wrote the file had no adhesion range, or a
  // smaller skin) would miss pairs: rebuild it, keeping the histories.
  if (list_reach.size() != 1 || list_reach[0] != e.search_extra_) {
    e.BuildNeighbors();
  } else {
    e.PrepareSlots();  // the per-slot arrays, refilled by the next step
  }
  e.MarkContactsLive();
  return e;
}

}  // namespace spreadlab::dem
