#pragma once
// Calibration of the surface energy γ: the DEM's layer statistics (mean depth, variance, …)
// made to match measured ones, with intervals that say honestly how well the measurement pins
// γ down.
//
// The loop. An initial design over u = ln γ — points of the grid (seven doublings 0.02–1.28
// mJ/m² by default), every point run with the same seeds (the same prepared beds: common
// random numbers) — then, until the budget of DEM runs is spent or the 95 % interval stops
// shrinking: fit a response model of each statistic (response.h), solve for γ, place the next
// batch of points where they most reduce the expected variance of û (averaged over the current
// profile likelihood of u), run them. The budget counts every run, the initial design (at most
// half of it) included. Batch size, seeds and threads come from the options, never from how
// many processes evaluate, so the answer does not depend on how it was run.
//
// The objective of one condition is χ²(u) = r(u)ᵀ C(u)⁻¹ r(u), r = model(u) − target,
// C = measurement covariance + the response model's covariance at u (the models' errors of two
// statistics correlated as their runs' noise is). Conditions (tools, speeds) of one powder add.
// Ceres minimises it for u within the prior range, with analytic derivatives and C held at the
// current iterate (re-weighted until û settles), and gives σ(û) from its covariance at the
// optimum. The intervals come from the profile: {u : χ²(u) − χ²(û) ≤ q} on a fine grid,
// q = t²_ν for the level, with ν the Welch–Satterthwaite combination of the two estimated
// variances' degrees of freedom — the measurement's (fewest layers − 1 over the conditions) and
// the noise estimate's (the smallest over the statistics), each weighted by its share of
// var(û); taking the smallest of each is conservative — so that few layers or replicates widen
// the interval as they should. An interval that reaches an end of the prior range is a bound
// ("γ < x at 95 %"), and both ends: unconstrained — the statistics are insensitive to γ there.
//
// Calibration never sees the DEM: a Simulator returns statistics for (condition, γ, seed).

#include <cstdint>
#include <functional>
#include <limits>
#include <string>
#include <vector>

#include <Eigen/Core>

#include "calibration/response.h"

namespace spreadlab::calibration {

struct Request {
  int condition = 0;
  double gamma_mj_m2 = 0.0;
  std::uint64_t seed = 1;
  // The second free parameter of a joint calibration (joint.h), in its own unit; NaN: none.
  double theta = std::numeric_limits<double>::quiet_NaN();
};

// The seam to whatever simulates a layer. Requests of one call are independent and may be
// evaluated in any order or at once; the result is in request order, one value per statistic
// of the request's condition.
class Simulator {
 public:
  virtual ~Simulator() = default;
  virtual std::vector<std::vector<double>> Evaluate(const std::vector<Request>& batch) = 0;
};

struct Evaluation {
  Request request;
  std::vector<double> stats;
};

struct Condition {
  std::string name;
  std::vector<std::string> statistics;  // e.g. "mean_um", "variance_um2"
  Eigen::VectorXd target;               // measured value of each statistic
  Eigen::MatrixXd target_cov;           // covariance of the target (of the set's mean)
  double target_dof = std::numeric_limits<double>::infinity();  // layers − 1, ∞ if known
  // Known noise of one run, per statistic (tests); empty = estimate it.
  std::vector<double> known_noise_sd;
  double known_seed_correlation = 0.0;
};

// How the run-to-run noise of the statistics is estimated (calibration.noise): from replicates
// (several seeds at one γ) where there are any, else from the residuals of a fit (kAuto); from
// replicates always; from the residuals always. A condition's known noise (tests) wins.
enum class NoiseEstimate { kAuto, kReplicates, kResiduals };
std::string ToString(NoiseEstimate noise);  // "auto" | "replicates" | "residuals"
// The config's word; throws InputError naming the words allowed.
NoiseEstimate ParseNoiseEstimate(const std::string& text);
// The config's word for the one-parameter loop's model family (auto, polynomial,
// polynomial1–polynomial3, gp); throws InputError naming those for any other word.
ModelFamily ParseModelFamily(const std::string& text);

struct CalibrationOptions {
  double gamma_min_mj_m2 = 0.02, gamma_max_mj_m2 = 1.28;  // the prior range
  int grid_points = 7;              // initial design chosen from this many log-spaced points
  int candidates_per_doubling = 4;  // later points: γ_min · 2^(k / this)
  int budget = 15;                  // DEM runs in all
  int initial_points = 0;           // 0: as many as half the budget allows, 3 ≤ n ≤ grid_points
  std::vector<std::uint64_t> seeds = {1, 2};  // each point is run with each seed
  int batch_points = 1;                       // new points per round
  // Stop early when the 95 % width shrinks by less than this in two rounds running; 0 spends
  // the whole budget.
  double stop_shrink_fraction = 0.0;
  NoiseEstimate noise = NoiseEstimate::kAuto;
  // ρ of runs sharing a seed where the runs cannot show it: used when there are no replicates,
  // and a floor on the estimate from fewer than ten seeds (a handful of seeds sees the seeds'
  // common part a handful of times: too few to rule it out). Conservative by default.
  double assumed_seed_correlation = 0.8;
  ModelFamily model = ModelFamily::kAuto;  // of the one-parameter loop, or of the joint one
  int profile_points = 801;

