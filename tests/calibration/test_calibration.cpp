// Calibration against analytic simulators: distributions, response models, the loop's
// intervals (coverage over repetitions), bounds in flat regions, joint conditions, targets from
// measured maps and the PSF blur.

#include <cmath>
#include <numeric>

#include <catch2/catch.hpp>

#include "calibration/analytic.h"
#include "calibration/calibrate.h"
#include "calibration/compare.h"
#include "calibration/distributions.h"
#include "calibration/response.h"
#include "layer/counter_rng.h"
#include "layer/error.h"
#include "layer/moments.h"

using namespace spreadlab;
using namespace spreadlab::calibration;

TEST_CASE("Student's t quantiles match published tables", "[calibration]") {
  // Two-sided 95 % points of t: ν = 1, 2, 5, 10, 30 (any statistics table).
  CHECK(StudentTTwoSided(0.95, 1) == Approx(12.706).epsilon(1e-4));
  CHECK(StudentTTwoSided(0.95, 2) == Approx(4.303).epsilon(1e-4));
  CHECK(StudentTTwoSided(0.95, 5) == Approx(2.5706).epsilon(1e-4));
  CHECK(StudentTTwoSided(0.95, 10) == Approx(2.228).epsilon(1e-4));
  CHECK(StudentTTwoSided(0.99, 30) == Approx(2.750).epsilon(1e-4));
  // ν → ∞: the χ²₁ quantiles 1.000 (68.27 %), 3.841 (95 %), 6.635 (99 %).
  CHECK(DeltaChi2Threshold(0.6827, INFINITY) == Approx(1.0).epsilon(1e-3));
  CHECK(DeltaChi2Threshold(0.95, INFINITY) == Approx(3.841).epsilon(1e-3));
  CHECK(DeltaChi2Threshold(0.99, 1e9) == Approx(6.635).epsilon(1e-3));
}

TEST_CASE("counter normal deviates have mean 0 and variance 1", "[calibration]") {
  double s = 0, s2 = 0;
  const int n = 200000;
  for (int i = 0; i < n; ++i) {
    const double z = CounterNormal(5, 3, static_cast<std::uint64_t>(i));
    s += z;
    s2 += z * z;
  }
  CHECK(std::abs(s / n) < 5.0 / std::sqrt(n));
  CHECK(s2 / n == Approx(1.0).margin(0.01));
}

namespace {

std::vector<Run> LinearRuns(double a, double b, double sd, int points, int seeds, std::uint64_t key,
                            double rho = 0.0) {
  std::vector<Run> r;
  for (int s = 1; s <= seeds; ++s) {
    const double common = CounterNormal(key, 99, static_cast<std::uint64_t>(s));
    for (int i = 0; i < points; ++i) {
      const double u = -3.9 + 4.15 * i / (points - 1);
      const double own =
          CounterNormal(key, static_cast<std::uint64_t>(s), static_cast<std::uint64_t>(i));
      r.push_back({u, static_cast<std::uint64_t>(s),
                   a + b * u + sd * (std::sqrt(rho) * common + std::sqrt(1 - rho) * own)});
    }
  }
  return r;
}

}  // namespace

TEST_CASE("polynomial fit: exact on a line, and its variance is the GLS one", "[calibration]") {
  std::vector<Run> runs;
  for (int i = 0; i < 5; ++i) runs.push_back({-2.0 + i, 1, 3.0 + 0.5 * (-2.0 + i)});
  const auto m = FitPolynomial(runs, KnownNoise(0.1), 1);
  const Prediction p = m->Predict(0.7);
  CHECK(p.mean == Approx(3.35).epsilon(1e-12));
  CHECK(p.slope == Approx(0.5).epsilon(1e-12));
  // Var of the fitted line at u with σ = 0.1 and u = −2…2: σ²(1/n + (u − ū)²/Σ(u − ū)²).
  CHECK(p.variance == Approx(0.01 * (1.0 / 5 + 0.49 / 10)).epsilon(1e-10));
  // A fantasy run at u = 0.7 lowers the variance there and leaves the mean.
  const auto f = m->WithFantasy(0.7, {2});
  CHECK(f->Predict(0.7).mean == Approx(p.mean));
  CHECK(f->Predict(0.7).variance < p.variance);
}

