#include "calibration/distributions.h"

#include <cmath>
#include <limits>

#include "layer/counter_rng.h"

namespace spreadlab::calibration {

namespace {

// Continued fraction of the incomplete beta (modified Lentz).
double BetaFraction(double a, double b, double x) {
  constexpr double kTiny = 1e-300;
  const double qab = a + b, qap = a + 1.0, qam = a - 1.0;
  double c = 1.0, d = 1.0 - qab * x / qap;
  if (std::abs(d) < kTiny) d = kTiny;
  d = 1.0 / d;
  double h = d;
  for (int m = 1; m <= 500; ++m) {
    const double m2 = 2.0 * m;
    double aa = m * (b - m) * x / ((qam + m2) * (a + m2));
    d = 1.0 + aa * d;
    if (std::abs(d) < kTiny) d = kTiny;
    c = 1.0 + aa / c;
    if (std::abs(c) < kTiny) c = kTiny;
    d = 1.0 / d;
    h *= d * c;
    aa = -(a + m) * (qab + m) * x / ((a + m2) * (qap + m2));
    d = 1.0 + aa * d;
    if (std::abs(d) < kTiny) d = kTiny;
    c = 1.0 + aa / c;
    if (std::abs(c) < kTiny) c = kTiny;
    d = 1.0 / d;
    const double del = d * c;
    h *= del;
    if (std::abs(del - 1.0) < 1e-15) break;
  }
  return h;
}

}  // namespace

double IncompleteBeta(double a, double b, double x) {
  if (x <= 0.0) return 0.0;
  if (x >= 1.0) return 1.0;
  const double ln_front =
      std::lgamma(a + b) - std::lgamma(a) - std::lgamma(b) + a * std::log(x) + b * std::log1p(-x);
  const double front = std::exp(ln_front);
  if (x < (a + 1.0) / (a + b + 2.0)) return front * BetaFraction(a, b, x) / a;
  return 1.0 - front * BetaFraction(b, a, 1.0 - x) / b;
}

double StudentTCdf(double t, double nu) {
  if (!std::isfinite(nu) || nu > 1e7) return 0.5 * std::erfc(-t / std::sqrt(2.0));
  const double x = nu / (nu + t * t);
  const double tail = 0.5 * IncompleteBeta(0.5 * nu, 0.5, x);  // P(T > |t|)
  return t >= 0 ? 1.0 - tail : tail;
}

double StudentTTwoSided(double level, double nu) {
  const double target = 0.5 * (1.0 + level);
  double lo = 0.0, hi = 1.0;
  while (StudentTCdf(hi, nu) < target && hi < 1e12) hi *= 2.0;
  for (int i = 0; i < 200 && hi - lo > 1e-12 * hi; ++i) {
    const double mid = 0.5 * (lo + hi);
    (StudentTCdf(mid, nu) < target ? lo : hi) = mid;
  }
  return 0.5 * (lo + hi);
}

double DeltaChi2Threshold(double level, double nu) {
  const double t = StudentTTwoSided(level, nu);
  return t * t;
}

double CounterNormal(std::uint64_t seed, std::uint64_t stream, std::uint64_t index) {
  const double u1 = CounterUniform01(seed, stream, 2 * index);
  const double u2 = CounterUniform01(seed, stream, 2 * index + 1);
  return std::sqrt(-2.0 * std::log(u1)) * std::cos(2.0 * 3.14159265358979323846 * u2);
}

}  // namespace spreadlab::calibration
