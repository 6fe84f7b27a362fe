// Joint calibration of γ and a second parameter against analytic simulators: a case the two
// statistics separate (the truth inside both intervals, the correlation finite and moderate), a
// case they cannot (only u + v matters: a warning, no invented precision), and bad options.

#include <cmath>
#include <string>

#include <catch2/catch.hpp>

#include "calibration/analytic.h"
#include "calibration/distributions.h"
#include "calibration/joint.h"
#include "layer/error.h"

using namespace spreadlab;
using namespace spreadlab::calibration;

namespace {

constexpr double kGamma = 0.11, kTheta = 0.07;  // the truth (θ: rolling resistance)

// A condition whose targets are the curves at the truth plus a measurement error of ±sd (a
// fixed deviate of `rep`), known to ±sd with 9 degrees of freedom.
Condition TargetAt(const std::vector<AnalyticResponse2>& resp, double mean_sd, double var_sd,
                   int rep = 0) {
  Condition c;
  c.name = "blade45";
  c.statistics = {"mean_um", "variance_um2"};
  c.target.resize(2);
  const double sd[2] = {mean_sd, var_sd};
  for (int s = 0; s < 2; ++s) {
    c.target(s) =
        resp[static_cast<std::size_t>(s)].mean(std::log(kGamma), kTheta) +
        sd[s] * CounterNormal(31, static_cast<std::uint64_t>(s), static_cast<std::uint64_t>(rep));
  }
  c.target_cov = Eigen::Matrix2d::Zero();
  c.target_cov(0, 0) = mean_sd * mean_sd;
  c.target_cov(1, 1) = var_sd * var_sd;
  c.target_dof = 9;
  return c;
}

JointOptions Options(int budget) {
  JointOptions o;
  o.base.budget = budget;
  o.base.seeds = {1, 2};
  o.second.name = "dem.rolling_friction";
  o.second.lo = 0.02;
  o.second.hi = 0.2;
  o.profile_points = 81;
  o.candidates = 7;
  return o;
}

bool Inside(const Interval& i, double x) { return i.lo <= x && x <= i.hi; }

}  // namespace

TEST_CASE("joint calibration separates γ and θ when the statistics move them differently",
          "[calibration][joint]") {
  // Mean rises with both, variance falls with γ and rises with θ: the whitened sensitivities
  // point along different directions.
  const std::vector<AnalyticResponse2> resp = {
      {[](double u, double th) { return 60.0 + 6.0 * u + 5.0 * std::log(th); },
       [](double, double) { return 0.6; }},
      {[](double u, double th) { return 150.0 - 20.0 * u + 25.0 * std::log(th); },
       [](double, double) { return 4.0; }}};
  int inside_g = 0, inside_t = 0, identifiable = 0;
  const int reps = 6;
  for (int rep = 0; rep < reps; ++rep) {
    AnalyticSimulator2 sim({resp}, 0.5, 100 + static_cast<std::uint64_t>(rep));
    const JointResult r = CalibrateJoint({TargetAt(resp, 0.4, 3.0, rep)}, Options(20), sim);
    CHECK(sim.runs() == 20);  // the whole budget, initial design included
    CHECK(r.evaluations.size() == 20);
    inside_g += Inside(r.Gamma(0.95), kGamma);
    inside_t += Inside(r.Theta(0.95), kTheta);
    identifiable += r.identifiable;
    CHECK(r.Gamma(0.95).kind == IntervalKind::kInterval);
    CHECK(r.Theta(0.95).kind == IntervalKind::kInterval);
    CHECK(std::isfinite(r.correlation));
    CHECK(std::abs(r.correlation) < 0.9);
    // The point estimate within the 95 % intervals, which are nested.
    CHECK(Inside(r.Gamma(0.95), r.gamma_hat_mj_m2));
    CHECK(Inside(r.Theta(0.95), r.theta_hat));
    CHECK(r.Gamma(0.6827).lo >= r.Gamma(0.95).lo - 1e-12);
    CHECK(r.Gamma(0.99).hi >= r.Gamma(0.95).hi - 1e-12);
    // Much narrower than the prior range (a factor 64 in γ, 10 in θ); with two seeds the
    // noise estimate has few degrees of freedom, which widens the intervals as it should.
    CHECK(r.Gamma(0.95).hi / r.Gamma(0.95).lo < 8.0);
    CHECK(r.Theta(0.95).hi / r.Theta(0.95).lo < 5.0);
  }
  CHECK(identifiable == reps);
  CHECK(inside_g >= reps - 1);
  CHECK(inside_t >= reps - 1);
}

