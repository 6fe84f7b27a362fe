#include "calibration/response.h"

#include <algorithm>
#include <cmath>
#include <functional>
#include <map>
#include <stdexcept>

#include <Eigen/Dense>

#include "layer/enum_names.h"
#include "layer/error.h"

namespace spreadlab::calibration {

namespace {

// ψ and ψ' (digamma, trigamma) by recurrence and the asymptotic series.
double Digamma(double x) {
  double r = 0.0;
  while (x < 6.0) {
    r -= 1.0 / x;
    x += 1.0;
  }
  const double f = 1.0 / (x * x);
  return r + std::log(x) - 0.5 / x -
         f * (1.0 / 12 - f * (1.0 / 120 - f * (1.0 / 252 - f * (1.0 / 240 - f / 132))));
}

double Trigamma(double x) {
  double r = 0.0;
  while (x < 6.0) {
    r += 1.0 / (x * x);
    x += 1.0;
  }
  const double f = 1.0 / (x * x);
  return r + 1.0 / x + f / 2.0 +
         f / x * (1.0 / 6 - f * (1.0 / 30 - f * (1.0 / 42 - f * (1.0 / 30))));
}

std::map<double, std::vector<std::size_t>> ByU(const std::vector<Run>& runs) {
  std::map<double, std::vector<std::size_t>> g;
  for (std::size_t i = 0; i < runs.size(); ++i) g[runs[i].u].push_back(i);
  return g;
}

Eigen::MatrixXd NoiseCovariance(const std::vector<Run>& runs, const NoiseModel& noise) {
  const auto n = static_cast<Eigen::Index>(runs.size());
  Eigen::VectorXd sd(n);
  for (Eigen::Index i = 0; i < n; ++i) sd(i) = std::sqrt(noise.Variance(runs[i].u));
  Eigen::MatrixXd s(n, n);
  for (Eigen::Index i = 0; i < n; ++i) {
    for (Eigen::Index j = 0; j < n; ++j) {
      const double c = i == j ? 1.0 : runs[i].seed == runs[j].seed ? noise.seed_correlation : 0.0;
      s(i, j) = c * sd(i) * sd(j);
    }
  }
  return s;
}

Eigen::VectorXd Values(const std::vector<Run>& runs) {
  Eigen::VectorXd y(static_cast<Eigen::Index>(runs.size()));
  for (std::size_t i = 0; i < runs.size(); ++i) y(static_cast<Eigen::Index>(i)) = runs[i].y;
  return y;
}

std::vector<Run> Fantasy(const ResponseModel& m, std::vector<Run> runs, double u,
                         const std::vector<std::uint64_t>& seeds) {
  const double y = m.Predict(u).mean;
  for (std::uint64_t s : seeds) runs.push_back({u, s, y});
  return runs;
}

class Polynomial final : public ResponseModel {
 public:
  Polynomial(std::vector<Run> runs, NoiseModel noise, int degree, double c, double s)
      : runs_(std::move(runs)), noise_(std::move(noise)), degree_(degree), c_(c), s_(s) {
    const auto n = static_cast<Eigen::Index>(runs_.size());
    const Eigen::Index p = degree_ + 1;
    if (n < p) throw std::invalid_argument("polynomial fit: fewer runs than coefficients");
    Eigen::MatrixXd x(n, p);
    for (Eigen::Index i = 0; i < n; ++i) x.row(i) = Basis(runs_[i].u).transpose();
    const Eigen::LLT<Eigen::MatrixXd> llt(NoiseCovariance(runs_, noise_));
    const Eigen::MatrixXd a = llt.matrixL().solve(x);
    const Eigen::VectorXd b = llt.matrixL().solve(Values(runs_));
    cov_ = (a.transpose() * a).ldlt().solve(Eigen::MatrixXd::Identity(p, p));
    beta_ = cov_ * (a.transpose() * b);
    const Eigen::VectorXd r = b - a * beta_;
    chi2_ = r.squaredNorm();
  }
  std::string Name() const override { return "polynomial" + std::to_string(degree_); }
  Prediction Predict(double u) const override {
    const Eigen::VectorXd x = Basis(u);
    Eigen::VectorXd dx = Eigen::VectorXd::Zero(degree_ + 1);
    const double t = (u - c_) / s_;
    for (int k = 1; k <= degree_; ++k) dx(k) = k * std::pow(t, k - 1) / s_;
    return {x.dot(beta_), dx.dot(beta_), x.dot(cov_ * x)};
  }
  std::unique_ptr<ResponseModel> WithFantasy(
      double u, const std::vector<std::uint64_t>& seeds) const override {
    return std::make_unique<Polynomial>(Fantasy(*this, runs_, u, seeds), noise_, degree_, c_, s_);
  }
  double chi2() const { return chi2_; }

