#pragma once
// Integration, velocity Verlet: the half kicks of velocity and spin, and the drift of the
// positions, over a range of particles (a thread's share). The drift also tracks the two
// largest displacements since the neighbour list was built (the list's rebuild test), and can
// take the previous step's closing half kick with it (one pass over the particles instead of
// two: the same operations in the same order, so the same bits). Frozen particles are skipped.
//
// DriftRange is inline: the force loop calls it for its block once the block's forces are final
// (Engine::Run). Where the CPU has AVX-512, DriftRangeV4 does the same eight particles at a time
// with the same IEEE operations in the same order.

#include <array>
#include <cmath>
#include <cstdint>
#include <vector>

#include "dem/box_image.h"
#include "dem/particles.h"

namespace spreadlab::dem {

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

DriftArrays MakeDriftArrays(Particles& p, std::vector<Vec3>& x_at_build, const std::uint8_t* frozen,
                            const BoxImage& image, double dt);

// Particles [i_lo, i_hi) that move: the last step's closing half kick if kick_first, the half
// kick and the drift of this one, and their displacements since the last rebuild into moved.
// The same operations as Vec3 arithmetic, Wrap and MinimumImage. Everything into locals first,
// and a particle's values all loaded before any store: through the pointers the compiler must
// assume each store may change any array and any of a's fields, and reload after each
// (bench/NOTES.md, "Drift through locals").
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

// DriftRange eight particles at a time (AVX-512) where the CPU has it, else DriftRange itself.
void DriftRangeV4(const DriftArrays& a, std::size_t i_lo, std::size_t i_hi, bool kick_first,
                  Top2& moved);

// The closing half kick of particles [i_lo, i_hi): v += ½ dt F/m, ω += ½ dt T/I.
void HalfKickRange(Particles& p, const std::uint8_t* frozen, double dt, std::size_t i_lo,
                   std::size_t i_hi);

}  // namespace spreadlab::dem
