#include "calibration/joint.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <map>
#include <memory>
#include <stdexcept>
#include <utility>

#include <ceres/ceres.h>
#include <Eigen/Dense>

#include "calibration/ceres_setup.h"
#include "calibration/distributions.h"
#include "calibration/response.h"
#include "layer/error.h"

namespace spreadlab::calibration {

namespace {

using Vec2 = Eigen::Vector2d;
constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();

// x = (ln γ, v) ↔ t ∈ [−1, 1]².
struct Box2 {
  Vec2 lo, hi;
  Vec2 T(const Vec2& x) const {
    return ((x - lo).array() / (hi - lo).array() * 2.0 - 1.0).matrix();
  }
  Vec2 X(const Vec2& t) const {
    return (lo.array() + (t.array() + 1.0) * 0.5 * (hi - lo).array()).matrix();
  }
  Vec2 Half() const { return 0.5 * (hi - lo); }
};

double VOf(const SecondParameter& p, double theta) { return p.log_scale ? std::log(theta) : theta; }
double ThetaOf(const SecondParameter& p, double v) { return p.log_scale ? std::exp(v) : v; }

Box2 MakeBox(const JointOptions& o) {
  return {Vec2(std::log(o.base.gamma_min_mj_m2), VOf(o.second, o.second.lo)),
          Vec2(std::log(o.base.gamma_max_mj_m2), VOf(o.second, o.second.hi))};
}

// Four significant digits, so that the values run are short and print exactly (the double
// nearest the printed value).
double RoundSig(double g) {
  if (!(g != 0) || !std::isfinite(g)) return g;
  char b[32];
  std::snprintf(b, sizeof b, "%.4g", g);
  return std::strtod(b, nullptr);
}

struct Run2 {
  Vec2 t;
  std::uint64_t seed;
  double y;
};

struct Pred2 {
  double mean = 0.0, variance = 0.0;
  Vec2 grad = Vec2::Zero();  // d mean / dt
};

// The noise covariance of runs: constant σ², ρ between runs of one seed.
Eigen::MatrixXd NoiseCov(const std::vector<Run2>& runs, double var, double rho) {
  const auto n = static_cast<Eigen::Index>(runs.size());
  Eigen::MatrixXd c(n, n);
  for (Eigen::Index i = 0; i < n; ++i)
    for (Eigen::Index j = 0; j < n; ++j)
      c(i, j) = var * (i == j ? 1.0 : runs[i].seed == runs[j].seed ? rho : 0.0);
  return c;
}

Eigen::VectorXd Values(const std::vector<Run2>& runs) {
  Eigen::VectorXd y(static_cast<Eigen::Index>(runs.size()));
  for (std::size_t i = 0; i < runs.size(); ++i) y(static_cast<Eigen::Index>(i)) = runs[i].y;
  return y;
}

class Surface {
 public:
  virtual ~Surface() = default;
  virtual std::string Name() const = 0;
  virtual Pred2 Predict(const Vec2& t) const = 0;
  virtual std::unique_ptr<Surface> WithFantasy(const Vec2& t,
                                               const std::vector<std::uint64_t>& seeds) const = 0;
};

std::vector<Run2> Fantasy(const Surface& m, std::vector<Run2> runs, const Vec2& t,
                          const std::vector<std::uint64_t>& seeds) {
  const double y = m.Predict(t).mean;
  for (std::uint64_t s : seeds) runs.push_back({t, s, y});
  return runs;
}

// Plane (degree 1) or quadratic (degree 2) by generalised least squares.
class PolySurface final : public Surface {
 public:
  PolySurface(std::vector<Run2> runs, double var, double rho, int degree)
      : runs_(std::move(runs)), var_(var), rho_(rho), degree_(degree) {
    const auto n = static_cast<Eigen::Index>(runs_.size());
    const Eigen::Index p = Size();
    if (n < p) throw std::invalid_argument("surface fit: fewer runs than coefficients");
    Eigen::MatrixXd x(n, p);
    for (Eigen::Index i = 0; i < n; ++i) x.row(i) = Basis(runs_[i].t).transpose();
    const Eigen::LLT<Eigen::MatrixXd> llt(NoiseCov(runs_, var_, rho_));
    const Eigen::MatrixXd a = llt.matrixL().solve(x);
    const Eigen::VectorXd b = llt.matrixL().solve(Values(runs_));
    // The points must determine every coefficient (a quadratic on the centre and the corners
    // alone cannot tell t0² from t1²).
    if (Eigen::ColPivHouseholderQR<Eigen::MatrixXd>(a).rank() < p)
      throw std::invalid_argument("surface fit: the points do not determine a " + Name());
    cov_ = (a.transpose() * a).ldlt().solve(Eigen::MatrixXd::Identity(p, p));
    beta_ = cov_ * (a.transpose() * b);
  }
  std::string Name() const override { return degree_ == 1 ? "plane" : "quadratic"; }
  Pred2 Predict(const Vec2& t) const override {
    const Eigen::VectorXd x = Basis(t);
    Eigen::VectorXd d0 = Eigen::VectorXd::Zero(Size()), d1 = Eigen::VectorXd::Zero(Size());
    d0(1) = 1.0;
    d1(2) = 1.0;
    if (degree_ == 2) {
      d0(3) = 2 * t(0);
      d0(4) = t(1);
      d1(4) = t(0);
      d1(5) = 2 * t(1);
    }
    return {x.dot(beta_), x.dot(cov_ * x), Vec2(d0.dot(beta_), d1.dot(beta_))};
  }
  std::unique_ptr<Surface> WithFantasy(const Vec2& t,
                                       const std::vector<std::uint64_t>& seeds) const override {
    return std::make_unique<PolySurface>(Fantasy(*this, runs_, t, seeds), var_, rho_, degree_);
  }
  Eigen::Index Size() const { return degree_ == 1 ? 3 : 6; }

