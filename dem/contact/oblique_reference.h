#pragma once
// A reference solution for tests and benchmarks, not used by the engine.
//
#include <cmath>
#include <numbers>

#include "dem/contact/normal.h"

namespace spreadlab::dem::contact {

// A converged ODE solve of one oblique impact with a fixed normal (the same contact model:
// clipped normal spring-dashpot; tangential spring without dashpot, capped at μ F_N with F_N the
// whole normal force, dashpot included; no rolling). Relative motion only: the overlap δ with
// m_eff δ̈ = −F_N, the slip velocity u of the contact point with u̇ = 3.5 F_T / m_eff (3.5 =
// 1 + m r²/I for a solid sphere, for a sphere on a plate and for two equal spheres alike), the
// spring ξ̇ = u with F_T = −k_T ξ projected onto |F_T| ≤ μ F_N after each step. Classical RK4
// for the smooth part; `steps` per contact time.
struct Oblique {
  double normal_restitution = 0;  // −δ̇ after / δ̇ before
  double slip_ratio = 0;  // u after / u before (−β, the tangential restitution's negative)
};

inline Oblique ObliqueImpactOde(double angle_rad, double speed, double m_eff, double k_n,
                                double d_n, double k_t, double mu, int steps) {
  const double vn = speed * std::cos(angle_rad), u0 = speed * std::sin(angle_rad);
  const double h = std::numbers::pi * std::sqrt(m_eff / k_n) / steps;
  double delta = 0, rate = vn, u = u0, xi = 0;
  auto normal = [&](double dl, double rt) { return NormalForce(dl, rt, k_n, d_n); };
  auto tangential = [&](double x, double fn) {
    const double ft = -k_t * x, cap = mu * fn;
    return std::abs(ft) > cap ? std::copysign(cap, ft) : ft;
  };
  for (int s = 0; s < 100 * steps; ++s) {
    // State (δ, δ̇, u, ξ); derivatives (δ̇, −F_N/m, 3.5 F_T/m, u).
    auto deriv = [&](double dl, double rt, double uu, double x, double out[4]) {
      const double fn = normal(dl, rt);
      out[0] = rt;
      out[1] = -fn / m_eff;
      out[2] = 3.5 * tangential(x, fn) / m_eff;
      out[3] = uu;
    };
    double k1[4], k2[4], k3[4], k4[4];
    deriv(delta, rate, u, xi, k1);
    deriv(delta + 0.5 * h * k1[0], rate + 0.5 * h * k1[1], u + 0.5 * h * k1[2],
          xi + 0.5 * h * k1[3], k2);
    deriv(delta + 0.5 * h * k2[0], rate + 0.5 * h * k2[1], u + 0.5 * h * k2[2],
          xi + 0.5 * h * k2[3], k3);
    deriv(delta + h * k3[0], rate + h * k3[1], u + h * k3[2], xi + h * k3[3], k4);
    delta += h / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0]);
    rate += h / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1]);
    u += h / 6 * (k1[2] + 2 * k2[2] + 2 * k3[2] + k4[2]);
    xi += h / 6 * (k1[3] + 2 * k2[3] + 2 * k3[3] + k4[3]);
    // The Coulomb limit: the spring holds at most the cap (history reset on slip).
    const double cap = mu * normal(delta, rate);
    if (std::abs(k_t * xi) > cap) xi = std::copysign(cap / k_t, xi);
    if (delta < 0) break;
  }
  return {-rate / vn, u / u0};
}

}  // namespace spreadlab::dem::contact