TEST_CASE("runs sharing a seed: the curve's level keeps the seed's share of the noise",
          "[calibration]") {
  // All points run with one seed and ρ = 0.6: the level of the curve is uncertain by ρσ²
  // however many points there are.
  std::vector<Run> runs;
  for (int i = 0; i < 40; ++i) runs.push_back({-2.0 + 0.1 * i, 1, 1.0});
  const auto m = FitPolynomial(runs, KnownNoise(1.0, 0.6), 1);
  CHECK(m->Predict(0.0).variance > 0.6 * 0.99);
  CHECK(m->Predict(0.0).variance < 0.6 + 0.4 * 2.0 / 40);
}

TEST_CASE("noise from replicates: σ², its trend in γ and the seeds' correlation", "[calibration]") {
  SECTION("constant σ, independent seeds") {
    const std::vector<Run> runs = LinearRuns(10.0, 2.0, 0.5, 7, 20, 11);
    const NoiseModel n = NoiseFromReplicates(runs, 0.5);
    CHECK(std::sqrt(n.Variance(-1.8)) == Approx(0.5).epsilon(0.13));  // 140 runs: ±6 % (1σ)
    CHECK(n.seed_correlation < 0.1);
    CHECK_FALSE(n.correlation_assumed);
    CHECK(n.dof == Approx(7 * 19).margin(1));
  }
  SECTION("seeds correlated by ρ = 0.7") {
    // The seeds' common part is seen once per seed, so 80 seeds for a ±0.06 estimate of ρ.
    const std::vector<Run> runs = LinearRuns(10.0, 2.0, 0.5, 7, 80, 12, 0.7);
    const NoiseModel n = NoiseFromReplicates(runs, 0.0);
    CHECK(n.seed_correlation == Approx(0.7).margin(0.12));
    CHECK(std::sqrt(n.Variance(-1.8)) == Approx(0.5).epsilon(0.15));
    // …and the estimate's degrees of freedom are those of the common part, not of every run.
    CHECK(n.dof < 0.5 * 7 * 79);
  }
  SECTION("σ growing tenfold over the range is seen as a trend") {
    std::vector<Run> runs;
    for (int s = 1; s <= 10; ++s)
      for (int i = 0; i < 7; ++i) {
        const double u = -3.9 + 4.15 * i / 6;
        const double sd = 0.1 * std::exp(std::log(10.0) * (u + 3.9) / 4.15);
        runs.push_back(
            {u, static_cast<std::uint64_t>(s),
             sd * CounterNormal(13, static_cast<std::uint64_t>(s), static_cast<std::uint64_t>(i))});
      }
    const NoiseModel n = NoiseFromReplicates(runs, 0.0);
    CHECK(std::sqrt(n.Variance(-3.9)) == Approx(0.1).epsilon(0.35));
    CHECK(std::sqrt(n.Variance(0.25)) == Approx(1.0).epsilon(0.35));
  }
  SECTION("no replicates is an error that names the fix") {
    const std::vector<Run> runs = LinearRuns(1, 1, 1, 5, 1, 1);
    CHECK_THROWS_WITH(NoiseFromReplicates(runs, 0.5), Catch::Contains("seeds_per_point"));
  }
}

