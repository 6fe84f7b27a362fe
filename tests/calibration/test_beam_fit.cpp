// Beam-path calibration from reference foils: foil transmissions synthesised through a hidden
// path (plate 2.1 mm, 49 kV, escape fraction 0.6 — not the defaults) with stated noise and
// thickness tolerance; the fitted path must give the depths of 10–100 µm Ti-6Al-4V, warn when
// one material at one voltage cannot separate the parameters, and separate them when a second
// material and a second voltage are imaged.

#include <cmath>

#include <catch2/catch.hpp>

#include "calibration/beam_fit.h"
#include "calibration/distributions.h"
#include "layer/error.h"
#include "xray/forward_model.h"

using namespace spreadlab;
using namespace spreadlab::calibration;

namespace {

xray::BeamOptions Hidden() {
  xray::BeamOptions b = xray::BeamOptions::Default();
  xray::ParameterRef(b, xray::BeamParameter::kPlateThickness) = 2100.0;
  b.spectrum.kv = 49.0;
  b.detector.escape_fraction = 0.6;
  return b;
}

struct FoilSpec {
  std::string material;
  double nominal_um;
  double kv;  // NaN: the nominal setting (50 kV)
};

// Mean foil transmissions through `hidden` for true thicknesses nominal + tolerance·z, with
// Gaussian noise σ_T: what the mean over a foil's region of an image gives.
std::vector<FoilMeasurement> Foils(const std::vector<FoilSpec>& specs, double tolerance_um,
                                   double sigma_t, std::uint64_t seed) {
  const xray::BeamOptions hidden = Hidden();
  std::vector<FoilMeasurement> out;
  for (std::size_t i = 0; i < specs.size(); ++i) {
    xray::BeamOptions b = hidden;
    if (std::isfinite(specs[i].kv)) b.spectrum.kv = specs[i].kv - 1.0;  // the same 1 kV offset
    const xray::TransmissionModel m(b, b.materials.Get(specs[i].material));
    const double t_true = specs[i].nominal_um + tolerance_um * CounterNormal(seed, 1, i);
    FoilMeasurement f;
    f.material = specs[i].material;
    f.nominal_um = specs[i].nominal_um;
    f.tolerance_um = tolerance_um;
    f.transmission = m.Transmission(t_true) + sigma_t * CounterNormal(seed, 2, i);
    f.sigma = sigma_t;
    f.kv_setting = specs[i].kv;
    out.push_back(f);
  }
  return out;
}

const std::vector<FoilSpec> kTi = {
    {"ti64", 10, NAN}, {"ti64", 25, NAN}, {"ti64", 50, NAN}, {"ti64", 100, NAN}};

double TrueT(double d) {
  const xray::BeamOptions h = Hidden();
  return xray::TransmissionModel(h, h.materials.Get("ti64")).Transmission(d);
}

}  // namespace

TEST_CASE("four Ti-6Al-4V foils: depths right to 0.3 µm, the parameters flagged unidentifiable",
          "[calibration][beam]") {
  const std::vector<FoilMeasurement> foils = Foils(kTi, 0.1, 1e-4, 7);
  const BeamFitResult fit = FitBeam(xray::BeamOptions::Default(), foils);
  INFO("singular values " << fit.singular_values[0] << " " << fit.singular_values[1] << " "
                          << fit.singular_values[2]);
  // Near rank one: the smallest singular value is far below the largest, and the fit says so.
  CHECK(fit.singular_values.back() / fit.singular_values.front() < 0.01);
  CHECK(fit.singular_values.back() < 1.0);
  REQUIRE_FALSE(fit.warnings.empty());
  CHECK_THAT(fit.warnings.front(), Catch::Contains("cannot separate"));
  double worst_default = 0.0;
  for (double d : {10.0, 25.0, 50.0, 100.0}) {
    const double t = TrueT(d);
    const double fitted = DepthFromTransmission(fit.beam, "ti64", t);
    const double naive = DepthFromTransmission(xray::BeamOptions::Default(), "ti64", t);
    INFO("d = " << d << " µm: fitted " << fitted << ", default path " << naive);
    CHECK(std::abs(fitted - d) < 0.3);
    worst_default = std::max(worst_default, std::abs(naive - d));
  }
  CHECK(worst_default > 1.0);  // the defaults are off by more than a micrometre
}