 private:
  Eigen::VectorXd Basis(const Vec2& t) const {
    Eigen::VectorXd x(Size());
    x(0) = 1.0;
    x(1) = t(0);
    x(2) = t(1);
    if (degree_ == 2) {
      x(3) = t(0) * t(0);
      x(4) = t(0) * t(1);
      x(5) = t(1) * t(1);
    }
    return x;
  }
  std::vector<Run2> runs_;
  double var_, rho_;
  int degree_;
  Eigen::VectorXd beta_;
  Eigen::MatrixXd cov_;
};

// Universal kriging: a linear trend plus an anisotropic squared-exponential process.
class GpSurface final : public Surface {
 public:
  GpSurface(std::vector<Run2> runs, double var, double rho, double amp2, Vec2 len)
      : runs_(std::move(runs)), var_(var), rho_(rho), amp2_(amp2), len_(len) {
    const auto n = static_cast<Eigen::Index>(runs_.size());
    Eigen::MatrixXd k = NoiseCov(runs_, var_, rho_);
    for (Eigen::Index i = 0; i < n; ++i)
      for (Eigen::Index j = 0; j < n; ++j) k(i, j) += Kernel(runs_[i].t, runs_[j].t);
    // A jitter of the scale keeps duplicated points without noise factorisable.
    k.diagonal().array() += 1e-10 * (amp2_ + var_);
    llt_.compute(k);
    h_.resize(n, 3);
    for (Eigen::Index i = 0; i < n; ++i) h_.row(i) << 1.0, runs_[i].t(0), runs_[i].t(1);
    kinv_h_ = llt_.solve(h_);
    a_inv_ = (h_.transpose() * kinv_h_).inverse();
    const Eigen::VectorXd y = Values(runs_);
    beta_ = a_inv_ * (kinv_h_.transpose() * y);
    resid_ = y - h_ * beta_;
    alpha_ = llt_.solve(resid_);
    // Restricted log likelihood (up to a constant).
    const Eigen::MatrixXd l = llt_.matrixL();
    double logdet = 0.0;
    for (Eigen::Index i = 0; i < n; ++i) logdet += 2.0 * std::log(l(i, i));
    reml_ =
        -0.5 * (logdet + std::log((h_.transpose() * kinv_h_).determinant()) + resid_.dot(alpha_));
  }
  std::string Name() const override { return "gp"; }
  Pred2 Predict(const Vec2& t) const override {
    const auto n = static_cast<Eigen::Index>(runs_.size());
    Eigen::VectorXd kv(n);
    Eigen::MatrixXd dk(n, 2);
    for (Eigen::Index i = 0; i < n; ++i) {
      kv(i) = Kernel(t, runs_[i].t);
      for (int d = 0; d < 2; ++d) dk(i, d) = -kv(i) * (t(d) - runs_[i].t(d)) / (len_(d) * len_(d));
    }
    const Eigen::Vector3d h(1.0, t(0), t(1));
    Pred2 p;
    p.mean = h.dot(beta_) + kv.dot(alpha_);
    p.grad = Vec2(beta_(1), beta_(2)) + dk.transpose() * alpha_;
    const Eigen::VectorXd kinv_k = llt_.solve(kv);
    const Eigen::Vector3d r = h - kinv_h_.transpose() * kv;
    p.variance = std::max(0.0, amp2_ - kv.dot(kinv_k) + r.dot(a_inv_ * r));
    return p;
  }
  std::unique_ptr<Surface> WithFantasy(const Vec2& t,
                                       const std::vector<std::uint64_t>& seeds) const override {
    return std::make_unique<GpSurface>(Fantasy(*this, runs_, t, seeds), var_, rho_, amp2_, len_);
  }
  double reml() const { return reml_; }
  double amp2() const { return amp2_; }
  Vec2 len() const { return len_; }

 private:
  double Kernel(const Vec2& a, const Vec2& b) const {
    const Vec2 z = ((a - b).array() / len_.array()).matrix();
    return amp2_ * std::exp(-0.5 * z.squaredNorm());
  }
  std::vector<Run2> runs_;
  double var_, rho_, amp2_;
  Vec2 len_;
  Eigen::LLT<Eigen::MatrixXd> llt_;
  Eigen::MatrixXd h_, kinv_h_;
  Eigen::Matrix3d a_inv_;
  Eigen::VectorXd beta_, resid_, alpha_;
  double reml_ = 0.0;
};

std::unique_ptr<GpSurface> FitGp(const std::vector<Run2>& runs, double var, double rho) {
  // The amplitude relative to the spread of the values about a plane.
  const Eigen::VectorXd y = Values(runs);
  const double spread = std::max((y.array() - y.mean()).square().mean(), 1e-12 * (1 + var));
  std::unique_ptr<GpSurface> best;
  for (double a : {0.03, 0.1, 0.3, 1.0, 3.0, 10.0}) {
    for (double l0 : {0.35, 0.7, 1.4, 2.8}) {
      for (double l1 : {0.35, 0.7, 1.4, 2.8}) {
        auto g = std::make_unique<GpSurface>(runs, var, rho, a * spread, Vec2(l0, l1));
        if (std::isfinite(g->reml()) && (!best || g->reml() > best->reml())) best = std::move(g);
      }
    }
  }
  if (!best) throw std::runtime_error("surface fit: no Gaussian process could be fitted");
  return best;
}

// A model with its variance scaled (the cross-validation misfit).
class Inflated final : public Surface {
 public:
  Inflated(std::unique_ptr<Surface> m, double f) : m_(std::move(m)), f_(f) {}
  std::string Name() const override { return m_->Name(); }
  Pred2 Predict(const Vec2& t) const override {
    Pred2 p = m_->Predict(t);
    p.variance *= f_;
    return p;
  }
  std::unique_ptr<Surface> WithFantasy(const Vec2& t,
                                       const std::vector<std::uint64_t>& seeds) const override {
    return std::make_unique<Inflated>(m_->WithFantasy(t, seeds), f_);
  }