TEST_CASE("cross validation prefers a curve where the response is curved", "[calibration]") {
  std::vector<Run> runs;
  for (int s = 1; s <= 2; ++s)
    for (int i = 0; i < 9; ++i) {
      const double u = -3.9 + 4.15 * i / 8;
      runs.push_back(
          {u, static_cast<std::uint64_t>(s),
           20.0 * std::tanh(1.5 * (u + 1.8)) + 0.2 * CounterNormal(4, static_cast<std::uint64_t>(s),
                                                                   static_cast<std::uint64_t>(i))});
    }
  const ModelChoice c = ChooseModel(runs, KnownNoise(0.2), ModelFamily::kAuto);
  CHECK(c.cv_scores.size() == 4);  // polynomials 1–3 and the GP
  CHECK(c.model->Name() != "polynomial1");
  CHECK(c.model->Predict(-1.8).mean == Approx(0.0).margin(1.0));
  // On a line with noise a line (or a GP that is one) is chosen in most realisations.
  int lines = 0;
  for (std::uint64_t key = 20; key < 40; ++key) {
    const ModelChoice l = ChooseModel(LinearRuns(5.0, 1.0, 0.3, 7, 2, key), KnownNoise(0.3));
    lines += l.model->Name() == "polynomial1" || l.model->Name() == "gp";
  }
  CHECK(lines >= 14);
}

namespace {

// A condition whose target is the mean of `layers` draws at u0 with seeds ≥ 1000 (never used
// by the calibration), with the covariance known (dof ∞) or estimated from the draws.
Condition MakeTarget(const std::vector<AnalyticResponse>& resp, double u0, double rho,
                     std::uint64_t key, int layers, bool known_cov) {
  Condition c;
  c.name = "test";
  c.statistics = {"mean_um", "variance_um2"};
  const auto k = static_cast<Eigen::Index>(resp.size());
  AnalyticSimulator sim({resp}, rho, key);
  std::vector<Request> req;
  for (int i = 0; i < layers; ++i)
    req.push_back({0, std::exp(u0), 1000 + static_cast<std::uint64_t>(i)});
  const auto out = sim.Evaluate(req);
  c.target = Eigen::VectorXd::Zero(k);
  for (const auto& y : out)
    for (Eigen::Index s = 0; s < k; ++s) c.target(s) += y[static_cast<std::size_t>(s)] / layers;
  c.target_cov = Eigen::MatrixXd::Zero(k, k);
  if (known_cov) {
    for (Eigen::Index s = 0; s < k; ++s)
      c.target_cov(s, s) = std::pow(resp[static_cast<std::size_t>(s)].sd(u0), 2) / layers;
  } else {
    for (const auto& y : out)
      for (Eigen::Index a = 0; a < k; ++a)
        for (Eigen::Index b = 0; b < k; ++b)
          c.target_cov(a, b) += (y[static_cast<std::size_t>(a)] - c.target(a)) *
                                (y[static_cast<std::size_t>(b)] - c.target(b)) / (layers - 1) /
                                layers;
    c.target_dof = layers - 1;
  }
  return c;
}

bool Covers(const Interval& i, double gamma) { return gamma >= i.lo && gamma <= i.hi; }

}  // namespace