 private:
  Eigen::VectorXd Basis(double u) const {
    Eigen::VectorXd x(degree_ + 1);
    const double t = (u - c_) / s_;
    double p = 1.0;
    for (int k = 0; k <= degree_; ++k, p *= t) x(k) = p;
    return x;
  }
  std::vector<Run> runs_;
  NoiseModel noise_;
  int degree_;
  double c_, s_;
  Eigen::VectorXd beta_;
  Eigen::MatrixXd cov_;
  double chi2_ = 0.0;
};

std::pair<double, double> CentreScale(const std::vector<Run>& runs) {
  const std::vector<double> u = DistinctU(runs);
  const double lo = u.front(), hi = u.back();
  return {0.5 * (lo + hi), hi > lo ? 0.5 * (hi - lo) : 1.0};
}

class GaussianProcess final : public ResponseModel {
 public:
  GaussianProcess(std::vector<Run> runs, NoiseModel noise, double amp2, double length, double c)
      : runs_(std::move(runs)), noise_(std::move(noise)), amp2_(amp2), len_(length), c_(c) {
    const auto n = static_cast<Eigen::Index>(runs_.size());
    Eigen::MatrixXd k = NoiseCovariance(runs_, noise_);
    for (Eigen::Index i = 0; i < n; ++i)
      for (Eigen::Index j = 0; j < n; ++j) k(i, j) += Kernel(runs_[i].u, runs_[j].u);
    llt_.compute(k);
    h_.resize(n, 2);
    for (Eigen::Index i = 0; i < n; ++i) h_.row(i) << 1.0, runs_[i].u - c_;
    kinv_h_ = llt_.solve(h_);
    const Eigen::Matrix2d a = h_.transpose() * kinv_h_;
    a_inv_ = a.inverse();
    const Eigen::VectorXd y = Values(runs_);
    beta_ = a_inv_ * (kinv_h_.transpose() * y);
    alpha_ = llt_.solve(y - h_ * beta_);
    // Restricted log likelihood (constants dropped).
    const Eigen::VectorXd r = y - h_ * beta_;
    double logdet = 0.0;
    const Eigen::MatrixXd l = llt_.matrixL();
    for (Eigen::Index i = 0; i < n; ++i) logdet += 2.0 * std::log(l(i, i));
    reml_ = -0.5 * r.dot(alpha_) - 0.5 * logdet - 0.5 * std::log(a.determinant());
  }
  std::string Name() const override { return "gp"; }
  Prediction Predict(double u) const override {
    const auto n = static_cast<Eigen::Index>(runs_.size());
    Eigen::VectorXd ks(n), dks(n);
    for (Eigen::Index i = 0; i < n; ++i) {
      ks(i) = Kernel(u, runs_[i].u);
      dks(i) = -(u - runs_[i].u) / (len_ * len_) * ks(i);
    }
    const Eigen::Vector2d hs(1.0, u - c_);
    const Eigen::VectorXd kinv_ks = llt_.solve(ks);
    const Eigen::Vector2d r = hs - h_.transpose() * kinv_ks;
    const double var = amp2_ - ks.dot(kinv_ks) + r.dot(a_inv_ * r);
    return {hs.dot(beta_) + ks.dot(alpha_), beta_(1) + dks.dot(alpha_), std::max(var, 0.0)};
  }
  std::unique_ptr<ResponseModel> WithFantasy(
      double u, const std::vector<std::uint64_t>& seeds) const override {
    return std::make_unique<GaussianProcess>(Fantasy(*this, runs_, u, seeds), noise_, amp2_, len_,
                                             c_);
  }
  double reml() const { return reml_; }