TEST_CASE("a second material and a second voltage separate plate, voltage and escape fraction",
          "[calibration][beam]") {
  std::vector<FoilSpec> specs = kTi;
  for (double kv : {40.0}) {
    for (double d : {10.0, 25.0, 50.0, 100.0}) specs.push_back({"ti64", d, kv});
  }
  for (double d : {200.0, 500.0, 1000.0}) specs.push_back({"al6061", d, NAN});
  const std::vector<FoilMeasurement> foils = Foils(specs, 0.1, 1e-4, 8);
  const BeamFitResult fit = FitBeam(xray::BeamOptions::Default(), foils);
  const double truth[] = {2100.0, 49.0, 0.6};
  INFO("values " << fit.value.transpose() << " ± " << fit.sigma.transpose());
  INFO("singular values " << fit.singular_values[0] << " " << fit.singular_values[1] << " "
                          << fit.singular_values[2]);
  int determined = 0;
  for (int j = 0; j < 3; ++j) {
    determined += fit.determined[static_cast<std::size_t>(j)];
    if (fit.determined[static_cast<std::size_t>(j)]) {
      CHECK(std::abs(fit.value(j) - truth[j]) < 3.5 * fit.sigma(j));
    }
  }
  CHECK(determined >= 2);
  CHECK(fit.warnings.empty());  // every direction known better than its prior
  // Better conditioned than one material at one voltage.
  const BeamFitResult one = FitBeam(xray::BeamOptions::Default(), Foils(kTi, 0.1, 1e-4, 8));
  CHECK(fit.singular_values.back() / fit.singular_values.front() >
        3.0 * one.singular_values.back() / one.singular_values.front());
  for (double d : {10.0, 50.0, 100.0}) {
    CHECK(std::abs(DepthFromTransmission(fit.beam, "ti64", TrueT(d)) - d) < 0.3);
  }
}

TEST_CASE("beam fit: bad foils are refused with the foil named", "[calibration][beam]") {
  std::vector<FoilMeasurement> foils = Foils(kTi, 0.1, 1e-4, 9);
  foils[2].sigma = 0.0;
  CHECK_THROWS_WITH(FitBeam(xray::BeamOptions::Default(), foils), Catch::Contains("foil 3"));
  foils[2].sigma = 1e-4;
  foils[1].material = "unobtainium";
  CHECK_THROWS_AS(FitBeam(xray::BeamOptions::Default(), foils), InputError);
  CHECK_THROWS_AS(FitBeam(xray::BeamOptions::Default(), {}), InputError);
}

TEST_CASE("pull test: over repeated noisy foil sets the depth error is within its stated σ",
          "[calibration][beam][slow]") {
  const std::vector<xray::BeamParameter> params = BeamFitOptions{}.parameters;
  int inside3 = 0, n = 0, within03 = 0;
  double sum_pull2 = 0.0;
  for (std::uint64_t rep = 0; rep < 200; ++rep) {
    const BeamFitResult fit =
        FitBeam(xray::BeamOptions::Default(), Foils(kTi, 0.1, 1e-4, 1000 + rep));
    for (double d : {10.0, 50.0, 100.0}) {
      const double t = TrueT(d);
      const double err = DepthFromTransmission(fit.beam, "ti64", t) - d;
      const double sigma = DepthSigma(fit, params, "ti64", t);
      const double pull = err / sigma;
      inside3 += std::abs(pull) < 3.0;
      within03 += std::abs(err) < 0.3;
      sum_pull2 += pull * pull;
      ++n;
    }
  }
  const double rms = std::sqrt(sum_pull2 / n);
  INFO("|pull| < 3: " << inside3 << "/" << n << ", RMS pull " << rms
                      << ", |error| < 0.3 µm: " << within03);
  CHECK(inside3 >= 0.97 * n);
  CHECK(rms > 0.6);
  CHECK(rms < 1.5);
  CHECK(within03 >= 0.95 * n);
}