TEST_CASE("linear response, known Gaussian noise: the loop finds γ and its interval",
          "[calibration]") {
  const std::vector<AnalyticResponse> resp = {
      {[](double u) { return 60.0 + 8.0 * u; }, [](double) { return 1.5; }},
      {[](double u) { return 300.0 - 40.0 * u; }, [](double) { return 12.0; }}};
  const double u0 = std::log(0.11);
  Condition c = MakeTarget(resp, u0, 0.0, 77, 4, true);
  c.known_noise_sd = {1.5, 12.0};
  CalibrationOptions o;
  o.budget = 15;
  o.seeds = {1};
  AnalyticSimulator sim({resp}, 0.0, 78);
  const CalibrationResult r = Calibrate({c}, o, sim);
  CHECK(sim.runs() <= 15);
  CHECK(static_cast<int>(r.evaluations.size()) == sim.runs());
  CHECK(r.Gamma(0.95).kind == IntervalKind::kInterval);
  CHECK(Covers(r.Gamma(0.99), 0.11));
  CHECK(std::abs(std::log(r.gamma_hat_mj_m2 / 0.11)) < 0.3);
  // Nested intervals, and Ceres's σ agrees with the profile's 68 % half-width (linear case).
  CHECK(r.Gamma(0.6827).lo >= r.Gamma(0.95).lo);
  CHECK(r.Gamma(0.95).lo >= r.Gamma(0.99).lo);
  CHECK(r.Gamma(0.99).hi >= r.Gamma(0.95).hi);
  const double half68 = 0.5 * std::log(r.Gamma(0.6827).hi / r.Gamma(0.6827).lo);
  CHECK(r.sigma_ln_gamma == Approx(half68).epsilon(0.2));
  CHECK(std::isinf(r.dof));
  // The status is the 95 % interval's kind; the loop spent its budget.
  CHECK(r.status == CalibrationStatus::kTwoSided);
  CHECK(r.stop_reason == StopReason::kBudgetSpent);
  CHECK(r.StopMessage() == "the budget of 15 DEM runs is spent");
}

TEST_CASE("the options' words: each to its type and back, anything else refused by name",
          "[calibration]") {
  for (NoiseEstimate n :
       {NoiseEstimate::kAuto, NoiseEstimate::kReplicates, NoiseEstimate::kResiduals})
    CHECK(ParseNoiseEstimate(ToString(n)) == n);
  CHECK(ToString(NoiseEstimate::kReplicates) == "replicates");
  CHECK_THROWS_WITH(ParseNoiseEstimate("spread"),
                    "calibration: noise must be \"auto\", \"replicates\" or \"residuals\", not "
                    "\"spread\"");
  for (const char* w : {"auto", "polynomial", "polynomial1", "polynomial2", "polynomial3", "gp"})
    CHECK(ToString(ParseModelFamily(w)) == w);
  const std::string words =
      "calibration: model must be \"auto\", \"polynomial\", \"polynomial1\"–\"polynomial3\" or "
      "\"gp\", not ";
  CHECK_THROWS_WITH(ParseModelFamily("spline"), words + "\"spline\"");
  CHECK_THROWS_WITH(ParseModelFamily("plane"), words + "\"plane\"");  // the joint loop's
  CalibrationOptions o;
  o.model = ModelFamily::kQuadratic;
  CHECK_THROWS_WITH(o.Check(), words + "\"quadratic\"");
  o.model = ModelFamily::kPolynomial3;
  o.budget = 6;
  o.seeds = {1};
  CHECK_THROWS_WITH(o.InitialPoints(1), Catch::Contains("model = \"polynomial3\" needs"));
  CHECK(PolynomialDegree(ModelFamily::kPolynomial2) == 2);
  CHECK(PolynomialDegree(ModelFamily::kPolynomial) == 0);
  CHECK(ToString(IntervalKind::kUpperBound) == "upper_bound");
  CHECK(ToString(CalibrationStatus::kTwoSided) == "interval");
  CHECK(ToString(CalibrationStatus::kUnconstrained) == "unconstrained");
  CHECK(StatusOf(IntervalKind::kLowerBound) == CalibrationStatus::kLowerBound);
}