 private:
  std::unique_ptr<Surface> m_;
  double f_;
};

std::map<std::pair<double, double>, std::vector<std::size_t>> ByPoint(
    const std::vector<Run2>& runs) {
  std::map<std::pair<double, double>, std::vector<std::size_t>> g;
  for (std::size_t i = 0; i < runs.size(); ++i) g[{runs[i].t(0), runs[i].t(1)}].push_back(i);
  return g;
}

std::unique_ptr<Surface> FitFamily(ModelFamily family, const std::vector<Run2>& runs, double var,
                                   double rho) {
  if (family == ModelFamily::kPlane) return std::make_unique<PolySurface>(runs, var, rho, 1);
  if (family == ModelFamily::kQuadratic) return std::make_unique<PolySurface>(runs, var, rho, 2);
  return FitGp(runs, var, rho);
}

std::size_t MinPoints(ModelFamily family) {
  return family == ModelFamily::kPlane ? 4 : family == ModelFamily::kQuadratic ? 7 : 5;
}

struct SurfaceChoice {
  std::unique_ptr<Surface> model;
  std::vector<std::pair<std::string, double>> cv_scores;
  double inflation = 1.0;
};

// Leave one point out: the negative log predictive density of each held-out point's mean, scored
// on interior points only (strictly inside the bounding box of the others in both coordinates):
// calibration never extrapolates, and corners would judge the families on that.
SurfaceChoice ChooseSurface(const std::vector<Run2>& runs, double var, double rho,
                            ModelFamily family) {
  const auto points = ByPoint(runs);
  std::vector<ModelFamily> families;
  for (ModelFamily f : {ModelFamily::kPlane, ModelFamily::kQuadratic, ModelFamily::kGp}) {
    if (family != ModelFamily::kAuto && family != f) continue;
    if (points.size() >= MinPoints(f) || family == f) families.push_back(f);
  }
  if (families.empty()) families.push_back(ModelFamily::kPlane);
  const double inf = std::numeric_limits<double>::infinity();
  SurfaceChoice best;
  double best_score = inf, best_z2 = 1.0;
  std::string last_error;
  for (ModelFamily f : families) {
    std::unique_ptr<Surface> full;
    try {
      full = FitFamily(f, runs, var, rho);
    } catch (const std::exception& e) {
      last_error = e.what();
      best.cv_scores.push_back({ToString(f), inf});
      continue;  // the family cannot be fitted to these points at all
    }
    double score = 0.0, z2 = 0.0;
    int held = 0, failed = 0;
    for (const auto& [pt, idx] : points) {
      std::vector<Run2> rest;
      for (std::size_t i = 0; i < runs.size(); ++i) {
        if (std::find(idx.begin(), idx.end(), i) == idx.end()) rest.push_back(runs[i]);
      }
      const Vec2 at(pt.first, pt.second);
      bool interior = !rest.empty();
      for (int d = 0; d < 2 && interior; ++d) {
        double lo = inf, hi = -inf;
        for (const Run2& r : rest) {
          lo = std::min(lo, r.t(d));
          hi = std::max(hi, r.t(d));
        }
        interior = lo < at(d) && at(d) < hi;
      }
      if (!interior) continue;
      double mean = 0.0;
      for (std::size_t i : idx) mean += runs[i].y;
      mean /= static_cast<double>(idx.size());
      try {
        const std::unique_ptr<Surface> m = FitFamily(f, rest, var, rho);
        const Pred2 p = m->Predict(at);
        const double v = p.variance + var / static_cast<double>(idx.size());
        const double z = (mean - p.mean) * (mean - p.mean) / v;
        if (!std::isfinite(z) || !(v > 0)) throw std::runtime_error("no prediction");
        score += z + std::log(2 * M_PI * v);
        z2 += z;
        ++held;
      } catch (const std::exception&) {
        ++failed;  // the family cannot be fitted without this point
      }
    }
    // A family that cannot predict some interior point loses; with no interior point at all
    // the families tie (0) and the first that fits — the simplest — is taken.
    score = failed > 0 ? inf : held > 0 ? score / held : 0.0;
    best.cv_scores.push_back({ToString(f), score});
    if (!best.model || score < best_score) {
      best_score = score;
      best_z2 = held > 0 ? z2 / held : 1.0;
      best.model = std::move(full);
    }
  }
  if (!best.model) {
    throw InputError("calibration: no response surface can be fitted to these points (" +
                     last_error + "); use model = \"auto\" or a larger budget");
  }
  best.inflation = std::isfinite(best_z2) ? std::max(1.0, best_z2) : 1.0;
  best.model = std::make_unique<Inflated>(std::move(best.model), best.inflation);
  return best;
}

struct Noise2 {
  double var = 0.0, rho = 0.0, dof = std::numeric_limits<double>::infinity();
  std::string source;
};

struct Fitted2 {
  const std::vector<Condition>* conditions = nullptr;
  std::vector<std::vector<std::unique_ptr<Surface>>> models;    // [condition][statistic]
  std::vector<std::vector<std::unique_ptr<GpSurface>>> design;  // GPs for the design
  std::vector<Eigen::MatrixXd> stat_corr;
  std::vector<std::string> names;
  double noise_dof = std::numeric_limits<double>::infinity();
};

std::vector<Run2> RunsOf(const Box2& box, const SecondParameter& sp,
                         const std::vector<Evaluation>& evals, int condition, std::size_t stat) {
  std::vector<Run2> r;
  for (const Evaluation& e : evals) {
    if (e.request.condition != condition) continue;
    const Vec2 x(std::log(e.request.gamma_mj_m2), VOf(sp, e.request.theta));
    r.push_back({box.T(x), e.request.seed, e.stats.at(stat)});
  }
  return r;
}

// Pseudo-1-D runs labelled by point, for the replicate noise estimate (no slope: the label is
// not a coordinate).
std::vector<Run> Labelled(const std::vector<Run2>& runs) {
  std::map<std::pair<double, double>, double> label;
  for (const Run2& r : runs) label.emplace(std::make_pair(r.t(0), r.t(1)), 0.0);
  double k = 0.0;
  for (auto& [pt, l] : label) l = k++;
  std::vector<Run> out;
  for (const Run2& r : runs) out.push_back({label.at({r.t(0), r.t(1)}), r.seed, r.y});
  return out;
}

Noise2 EstimateNoise(const std::vector<Run2>& runs, const Condition& cond, std::size_t s,
                     const CalibrationOptions& o) {
  Noise2 n;
  if (!cond.known_noise_sd.empty()) {
    n.var = cond.known_noise_sd.at(s) * cond.known_noise_sd.at(s);
    n.rho = cond.known_seed_correlation;
    n.source = "known";
    return n;
  }
  bool replicates = false;
  for (const auto& [pt, idx] : ByPoint(runs)) replicates = replicates || idx.size() >= 2;
  if (o.noise == NoiseEstimate::kReplicates || (o.noise == NoiseEstimate::kAuto && replicates)) {
    const NoiseModel m = NoiseFromReplicates(Labelled(runs), o.assumed_seed_correlation, false);
    n.var = m.Variance(0.0);
    n.rho = m.seed_correlation;
    n.dof = m.dof;
    n.source = "replicates";
    return n;
  }
  // Residuals of a plane (ρ assumed).
  const auto pts = ByPoint(runs).size();
  if (pts < 4) {
    throw InputError("calibration: the noise cannot be estimated from the residuals of " +
                     std::to_string(pts) +
                     " points; run each point with ≥ 2 seeds or raise calibration.budget");
  }
  // σ² from the generalised residual χ² of a plane under the correlation structure of the runs
  // (unit variance, ρ between runs of one seed): the seeds' common part is in the residuals
  // only as far as the correlation says, and σ² is the total variance of one run.
  const auto nr = static_cast<Eigen::Index>(runs.size());
  Eigen::MatrixXd x(nr, 3);
  for (Eigen::Index i = 0; i < nr; ++i) x.row(i) << 1.0, runs[i].t(0), runs[i].t(1);
  const Eigen::LLT<Eigen::MatrixXd> llt(NoiseCov(runs, 1.0, o.assumed_seed_correlation));
  const Eigen::MatrixXd a = llt.matrixL().solve(x);
  const Eigen::VectorXd b = llt.matrixL().solve(Values(runs));
  const Eigen::VectorXd beta = a.colPivHouseholderQr().solve(b);
  n.var = std::max((b - a * beta).squaredNorm() / static_cast<double>(nr - 3), 1e-300);
  n.rho = o.assumed_seed_correlation;
  n.dof = static_cast<double>(nr - 3);
  n.source = "residuals";
  return n;
}

Fitted2 Fit(const std::vector<Condition>& conditions, const JointOptions& o, const Box2& box,
            const std::vector<Evaluation>& evals) {
  Fitted2 f;
  f.conditions = &conditions;
  for (std::size_t c = 0; c < conditions.size(); ++c) {
    const Condition& cond = conditions[c];
    const std::size_t k = cond.statistics.size();
    std::vector<std::vector<Run2>> runs(k);
    std::vector<std::unique_ptr<Surface>> ms;
    std::vector<std::unique_ptr<GpSurface>> ds;
    for (std::size_t s = 0; s < k; ++s) {
      runs[s] = RunsOf(box, o.second, evals, static_cast<int>(c), s);
      const Noise2 noise = EstimateNoise(runs[s], cond, s, o.base);
      f.noise_dof = std::min(f.noise_dof, noise.dof);
      SurfaceChoice choice = ChooseSurface(runs[s], noise.var, noise.rho, o.base.model);
      f.names.push_back(cond.name + ":" + cond.statistics[s] + "=" + choice.model->Name());
      ms.push_back(std::move(choice.model));
      ds.push_back(FitGp(runs[s], noise.var, noise.rho));
    }
    // The statistics' noise correlation, from the deviations about each point's mean (or about
    // the fitted surface without replicates).
    Eigen::MatrixXd corr =
        Eigen::MatrixXd::Identity(static_cast<Eigen::Index>(k), static_cast<Eigen::Index>(k));
    if (cond.known_noise_sd.empty() && k >= 2) {
      const auto n = static_cast<Eigen::Index>(runs[0].size());
      Eigen::MatrixXd dev(n, static_cast<Eigen::Index>(k));
      const auto pts = ByPoint(runs[0]);
      for (std::size_t s = 0; s < k; ++s) {
        for (const auto& [pt, idx] : pts) {
          double m = 0.0;
          for (std::size_t i : idx) m += runs[s][i].y;
          m /= static_cast<double>(idx.size());
          for (std::size_t i : idx) {
            dev(static_cast<Eigen::Index>(i), static_cast<Eigen::Index>(s)) =
                idx.size() >= 2 ? runs[s][i].y - m
                                : runs[s][i].y - ms[s]->Predict(runs[s][i].t).mean;
          }
        }
      }
      for (Eigen::Index a = 0; a < corr.rows(); ++a) {
        for (Eigen::Index b = a + 1; b < corr.cols(); ++b) {
          const double saa = dev.col(a).squaredNorm(), sbb = dev.col(b).squaredNorm();
          const double r =
              saa > 0 && sbb > 0 ? dev.col(a).dot(dev.col(b)) / std::sqrt(saa * sbb) : 0;
          corr(a, b) = corr(b, a) = std::clamp(r, -0.99, 0.99);
        }
      }
    }
    f.stat_corr.push_back(corr);
    f.models.push_back(std::move(ms));
    f.design.push_back(std::move(ds));
  }
  return f;
}

struct Terms2 {
  Eigen::VectorXd r;
  Eigen::MatrixXd g;  // k × 2, d model / dt
  Eigen::MatrixXd c;  // total covariance
};

template <typename Models>
Terms2 TermsAt(const Fitted2& f, const Models& models, std::size_t c, const Vec2& t) {
  const Condition& cond = (*f.conditions)[c];
  const auto k = static_cast<Eigen::Index>(cond.statistics.size());
  Terms2 out;
  out.r.resize(k);
  out.g.resize(k, 2);
  Eigen::VectorXd sd(k);
  for (Eigen::Index s = 0; s < k; ++s) {
    const Pred2 p = models[c][static_cast<std::size_t>(s)]->Predict(t);
    out.r(s) = p.mean - cond.target(s);
    out.g.row(s) = p.grad.transpose();
    sd(s) = std::sqrt(p.variance);
  }
  out.c = cond.target_cov + sd.asDiagonal() * f.stat_corr[c] * sd.asDiagonal();
  return out;
}

double Chi2(const Fitted2& f, const Vec2& t) {
  double chi2 = 0.0;
  for (std::size_t c = 0; c < f.models.size(); ++c) {
    const Terms2 tm = TermsAt(f, f.models, c, t);
    chi2 += tm.r.dot(tm.c.ldlt().solve(tm.r));
  }
  return chi2;
}

// L⁻¹ of a covariance, with a jitter of its scale if it is (near) singular.
Eigen::MatrixXd Whitener(const Eigen::MatrixXd& c) {
  Eigen::LLT<Eigen::MatrixXd> llt(c);
  for (double jitter = 1e-12; llt.info() != Eigen::Success && jitter < 1.0; jitter *= 100) {
    llt.compute(c + jitter * c.diagonal().cwiseAbs().maxCoeff() *
                        Eigen::MatrixXd::Identity(c.rows(), c.cols()));
  }
  if (llt.info() != Eigen::Success)
    throw std::runtime_error("calibration: the residual covariance is not positive definite");
  const Eigen::MatrixXd l = llt.matrixL();
  return l.triangularView<Eigen::Lower>().solve(Eigen::MatrixXd::Identity(l.rows(), l.cols()));
}

class Residual2 final : public ceres::CostFunction {
 public:
  Residual2(const std::vector<std::unique_ptr<Surface>>* models, Eigen::VectorXd target,
            Eigen::MatrixXd l_inv)
      : models_(models), target_(std::move(target)), l_inv_(std::move(l_inv)) {
    set_num_residuals(static_cast<int>(target_.size()));
    mutable_parameter_block_sizes()->push_back(2);
  }
  bool Evaluate(double const* const* p, double* residuals, double** jacobians) const override {
    const auto k = target_.size();
    Eigen::VectorXd r(k);
    Eigen::MatrixXd g(k, 2);
    for (Eigen::Index s = 0; s < k; ++s) {
      const Pred2 pr = (*models_)[static_cast<std::size_t>(s)]->Predict(Vec2(p[0][0], p[0][1]));
      r(s) = pr.mean - target_(s);
      g.row(s) = pr.grad.transpose();
    }
    Eigen::Map<Eigen::VectorXd>(residuals, k) = l_inv_ * r;
    if (jacobians && jacobians[0]) {
      // Row-major k × 2.
      Eigen::Map<Eigen::Matrix<double, Eigen::Dynamic, 2, Eigen::RowMajor>>(jacobians[0], k, 2) =
          l_inv_ * g;
    }
    return true;
  }

