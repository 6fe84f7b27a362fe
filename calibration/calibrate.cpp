#include "calibration/calibrate.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <map>
#include <memory>

#include <ceres/ceres.h>
#include <Eigen/Dense>

#include "calibration/ceres_setup.h"
#include "calibration/distributions.h"
#include "layer/enum_names.h"
#include "layer/error.h"

namespace spreadlab::calibration {

namespace {

constexpr double kLevels[] = {0.6827, 0.95, 0.99};

using Models = std::vector<std::vector<std::shared_ptr<const ResponseModel>>>;  // [c][s]

struct Fitted {
  const std::vector<Condition>* conditions = nullptr;
  Models models;
  std::vector<Eigen::MatrixXd> stat_corr;  // [c]: correlation of the statistics' noise
  std::vector<ConditionFit> fits;
  double noise_dof = std::numeric_limits<double>::infinity();
  double u_lo = 0.0, u_hi = 0.0;
};

std::vector<Run> RunsOf(const std::vector<Evaluation>& evals, int c, std::size_t s) {
  std::vector<Run> runs;
  for (const Evaluation& e : evals) {
    if (e.request.condition != c) continue;
    runs.push_back({std::log(e.request.gamma_mj_m2), e.request.seed, e.stats.at(s)});
  }
  return runs;
}

bool HasReplicates(const std::vector<Run>& runs) {
  std::map<double, int> n;
  for (const Run& r : runs)
    if (++n[r.u] >= 2) return true;
  return false;
}

// Correlation of the statistics' run-to-run noise: from the runs' deviations from their
// point's mean (replicates) or from each model (no replicates).
Eigen::MatrixXd StatCorrelation(const std::vector<std::vector<Run>>& runs,
                                const std::vector<std::shared_ptr<const ResponseModel>>& models,
                                bool replicates) {
  const auto k = static_cast<Eigen::Index>(runs.size());
  Eigen::MatrixXd r = Eigen::MatrixXd::Identity(k, k);
  if (k < 2) return r;
  const std::size_t n = runs[0].size();
  Eigen::MatrixXd dev(static_cast<Eigen::Index>(n), k);
  for (Eigen::Index s = 0; s < k; ++s) {
    std::map<double, std::pair<double, int>> mean;
    for (const Run& x : runs[s]) {
      mean[x.u].first += x.y;
      mean[x.u].second += 1;
    }
    for (std::size_t i = 0; i < n; ++i) {
      const Run& x = runs[s][i];
      const auto& [sum, cnt] = mean[x.u];
      dev(static_cast<Eigen::Index>(i), s) =
          replicates ? (cnt >= 2 ? x.y - sum / cnt : 0.0) : x.y - models[s]->Predict(x.u).mean;
    }
  }
  for (Eigen::Index a = 0; a < k; ++a) {
    for (Eigen::Index b = a + 1; b < k; ++b) {
      const double saa = dev.col(a).squaredNorm(), sbb = dev.col(b).squaredNorm();
      const double c = saa > 0 && sbb > 0 ? dev.col(a).dot(dev.col(b)) / std::sqrt(saa * sbb) : 0;
      r(a, b) = r(b, a) = std::clamp(c, -0.99, 0.99);
    }
  }
  return r;
}

Fitted Fit(const std::vector<Condition>& conditions, const CalibrationOptions& o,
           const std::vector<Evaluation>& evals) {
  Fitted f;
  f.conditions = &conditions;
  f.u_lo = std::log(o.gamma_min_mj_m2);
  f.u_hi = std::log(o.gamma_max_mj_m2);
  for (std::size_t c = 0; c < conditions.size(); ++c) {
    const Condition& cond = conditions[c];
    const std::size_t k = cond.statistics.size();
    std::vector<std::vector<Run>> runs(k);
    for (std::size_t s = 0; s < k; ++s) runs[s] = RunsOf(evals, static_cast<int>(c), s);
    const bool replicates = HasReplicates(runs[0]);
    ConditionFit cf;
    cf.name = cond.name;
    std::vector<std::shared_ptr<const ResponseModel>> ms;
    for (std::size_t s = 0; s < k; ++s) {
      NoiseModel noise;
      if (!cond.known_noise_sd.empty()) {
        noise = KnownNoise(cond.known_noise_sd.at(s), cond.known_seed_correlation);
      } else if (o.noise == NoiseEstimate::kReplicates ||
                 (o.noise == NoiseEstimate::kAuto && replicates)) {
        noise = NoiseFromReplicates(runs[s], o.assumed_seed_correlation);
      } else {
        noise = NoiseFromResiduals(runs[s], o.assumed_seed_correlation);
      }
      f.noise_dof = std::min(f.noise_dof, noise.dof);
      ModelChoice choice = ChooseModel(runs[s], noise, o.model);
      StatisticFit sf;
      sf.name = cond.statistics[s];
      sf.model = choice.model->Name();
      sf.cv_scores = choice.cv_scores;
      sf.noise = noise;
      std::map<double, std::pair<double, int>> pts;
      for (const Run& r : runs[s]) {
        pts[r.u].first += r.y;
        pts[r.u].second += 1;
      }
      for (const auto& [u, p] : pts) {
        sf.u.push_back(u);
        sf.mean.push_back(p.first / p.second);
        sf.runs.push_back(p.second);
        sf.prediction.push_back(choice.model->Predict(u));
      }
      ms.push_back(std::shared_ptr<const ResponseModel>(std::move(choice.model)));
      cf.statistics.push_back(std::move(sf));
    }
    Eigen::MatrixXd corr =
        cond.known_noise_sd.empty()
            ? StatCorrelation(runs, ms, replicates)
            : Eigen::MatrixXd::Identity(static_cast<Eigen::Index>(k), static_cast<Eigen::Index>(k));
    cf.stat_correlation = k >= 2 ? corr(0, 1) : 0.0;
    f.stat_corr.push_back(corr);
    f.models.push_back(std::move(ms));
    f.fits.push_back(std::move(cf));
  }
  return f;
}

struct Terms {
  Eigen::VectorXd r, g;   // residual, d model / du
  Eigen::MatrixXd c, cm;  // total covariance, the model's part
};

Terms TermsAt(const Fitted& f, const Models& models, std::size_t c, double u) {
  const Condition& cond = (*f.conditions)[c];
  const auto k = static_cast<Eigen::Index>(cond.statistics.size());
  Terms t;
  t.r.resize(k);
  t.g.resize(k);
  Eigen::VectorXd sd(k);
  for (Eigen::Index s = 0; s < k; ++s) {
    const Prediction p = models[c][static_cast<std::size_t>(s)]->Predict(u);
    t.r(s) = p.mean - cond.target(s);
    t.g(s) = p.slope;
    sd(s) = std::sqrt(p.variance);
  }
  t.cm = sd.asDiagonal() * f.stat_corr[c] * sd.asDiagonal();
  t.c = cond.target_cov + t.cm;
  return t;
}

double Chi2(const Fitted& f, const Models& models, double u) {
  double chi2 = 0.0;
  for (std::size_t c = 0; c < models.size(); ++c) {
    const Terms t = TermsAt(f, models, c, u);
    chi2 += t.r.dot(t.c.ldlt().solve(t.r));
  }
  return chi2;
}

// Fisher information of u (C held fixed) and its split into the measurement's and the
// models' shares of var(û).
struct Info {
  double info = 0.0, var_target = 0.0, var_model = 0.0;
};

Info InfoAt(const Fitted& f, const Models& models, double u) {
  Info in;
  double vt = 0.0, vm = 0.0;
  for (std::size_t c = 0; c < models.size(); ++c) {
    const Terms t = TermsAt(f, models, c, u);
    const Eigen::VectorXd w = t.c.ldlt().solve(t.g);
    in.info += t.g.dot(w);
    vt += w.dot((*f.conditions)[c].target_cov * w);
    vm += w.dot(t.cm * w);
  }
  if (in.info > 0) {
    in.var_target = vt / (in.info * in.info);
    in.var_model = vm / (in.info * in.info);
  }
  return in;
}

class Residual final : public ceres::CostFunction {
 public:
  Residual(const ResponseModel* const* models, Eigen::VectorXd target, Eigen::MatrixXd l_inv)
      : models_(models), target_(std::move(target)), l_inv_(std::move(l_inv)) {
    set_num_residuals(static_cast<int>(target_.size()));
    mutable_parameter_block_sizes()->push_back(1);
  }
  bool Evaluate(double const* const* p, double* residuals, double** jacobians) const override {
    const auto k = target_.size();
    Eigen::VectorXd r(k), g(k);
    for (Eigen::Index s = 0; s < k; ++s) {
      const Prediction pr = models_[s]->Predict(p[0][0]);
      r(s) = pr.mean - target_(s);
      g(s) = pr.slope;
    }
    Eigen::Map<Eigen::VectorXd>(residuals, k) = l_inv_ * r;
    if (jacobians && jacobians[0]) Eigen::Map<Eigen::VectorXd>(jacobians[0], k) = l_inv_ * g;
    return true;
  }