TEST_CASE("a result's report: the intervals described, the summary line by line", "[calibration]") {
  CalibrationResult r;
  r.gamma_hat_mj_m2 = 0.1123;
  r.sigma_ln_gamma = 0.25;
  r.stop_reason = StopReason::kStoppedShrinking;
  r.gamma_intervals = {{0.6827, 0.09, 0.14, IntervalKind::kInterval},
                       {0.95, 0.02, 0.3, IntervalKind::kUpperBound},
                       {0.99, 0.02, 1.28, IntervalKind::kUnconstrained}};
  r.status = StatusOf(r.gamma_intervals[1].kind);
  ConditionFit c;
  c.name = "blade45";
  StatisticFit s;
  s.name = "mean_um";
  s.model = "polynomial1";
  s.noise = KnownNoise(2.0, 0.5);
  s.u = {std::log(0.02), std::log(0.16)};
  s.mean = {25.0, 20.5};
  s.runs = {2, 1};
  s.prediction = {{25.1, 0.0, 0.04}, {20.4, 0.0, 0.09}};
  c.statistics.push_back(s);
  r.conditions.push_back(c);
  r.evaluations.resize(3);
  r.warnings = {"a warning"};
  CHECK(r.Gamma(0.6827).Describe() == "0.09–0.14 mJ/m²");
  CHECK(r.Gamma(0.95).Describe() == "γ < 0.3 mJ/m² (bound)");
  CHECK(r.Gamma(0.99).Describe() == "unconstrained in 0.02–1.28 mJ/m²");
  CHECK(Interval{0.95, 0.5, 1.28, IntervalKind::kLowerBound}.Describe("θ", "", "over") ==
        "θ > 0.5 (bound)");
  CHECK(r.BriefReport() == "γ̂ = 0.1123 mJ/m², 95 %: γ < 0.3 mJ/m² (bound)");
  CHECK(r.FullReport({7, 2, 12.4, "out/calibration.json"}) ==
        "calibration run 7: 3 DEM runs (2 done before), 12 s; the 95 % interval stopped "
        "shrinking (two rounds)\n"
        "  blade45 mean_um: model polynomial1, noise σ 2 (known, ρ 0.50)\n"
        "     gamma_mJ_m2  runs         mean        model   model_sd\n"
        "            0.02     2      25.0000      25.1000     0.2000\n"
        "            0.16     1      20.5000      20.4000     0.3000\n"
        "  γ̂ = 0.1123 mJ/m² (Ceres σ(ln γ) = 0.250)\n"
        "    68 %: 0.09–0.14 mJ/m²\n"
        "    95 %: γ < 0.3 mJ/m² (bound)\n"
        "    99 %: unconstrained in 0.02–1.28 mJ/m²\n"
        "  warning: a warning\n"
        "  result: out/calibration.json\n");
  CHECK_THROWS_AS(r.Gamma(0.9), std::out_of_range);
}

TEST_CASE("coverage (i): linear response, known noise, 2000 repetitions", "[calibration][slow]") {
  const std::vector<AnalyticResponse> resp = {
      {[](double u) { return 60.0 + 8.0 * u; }, [](double) { return 1.5; }},
      {[](double u) { return 300.0 - 40.0 * u; }, [](double) { return 12.0; }}};
  int covered95 = 0, covered68 = 0;
  const int reps = 2000;
  for (int rep = 0; rep < reps; ++rep) {
    const double u0 = std::log(0.11);
    Condition c = MakeTarget(resp, u0, 0.0, 50000 + static_cast<std::uint64_t>(rep), 3, true);
    c.known_noise_sd = {1.5, 12.0};
    CalibrationOptions o;
    o.budget = 9;
    o.seeds = {1};
    o.profile_points = 201;
    AnalyticSimulator sim({resp}, 0.0, 90000 + static_cast<std::uint64_t>(rep));
    const CalibrationResult r = Calibrate({c}, o, sim);
    covered95 += Covers(r.Gamma(0.95), 0.11);
    covered68 += Covers(r.Gamma(0.6827), 0.11);
  }
  INFO("95 % coverage " << covered95 << "/" << reps << ", 68 %: " << covered68);
  CHECK(covered95 >= 1870);  // 93.5–96.5 %
  CHECK(covered95 <= 1930);
  CHECK(covered68 >= 1280);  // 64–72.5 % (±3.5σ of 2000 draws at 68.3 %)
  CHECK(covered68 <= 1450);
}

