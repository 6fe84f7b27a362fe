// The depth trend along the spreading direction (layer/trend.h): an exact ramp's slope, the
// standard error against the scatter of the slope over many noisy maps, the thirds, the mask.

#include <catch2/catch.hpp>

#include <cmath>
#include <random>
#include <vector>

#include "layer/trend.h"

using namespace spreadlab;

namespace {

layer::DepthMap Map(int nx, int ny, double pixel_um) {
  layer::DepthMap m;
  m.pixel_um = pixel_um;
  m.Resize(nx, ny, false);
  return m;
}

}  // namespace

TEST_CASE("depth trend: a ramp's slope exactly, with no scatter about it") {
  layer::DepthMap m = Map(120, 10, 25.0);
  for (int y = 0; y < m.ny; ++y)
    for (int x = 0; x < m.nx; ++x)
      m.depth_um[static_cast<std::size_t>(y * m.nx + x)] =
          static_cast<float>(40.0 - 2.0 * 1e-3 * 25.0 * (x + 0.5));  // −2 µm per mm
  const layer::DepthTrend t = layer::ComputeDepthTrend(m, 125.0);
  CHECK(t.lines_per_block == 5);
  CHECK(t.blocks == 24);
  CHECK(t.slope_um_per_mm == Approx(-2.0).epsilon(1e-5));
  CHECK(t.slope_se_um_per_mm < 1e-4);
  // Thirds of 3 mm: means at 0.5 mm and 2.5 mm.
  CHECK(t.first_third_um == Approx(39.0).epsilon(1e-5));
  CHECK(t.last_third_um == Approx(35.0).epsilon(1e-5));
}

TEST_CASE("depth trend: the standard error is the scatter of the slope over noisy maps") {
  std::mt19937_64 rng(7);
  std::normal_distribution<double> noise(0.0, 5.0);
  const int maps = 400;
  double sum = 0, sum2 = 0, se = 0;
  int beyond_2se = 0;
  for (int k = 0; k < maps; ++k) {
    layer::DepthMap m = Map(120, 20, 25.0);
    for (float& d : m.depth_um) d = static_cast<float>(35.0 + noise(rng));
    const layer::DepthTrend t = layer::ComputeDepthTrend(m, 125.0);
    sum += t.slope_um_per_mm;
    sum2 += t.slope_um_per_mm * t.slope_um_per_mm;
    se += t.slope_se_um_per_mm;
    beyond_2se += std::abs(t.slope_um_per_mm) > 2 * t.slope_se_um_per_mm;
  }
  const double mean = sum / maps, sd = std::sqrt(sum2 / maps - mean * mean);
  INFO("slope sd " << sd << " µm/mm, mean SE " << se / maps << ", beyond 2 SE " << beyond_2se);
  // The closed form for independent pixels: σ / √(pixels per block) / √Σ(x_b − x̄)².
  double sxx = 0;
  for (int b = 0; b < 24; ++b) {
    const double dx = 0.125 * (b + 0.5) - 1.5;
    sxx += dx * dx;
  }
  const double closed = 5.0 / std::sqrt(5.0 * 20.0) / std::sqrt(sxx);
  CHECK(sd == Approx(closed).epsilon(0.1));
  CHECK(se / maps == Approx(closed).epsilon(0.1));
  // t with 22 degrees of freedom: P(|t| > 2) = 5.8 %.
  CHECK(beyond_2se > maps * 0.02);
  CHECK(beyond_2se < maps * 0.11);
}

TEST_CASE("depth trend: masked pixels are left out, along y as along x") {
  layer::DepthMap m = Map(10, 60, 25.0);
  m.spreading_axis = layer::SpreadingAxis::kY;
  for (int y = 0; y < m.ny; ++y)
    for (int x = 0; x < m.nx; ++x) {
      const std::size_t i = static_cast<std::size_t>(y * m.nx + x);
      m.depth_um[i] = static_cast<float>(20.0 + 1e-3 * 25.0 * (y + 0.5));  // +1 µm per mm
      if (x == 3) {  // a dead column: a huge value, masked
        m.depth_um[i] = std::nanf("");
        m.mask[i] = 0;
      }
    }
  const layer::DepthTrend t = layer::ComputeDepthTrend(m, 50.0);
  CHECK(t.blocks == 30);
  CHECK(t.slope_um_per_mm == Approx(1.0).epsilon(1e-4));
}