  // Throws InputError naming the bad option and its allowed range.
  void Check() const;
  // The initial design's size for `conditions` conditions; throws InputError (naming
  // calibration.budget) if half the budget cannot hold at least 3 points of every seed.
  int InitialPoints(int conditions) const;
};

// The initial design Calibrate starts with: InitialPoints of the log grid, each with every
// seed, for each condition (it depends on the options alone, not on the measurements).
std::vector<Request> InitialDesign(const CalibrationOptions& options, int conditions);

// What an interval of a parameter is: two-sided, a bound (it reaches one end of the prior
// range), or unconstrained (it reaches both).
enum class IntervalKind { kInterval, kUpperBound, kLowerBound, kUnconstrained };
std::string ToString(IntervalKind kind);  // "interval" | "upper_bound" | …, as recorded

// An interval of one parameter at a confidence level, from its profile χ²; lo and hi in the
// parameter's unit (mJ/m² for γ).
struct Interval {
  double level = 0.0;
  double lo = 0.0, hi = 0.0;
  IntervalKind kind = IntervalKind::kInterval;
  // For the summary: "0.091–0.134 mJ/m²", "γ < 0.05 mJ/m² (bound)", "γ > 0.5 mJ/m² (bound)" or
  // "unconstrained in 0.02–1.28 mJ/m²", with the parameter's `name`, its `unit` (with its
  // leading space, if any) and the preposition `across` of the unconstrained case.
  std::string Describe(const std::string& name = "γ", const std::string& unit = " mJ/m²",
                       const std::string& across = "in") const;
};

// How well the statistics pin γ down: the kind of its 95 % interval.
enum class CalibrationStatus { kTwoSided, kUpperBound, kLowerBound, kUnconstrained };
// As recorded (calibrations.status): the 95 % interval's kind, "interval", "upper_bound", ….
std::string ToString(CalibrationStatus status);
CalibrationStatus StatusOf(IntervalKind kind95);

// Why the one-parameter loop ended; kNone: no loop (Analyse).
enum class StopReason { kNone, kBudgetSpent, kStoppedShrinking, kCandidatesExhausted };

// What a report says of the run around a result: its id, the evaluations found done before,
// its wall time and where the result is written.
struct ReportedRun {
  std::int64_t id = 0;
  int reused_evaluations = 0;
  double wall_s = 0.0;
  std::string result_path;
};

struct StatisticFit {
  std::string name;
  std::string model;
  std::vector<std::pair<std::string, double>> cv_scores;
  NoiseModel noise;
  std::vector<double> u, mean;         // distinct points and the runs' mean there
  std::vector<int> runs;               // runs per point
  std::vector<Prediction> prediction;  // the model at each point
};

struct ConditionFit {
  std::string name;
  std::vector<StatisticFit> statistics;
  double stat_correlation = 0.0;  // of the first two statistics' noise
};

struct CalibrationResult {
  CalibrationStatus status = CalibrationStatus::kTwoSided;
  StopReason stop_reason = StopReason::kNone;
  int budget = 0;  // the DEM runs the loop could spend (for the stop reason's text)
  double gamma_hat_mj_m2 = 0.0;
  double sigma_ln_gamma = 0.0;  // from Ceres's covariance at the optimum
  double chi2_min = 0.0;
  double dof = 0.0;                       // Welch–Satterthwaite ν of the intervals
  std::vector<Interval> gamma_intervals;  // 68 %, 95 %, 99 %, in mJ/m²
  std::vector<double> profile_u, profile_dchi2;
  std::vector<ConditionFit> conditions;
  std::vector<Evaluation> evaluations;
  std::vector<double> width95_history;  // ln-width of the 95 % interval after each fit
  std::vector<std::string> warnings;

  const Interval& Gamma(double level) const;  // throws std::out_of_range for another level
  // "the budget of 15 DEM runs is spent", …; empty for kNone.
  std::string StopMessage() const;
  // One line: "γ̂ = 0.1123 mJ/m², 95 %: 0.08–0.15 mJ/m²".
  std::string BriefReport() const;
  // The summary `spreadlab calibrate` prints: the run, its DEM runs and why the loop stopped;
  // each statistic's model and noise with its table of points; γ̂ (with Ceres's σ), the
  // intervals, the warnings and where the result is.
  std::string FullReport(const ReportedRun& run) const;
};

using Progress = std::function<void(const std::string&)>;

// Throws InputError unless every condition has a target and a covariance for each statistic
// (and known noise, if given, for each).
void CheckConditions(const std::vector<Condition>& conditions);

// Runs the loop. Throws InputError for bad options or conditions.
CalibrationResult Calibrate(const std::vector<Condition>& conditions,
                            const CalibrationOptions& options, Simulator& simulator,
                            const Progress& progress = {});

// Fits and solves on given evaluations (no new runs): the result of one round of the loop.
CalibrationResult Analyse(const std::vector<Condition>& conditions,
                          const CalibrationOptions& options,
                          const std::vector<Evaluation>& evaluations);

}  // namespace spreadlab::calibration