namespace {

// (ii): flat below γ_f = 0.06 mJ/m², rising above it; noise growing with γ; seeds correlated.
double Softplus(double x) { return 0.3 * std::log1p(std::exp(x / 0.3)); }
const double kUf = std::log(0.06);
std::vector<AnalyticResponse> HingeResponse() {
  return {{[](double u) { return 50.0 + 12.0 * Softplus(u - kUf); },
           [](double u) { return 0.8 * std::exp(0.25 * (u + 2.0)); }},
          {[](double u) { return 200.0 + 60.0 * Softplus(u - kUf); },
           [](double u) { return 8.0 * std::exp(0.25 * (u + 2.0)); }}};
}

struct Coverage {
  int reps = 0, covered95 = 0, covered68 = 0, bounds95 = 0;
};

Coverage RunHinge(double gamma0, int reps, std::uint64_t key0) {
  Coverage cv;
  for (int rep = 0; rep < reps; ++rep) {
    const std::uint64_t key = key0 + static_cast<std::uint64_t>(rep);
    const Condition c = MakeTarget(HingeResponse(), std::log(gamma0), 0.5, key, 5, false);
    CalibrationOptions o;
    o.budget = 15;
    o.seeds = {1, 2};
    o.profile_points = 201;
    AnalyticSimulator sim({HingeResponse()}, 0.5, key + 77777);
    const CalibrationResult r = Calibrate({c}, o, sim);
    ++cv.reps;
    cv.covered95 += Covers(r.Gamma(0.95), gamma0);
    cv.covered68 += Covers(r.Gamma(0.6827), gamma0);
    cv.bounds95 += r.Gamma(0.95).kind == IntervalKind::kUpperBound;
  }
  return cv;
}

}  // namespace

TEST_CASE("coverage (ii): flat region, noise changing with γ, estimated from replicates",
          "[calibration][slow]") {
  const Coverage cv = RunHinge(0.2, 1000, 20000);
  INFO("95 %: " << cv.covered95 << "/" << cv.reps << ", 68 %: " << cv.covered68);
  CHECK(cv.covered95 >= 920);
}

TEST_CASE("a truth in the flat region is reported as a bound", "[calibration]") {
  const Coverage cv = RunHinge(0.025, 100, 40000);
  INFO("95 % bounds: " << cv.bounds95 << "/" << cv.reps << ", covered " << cv.covered95);
  CHECK(cv.bounds95 >= 90);
  CHECK(cv.covered95 >= 90);
}

namespace {

layer::DepthMap NoiseMap(int nx, int ny, double mean, double sd, std::uint64_t key) {
  layer::DepthMap m;
  m.Resize(nx, ny, true);
  m.pixel_um = 10.0;
  for (std::size_t i = 0; i < m.size(); ++i) {
    m.depth_um[i] = static_cast<float>(mean + sd * CounterNormal(key, 1, i));
    m.sigma_um[i] = static_cast<float>(sd);
  }
  return m;
}

}  // namespace

TEST_CASE("PSF blur: constant stays constant, white noise loses the Gaussian's share",
          "[calibration]") {
  layer::DepthMap flat = NoiseMap(64, 48, 80.0, 0.0, 1);
  flat.mask[100] = 0;
  flat.depth_um[100] = NAN;
  const layer::DepthMap b = BlurDepthMap(flat, 25.0);
  for (std::size_t i = 0; i < b.size(); ++i) {
    if (b.mask[i]) REQUIRE(b.depth_um[i] == Approx(80.0).epsilon(1e-6));
  }
  CHECK(std::isnan(b.depth_um[100]));
  // σ = 2 px: per axis the variance of white noise falls by Σk²/(Σk)² ≈ 1/(2√π·2).
  const layer::DepthMap noise = NoiseMap(256, 256, 0.0, 1.0, 2);
  const double v = layer::ComputeMoments(BlurDepthMap(noise, 20.0)).variance_um2;
  const double expected = std::pow(1.0 / (2.0 * std::sqrt(M_PI) * 2.0), 2);
  CHECK(v == Approx(expected).epsilon(0.1));
  CHECK(layer::ComputeMoments(BlurDepthMap(noise, 0.0)).variance_um2 ==
        layer::ComputeMoments(noise).variance_um2);
  CHECK_THROWS_AS(BlurDepthMap(noise, -1.0), InputError);
}