 private:
  double Kernel(double a, double b) const {
    const double d = (a - b) / len_;
    return amp2_ * std::exp(-0.5 * d * d);
  }
  std::vector<Run> runs_;
  NoiseModel noise_;
  double amp2_, len_, c_;
  Eigen::LLT<Eigen::MatrixXd> llt_;
  Eigen::MatrixXd h_, kinv_h_;
  Eigen::Matrix2d a_inv_;
  Eigen::Vector2d beta_;
  Eigen::VectorXd alpha_;
  double reml_ = 0.0;
};

// A model whose curve variance is scaled by the misfit cross validation found.
class Inflated final : public ResponseModel {
 public:
  Inflated(std::unique_ptr<ResponseModel> m, double scale) : m_(std::move(m)), scale_(scale) {}
  std::string Name() const override { return m_->Name(); }
  Prediction Predict(double u) const override {
    Prediction p = m_->Predict(u);
    p.variance *= scale_;
    return p;
  }
  std::unique_ptr<ResponseModel> WithFantasy(
      double u, const std::vector<std::uint64_t>& seeds) const override {
    return std::make_unique<Inflated>(m_->WithFantasy(u, seeds), scale_);
  }

 private:
  std::unique_ptr<ResponseModel> m_;
  double scale_;
};

}  // namespace

double NoiseModel::Variance(double u) const {
  return std::exp(log_var0 + log_var_slope * (u - u_ref));
}

NoiseModel KnownNoise(double sd, double seed_correlation) {
  NoiseModel n;
  n.log_var0 = 2.0 * std::log(sd);
  n.seed_correlation = seed_correlation;
  n.source = "known";
  return n;
}

std::vector<double> DistinctU(const std::vector<Run>& runs) {
  std::vector<double> u;
  for (const Run& r : runs) u.push_back(r.u);
  std::sort(u.begin(), u.end());
  u.erase(std::unique(u.begin(), u.end()), u.end());
  return u;
}

NoiseModel NoiseFromReplicates(const std::vector<Run>& runs, double assumed_rho, bool allow_slope) {
  struct Point {
    double u, s2, k;
    std::vector<std::size_t> idx;
    double mean;
  };
  std::vector<Point> pts;
  for (const auto& [u, idx] : ByU(runs)) {
    if (idx.size() < 2) continue;
    double m = 0.0;
    for (std::size_t i : idx) m += runs[i].y;
    m /= static_cast<double>(idx.size());
    double ss = 0.0;
    for (std::size_t i : idx) ss += (runs[i].y - m) * (runs[i].y - m);
    const double k = static_cast<double>(idx.size() - 1);
    pts.push_back({u, ss / k, k, idx, m});
  }
  if (pts.empty()) {
    throw InputError(
        "calibration noise: no γ was run with two or more seeds, so the run-to-run noise "
        "cannot be estimated from replicates; use seeds_per_point ≥ 2 or noise = \"residuals\"");
  }
  NoiseModel n;
  n.source = "replicates";
  double sum_k = 0.0, sum_ks2 = 0.0, sum_w = 0.0, sum_wu = 0.0;
  for (const Point& p : pts) {
    sum_k += p.k;
    sum_ks2 += p.k * p.s2;
    const double w = 1.0 / Trigamma(0.5 * p.k);
    sum_w += w;
    sum_wu += w * p.u;
  }
  const double pooled = sum_ks2 / sum_k;
  n.u_ref = sum_wu / sum_w;
  n.log_var0 = std::log(std::max(pooled, 1e-300));
  double max_k = 0.0;
  for (const Point& p : pts) max_k = std::max(max_k, p.k);
  // Degrees of freedom of the estimate once ρ is known (set below): the seeds' common part is
  // seen once per seed however many points share it.
  auto dof_with = [&](double rho, double independent_dof) {
    return 1.0 / (rho * rho / max_k + (1.0 - rho) * (1.0 - rho) / independent_dof);
  };
  double independent_dof = sum_k;
  if (allow_slope && pts.size() >= 4 && pooled > 0.0) {
    // ln s² is unbiased for ln σ² after the ψ correction; Var ln s² = ψ'(k/2).
    double sw = 0.0, swz = 0.0, swx = 0.0, swxx = 0.0, swxz = 0.0;
    for (const Point& p : pts) {
      if (p.s2 <= 0.0) continue;  // no spread at all: ln s² undefined
      const double w = 1.0 / Trigamma(0.5 * p.k);
      sw += w;
      const double z = std::log(p.s2) - (Digamma(0.5 * p.k) - std::log(0.5 * p.k));
      const double x = p.u - n.u_ref;
      swz += w * z;
      swx += w * x;
      swxx += w * x * x;
      swxz += w * x * z;
    }
    const double det = sw * swxx - swx * swx;
    if (det > 0.0) {
      const double slope = (sw * swxz - swx * swz) / det;
      const double se = std::sqrt(sw / det);
      if (std::abs(slope) > 2.0 * se) {  // only a slope the replicates can tell from zero
        n.log_var_slope = slope;
        n.log_var0 = (swz - slope * swx) / sw;
        independent_dof = sum_k - 1.0;
      }
    }
  }
  // ρ: do the seeds' deviations from each point's mean agree between points?
  double num = 0.0, den = 0.0;
  std::size_t n_num = 0, n_den = 0;
  for (std::size_t a = 0; a < pts.size(); ++a) {
    const double sa = std::sqrt(n.Variance(pts[a].u));
    for (std::size_t i : pts[a].idx) {
      const double wa = (runs[i].y - pts[a].mean) / sa;
      den += wa * wa;
      ++n_den;
      for (std::size_t b = a + 1; b < pts.size(); ++b) {
        const double sb = std::sqrt(n.Variance(pts[b].u));
        for (std::size_t j : pts[b].idx) {
          if (runs[j].seed != runs[i].seed) continue;
          num += wa * (runs[j].y - pts[b].mean) / sb;
          ++n_num;
        }
      }
    }
  }
  if (n_num > 0 && den > 0.0) {
    n.seed_correlation = std::clamp(
        (num / static_cast<double>(n_num)) / (den / static_cast<double>(n_den)), 0.0, 0.99);
    // Fewer than ten seeds show the seeds' common part too few times to rule it out, so the
    // estimate is not allowed below the assumption.
    if (max_k < 9.0 && n.seed_correlation < assumed_rho) {
      n.seed_correlation = assumed_rho;
      n.correlation_assumed = true;
    }
  } else {
    n.seed_correlation = assumed_rho;
    n.correlation_assumed = true;
  }
  n.dof = dof_with(n.seed_correlation, independent_dof);
  return n;
}

NoiseModel NoiseFromResiduals(const std::vector<Run>& runs, double assumed_rho) {
  const std::size_t distinct = DistinctU(runs).size();
  if (distinct < 3) {
    throw InputError(
        "calibration noise: estimating the noise from residuals needs runs at three or more "
        "values of γ; add points or use seeds_per_point ≥ 2");
  }
  const int degree = distinct >= 4 ? 2 : 1;
  NoiseModel unit;
  unit.seed_correlation = assumed_rho;
  const auto [c, s] = CentreScale(runs);
  const Polynomial fit(runs, unit, degree, c, s);
  const double dof = static_cast<double>(runs.size()) - (degree + 1);
  NoiseModel n;
  n.source = "residuals";
  n.seed_correlation = assumed_rho;
  n.correlation_assumed = true;
  n.log_var0 = std::log(std::max(fit.chi2() / dof, 1e-300));
  n.dof = dof;
  return n;
}

std::unique_ptr<ResponseModel> FitPolynomial(const std::vector<Run>& runs, const NoiseModel& noise,
                                             int degree) {
  const auto [c, s] = CentreScale(runs);
  return std::make_unique<Polynomial>(runs, noise, degree, c, s);
}

std::unique_ptr<ResponseModel> FitGaussianProcess(const std::vector<Run>& runs,
                                                  const NoiseModel& noise) {
  const std::vector<double> u = DistinctU(runs);
  const double span = std::max(u.back() - u.front(), 1e-6);
  const double c = 0.5 * (u.front() + u.back());
  double mean = 0.0, var = 0.0, noise_var = 0.0;
  for (const Run& r : runs) mean += r.y;
  mean /= static_cast<double>(runs.size());
  for (const Run& r : runs) {
    var += (r.y - mean) * (r.y - mean);
    noise_var += noise.Variance(r.u);
  }
  var /= static_cast<double>(runs.size());
  noise_var /= static_cast<double>(runs.size());
  const double v0 = std::max({var, noise_var, 1e-300});
  std::unique_ptr<GaussianProcess> best;
  for (double lf : {0.2, 0.3, 0.5, 0.8, 1.2, 2.0, 3.0}) {
    for (int e = -8; e <= 4; ++e) {
      auto gp = std::make_unique<GaussianProcess>(runs, noise, v0 * std::pow(10.0, 0.5 * e),
                                                  lf * span, c);
      if (std::isfinite(gp->reml()) && (!best || gp->reml() > best->reml())) best = std::move(gp);
    }
  }
  if (!best) throw std::runtime_error("Gaussian-process fit failed for every hyperparameter");
  return best;
}

namespace {
constexpr EnumNames<ModelFamily, 8> kModelFamilyNames = {
    {{ModelFamily::kAuto, "auto"},
     {ModelFamily::kPolynomial, "polynomial"},
     {ModelFamily::kPolynomial1, "polynomial1"},
     {ModelFamily::kPolynomial2, "polynomial2"},
     {ModelFamily::kPolynomial3, "polynomial3"},
     {ModelFamily::kGp, "gp"},
     {ModelFamily::kPlane, "plane"},
     {ModelFamily::kQuadratic, "quadratic"}}};
}  // namespace

std::string ToString(ModelFamily family) { return NameOf(kModelFamilyNames, family); }

std::optional<ModelFamily> ModelFamilyNamed(const std::string& text) {
  return ValueNamed(kModelFamilyNames, text);
}

int PolynomialDegree(ModelFamily family) {
  switch (family) {
    case ModelFamily::kPolynomial1:
      return 1;
    case ModelFamily::kPolynomial2:
      return 2;
    case ModelFamily::kPolynomial3:
      return 3;
    default:
      return 0;
  }
}

ModelChoice ChooseModel(const std::vector<Run>& runs, const NoiseModel& noise, ModelFamily family) {
  const std::vector<double> u = DistinctU(runs);
  const std::size_t n = u.size();
  if (n < 2) {
    throw InputError("calibration: a response model needs runs at two or more values of γ");
  }
  struct Candidate {
    std::string name;
    std::function<std::unique_ptr<ResponseModel>(const std::vector<Run>&)> fit;
  };
  std::vector<Candidate> cands;
  const int degree = PolynomialDegree(family);  // 0: any degree, cross validation picks
  if (family == ModelFamily::kAuto || family == ModelFamily::kPolynomial || degree > 0) {
    for (int d = 1; d <= 3; ++d) {
      if (degree > 0 && d != degree) continue;
      if (n >= static_cast<std::size_t>(d) + 2 || (d == 1 && n < 3) ||
          (d == degree && n >= static_cast<std::size_t>(d) + 1)) {
        cands.push_back({"polynomial" + std::to_string(d), [&noise, d](const std::vector<Run>& r) {
                           return FitPolynomial(r, noise, d);
                         }});
      }
    }
  }
  if ((family == ModelFamily::kAuto || family == ModelFamily::kGp) && n >= 4) {
    cands.push_back(
        {"gp", [&noise](const std::vector<Run>& r) { return FitGaussianProcess(r, noise); }});
  }
  if (cands.empty()) {
    throw InputError("calibration: response model \"" + ToString(family) +
                     "\" needs runs at more values of γ (or use model = \"auto\")");
  }
  ModelChoice choice;
  if (cands.size() == 1 || n < 3) {
    choice.model = cands.front().fit(runs);
    return choice;
  }
  const auto groups = ByU(runs);
  double best = std::numeric_limits<double>::infinity();
  std::size_t best_k = 0;
  std::vector<double> misfit(cands.size(), 0.0);  // mean z² at interior held-out points
  for (std::size_t k = 0; k < cands.size(); ++k) {
    double score = 0.0, z2 = 0.0;
    int interior = 0;
    for (const auto& [uh, idx] : groups) {
      std::vector<Run> train;
      for (const Run& r : runs)
        if (r.u != uh) train.push_back(r);
      const Prediction p = cands[k].fit(train)->Predict(uh);
      double ybar = 0.0;
      for (std::size_t i : idx) ybar += runs[i].y;
      ybar /= static_cast<double>(idx.size());
      const double v = p.variance + noise.Variance(uh) / static_cast<double>(idx.size());
      // Calibration interpolates, never extrapolates: with enough points only the interior
      // ones are scored (an end point held out tests extrapolation, which is never used).
      const bool inner = uh != u.front() && uh != u.back();
      if (inner || n < 5) score += (ybar - p.mean) * (ybar - p.mean) / v + std::log(v);
      if (inner) {
        z2 += (ybar - p.mean) * (ybar - p.mean) / v;
        ++interior;
      }
    }
    misfit[k] = interior >= 2 ? z2 / interior : 1.0;
    choice.cv_scores.emplace_back(cands[k].name, score);
    if (score < best) {
      best = score;
      best_k = k;
    }
  }
  // Where held-out points miss the curve by more than its variance and the noise explain, the
  // misfit is the model's (a shape it cannot follow): the curve's variance is scaled by it.
  choice.inflation = std::max(1.0, misfit[best_k]);
  choice.model = std::make_unique<Inflated>(cands[best_k].fit(runs), choice.inflation);
  return choice;
}

}  // namespace spreadlab::calibration
