#pragma once
// The whole contact law (DESIGN.md, "DEM") evaluated for a batch of contacts at once, stored as
// structure-of-arrays so that the compiler can run several contacts per instruction. The same
// law as the stateless parts in normal.h, tangential.h and adhesion.h (each tested on its own),
// written per component and without branches (selects instead), and checked against them
// contact by contact in tests/dem/test_contact.cpp. SI units.
//
// A contact is given by the vector d from i to j (|d| the distance between the centres; n =
// d/|d|), its gap |d| − (r_i + r_j) + g_add (negative = overlap; a wall passes d = its inward
// normal reversed, |d|² = 1, r_i + r_j = 1 and the gap as g_add, exactly), the radii (r_j = 0 for a
// wall), the reduced radius and √(reduced mass), the relative velocity v_i − v_j, both angular
// velocities and its two histories (updated in place). It yields the force on i and the torques on
// i and j. Out of touch, both histories are cleared and only adhesion acts.

#include <cmath>
#include <cstddef>

namespace spreadlab::dem::contact {

// The run's constants of the law.
struct BatchLaw {
  double k_n, k_t, k_r, dt;
  double damp_n, damp_t, damp_r;  // 2ζ√k of each dashpot (times √m_eff per contact)
  double friction, rolling_friction;
  double pull_off_per_r, join_gap, hamaker_over_6, cutoff;  // 4πγ, g₀, A/6, range
};

// 64-byte aligned, with every array a multiple of 64 bytes long, so that no vector load or
// store of the kernel straddles two cache lines.
template <int kCapacity>
struct alignas(64) ContactBatch {
  static_assert(kCapacity % 8 == 0, "whole cache lines per array");
  static constexpr int kSize = kCapacity;
  // In.
  double dx[kCapacity], dy[kCapacity], dz[kCapacity], dist2[kCapacity];
  double rsum[kCapacity], gap_add[kCapacity];
  double ri[kCapacity], rj[kCapacity], reff[kCapacity], sqm[kCapacity];
  double vx[kCapacity], vy[kCapacity], vz[kCapacity];  // v_i − v_j
  double wix[kCapacity], wiy[kCapacity], wiz[kCapacity];
  double wjx[kCapacity], wjy[kCapacity], wjz[kCapacity];
  // In and out.
  double htx[kCapacity], hty[kCapacity], htz[kCapacity];
  double hrx[kCapacity], hry[kCapacity], hrz[kCapacity];
  // Out.
  double fx[kCapacity], fy[kCapacity], fz[kCapacity];
  double tix[kCapacity], tiy[kCapacity], tiz[kCapacity];
  double tjx[kCapacity], tjy[kCapacity], tjz[kCapacity];
  double touching[kCapacity];  // 1 or 0
  int count = 0;
};

namespace batch_detail {

// Rotates the history (x, y, z) into the plane normal to n keeping its length, adds v·dt, and
// returns the capped spring-dashpot force (F_x, F_y, F_z); the history is reset to the Coulomb
// limit on slip. As CappedSpringDashpot in tangential.h.
[[gnu::always_inline]] inline void Capped(double& hx, double& hy, double& hz, double nx, double ny,
                                          double nz, double vx, double vy, double vz, double dt,
                                          double k, double d, double cap, double& fx, double& fy,
                                          double& fz) {
  const double len2 = hx * hx + hy * hy + hz * hz;
  const double along = hx * nx + hy * ny + hz * nz;
  double px = hx - along * nx, py = hy - along * ny, pz = hz - along * nz;
  const double proj2 = px * px + py * py + pz * pz;
  // The rescale 1/√(1 − x), x = along²/|h|²: the series below 1e-6 (error < 4e-19), else exact.
  const double x = along * along / (len2 > 0 ? len2 : 1.0);
  const double series = 1.0 + x * (0.5 + 0.375 * x);
  const double exact = proj2 > 0 ? std::sqrt(len2 / (proj2 > 0 ? proj2 : 1.0)) : 1.0;
  const double scale = x < 1e-6 ? series : exact;
  px = px * scale + vx * dt;
  py = py * scale + vy * dt;
  pz = pz * scale + vz * dt;
  fx = -k * px - d * vx;
  fy = -k * py - d * vy;
  fz = -k * pz - d * vz;
  const double f2 = fx * fx + fy * fy + fz * fz;
  const bool slip = f2 > cap * cap;
  const double shrink = slip ? cap / std::sqrt(slip ? f2 : 1.0) : 1.0;
  fx *= shrink;
  fy *= shrink;
  fz *= shrink;
  const double inv_k = k > 0 ? -1.0 / (k > 0 ? k : 1.0) : 0.0;
  hx = slip ? fx * inv_k : px;
  hy = slip ? fy * inv_k : py;
  hz = slip ? fz * inv_k : pz;
}

}  // namespace batch_detail

template <bool kAdhesion, bool kRolling, int kCapacity>
[[gnu::always_inline]] inline void EvaluateBatch(const BatchLaw& law_in,
                                                 ContactBatch<kCapacity>& b) {
  using batch_detail::Capped;
  // Local copies: the compiler then knows that no store into the batch changes them.
  const BatchLaw law = law_in;
  const int count = b.count;
  for (int l = 0; l < count; ++l) {
    const double dist = std::sqrt(b.dist2[l]);
    const double inv = dist > 0 ? 1.0 / (dist > 0 ? dist : 1.0) : 0.0;
    // Coincident centres: an arbitrary but fixed normal.
    const double nx = dist > 0 ? b.dx[l] * inv : 0.0, ny = dist > 0 ? b.dy[l] * inv : 0.0,
                 nz = dist > 0 ? b.dz[l] * inv : 1.0;
    const double gap = (dist - b.rsum[l]) + b.gap_add[l];
    const bool touch = gap < 0;
    double adhesion = 0;
    if constexpr (kAdhesion) {
      const double g = gap > law.join_gap ? gap : law.join_gap;  // the tail's gap, kept ≥ g₀
      const double tail = law.hamaker_over_6 * b.reff[l] / (g * g);
      adhesion =
          gap > law.cutoff ? 0.0 : (gap <= law.join_gap ? law.pull_off_per_r * b.reff[l] : tail);
    }
    // Normal: k δ + d δ̇, clipped at zero (δ̇ = (v_i − v_j)·n while approaching).
    const double overlap = touch ? -gap : 0.0;
    const double rate = b.vx[l] * nx + b.vy[l] * ny + b.vz[l] * nz;
    const double fn_raw = law.k_n * overlap + law.damp_n * b.sqm[l] * rate;
    const double fn = (touch & (fn_raw > 0)) ? fn_raw : 0.0;
    // Tangential velocity of the contact point: v_rel − (v_rel·n) n with
    // v_rel = v_i − v_j + (r_i ω_i + r_j ω_j) × n.
    const double ax = b.ri[l] * b.wix[l] + b.rj[l] * b.wjx[l];
    const double ay = b.ri[l] * b.wiy[l] + b.rj[l] * b.wjy[l];
    const double az = b.ri[l] * b.wiz[l] + b.rj[l] * b.wjz[l];
    const double ux = b.vx[l] + (ay * nz - az * ny);
    const double uy = b.vy[l] + (az * nx - ax * nz);
    const double uz = b.vz[l] + (ax * ny - ay * nx);
    const double un = ux * nx + uy * ny + uz * nz;
    double ftx, fty, ftz;
    double htx = b.htx[l], hty = b.hty[l], htz = b.htz[l];
    Capped(htx, hty, htz, nx, ny, nz, ux - un * nx, uy - un * ny, uz - un * nz, law.dt, law.k_t,
           law.damp_t * b.sqm[l], law.friction * fn, ftx, fty, ftz);
    const double lx = ny * ftz - nz * fty, ly = nz * ftx - nx * ftz, lz = nx * fty - ny * ftx;
    double tix = b.ri[l] * lx, tiy = b.ri[l] * ly, tiz = b.ri[l] * lz;
    double tjx = b.rj[l] * lx, tjy = b.rj[l] * ly, tjz = b.rj[l] * lz;
    if constexpr (kRolling) {
      // Rolling: v_r = r_eff (ω_i − ω_j) × n; torque r_eff n × F_r on i, its opposite on j.
      const double re = b.reff[l];
      const double dx = b.wix[l] - b.wjx[l], dy = b.wiy[l] - b.wjy[l], dz = b.wiz[l] - b.wjz[l];
      const double rvx = re * (dy * nz - dz * ny), rvy = re * (dz * nx - dx * nz),
                   rvz = re * (dx * ny - dy * nx);
      double hrx = b.hrx[l], hry = b.hry[l], hrz = b.hrz[l], frx, fry, frz;
      Capped(hrx, hry, hrz, nx, ny, nz, rvx, rvy, rvz, law.dt, law.k_r, law.damp_r * b.sqm[l],
             law.rolling_friction * fn, frx, fry, frz);
      const double trx = re * (ny * frz - nz * fry), try_ = re * (nz * frx - nx * frz),
                   trz = re * (nx * fry - ny * frx);
      tix += trx;
      tiy += try_;
      tiz += trz;
      tjx -= trx;
      tjy -= try_;
      tjz -= trz;
      b.hrx[l] = touch ? hrx : 0.0;
      b.hry[l] = touch ? hry : 0.0;
      b.hrz[l] = touch ? hrz : 0.0;
    }
    b.htx[l] = touch ? htx : 0.0;
    b.hty[l] = touch ? hty : 0.0;
    b.htz[l] = touch ? htz : 0.0;
    const double fa = adhesion - fn;  // along n: adhesion pulls i towards j, contact pushes away
    b.fx[l] = fa * nx + (touch ? ftx : 0.0);
    b.fy[l] = fa * ny + (touch ? fty : 0.0);
    b.fz[l] = fa * nz + (touch ? ftz : 0.0);
    b.tix[l] = touch ? tix : 0.0;
    b.tiy[l] = touch ? tiy : 0.0;
    b.tiz[l] = touch ? tiz : 0.0;
    b.tjx[l] = touch ? tjx : 0.0;
    b.tjy[l] = touch ? tjy : 0.0;
    b.tjz[l] = touch ? tjz : 0.0;
    b.touching[l] = touch ? 1.0 : 0.0;
  }
}

// The batch the engine uses, and the instruction set its kernel runs with: the widest the
// processor has (x86-64-v4: AVX-512, v3: AVX2, base: SSE2); all give identical results.
using Batch = ContactBatch<64>;
enum class BatchIsa { kBase, kV3, kV4 };
bool BatchIsaAvailable(BatchIsa isa);
BatchIsa BestBatchIsa();
const char* BatchIsaName(BatchIsa isa);
void Evaluate(BatchIsa isa, bool adhesion, bool rolling, const BatchLaw& law, Batch& b);

}  // namespace spreadlab::dem::contact