TEST_CASE("joint calibration warns when only a combination of γ and θ is determined",
          "[calibration][joint]") {
  // Both statistics depend on u + ln θ alone: one direction is invisible.
  const std::vector<AnalyticResponse2> resp = {
      {[](double u, double th) { return 60.0 + 6.0 * (u + std::log(th)); },
       [](double, double) { return 0.6; }},
      {[](double u, double th) { return 150.0 - 20.0 * (u + std::log(th)); },
       [](double, double) { return 4.0; }}};
  AnalyticSimulator2 sim({resp}, 0.5, 7);
  const JointResult r = CalibrateJoint({TargetAt(resp, 0.4, 3.0)}, Options(20), sim);
  CHECK_FALSE(r.identifiable);
  CHECK(r.singular_values(1) < 0.1 * r.singular_values(0));
  bool warned = false;
  for (const std::string& w : r.warnings)
    warned = warned || w.find("not separately identifiable") != std::string::npos;
  CHECK(warned);
  // The weak direction is along (1, −1) in (ln γ, ln θ): the invisible one.
  CHECK(std::abs(std::abs(r.weak_direction(0)) - std::sqrt(0.5)) < 0.1);
  CHECK(r.weak_direction(0) * r.weak_direction(1) < 0);
  // No invented precision: each interval spans most of its prior range (in log units).
  CHECK(std::log(r.Gamma(0.95).hi / r.Gamma(0.95).lo) > 0.5 * std::log(0.2 / 0.02));
  CHECK(std::log(r.Theta(0.95).hi / r.Theta(0.95).lo) > 0.5 * std::log(0.2 / 0.02));
  // The truth is still inside both.
  CHECK(Inside(r.Gamma(0.95), kGamma));
  CHECK(Inside(r.Theta(0.95), kTheta));
}

TEST_CASE("joint calibration refuses options it cannot honour", "[calibration][joint]") {
  const std::vector<AnalyticResponse2> resp = {
      {[](double u, double) { return u; }, [](double, double) { return 1.0; }},
      {[](double u, double) { return -u; }, [](double, double) { return 1.0; }}};
  AnalyticSimulator2 sim({resp}, 0.0, 1);
  const Condition c = TargetAt(resp, 1.0, 1.0);
  JointOptions o = Options(12);  // half of 12 holds 3 points × 2 seeds: too few for a surface
  CHECK_THROWS_WITH(CalibrateJoint({c}, o, sim), Catch::Contains("calibration.budget"));
  o = Options(20);
  o.base.model = ModelFamily::kPolynomial2;
  CHECK_THROWS_WITH(CalibrateJoint({c}, o, sim), Catch::Contains("\"plane\", \"quadratic\""));
  CHECK_THROWS_WITH(ParseJointModelFamily("polynomial"),
                    "calibration: with a second parameter, model must be \"auto\", \"plane\", "
                    "\"quadratic\" or \"gp\", not \"polynomial\"");
  CHECK(ParseJointModelFamily("quadratic") == ModelFamily::kQuadratic);
  o = Options(20);
  o.second.lo = 0.0;
  CHECK_THROWS_WITH(CalibrateJoint({c}, o, sim), Catch::Contains("log scale"));
  CHECK(sim.runs() == 0);
}

TEST_CASE("a joint result's report: both parameters' intervals, the summary line by line",
          "[calibration][joint]") {
  JointResult r;
  r.second.name = "dem.rolling_friction";
  r.gamma_hat_mj_m2 = 0.1123;
  r.theta_hat = 0.07;
  r.correlation = -0.5;
  r.singular_values = Eigen::Vector2d(2.0, 0.5);
  r.models = {"a:mean_um=plane", "a:variance_um2=gp"};
  for (double level : {0.6827, 0.95, 0.99}) {
    r.gamma_intervals.push_back({level, 0.09, 0.14, IntervalKind::kInterval});
    r.theta_intervals.push_back({level, 0.02, 0.2, IntervalKind::kUnconstrained});
  }
  r.evaluations.resize(8);
  CHECK(r.ModelList() == "a:mean_um=plane,a:variance_um2=gp");
  CHECK(r.second.AxisName() == "ln dem.rolling_friction");
  CHECK(r.BriefReport() ==
        "γ̂ = 0.1123 mJ/m², dem.rolling_friction = 0.07; 95 %: γ 0.09–0.14 mJ/m²; "
        "dem.rolling_friction unconstrained over 0.02–0.2");
  const std::string line = "γ 0.09–0.14 mJ/m²; dem.rolling_friction unconstrained over 0.02–0.2\n";
  CHECK(r.FullReport({3, 0, 99.6, "calibration.json"}) ==
        "joint calibration run 3: γ and dem.rolling_friction, 8 DEM runs (0 done before), 100 s\n"
        "  models: a:mean_um=plane,a:variance_um2=gp\n"
        "  γ̂ = 0.1123 mJ/m², dem.rolling_friction = 0.07; correlation of (ln γ, ln "
        "dem.rolling_friction) -0.500; whitened sensitivities 2, 0.5\n"
        "    68 %: " +
            line + "    95 %: " + line + "    99 %: " + line + "  result: calibration.json\n");
}