 private:
  const std::vector<std::unique_ptr<Surface>>* models_;
  Eigen::VectorXd target_;
  Eigen::MatrixXd l_inv_;
};

// Ceres from t0, C re-weighted at each outer iterate; the covariance of t (NaN if singular).
std::pair<Vec2, Eigen::Matrix2d> SolveCeres(const Fitted2& f, Vec2 t) {
  Eigen::Matrix2d cov = Eigen::Matrix2d::Constant(kNaN);
  for (int outer = 0; outer < 20; ++outer) {
    const Vec2 start = t;
    ceres::Problem problem;
    double x[2] = {t(0), t(1)};
    for (std::size_t c = 0; c < f.models.size(); ++c) {
      const Terms2 tm = TermsAt(f, f.models, c, t);
      problem.AddResidualBlock(
          new Residual2(&f.models[c], (*f.conditions)[c].target, Whitener(tm.c)), nullptr, x);
    }
    for (int d = 0; d < 2; ++d) {
      problem.SetParameterLowerBound(x, d, -1.0);
      problem.SetParameterUpperBound(x, d, 1.0);
    }
    const ceres::Solver::Options so = TightSolverOptions();
    ceres::Solver::Summary summary;
    ceres::Solve(so, &problem, &summary);
    t = Vec2(x[0], x[1]);
    const ceres::Covariance::Options co = CovarianceOptions();
    ceres::Covariance covariance(co);
    std::vector<std::pair<const double*, const double*>> blocks = {{x, x}};
    double m[4];
    if (covariance.Compute(blocks, &problem) && covariance.GetCovarianceBlock(x, x, m) &&
        std::isfinite(m[0]) && std::isfinite(m[3]) && m[0] > 0 && m[3] > 0) {
      cov << m[0], m[1], m[2], m[3];
    } else {
      cov.setConstant(kNaN);
    }
    if ((t - start).norm() < 1e-9) break;
  }
  return {t, cov};
}

// The interval {x : profile(x) − min ≤ q} on grid values `x` (ascending), ends interpolated.
Interval FromProfile(const std::vector<double>& x, const std::vector<double>& d, double q,
                     double level, bool& gaps) {
  Interval iv;
  iv.level = level;
  std::size_t first = x.size(), last = 0;
  for (std::size_t i = 0; i < x.size(); ++i) {
    if (d[i] <= q) {
      first = std::min(first, i);
      last = i;
    }
  }
  if (first == x.size())
    first = last = static_cast<std::size_t>(std::min_element(d.begin(), d.end()) - d.begin());
  for (std::size_t i = first; i <= last; ++i) gaps = gaps || d[i] > q;
  auto cross = [&](std::size_t in, std::size_t out) {
    const double a = d[in] - q, b = d[out] - q;
    const double w = b != a ? a / (a - b) : 0.5;
    return x[in] + w * (x[out] - x[in]);
  };
  const bool at_lo = first == 0, at_hi = last + 1 == x.size();
  iv.lo = at_lo ? x.front() : cross(first, first - 1);
  iv.hi = at_hi ? x.back() : cross(last, last + 1);
  iv.kind = at_lo && at_hi ? IntervalKind::kUnconstrained
            : at_lo        ? IntervalKind::kUpperBound
            : at_hi        ? IntervalKind::kLowerBound
                           : IntervalKind::kInterval;
  return iv;
}

std::string Num(double v) {
  char b[32];
  std::snprintf(b, sizeof b, "%.4g", v);
  return b;
}

// The whitened sensitivities of every statistic to t, conditions stacked: rows of L⁻¹ G.
Eigen::MatrixXd WhitenedJacobian(const Fitted2& f, const Vec2& t) {
  Eigen::MatrixXd j(0, 2);
  for (std::size_t c = 0; c < f.models.size(); ++c) {
    const Terms2 tm = TermsAt(f, f.models, c, t);
    const Eigen::MatrixXd w = Whitener(tm.c) * tm.g;
    Eigen::MatrixXd jj(j.rows() + w.rows(), 2);
    jj << j, w;
    j = jj;
  }
  return j;
}

// The Gauss–Newton covariance of t, (JᵀJ)⁻¹ for the whitened Jacobian J, NaN when singular.
Eigen::Matrix2d GaussNewtonCovariance(const Eigen::MatrixXd& j) {
  const Eigen::Matrix2d info = j.transpose() * j;
  const Eigen::JacobiSVD<Eigen::Matrix2d> svd(info);
  if (!(svd.singularValues()(1) > 1e-14 * svd.singularValues()(0)))
    return Eigen::Matrix2d::Constant(kNaN);
  return info.inverse();
}

JointResult Solve(const Fitted2& f, const JointOptions& o, const Box2& box) {
  JointResult res;
  const int np = std::max(o.profile_points, 21);
  std::vector<double> grid(static_cast<std::size_t>(np));
  for (int i = 0; i < np; ++i) grid[static_cast<std::size_t>(i)] = -1.0 + 2.0 * i / (np - 1);
  Eigen::MatrixXd chi2(np, np);
  Eigen::Index bi = 0, bj = 0;
  for (Eigen::Index i = 0; i < np; ++i) {
    for (Eigen::Index j = 0; j < np; ++j) {
      chi2(i, j) =
          Chi2(f, Vec2(grid[static_cast<std::size_t>(i)], grid[static_cast<std::size_t>(j)]));
      if (chi2(i, j) < chi2(bi, bj)) {
        bi = i;
        bj = j;
      }
    }
  }
  const Vec2 t_grid(grid[static_cast<std::size_t>(bi)], grid[static_cast<std::size_t>(bj)]);
  auto [t_hat, cov_t] = SolveCeres(f, t_grid);
  double chi2_hat = Chi2(f, t_hat);
  const bool fell_back = !(chi2_hat <= chi2(bi, bj));
  if (fell_back) {  // a local minimum worse than the grid's best
    t_hat = t_grid;
    chi2_hat = chi2(bi, bj);
  }
  const Eigen::MatrixXd jac = WhitenedJacobian(f, t_hat);
  const Eigen::Matrix2d gauss_newton = GaussNewtonCovariance(jac);
  if (fell_back) cov_t = gauss_newton;
  // Singular at the optimum (a flat direction): no covariance, rather than a pseudo-inverse
  // that would look finite and small.
  if (!gauss_newton.allFinite()) cov_t.setConstant(kNaN);
  res.chi2_min = chi2_hat;
  const Vec2 x_hat = box.X(t_hat);
  res.gamma_hat_mj_m2 = std::exp(x_hat(0));
  res.theta_hat = ThetaOf(o.second, x_hat(1));
  const Eigen::Matrix2d d = box.Half().asDiagonal();
  res.covariance = d * cov_t * d;
  res.correlation = cov_t(0, 1) / std::sqrt(cov_t(0, 0) * cov_t(1, 1));
  // Degrees of freedom: the smaller of the measurement's and the noise estimate's.
  double target_dof = std::numeric_limits<double>::infinity();
  for (const Condition& c : *f.conditions) target_dof = std::min(target_dof, c.target_dof);
  res.dof = std::min(target_dof, f.noise_dof);
  // Profiles of each parameter (the other minimised on the grid).
  std::vector<double> prof_g(static_cast<std::size_t>(np)), prof_t(static_cast<std::size_t>(np));
  for (Eigen::Index i = 0; i < np; ++i) {
    prof_g[static_cast<std::size_t>(i)] = chi2.row(i).minCoeff() - chi2_hat;
    prof_t[static_cast<std::size_t>(i)] = chi2.col(i).minCoeff() - chi2_hat;
  }
  std::vector<double> xg(static_cast<std::size_t>(np)), xt(static_cast<std::size_t>(np));
  for (std::size_t i = 0; i < grid.size(); ++i) {
    const Vec2 x = box.X(Vec2(grid[i], grid[i]));
    xg[i] = x(0);
    xt[i] = x(1);
  }
  bool gaps = false;
  for (double level : {0.6827, 0.95, 0.99}) {
    const double q = DeltaChi2Threshold(level, res.dof);
    Interval g = FromProfile(xg, prof_g, q, level, gaps);
    g.lo = std::exp(g.lo);
    g.hi = std::exp(g.hi);
    res.gamma_intervals.push_back(g);
    Interval th = FromProfile(xt, prof_t, q, level, gaps);
    th.lo = ThetaOf(o.second, th.lo);
    th.hi = ThetaOf(o.second, th.hi);
    res.theta_intervals.push_back(th);
  }
  if (gaps) {
    res.warnings.push_back(
        "a profile has more than one region below its threshold; the intervals are their hulls");
  }
  // Identifiability: the whitened sensitivities with respect to t (the prior box).
  const Eigen::JacobiSVD<Eigen::MatrixXd> svd(jac, Eigen::ComputeFullV);
  res.singular_values = Vec2(svd.singularValues()(0),
                             svd.singularValues().size() > 1 ? svd.singularValues()(1) : 0.0);
  const Vec2 weak_t = svd.matrixV().col(1);
  res.weak_direction = (d * weak_t).normalized();
  const double ratio =
      res.singular_values(0) > 0 ? res.singular_values(1) / res.singular_values(0) : 0.0;
  res.identifiable =
      ratio >= o.min_singular_ratio && std::abs(res.correlation) <= o.max_correlation;
  if (!res.identifiable && !std::isfinite(res.correlation) && ratio >= o.min_singular_ratio) {
    res.warnings.push_back(
        "the covariance of γ and " + o.second.name +
        " is singular at the optimum (the model's slopes vanish there), so they are not "
        "separately identified at this point; see their profile intervals");
  } else if (!res.identifiable) {
    const std::string v = o.second.log_scale ? "ln " + o.second.name : o.second.name;
    res.warnings.push_back(
        "γ and " + o.second.name +
        " are not separately identifiable from these statistics: the whitened sensitivities "
        "over the prior box have singular values " +
        Num(res.singular_values(0)) + " and " + Num(res.singular_values(1)) + " (ratio " +
        Num(ratio) + ", limit " + Num(o.min_singular_ratio) + "), correlation " +
        (std::isfinite(res.correlation) ? Num(res.correlation)
                                        : std::string("undefined (singular covariance)")) +
        "; the combination " + Num(res.weak_direction(0)) + "·ln γ " +
        (res.weak_direction(1) < 0 ? "− " : "+ ") + Num(std::abs(res.weak_direction(1))) + "·" + v +
        " is not determined, so the intervals stretch along it as far as the prior range "
        "allows; add a condition (another tool or speed) or a statistic that moves them "
        "differently, or fix one of them");
  }
  for (const Interval& iv : res.gamma_intervals) {
    if (iv.level == 0.95) res.status = StatusOf(iv.kind);
    if (iv.level == 0.95 && iv.kind != IntervalKind::kInterval) {
      res.warnings.push_back("γ: the 95 % interval reaches the prior range (" + ToString(iv.kind) +
                             "); the statistics do not pin γ down there");
    }
  }
  for (const Interval& iv : res.theta_intervals) {
    if (iv.level == 0.95 && iv.kind != IntervalKind::kInterval) {
      res.warnings.push_back(o.second.name + ": the 95 % interval reaches the prior range (" +
                             ToString(iv.kind) + "); the statistics do not pin it down there");
    }
  }
  res.models = f.names;
  res.second = o.second;
  return res;
}

std::vector<Vec2> InitialDesign(int n0) {
  std::vector<Vec2> pts;
  if (n0 >= 9) {
    for (double a : {-1.0, 0.0, 1.0})
      for (double b : {-1.0, 0.0, 1.0}) pts.push_back(Vec2(a, b));
    return pts;
  }
  const std::vector<Vec2> corners = {Vec2(-1, -1), Vec2(1, -1), Vec2(-1, 1), Vec2(1, 1)};
  if (n0 == 4) return corners;
  pts.push_back(Vec2(0, 0));
  for (const Vec2& c : corners) pts.push_back(c);
  for (const Vec2& e : {Vec2(0, -1), Vec2(0, 1), Vec2(-1, 0), Vec2(1, 0)}) {
    if (static_cast<int>(pts.size()) < n0) pts.push_back(e);
  }
  return pts;
}

// The point of `box` at t, rounded to the values run; the requests of it for every condition
// and seed.
std::vector<Request> RequestsAt(const Box2& box, const JointOptions& o, const Vec2& t,
                                int conditions, const std::vector<std::uint64_t>& seeds) {
  const Vec2 x = box.X(t);
  const double g = RoundSig(std::exp(x(0))), th = RoundSig(ThetaOf(o.second, x(1)));
  std::vector<Request> r;
  for (int c = 0; c < conditions; ++c)
    for (std::uint64_t s : seeds) r.push_back({c, g, s, th});
  return r;
}

// Where one more point (all seeds) most reduces the model variance, weighted by the
// likelihood of t and scaled by each target's variance.
Vec2 NextPoint(const Fitted2& f, const JointOptions& o, const std::vector<std::uint64_t>& seeds) {
  const int nw = 21;
  std::vector<Vec2> where;
  std::vector<double> weight;
  double chi2_min = std::numeric_limits<double>::infinity();
  std::vector<double> chi2s;
  for (int i = 0; i < nw; ++i) {
    for (int j = 0; j < nw; ++j) {
      const Vec2 t(-1.0 + 2.0 * i / (nw - 1), -1.0 + 2.0 * j / (nw - 1));
      where.push_back(t);
      chi2s.push_back(Chi2(f, t));
      chi2_min = std::min(chi2_min, chi2s.back());
    }
  }
  std::vector<Vec2> w_at;
  for (std::size_t k = 0; k < where.size(); ++k) {
    const double w = std::exp(-0.5 * (chi2s[k] - chi2_min));
    if (w < 1e-4) continue;
    w_at.push_back(where[k]);
    weight.push_back(w);
  }
  // The design models' current variance at those points (the same for every candidate).
  std::vector<std::vector<std::vector<double>>> before(f.design.size());
  for (std::size_t c = 0; c < f.design.size(); ++c) {
    for (const auto& gp : f.design[c]) {
      std::vector<double> v;
      for (const Vec2& t : w_at) v.push_back(gp->Predict(t).variance);
      before[c].push_back(std::move(v));
    }
  }
  Vec2 best = Vec2::Zero();
  double best_gain = -1.0;
  const int nc = std::max(o.candidates, 3);
  for (int a = 0; a < nc; ++a) {
    for (int b = 0; b < nc; ++b) {
      const Vec2 cand(-1.0 + 2.0 * a / (nc - 1), -1.0 + 2.0 * b / (nc - 1));
      double gain = 0.0;
      for (std::size_t c = 0; c < f.design.size(); ++c) {
        const Condition& cond = (*f.conditions)[c];
        for (std::size_t s = 0; s < f.design[c].size(); ++s) {
          const auto& gp = f.design[c][s];
          const std::unique_ptr<Surface> after = gp->WithFantasy(cand, seeds);
          const double scale = 1.0 / std::max(cond.target_cov(static_cast<Eigen::Index>(s),
                                                              static_cast<Eigen::Index>(s)),
                                              1e-300);
          for (std::size_t k = 0; k < w_at.size(); ++k)
            gain += weight[k] * scale * (before[c][s][k] - after->Predict(w_at[k]).variance);
        }
      }
      if (gain > best_gain) {
        best_gain = gain;
        best = cand;
      }
    }
  }
  return best;
}

// The joint loop's words for its model families, in its messages.
std::string JointModelWordsError(const std::string& word) {
  return "calibration: with a second parameter, model must be \"auto\", \"plane\", \"quadratic\" "
         "or \"gp\", not \"" +
         word + "\"";
}

bool JointFamily(ModelFamily f) {
  return f == ModelFamily::kAuto || f == ModelFamily::kPlane || f == ModelFamily::kQuadratic ||
         f == ModelFamily::kGp;
}

}  // namespace

std::string SecondParameter::AxisName() const { return log_scale ? "ln " + name : name; }

ModelFamily ParseJointModelFamily(const std::string& text) {
  const std::optional<ModelFamily> f = ModelFamilyNamed(text);
  if (!f || !JointFamily(*f)) throw InputError(JointModelWordsError(text));
  return *f;
}

void JointOptions::Check() const {
  CalibrationOptions b = base;
  b.model = ModelFamily::kAuto;
  b.Check();
  auto fail = [](const std::string& m) { throw InputError("calibration: " + m); };
  if (!JointFamily(base.model)) throw InputError(JointModelWordsError(ToString(base.model)));
  if (!(second.hi > second.lo) || !std::isfinite(second.lo) || !std::isfinite(second.hi))
    fail("the second parameter's range must be finite with lo < hi");
  if (second.log_scale && !(second.lo > 0))
    fail("a second parameter on a log scale needs a range above 0");
  if (profile_points < 21) fail("profile_points must be ≥ 21");
  if (candidates < 3) fail("candidates must be ≥ 3");
  if (!(min_singular_ratio > 0 && min_singular_ratio < 1))
    fail("min_singular_ratio must be in (0, 1)");
  if (!(max_correlation > 0 && max_correlation < 1)) fail("max_correlation must be in (0, 1)");
}

int JointOptions::InitialPoints(int conditions) const {
  const int s = static_cast<int>(base.seeds.size());
  const int n0 = std::min(9, base.budget / 2 / (s * conditions));
  if (n0 < 4) {
    throw InputError(
        "calibration: with a second parameter the initial design needs at least 4 "
        "points × " +
        std::to_string(s) + " seed(s) × " + std::to_string(conditions) +
        " condition(s) in half the budget; raise calibration.budget to at least " +
        std::to_string(8 * s * conditions) + " or use fewer seeds");
  }
  return n0;
}

const Interval& JointResult::Gamma(double level) const {
  for (const Interval& i : gamma_intervals)
    if (std::abs(i.level - level) < 1e-3) return i;
  throw std::out_of_range("no γ interval at that level");
}

const Interval& JointResult::Theta(double level) const {
  for (const Interval& i : theta_intervals)
    if (std::abs(i.level - level) < 1e-3) return i;
  throw std::out_of_range("no θ interval at that level");
}

JointResult AnalyseJoint(const std::vector<Condition>& conditions, const JointOptions& options,
                         const std::vector<Evaluation>& evaluations) {
  options.Check();
  CheckConditions(conditions);
  const Box2 box = MakeBox(options);
  const Fitted2 f = Fit(conditions, options, box, evaluations);
  JointResult r = Solve(f, options, box);
  r.evaluations = evaluations;
  return r;
}

JointResult CalibrateJoint(const std::vector<Condition>& conditions, const JointOptions& options,
                           Simulator& simulator, const Progress& progress) {
  options.Check();
  CheckConditions(conditions);
  const Box2 box = MakeBox(options);
  const int nc = static_cast<int>(conditions.size());
  const std::vector<std::uint64_t>& seeds = options.base.seeds;
  const int n0 = options.InitialPoints(nc);
  std::vector<Evaluation> evals;
  auto run = [&](const std::vector<Request>& batch) {
    const std::vector<std::vector<double>> out = simulator.Evaluate(batch);
    if (out.size() != batch.size())
      throw std::runtime_error("calibration: the simulator returned a wrong number of results");
    for (std::size_t i = 0; i < batch.size(); ++i) evals.push_back({batch[i], out[i]});
  };
  std::vector<Request> initial;
  for (const Vec2& t : InitialDesign(n0)) {
    for (const Request& r : RequestsAt(box, options, t, nc, seeds)) initial.push_back(r);
  }
  if (progress) {
    progress("joint calibration: initial design of " + std::to_string(n0) + " points (" +
             std::to_string(initial.size()) + " DEM runs) over γ × " + options.second.name);
  }
  run(initial);
  while (static_cast<int>(evals.size()) + nc <= options.base.budget) {
    const Fitted2 f = Fit(conditions, options, box, evals);
    // As many of the seeds as the budget still holds.
    const auto left =
        static_cast<std::size_t>((options.base.budget - static_cast<int>(evals.size())) / nc);
    const std::vector<std::uint64_t> use(
        seeds.begin(), seeds.begin() + static_cast<std::ptrdiff_t>(std::min(left, seeds.size())));
    const Vec2 t = NextPoint(f, options, use);
    const std::vector<Request> batch = RequestsAt(box, options, t, nc, use);
    if (progress) {
      progress("joint calibration: next point γ = " + Num(batch[0].gamma_mj_m2) + " mJ/m², " +
               options.second.name + " = " + Num(batch[0].theta) + " (" +
               std::to_string(evals.size() + batch.size()) + "/" +
               std::to_string(options.base.budget) + " runs)");
    }
    run(batch);
  }
  return AnalyseJoint(conditions, options, evals);
}

}  // namespace spreadlab::calibration
