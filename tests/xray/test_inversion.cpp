#include <catch2/catch.hpp>

#include <cmath>
#include <limits>

#include "xray/beam.h"
#include "xray/forward_model.h"
#include "xray/inversion.h"

using namespace spreadlab;

TEST_CASE("noise-free round trip d -> T -> d within 0.01 um over 0-200 um") {
  const xray::BeamOptions beam = xray::BeamOptions::Default();
  for (const char* mat : {"ti64", "alsi10mg"}) {
    const xray::TransmissionModel model(beam, beam.materials.Get(mat));
    const xray::InversionTable table(model, beam.max_depth_um, beam.table_step_um);
    double worst = 0;
    for (double d = 0.0; d <= 200.0; d += 0.137) {
      worst = std::max(worst, std::abs(table.Depth(-std::log(model.Transmission(d))) - d));
    }
    INFO(mat << " worst error " << worst << " µm");
    CHECK(worst < 0.01);
    CHECK(table.Depth(0.0) == 0.0);
  }
}

TEST_CASE("T slightly above 1 inverts to a small negative depth by extrapolation") {
  const xray::BeamOptions beam = xray::BeamOptions::Default();
  const xray::TransmissionModel model(beam, beam.materials.Get("ti64"));
  const xray::InversionTable table(model, 400, 0.05);
  const double slope0 = 1.0 / model.LogSlope(0.0);
  CHECK(table.Depth(-std::log(1.001)) == Approx(-std::log(1.001) * slope0).epsilon(1e-3));
  CHECK(table.Depth(-std::log(1.001)) < 0);
}

TEST_CASE("each pixel defect is masked and counted") {
  const xray::BeamOptions beam = xray::BeamOptions::Default();
  const xray::TransmissionModel model(beam, beam.materials.Get("ti64"));
  const xray::InversionTable table(model, 400, 0.05);
  xray::CountImages im;
  im.nx = 4;
  im.ny = 2;
  im.n_bare = im.n_layer = 10;
  im.gain_adc_per_photon = 1.0;
  im.dead_threshold_adc = 100.0;
  const double b = 10 * 8000.0;
  const double nan = std::numeric_limits<double>::quiet_NaN();
  im.bare = {b, b, 10 * 50.0, nan, b, b, b, b};
  im.layer = {b * model.Transmission(40), -5.0, b, b, nan, 1.2 * b, 1e-30 * b, b * 1.0005};
  layer::DepthMap map;
  const xray::PixelCounts c = xray::InvertCounts(table, im, {}, map);
  CHECK(map.mask == std::vector<std::uint8_t>{1, 0, 0, 0, 0, 0, 0, 1});
  CHECK(c.t_nonpositive == 1);  // pixel 1
  CHECK(c.dead == 1);           // pixel 2
  CHECK(c.saturated == 2);      // pixels 3 and 4
  CHECK(c.t_above_one == 1);    // pixel 5: T = 1.2, far beyond 5 σ
  CHECK(c.beyond_table == 1);   // pixel 6
  CHECK(c.masked() == 6);
  CHECK(map.depth_um[0] == Approx(40).margin(1e-3));
  CHECK(map.depth_um[7] < 0);  // T = 1.0005 is within 5 σ: small negative depth
  CHECK(std::isnan(map.depth_um[1]));
  // σ from counting statistics: var(T)/T² = 1/L + 1/B in photons at gain 1.
  const double t = model.Transmission(40);
  const double rel = std::sqrt(1.0 / (b * t) + 1.0 / b);
  CHECK(map.sigma_um[0] == Approx(rel / model.LogSlope(40)).epsilon(2e-3));
}

TEST_CASE("the table step bounds the depth step and the interpolation error") {
  const xray::BeamOptions beam = xray::BeamOptions::Default();
  const xray::TransmissionModel model(beam, beam.materials.Get("ti64"));
  const xray::InversionTable coarse(model, 400, 1.0);
  const xray::InversionTable fine(model, 400, 0.01);
  CHECK(fine.size() > 50 * coarse.size());
  double worst = 0;
  for (double d = 0.5; d < 400; d += 1.3) {
    worst = std::max(worst, std::abs(coarse.Depth(-std::log(model.Transmission(d))) - d));
  }
  CHECK(worst < 0.01);  // d(u) is nearly linear: even a 1 µm table is accurate
}

TEST_CASE("a transmission map with NaN, non-positive and too-deep pixels is masked and counted") {
  const xray::BeamOptions beam = xray::BeamOptions::Default();
  const xray::TransmissionModel model(beam, beam.materials.Get("ti64"));
  const xray::InversionTable table(model, 200, 0.05);
  const std::vector<double> t = {1.0,  model.Transmission(100), std::nan(""), 0.0,
                                 -0.5, model.Transmission(300), 1.01};
  std::vector<float> d;
  std::vector<std::uint8_t> mask;
  const xray::PixelCounts c = xray::InvertTransmissionMap(table, t, d, mask);
  CHECK(mask == std::vector<std::uint8_t>{1, 1, 0, 0, 0, 0, 1});
  CHECK(c.not_a_number == 1);
  CHECK(c.t_nonpositive == 2);
  CHECK(c.beyond_table == 1);
  CHECK(d[0] == 0.0f);
  CHECK(d[1] == Approx(100).margin(1e-3));
  CHECK(d[6] < 0);
  CHECK(xray::DescribeMasked(c) == "T<=0 2, NaN/Inf 1, beyond the table 1");
}

TEST_CASE("inversion at the table's ends: zero depth, the table maximum, beyond it, ±inf") {
  const xray::BeamOptions beam = xray::BeamOptions::Default();
  const xray::TransmissionModel model(beam, beam.materials.Get("ti64"));
  const xray::InversionTable table(model, 200, 0.05);
  const double t_max = model.Transmission(200);
  const double inf = std::numeric_limits<double>::infinity();
  const std::vector<double> t = {1.0, t_max, t_max * (1 - 1e-9),
                                 inf, -inf,  std::numeric_limits<double>::denorm_min()};
  std::vector<float> d;
  std::vector<std::uint8_t> mask;
  const xray::PixelCounts c = xray::InvertTransmissionMap(table, t, d, mask);
  CHECK(mask == std::vector<std::uint8_t>{1, 1, 0, 0, 0, 0});
  CHECK(d[0] == 0.0f);                      // a depth map of zeros
  CHECK(d[1] == Approx(200).margin(0.01));  // the table maximum, still inside
  CHECK(c.beyond_table == 2);               // just past the end, and T = 4.9e-324
  CHECK(c.not_a_number == 1);               // +inf is no transmission
  CHECK(c.t_nonpositive == 1);              // −inf
  for (float v : d) CHECK((std::isnan(v) || std::isfinite(v)));
  // The table's own lookups at and past its ends stay finite and clamp to the last cell's line.
  double depth = 0, slope = 0;
  table.Lookup(table.u_max(), depth, slope);
  CHECK(depth == Approx(200).margin(0.01));
  CHECK(std::isfinite(slope));
  table.Lookup(2 * table.u_max(), depth, slope);
  CHECK(depth > 200);
  CHECK(std::isfinite(depth));
}
