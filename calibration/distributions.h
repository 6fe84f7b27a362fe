#pragma once
// The few distribution functions calibration needs: Student's t (for intervals whose variance is
// estimated with finite degrees of freedom; its square is the Δχ² threshold, the χ²₁ quantile
// as ν → ∞), and a counter-based standard normal deviate for the analytic simulators.

#include <cstdint>

namespace spreadlab::calibration {

// Regularised incomplete beta I_x(a, b), a, b > 0, 0 ≤ x ≤ 1 (continued fraction).
double IncompleteBeta(double a, double b, double x);
// P(T ≤ t) for Student's t with ν > 0 degrees of freedom (ν = ∞ → standard normal).
double StudentTCdf(double t, double nu);
// The t with P(|T| ≤ t) = level, 0 < level < 1 (bisection on the CDF).
double StudentTTwoSided(double level, double nu);
// Threshold on Δχ² for a one-parameter interval of `level` when the variance has ν degrees of
// freedom: t²_ν (the F(1, ν) quantile), which tends to the χ²₁ quantile as ν → ∞.
double DeltaChi2Threshold(double level, double nu);
// A standard normal deviate of (seed, stream, index) by Box–Muller; reproducible.
double CounterNormal(std::uint64_t seed, std::uint64_t stream, std::uint64_t index);

}  // namespace spreadlab::calibration
