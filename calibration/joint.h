#pragma once
// Joint calibration of γ and a second free DEM parameter θ (rolling resistance μ_R, say): the
// same measured statistics, two unknowns, so the answer comes with their correlation and a clear
// warning when the measurement cannot tell them apart.
//
// Coordinates. x = (ln γ, v) with v = ln θ (log scale) or θ, mapped linearly onto t ∈ [−1, 1]²
// by the prior box, so that the models and the design see both axes alike.
//
// Response surfaces of each statistic over t, generalised least squares under the runs' noise
// (constant σ², runs sharing a seed correlated by ρ, as in response.h): a plane, a quadratic
// (six coefficients), and a Gaussian process with an anisotropic squared-exponential kernel on a
// linear trend (universal kriging; amplitude and the two lengths by restricted likelihood on a
// grid). Leave-one-point-out cross validation picks the family, and the chosen model's variance
// is scaled up by its held-out misfit, as in one dimension.
//
// Solve. χ²(t) = Σ_conditions rᵀ C⁻¹ r, C = measurement covariance + model covariance, is
// scanned on a grid and refined by Ceres (analytic derivatives, C re-weighted until t̂ settles),
// whose covariance at the optimum gives σ and the correlation of (ln γ, v). The intervals of each
// parameter come from its profile (χ² minimised over the other) on the grid: Δχ² ≤ t²_ν, ν the
// smaller of the measurement's and the noise estimate's degrees of freedom. An interval reaching
// an end of the prior range is a bound, both ends: unconstrained.
//
// Identifiability. The whitened Jacobian of all statistics with respect to (ln γ, v) scaled to
// the prior box has two singular values; their ratio, and the correlation, say whether the
// statistics move the two parameters along different directions. Below 0.1 (or |corr| > 0.9)
// only one combination is determined: the result says so, names the direction, and its
// intervals are the profiles' (wide, or bounds), not a point.
//
// Design. An initial set of points of the box (centre, corners, edge midpoints; on the γ grid),
// every point on the same seeds, at most half the budget; then one point at a time where the
// Gaussian process says a run would most reduce the model variance, weighted by the current
// likelihood of t, until the budget is spent.

#include <string>
#include <vector>

#include <Eigen/Core>

#include "calibration/calibrate.h"

namespace spreadlab::calibration {

struct SecondParameter {
  std::string name = "dem.rolling_friction";  // the config key it sets (for records)
  double lo = 0.02, hi = 0.2;                 // the prior range, in its own unit
  bool log_scale = true;
  // The name of its axis v in the covariance: "ln KEY" on a log scale, else KEY.
  std::string AxisName() const;
};

// The config's word for the joint loop's model family (auto, plane, quadratic, gp); throws
// InputError naming those for any other word.
ModelFamily ParseJointModelFamily(const std::string& text);

struct JointOptions {
  // γ range, budget, seeds, noise, assumed ρ and model family (kAuto, kPlane, kQuadratic or
  // kGp) as in one dimension; grid_points, candidates_per_doubling and batch_points unused.
  CalibrationOptions base;
  SecondParameter second;
  int profile_points = 161;  // per axis of the χ² grid
  int candidates = 9;        // per axis of the grid of later points
  // Identifiability thresholds.
  double min_singular_ratio = 0.1;
  double max_correlation = 0.9;

  void Check() const;  // InputError naming the bad option
  // Points of the initial design for `conditions` conditions (every point runs each seed for
  // each); throws InputError naming calibration.budget when half the budget holds fewer than 4.
  int InitialPoints(int conditions) const;
};

struct JointResult {
  CalibrationStatus status = CalibrationStatus::kTwoSided;  // of γ
  SecondParameter second;                                   // the parameter θ is
  double gamma_hat_mj_m2 = 0.0, theta_hat = 0.0;
  // Of (ln γ, v) from Ceres at the optimum; NaN where singular.
  Eigen::Matrix2d covariance = Eigen::Matrix2d::Constant(std::numeric_limits<double>::quiet_NaN());
  double correlation = std::numeric_limits<double>::quiet_NaN();
  Eigen::Vector2d singular_values = Eigen::Vector2d::Zero();  // largest first
  Eigen::Vector2d weak_direction = Eigen::Vector2d::Zero();   // in (ln γ, v), unit, the worse-
                                                              // determined combination
  bool identifiable = true;
  double chi2_min = 0.0, dof = 0.0;
  std::vector<Interval> gamma_intervals, theta_intervals;  // 68, 95, 99 %; θ in its own unit
  std::vector<std::string> models;  // per condition and statistic: "name:stat=family"
  std::vector<Evaluation> evaluations;
  std::vector<std::string> warnings;
  // Throw std::out_of_range for another level.
  const Interval& Gamma(double level) const;
  const Interval& Theta(double level) const;
  // The models as one text, "name:stat=family,…".
  std::string ModelList() const;
  // One line: "γ̂ = 0.1123 mJ/m², KEY = 0.07; 95 %: γ 0.08–0.15 mJ/m²; KEY 0.05–0.09".
  std::string BriefReport() const;
  // The summary `spreadlab calibrate` prints: the run and its DEM runs, the models, both
  // answers with their correlation and sensitivities, the intervals of both, the warnings and
  // where the result is.
  std::string FullReport(const ReportedRun& run) const;
};

// Runs the loop (Request::theta set on every request). Throws InputError for bad options.
JointResult CalibrateJoint(const std::vector<Condition>& conditions, const JointOptions& options,
                           Simulator& simulator, const Progress& progress = {});
// Fits and solves on given evaluations (no new runs).
JointResult AnalyseJoint(const std::vector<Condition>& conditions, const JointOptions& options,
                         const std::vector<Evaluation>& evaluations);

}  // namespace spreadlab::calibration
