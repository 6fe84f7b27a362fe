#pragma once
// Response models: a smooth curve of one layer statistic (mean depth, variance, …) over
// u = ln(γ / 1 mJ/m²) fitted to noisy DEM runs, with the variance of the fitted curve — the
// model's own uncertainty, which calibration adds to the measurement's.
//
// Noise. A run's statistic is f(u) + ε with Var ε = σ²(u), ln σ² linear in u (or constant), and
// runs that share a seed (the same prepared bed: common random numbers) correlated by ρ. The
// noise is known (tests), estimated from replicates (several seeds at one u: σ² from the
// spread at each point, ρ from how the seeds' deviations agree across points), or estimated
// from the residuals of a polynomial fit when there are no replicates (ρ then cannot be seen
// and is an assumption, reported as one; from fewer than ten seeds ρ is not taken below the
// assumption). Every estimate carries its degrees of freedom, the seeds' common part counted
// once per seed.
//
// Families, both generalised least squares under that noise covariance: polynomials in u of
// degree 1–3, and a Gaussian process (squared-exponential kernel on a linear trend, the
// trend's uncertainty included — universal kriging) whose amplitude and length are chosen by
// restricted likelihood on a grid. ChooseModel picks among them by leave-one-point-out cross
// validation (the negative log predictive density of each held-out point's mean).

#include <cstdint>
#include <limits>
#include <memory>
#include <optional>
#include <string>
#include <utility>
#include <vector>

namespace spreadlab::calibration {

// The family of the response models (calibration.model). The one-parameter loop chooses among
// polynomials (of any degree 1–3, or one degree) and a Gaussian process; the joint loop
// (joint.h) among a plane, a quadratic and a Gaussian process; kAuto: cross validation picks.
enum class ModelFamily {
  kAuto,
  kPolynomial,
  kPolynomial1,
  kPolynomial2,
  kPolynomial3,
  kGp,
  kPlane,
  kQuadratic
};
// The config's words: "auto", "polynomial", "polynomial1"–"polynomial3", "gp", "plane",
// "quadratic".
std::string ToString(ModelFamily family);
// The family of that word; nullopt for any other word (each loop's Parse… says which it takes).
std::optional<ModelFamily> ModelFamilyNamed(const std::string& text);
// 1–3 for the polynomials of one degree, else 0.
int PolynomialDegree(ModelFamily family);

struct Run {
  double u = 0.0;  // ln(γ / 1 mJ/m²)
  std::uint64_t seed = 0;
  double y = 0.0;  // the statistic
};

struct NoiseModel {
  double log_var0 = 0.0;       // ln σ² at u_ref
  double log_var_slope = 0.0;  // d ln σ² / du
  double u_ref = 0.0;
  double seed_correlation = 0.0;                         // ρ between runs sharing a seed
  double dof = std::numeric_limits<double>::infinity();  // of the σ² estimate
  std::string source = "known";                          // known | replicates | residuals
  bool correlation_assumed = false;
  double Variance(double u) const;
};

NoiseModel KnownNoise(double sd, double seed_correlation = 0.0);
// From replicates: needs at least one u with two or more seeds; ρ from the seeds' deviations
// when at least two such points share seeds (else `assumed_rho`, flagged). ln σ² is linear in u
// when at least four points have replicates (and `allow_slope`: u is an ordered coordinate, not
// a label), constant otherwise.
NoiseModel NoiseFromReplicates(const std::vector<Run>& runs, double assumed_rho,
                               bool allow_slope = true);
// From the residuals of a polynomial (degree ≤ 2) fit, with ρ assumed. Needs ≥ 3 distinct u.
NoiseModel NoiseFromResiduals(const std::vector<Run>& runs, double assumed_rho);

// Distinct u values of the runs, sorted.
std::vector<double> DistinctU(const std::vector<Run>& runs);

struct Prediction {
  double mean = 0.0;
  double slope = 0.0;     // d mean / du
  double variance = 0.0;  // of the fitted curve at u (not of a new run)
};

class ResponseModel {
 public:
  virtual ~ResponseModel() = default;
  virtual std::string Name() const = 0;
  virtual Prediction Predict(double u) const = 0;
  // The model with its hyperparameters kept, refitted with extra runs at `u` for `seeds` whose
  // values are its own prediction: the curve's variance such runs would leave (it does not
  // depend on the values they will have).
  virtual std::unique_ptr<ResponseModel> WithFantasy(
      double u, const std::vector<std::uint64_t>& seeds) const = 0;
};

std::unique_ptr<ResponseModel> FitPolynomial(const std::vector<Run>& runs, const NoiseModel& noise,
                                             int degree);
std::unique_ptr<ResponseModel> FitGaussianProcess(const std::vector<Run>& runs,
                                                  const NoiseModel& noise);

struct ModelChoice {
  std::unique_ptr<ResponseModel> model;
  std::vector<std::pair<std::string, double>> cv_scores;  // family → score (lower is better)
  // The chosen model's variance is scaled by max(1, mean z²) of its held-out interior points
  // (z = miss / predicted spread): misfit the noise cannot explain is the model's.
  double inflation = 1.0;
};
// `family`: kAuto (cross validation), kPolynomial (degree by cross validation), a polynomial of
// one degree, or kGp.
ModelChoice ChooseModel(const std::vector<Run>& runs, const NoiseModel& noise,
                        ModelFamily family = ModelFamily::kAuto);

}  // namespace spreadlab::calibration