TEST_CASE("measured targets: the inversion's noise variance is subtracted", "[calibration]") {
  // A pattern of variance 50 µm² (sinusoid of amplitude 10) under white noise of σ = 4 µm.
  std::vector<MeasuredLayer> layers;
  for (std::uint64_t k = 0; k < 4; ++k) {
    layer::DepthMap m = NoiseMap(200, 100, 0.0, 4.0, 10 + k);
    for (int r = 0; r < m.ny; ++r)
      for (int c = 0; c < m.nx; ++c)
        m.depth_um[static_cast<std::size_t>(r) * m.nx + c] +=
            static_cast<float>(60.0 + 10.0 * std::sin(2 * M_PI * c / 20.0));
    layers.push_back(MeasureLayer(m));
    CHECK(layers.back().variance_um2 == Approx(66.0).epsilon(0.05));
    CHECK(layers.back().noise_variance_um2 == Approx(16.0).epsilon(1e-6));
  }
  const Condition c = TargetsFromLayers("ti64", layers);
  CHECK(c.target(0) == Approx(60.0).margin(0.05));
  CHECK(c.target(1) == Approx(50.0).margin(1.0));
  CHECK(c.target_dof == 3);
  CHECK(c.target_cov(1, 1) >= std::pow(0.1 * 16.0, 2));
  CHECK_THROWS_WITH(TargetsFromLayers("ti64", {layers[0]}), Catch::Contains("at least 2"));
}

TEST_CASE("two conditions of one powder calibrate one γ jointly, more tightly than either",
          "[calibration]") {
  // Two tools: the first's statistics change slowly with γ, the second's faster but noisier.
  const std::vector<AnalyticResponse> a = {
      {[](double u) { return 60.0 + 3.0 * u; }, [](double) { return 1.0; }},
      {[](double u) { return 300.0 - 15.0 * u; }, [](double) { return 10.0; }}};
  const std::vector<AnalyticResponse> b = {
      {[](double u) { return 40.0 + 6.0 * u; }, [](double) { return 2.5; }},
      {[](double u) { return 150.0 - 30.0 * u; }, [](double) { return 25.0; }}};
  const double u0 = std::log(0.11);
  Condition ca = MakeTarget(a, u0, 0.0, 61, 4, true), cb = MakeTarget(b, u0, 0.0, 62, 4, true);
  ca.name = "blade45";
  cb.name = "cylinder";
  ca.known_noise_sd = {1.0, 10.0};
  cb.known_noise_sd = {2.5, 25.0};
  CalibrationOptions o;
  o.budget = 12;
  o.seeds = {1};
  auto width = [](const CalibrationResult& r) {
    return std::log(r.Gamma(0.95).hi / r.Gamma(0.95).lo);
  };
  AnalyticSimulator sa({a}, 0.0, 63), sb({b}, 0.0, 64), sab({a, b}, 0.0, 65);
  const CalibrationResult ra = Calibrate({ca}, o, sa);
  const CalibrationResult rb = Calibrate({cb}, o, sb);
  o.budget = 24;  // both conditions' runs in one budget
  const CalibrationResult rj = Calibrate({ca, cb}, o, sab);
  REQUIRE(rj.conditions.size() == 2);
  CHECK(rj.conditions[1].name == "cylinder");
  CHECK(rj.evaluations.size() == 24);
  CHECK(Covers(rj.Gamma(0.99), 0.11));
  CHECK(width(rj) < width(ra));
  CHECK(width(rj) < width(rb));
}