 private:
  const ResponseModel* const* models_;
  Eigen::VectorXd target_;
  Eigen::MatrixXd l_inv_;
};

// Ceres on the response models, C re-weighted at each outer iterate; σ(û) from Ceres's
// covariance (NaN where it is singular: a flat response).
std::pair<double, double> SolveCeres(const Fitted& f, double u0) {
  double u = u0, sigma = std::numeric_limits<double>::quiet_NaN();
  std::vector<std::vector<const ResponseModel*>> raw(f.models.size());
  for (std::size_t c = 0; c < f.models.size(); ++c)
    for (const auto& m : f.models[c]) raw[c].push_back(m.get());
  for (int outer = 0; outer < 20; ++outer) {
    const double start = u;
    ceres::Problem::Options po;
    ceres::Problem problem(po);
    double x = u;
    for (std::size_t c = 0; c < f.models.size(); ++c) {
      const Terms t = TermsAt(f, f.models, c, u);
      // C is a covariance; a (near-)singular one — a rank-deficient sample covariance of few
      // layers and a model of no variance — gets a jitter of its scale so that it whitens.
      Eigen::LLT<Eigen::MatrixXd> llt(t.c);
      for (double jitter = 1e-12; llt.info() != Eigen::Success && jitter < 1.0; jitter *= 100) {
        llt.compute(t.c + jitter * t.c.diagonal().cwiseAbs().maxCoeff() *
                              Eigen::MatrixXd::Identity(t.c.rows(), t.c.cols()));
      }
      if (llt.info() != Eigen::Success)
        throw std::runtime_error("calibration: the residual covariance is not positive definite");
      const Eigen::MatrixXd l = llt.matrixL();
      const Eigen::MatrixXd l_inv =
          l.triangularView<Eigen::Lower>().solve(Eigen::MatrixXd::Identity(l.rows(), l.cols()));
      problem.AddResidualBlock(new Residual(raw[c].data(), (*f.conditions)[c].target, l_inv),
                               nullptr, &x);
    }
    problem.SetParameterLowerBound(&x, 0, f.u_lo);
    problem.SetParameterUpperBound(&x, 0, f.u_hi);
    const ceres::Solver::Options so = TightSolverOptions();
    ceres::Solver::Summary summary;
    ceres::Solve(so, &problem, &summary);
    u = x;
    const ceres::Covariance::Options co = CovarianceOptions();
    ceres::Covariance cov(co);
    std::vector<std::pair<const double*, const double*>> blocks = {{&x, &x}};
    double var = 0.0;
    if (cov.Compute(blocks, &problem) && cov.GetCovarianceBlock(&x, &x, &var) && var > 0 &&
        std::isfinite(var)) {
      sigma = std::sqrt(var);
    } else {
      sigma = std::numeric_limits<double>::quiet_NaN();
    }
    if (std::abs(u - start) < 1e-9) break;
  }
  return {u, sigma};
}

void Solve(const Fitted& f, const CalibrationOptions& o, CalibrationResult& res) {
  const int np = std::max(o.profile_points, 11);
  res.profile_u.resize(static_cast<std::size_t>(np));
  std::vector<double> chi2(static_cast<std::size_t>(np));
  std::size_t best = 0;
  for (int i = 0; i < np; ++i) {
    const double u = f.u_lo + (f.u_hi - f.u_lo) * i / (np - 1);
    res.profile_u[static_cast<std::size_t>(i)] = u;
    chi2[static_cast<std::size_t>(i)] = Chi2(f, f.models, u);
    if (chi2[static_cast<std::size_t>(i)] < chi2[best]) best = static_cast<std::size_t>(i);
  }
  for (double c : chi2) {
    if (!std::isfinite(c)) {
      throw std::runtime_error(
          "calibration: the objective is not finite over the prior range (a statistic or its "
          "covariance is NaN or infinite)");
    }
  }
  const auto solved = SolveCeres(f, res.profile_u[best]);
  const double u_hat = solved.first, sigma = solved.second;
  const double chi2_hat = std::min(Chi2(f, f.models, u_hat), chi2[best]);
  res.gamma_hat_mj_m2 = std::exp(u_hat);
  res.sigma_ln_gamma = sigma;
  res.chi2_min = chi2_hat;
  res.profile_dchi2.resize(chi2.size());
  for (std::size_t i = 0; i < chi2.size(); ++i) res.profile_dchi2[i] = chi2[i] - chi2_hat;
  // Degrees of freedom of var(û): measurement and noise estimates combined.
  double target_dof = std::numeric_limits<double>::infinity();
  for (const Condition& c : *f.conditions) target_dof = std::min(target_dof, c.target_dof);
  const Info in = InfoAt(f, f.models, u_hat);
  auto term = [](double v, double nu) { return std::isfinite(nu) ? v * v / nu : 0.0; };
  const double den = term(in.var_target, target_dof) + term(in.var_model, f.noise_dof);
  const double tot = in.var_target + in.var_model;
  res.dof = den > 0 ? tot * tot / den
                    : (tot > 0 ? std::numeric_limits<double>::infinity()
                               : std::min(target_dof, f.noise_dof));
  if (!(res.dof > 0.5)) res.dof = 0.5;
  res.gamma_intervals.clear();
  const std::vector<double>& pu = res.profile_u;
  const std::vector<double>& d = res.profile_dchi2;
  for (double level : kLevels) {
    const double q = DeltaChi2Threshold(level, res.dof);
    std::size_t first = d.size(), last = 0;
    int runs_in = 0;
    bool inside = false;
    for (std::size_t i = 0; i < d.size(); ++i) {
      if (d[i] <= q) {
        first = std::min(first, i);
        last = i;
        if (!inside) ++runs_in;
        inside = true;
      } else {
        inside = false;
      }
    }
    Interval iv;
    iv.level = level;
    if (first == d.size()) {
      // The grid missed a minimum narrower than its step: bisect outwards from û to the grid
      // points on either side.
      std::size_t i = 0;
      while (i + 2 < pu.size() && pu[i + 1] < u_hat) ++i;
      auto outwards = [&](double out) {
        double a = u_hat, b = out;
        for (int it = 0; it < 60; ++it) {
          const double m = 0.5 * (a + b);
          (Chi2(f, f.models, m) - chi2_hat <= q ? a : b) = m;
        }
        return 0.5 * (a + b);
      };
      iv.lo = std::exp(outwards(pu[i]));
      iv.hi = std::exp(outwards(pu[i + 1]));
      iv.kind = IntervalKind::kInterval;
      res.gamma_intervals.push_back(iv);
      continue;
    }
    // The crossing between a grid point inside and one outside, by bisection on χ² itself.
    auto cross = [&](std::size_t in_i, std::size_t out_i) {
      double a = pu[in_i], b = pu[out_i];
      for (int it = 0; it < 40; ++it) {
        const double m = 0.5 * (a + b);
        (Chi2(f, f.models, m) - chi2_hat <= q ? a : b) = m;
      }
      return 0.5 * (a + b);
    };
    const bool at_lo = first == 0, at_hi = last == d.size() - 1;
    const double lo = at_lo ? pu.front() : cross(first, first - 1);
    const double hi = at_hi ? pu.back() : cross(last, last + 1);
    iv.lo = std::exp(std::min(lo, u_hat));
    iv.hi = std::exp(std::max(hi, u_hat));
    iv.kind = at_lo && at_hi ? IntervalKind::kUnconstrained
              : at_lo        ? IntervalKind::kUpperBound
              : at_hi        ? IntervalKind::kLowerBound
                             : IntervalKind::kInterval;
    if (runs_in > 1) {
      res.warnings.push_back("the " + std::to_string(static_cast<int>(level * 100 + 0.5)) +
                             " % region is not one interval (the statistics are not monotone in "
                             "γ); its hull is reported");
    }
    res.gamma_intervals.push_back(iv);
  }
  const Interval& i95 = res.gamma_intervals[1];
  res.status = StatusOf(i95.kind);
  if (i95.kind == IntervalKind::kUnconstrained) {
    res.warnings.push_back(
        "the measured statistics do not constrain γ within the prior range: the simulated "
        "statistics are insensitive to γ there, or the measurement is too uncertain");
  } else if (i95.kind != IntervalKind::kInterval) {
    res.warnings.push_back("the statistics are insensitive to γ towards the " +
                           std::string(i95.kind == IntervalKind::kUpperBound ? "low" : "high") +
                           " end of the range: the answer is a bound, not a point");
  }
  res.conditions = f.fits;
}

double Width95(const CalibrationResult& r) {
  const Interval& i = r.Gamma(0.95);
  return std::log(i.hi) - std::log(i.lo);
}

// Expected var(û) over the current profile likelihood, for the given models.
double ExpectedVariance(const Fitted& f, const Models& models, const std::vector<double>& u,
                        const std::vector<double>& w) {
  const double cap = (f.u_hi - f.u_lo) * (f.u_hi - f.u_lo) / 12.0;
  double e = 0.0;
  for (std::size_t j = 0; j < u.size(); ++j) {
    if (w[j] <= 0) continue;
    const double info = InfoAt(f, models, u[j]).info;
    e += w[j] * (info > 1.0 / cap ? 1.0 / info : cap);
  }
  return e;
}

// γ to four significant digits, so that the values run are short and print exactly.
double RoundSig(double g) {
  char b[32];
  std::snprintf(b, sizeof b, "%.4g", g);
  return std::strtod(b, nullptr);
}

std::vector<double> LogGrid(double lo, double hi, int n) {
  std::vector<double> g;
  for (int i = 0; i < n; ++i)
    g.push_back(RoundSig(std::exp(std::log(lo) + (std::log(hi) - std::log(lo)) * i / (n - 1))));
  return g;
}

// The one-parameter loop's words for its model families, in its messages.
std::string ModelWordsError(const std::string& word) {
  return "calibration: model must be \"auto\", \"polynomial\", \"polynomial1\"–\"polynomial3\" or "
         "\"gp\", not \"" +
         word + "\"";
}

bool OneParameterFamily(ModelFamily f) {
  return f != ModelFamily::kPlane && f != ModelFamily::kQuadratic;
}

}  // namespace

namespace {
constexpr EnumNames<NoiseEstimate, 3> kNoiseNames = {{{NoiseEstimate::kAuto, "auto"},
                                                      {NoiseEstimate::kReplicates, "replicates"},
                                                      {NoiseEstimate::kResiduals, "residuals"}}};
constexpr EnumNames<IntervalKind, 4> kIntervalKindNames = {
    {{IntervalKind::kInterval, "interval"},
     {IntervalKind::kUpperBound, "upper_bound"},
     {IntervalKind::kLowerBound, "lower_bound"},
     {IntervalKind::kUnconstrained, "unconstrained"}}};
}  // namespace

std::string ToString(NoiseEstimate noise) { return NameOf(kNoiseNames, noise); }

NoiseEstimate ParseNoiseEstimate(const std::string& text) {
  if (const auto n = ValueNamed(kNoiseNames, text)) return *n;
  throw InputError("calibration: noise must be \"auto\", \"replicates\" or \"residuals\", not \"" +
                   text + "\"");
}

ModelFamily ParseModelFamily(const std::string& text) {
  const std::optional<ModelFamily> f = ModelFamilyNamed(text);
  if (!f || !OneParameterFamily(*f)) throw InputError(ModelWordsError(text));
  return *f;
}

std::string ToString(IntervalKind kind) { return NameOf(kIntervalKindNames, kind); }

CalibrationStatus StatusOf(IntervalKind kind95) {
  switch (kind95) {
    case IntervalKind::kInterval:
      return CalibrationStatus::kTwoSided;
    case IntervalKind::kUpperBound:
      return CalibrationStatus::kUpperBound;
    case IntervalKind::kLowerBound:
      return CalibrationStatus::kLowerBound;
    case IntervalKind::kUnconstrained:
      return CalibrationStatus::kUnconstrained;
  }
  return CalibrationStatus::kTwoSided;
}

std::string ToString(CalibrationStatus status) {
  switch (status) {
    case CalibrationStatus::kTwoSided:
      return ToString(IntervalKind::kInterval);
    case CalibrationStatus::kUpperBound:
      return ToString(IntervalKind::kUpperBound);
    case CalibrationStatus::kLowerBound:
      return ToString(IntervalKind::kLowerBound);
    case CalibrationStatus::kUnconstrained:
      return ToString(IntervalKind::kUnconstrained);
  }
  return ToString(IntervalKind::kInterval);
}

void CalibrationOptions::Check() const {
  auto fail = [](const std::string& m) { throw InputError("calibration: " + m); };
  if (!(gamma_min_mj_m2 > 0) || !(gamma_max_mj_m2 > gamma_min_mj_m2))
    fail("gamma_min_mj_m2 must be > 0 and below gamma_max_mj_m2");
  if (grid_points < 3) fail("grid_points must be ≥ 3");
  if (candidates_per_doubling < 1) fail("candidates_per_doubling must be ≥ 1");
  if (seeds.empty()) fail("seeds must hold at least one seed");
  for (std::size_t i = 0; i < seeds.size(); ++i)
    for (std::size_t j = i + 1; j < seeds.size(); ++j)
      if (seeds[i] == seeds[j]) fail("seeds must differ from one another");
  if (batch_points < 1) fail("batch_points must be ≥ 1");
  if (!(stop_shrink_fraction >= 0 && stop_shrink_fraction < 1))
    fail("stop_shrink_fraction must be in [0, 1)");
  if (noise == NoiseEstimate::kReplicates && seeds.size() < 2)
    fail("noise = \"replicates\" needs ≥ 2 seeds");
  if (!OneParameterFamily(model)) throw InputError(ModelWordsError(ToString(model)));
  if (!(assumed_seed_correlation >= 0 && assumed_seed_correlation < 1))
    fail("assumed_seed_correlation must be in [0, 1)");
  if (initial_points < 0 || (initial_points > 0 && initial_points < 3))
    fail("initial_points must be 0 (automatic) or ≥ 3");
}

int CalibrationOptions::InitialPoints(int conditions) const {
  const int s = static_cast<int>(seeds.size());
  int n0 = initial_points;
  if (n0 == 0) n0 = std::min(grid_points, budget / 2 / (s * conditions));
  if (n0 < 3 || n0 * s * conditions * 2 > budget) {
    throw InputError("calibration: a budget of " + std::to_string(budget) +
                     " DEM runs cannot hold an initial design of at least 3 points × " +
                     std::to_string(s) + " seed(s) × " + std::to_string(conditions) +
                     " condition(s) in half of it; raise calibration.budget to at least " +
                     std::to_string(6 * s * conditions) + " or use fewer seeds");
  }
  if (n0 > grid_points) {
    throw InputError("calibration: initial_points (" + std::to_string(n0) +
                     ") exceeds grid_points (" + std::to_string(grid_points) + ")");
  }
  if (model == ModelFamily::kGp && n0 < 4) {
    throw InputError(
        "calibration: model = \"gp\" needs an initial design of 4 or more points; "
        "raise calibration.budget or use model = \"auto\"");
  }
  if (PolynomialDegree(model) > 0 && n0 < PolynomialDegree(model) + 1) {
    throw InputError("calibration: model = \"" + ToString(model) +
                     "\" needs an initial design of more "
                     "points than its degree; raise calibration.budget");
  }
  return n0;
}

std::string Interval::Describe(const std::string& name, const std::string& unit,
                               const std::string& across) const {
  char b[160];
  switch (kind) {
    case IntervalKind::kInterval:
      std::snprintf(b, sizeof b, "%.4g–%.4g%s", lo, hi, unit.c_str());
      break;
    case IntervalKind::kUpperBound:
      std::snprintf(b, sizeof b, "%s < %.4g%s (bound)", name.c_str(), hi, unit.c_str());
      break;
    case IntervalKind::kLowerBound:
      std::snprintf(b, sizeof b, "%s > %.4g%s (bound)", name.c_str(), lo, unit.c_str());
      break;
    case IntervalKind::kUnconstrained:
      std::snprintf(b, sizeof b, "unconstrained %s %.4g–%.4g%s", across.c_str(), lo, hi,
                    unit.c_str());
      break;
  }
  return b;
}

const Interval& CalibrationResult::Gamma(double level) const {
  for (const Interval& i : gamma_intervals)
    if (std::abs(i.level - level) < 1e-3) return i;
  throw std::out_of_range("no interval at that level");
}

std::string CalibrationResult::StopMessage() const {
  switch (stop_reason) {
    case StopReason::kNone:
      return "";
    case StopReason::kBudgetSpent:
      return "the budget of " + std::to_string(budget) + " DEM runs is spent";
    case StopReason::kStoppedShrinking:
      return "the 95 % interval stopped shrinking (two rounds)";
    case StopReason::kCandidatesExhausted:
      return "every candidate point has been run";
  }
  return "";
}

CalibrationResult Analyse(const std::vector<Condition>& conditions,
                          const CalibrationOptions& options,
                          const std::vector<Evaluation>& evaluations) {
  options.Check();
  const Fitted f = Fit(conditions, options, evaluations);
  CalibrationResult r;
  Solve(f, options, r);
  r.evaluations = evaluations;
  return r;
}

void CheckConditions(const std::vector<Condition>& conditions) {
  if (conditions.empty()) throw InputError("calibration: no measured condition given");
  for (const Condition& c : conditions) {
    const auto k = static_cast<Eigen::Index>(c.statistics.size());
    if (k == 0 || c.target.size() != k || c.target_cov.rows() != k || c.target_cov.cols() != k)
      throw InputError("calibration: condition \"" + c.name +
                       "\" needs a target and a covariance for each statistic");
    if (!c.known_noise_sd.empty() && static_cast<Eigen::Index>(c.known_noise_sd.size()) != k)
      throw InputError("calibration: condition \"" + c.name +
                       "\": known_noise_sd needs one value per statistic");
  }
}

std::vector<Request> InitialDesign(const CalibrationOptions& o, int n_cond) {
  const int n0 = o.InitialPoints(n_cond);
  const std::vector<double> grid = LogGrid(o.gamma_min_mj_m2, o.gamma_max_mj_m2, o.grid_points);
  std::vector<Request> batch;
  for (int c = 0; c < n_cond; ++c) {
    for (int i = 0; i < n0; ++i) {
      const auto g = static_cast<std::size_t>(
          std::lround(static_cast<double>(i) * (o.grid_points - 1) / (n0 - 1)));
      for (std::uint64_t seed : o.seeds) batch.push_back({c, grid[g], seed});
    }
  }
  return batch;
}

CalibrationResult Calibrate(const std::vector<Condition>& conditions, const CalibrationOptions& o,
                            Simulator& simulator, const Progress& progress) {
  o.Check();
  CheckConditions(conditions);
  const int n_cond = static_cast<int>(conditions.size());
  const int s = static_cast<int>(o.seeds.size());
  const std::vector<double> grid = LogGrid(o.gamma_min_mj_m2, o.gamma_max_mj_m2, o.grid_points);
  std::vector<Evaluation> evals;
  auto run = [&](const std::vector<Request>& batch) {
    const std::vector<std::vector<double>> out = simulator.Evaluate(batch);
    if (out.size() != batch.size()) throw std::runtime_error("simulator returned a short batch");
    for (std::size_t i = 0; i < batch.size(); ++i) {
      if (out[i].size() !=
          conditions[static_cast<std::size_t>(batch[i].condition)].statistics.size())
        throw std::runtime_error("simulator returned the wrong number of statistics");
      for (double v : out[i]) {
        if (!std::isfinite(v)) {
          char b[200];
          std::snprintf(b, sizeof b,
                        "calibration: the run at γ = %.4g mJ/m², seed %llu gave a non-finite "
                        "statistic (an empty layer?); narrow the prior range",
                        batch[i].gamma_mj_m2, static_cast<unsigned long long>(batch[i].seed));
          throw std::runtime_error(b);
        }
      }
      evals.push_back({batch[i], out[i]});
    }
  };
  {
    const std::vector<Request> batch = InitialDesign(o, n_cond);
    if (progress) progress("initial design: " + std::to_string(batch.size()) + " runs");
    run(batch);
  }
  // Candidate points for the later rounds.
  std::vector<double> cand;
  for (int k = 0;; ++k) {
    const double g =
        o.gamma_min_mj_m2 * std::pow(2.0, static_cast<double>(k) / o.candidates_per_doubling);
    if (g > o.gamma_max_mj_m2 * (1 + 1e-9)) break;
    cand.push_back(RoundSig(g));
  }
  std::vector<double> history;
  for (int round = 1;; ++round) {
    const Fitted f = Fit(conditions, o, evals);
    CalibrationResult res;
    Solve(f, o, res);
    history.push_back(Width95(res));
    res.width95_history = history;
    res.evaluations = evals;
    res.budget = o.budget;
    if (progress) {
      char b[256];
      std::snprintf(b, sizeof b, "round %d: %zu runs, %s", round, evals.size(),
                    res.BriefReport().c_str());
      progress(b);
    }
    const int left = o.budget - static_cast<int>(evals.size());
    const std::size_t h = history.size();
    auto stalled = [&](std::size_t i) {
      return history[i - 1] - history[i] < o.stop_shrink_fraction * history[i - 1];
    };
    if (o.stop_shrink_fraction > 0 && h >= 3 && stalled(h - 1) && stalled(h - 2)) {
      res.stop_reason = StopReason::kStoppedShrinking;
      return res;
    }
    if (left < s) {
      res.stop_reason = StopReason::kBudgetSpent;
      return res;
    }
    // Next batch: greedy, each pick's runs imagined before the next is chosen. The design uses
    // a Gaussian process of each statistic whatever model predicts — for the likelihood of u
    // that weights the candidates and for the variance they would remove: its variance grows
    // away from the runs, so points go where γ is likely and the runs are thin (a line's
    // variance would send them to the ends of the range, and a line through few points can be
    // confidently wrong).
    Models models = f.models;
    for (std::size_t c = 0; c < models.size(); ++c) {
      for (std::size_t s2 = 0; s2 < models[c].size(); ++s2) {
        const std::vector<Run> runs = RunsOf(evals, static_cast<int>(c), s2);
        if (DistinctU(runs).size() >= 3)
          models[c][s2] = FitGaussianProcess(runs, f.fits[c].statistics[s2].noise);
      }
    }
    std::vector<double> pu, w;
    {
      const int np = 61;
      double lo = std::numeric_limits<double>::infinity();
      std::vector<double> chi(np);
      for (int i = 0; i < np; ++i) {
        pu.push_back(f.u_lo + (f.u_hi - f.u_lo) * i / (np - 1));
        chi[static_cast<std::size_t>(i)] = Chi2(f, models, pu.back());
        lo = std::min(lo, chi[static_cast<std::size_t>(i)]);
      }
      double sum = 0.0;
      for (double c : chi) {
        w.push_back(std::exp(-0.5 * (c - lo)));
        sum += w.back();
      }
      for (double& x : w) x /= sum;
    }
    std::vector<Request> batch;
    const int points = std::min(o.batch_points, left / s);
    std::vector<std::pair<int, double>> taken;
    for (int p = 0; p < points; ++p) {
      double best = std::numeric_limits<double>::infinity();
      int best_c = -1;
      double best_g = 0.0;
      Models best_models;
      for (int c = 0; c < n_cond; ++c) {
        for (double g : cand) {
          const double u = std::log(g);
          bool used = false;
          for (const Evaluation& e : evals)
            used |=
                e.request.condition == c && std::abs(std::log(e.request.gamma_mj_m2) - u) < 1e-9;
          for (const auto& [tc, tg] : taken) used |= tc == c && std::abs(std::log(tg) - u) < 1e-9;
          if (used) continue;
          Models trial = models;
          for (auto& m : trial[static_cast<std::size_t>(c)]) m = m->WithFantasy(u, o.seeds);
          const double e = ExpectedVariance(f, trial, pu, w);
          if (e < best) {
            best = e;
            best_c = c;
            best_g = g;
            best_models = std::move(trial);
          }
        }
      }
      if (best_c < 0) break;
      taken.emplace_back(best_c, best_g);
      models = std::move(best_models);
      for (std::uint64_t seed : o.seeds) batch.push_back({best_c, best_g, seed});
    }
    if (batch.empty()) {
      res.stop_reason = StopReason::kCandidatesExhausted;
      return res;
    }
    run(batch);
  }
}

}  // namespace spreadlab::calibration
