#include "calibration/beam_fit.h"

#include <cmath>
#include <map>
#include <memory>

#include <ceres/ceres.h>
#include <Eigen/Dense>

#include "layer/error.h"
#include "xray/forward_model.h"

namespace spreadlab::calibration {

namespace {

// The path for parameter values `p` and a foil's tube setting.
xray::BeamOptions PathFor(const xray::BeamOptions& start,
                          const std::vector<xray::BeamParameter>& params, const double* p,
                          double kv_setting) {
  xray::BeamOptions b = start;
  double kv_offset = 0.0;
  for (std::size_t j = 0; j < params.size(); ++j) {
    if (params[j] == xray::BeamParameter::kTubeVoltage) {
      kv_offset = p[j] - start.spectrum.kv;
    } else {
      xray::ParameterRef(b, params[j]) = p[j];
    }
  }
  b.spectrum.kv = (std::isfinite(kv_setting) ? kv_setting : start.spectrum.kv) + kv_offset;
  if (b.detector.escape_fraction < 0) b.detector.escape_fraction = 0;  // within the line search
  if (b.detector.escape_fraction > 1) b.detector.escape_fraction = 1;
  return b;
}

struct FoilResiduals {
  const xray::BeamOptions* start;
  const std::vector<xray::BeamParameter>* params;
  const std::vector<FoilMeasurement>* foils;
  bool operator()(double const* const* x, double* r) const {
    const double* p = x[0];
    const double* t = x[1];
    // One forward model per (material, tube setting).
    std::map<std::pair<std::string, double>, std::unique_ptr<xray::TransmissionModel>> models;
    for (std::size_t i = 0; i < foils->size(); ++i) {
      const FoilMeasurement& f = (*foils)[i];
      const double kv = std::isfinite(f.kv_setting) ? f.kv_setting : -1.0;
      auto& m = models[{f.material, kv}];
      if (!m) {
        const xray::BeamOptions b = PathFor(*start, *params, p, f.kv_setting);
        m = std::make_unique<xray::TransmissionModel>(b, b.materials.Get(f.material));
      }
      r[i] = (m->Transmission(t[i]) - f.transmission) / f.sigma;
    }
    return true;
  }
};

// Priors as residuals: (x − μ) / σ.
class PriorResiduals final : public ceres::CostFunction {
 public:
  PriorResiduals(Eigen::VectorXd mean, Eigen::VectorXd sd)
      : mean_(std::move(mean)), sd_(std::move(sd)) {
    set_num_residuals(static_cast<int>(mean_.size()));
    mutable_parameter_block_sizes()->push_back(static_cast<int>(mean_.size()));
  }
  bool Evaluate(double const* const* x, double* r, double** jac) const override {
    const auto n = mean_.size();
    for (Eigen::Index i = 0; i < n; ++i) r[i] = (x[0][i] - mean_(i)) / sd_(i);
    if (jac && jac[0]) {
      for (Eigen::Index i = 0; i < n; ++i)
        for (Eigen::Index j = 0; j < n; ++j) jac[0][i * n + j] = i == j ? 1.0 / sd_(i) : 0.0;
    }
    return true;
  }

 private:
  Eigen::VectorXd mean_, sd_;
};

}  // namespace

double PriorSigma(xray::BeamParameter p) {
  switch (p) {
    case xray::BeamParameter::kPlateThickness:
      return 200.0;
    case xray::BeamParameter::kTubeVoltage:
      return 3.0;
    case xray::BeamParameter::kTakeoffAngle:
      return 5.0;
    case xray::BeamParameter::kEscapeFraction:
      return 0.5;
    case xray::BeamParameter::kCoverThickness:
      return 300.0;
  }
  return 1.0;
}

BeamFitResult FitBeam(const xray::BeamOptions& start, const std::vector<FoilMeasurement>& foils,
                      const BeamFitOptions& o) {
  if (foils.empty()) throw InputError("beam calibration: no foil given");
  if (o.parameters.empty()) throw InputError("beam calibration: no parameter to fit");
  for (std::size_t i = 0; i < foils.size(); ++i) {
    const FoilMeasurement& f = foils[i];
    const std::string where = "foil " + std::to_string(i + 1) + " (" + f.material + ", " +
                              std::to_string(f.nominal_um) + " µm)";
    if (!(f.nominal_um > 0)) throw InputError(where + ": thickness_um must be > 0");
    if (!(f.tolerance_um > 0))
      throw InputError(where + ": tolerance_um must be > 0 (the 1σ thickness tolerance)");
    if (!(f.transmission > 0 && f.transmission <= 1.5))
      throw InputError(where + ": transmission must be in (0, 1.5]");
    if (!(f.sigma > 0)) throw InputError(where + ": its transmission σ must be > 0");
    (void)start.materials.Get(f.material);  // throws for an unknown material
  }
  const std::size_t k = o.parameters.size(), n = foils.size();
  Eigen::VectorXd p0(static_cast<Eigen::Index>(k)), prior_sd(static_cast<Eigen::Index>(k));
  BeamFitResult res;
  for (std::size_t j = 0; j < k; ++j) {
    xray::BeamOptions b = start;
    p0(static_cast<Eigen::Index>(j)) = xray::ParameterRef(b, o.parameters[j]);
    prior_sd(static_cast<Eigen::Index>(j)) =
        o.prior_sigma.size() == k ? o.prior_sigma[j] : PriorSigma(o.parameters[j]);
    res.names.push_back(xray::ToString(o.parameters[j]));
  }
  std::vector<double> p(p0.data(), p0.data() + k), t(n), t_nom(n), t_sd(n);
  for (std::size_t i = 0; i < n; ++i) {
    t[i] = t_nom[i] = foils[i].nominal_um;
    t_sd[i] = foils[i].tolerance_um;
  }
  ceres::Problem problem;
  auto* cost = new ceres::DynamicNumericDiffCostFunction<FoilResiduals, ceres::CENTRAL>(
      new FoilResiduals{&start, &o.parameters, &foils});
  cost->AddParameterBlock(static_cast<int>(k));
  cost->AddParameterBlock(static_cast<int>(n));
  cost->SetNumResiduals(static_cast<int>(n));
  problem.AddResidualBlock(cost, nullptr, p.data(), t.data());
  problem.AddResidualBlock(new PriorResiduals(p0, prior_sd), nullptr, p.data());
  problem.AddResidualBlock(
      new PriorResiduals(Eigen::Map<Eigen::VectorXd>(t_nom.data(), static_cast<Eigen::Index>(n)),
                         Eigen::Map<Eigen::VectorXd>(t_sd.data(), static_cast<Eigen::Index>(n))),
      nullptr, t.data());
  for (std::size_t j = 0; j < k; ++j) {
    if (o.parameters[j] == xray::BeamParameter::kEscapeFraction) {
      problem.SetParameterLowerBound(p.data(), static_cast<int>(j), 0.0);
      problem.SetParameterUpperBound(p.data(), static_cast<int>(j), 1.0);
    } else if (o.parameters[j] != xray::BeamParameter::kTubeVoltage) {
      problem.SetParameterLowerBound(p.data(), static_cast<int>(j), 1e-3);
    }
  }
  for (std::size_t i = 0; i < n; ++i)
    problem.SetParameterLowerBound(t.data(), static_cast<int>(i), 1e-3);
  ceres::Solver::Options so;
  so.linear_solver_type = ceres::DENSE_QR;
  so.logging_type = ceres::SILENT;
  so.num_threads = 1;
  so.max_num_iterations = 200;
  so.function_tolerance = 1e-12;
  so.parameter_tolerance = 1e-10;
  ceres::Solver::Summary summary;
  ceres::Solve(so, &problem, &summary);
  // Covariance of the path parameters (thicknesses marginalised: the full block inverse).
  ceres::Covariance::Options co;
  co.algorithm_type = ceres::DENSE_SVD;
  co.null_space_rank = -1;
  ceres::Covariance cov(co);
  std::vector<std::pair<const double*, const double*>> blocks = {{p.data(), p.data()}};
  res.covariance =
      Eigen::MatrixXd::Zero(static_cast<Eigen::Index>(k), static_cast<Eigen::Index>(k));
  std::vector<double> c(k * k);
  if (cov.Compute(blocks, &problem) && cov.GetCovarianceBlock(p.data(), p.data(), c.data())) {
    for (std::size_t a = 0; a < k; ++a)
      for (std::size_t b = 0; b < k; ++b)
        res.covariance(static_cast<Eigen::Index>(a), static_cast<Eigen::Index>(b)) = c[a * k + b];
  } else {
    res.covariance.setConstant(std::numeric_limits<double>::quiet_NaN());
    res.warnings.push_back("the covariance of the fit could not be computed: no σ is given");
  }
  res.start = p0;
  res.value = Eigen::Map<Eigen::VectorXd>(p.data(), static_cast<Eigen::Index>(k));
  res.sigma = res.covariance.diagonal().cwiseSqrt();
  res.correlation = res.covariance;
  for (Eigen::Index a = 0; a < res.correlation.rows(); ++a)
    for (Eigen::Index b = 0; b < res.correlation.cols(); ++b)
      res.correlation(a, b) = res.sigma(a) > 0 && res.sigma(b) > 0
                                  ? res.covariance(a, b) / (res.sigma(a) * res.sigma(b))
                                  : 0.0;
  for (std::size_t j = 0; j < k; ++j) {
    // NaN σ (no covariance) compares false: not determined.
    res.determined.push_back(res.sigma(static_cast<Eigen::Index>(j)) <
                             0.5 * prior_sd(static_cast<Eigen::Index>(j)));
  }
  // The foils' Jacobian in the parameters (scaled by the priors), at the optimum.
  {
    FoilResiduals f{&start, &o.parameters, &foils};
    Eigen::MatrixXd jac(static_cast<Eigen::Index>(n), static_cast<Eigen::Index>(k));
    std::vector<double> r0(n), r1(n), r2(n);
    const double* x[2] = {p.data(), t.data()};
    f(x, r0.data());
    res.chi2 = 0.0;
    for (double v : r0) res.chi2 += v * v;
    for (std::size_t j = 0; j < k; ++j) {
      std::vector<double> q = p;
      const double h = 1e-3 * prior_sd(static_cast<Eigen::Index>(j));
      q[j] = p[j] + h;
      const double* xp[2] = {q.data(), t.data()};
      f(xp, r1.data());
      q[j] = p[j] - h;
      const double* xm[2] = {q.data(), t.data()};
      f(xm, r2.data());
      for (std::size_t i = 0; i < n; ++i) {
        jac(static_cast<Eigen::Index>(i), static_cast<Eigen::Index>(j)) =
            (r1[i] - r2[i]) / (2 * h) * prior_sd(static_cast<Eigen::Index>(j));
      }
    }
    Eigen::JacobiSVD<Eigen::MatrixXd> svd(jac, Eigen::ComputeFullV);
    for (Eigen::Index i = 0; i < svd.singularValues().size(); ++i)
      res.singular_values.push_back(svd.singularValues()(i));
    res.right_vectors = svd.matrixV();
    while (res.singular_values.size() < k) res.singular_values.push_back(0.0);
    const double ratio = res.singular_values.back() / std::max(res.singular_values.front(), 1e-300);
    if (res.singular_values.back() < o.min_singular_value) {
      std::string names;
      for (std::size_t j = 0; j < k; ++j) {
        if (!res.determined[j]) names += (names.empty() ? "" : ", ") + res.names[j];
      }
      char b[96];
      std::snprintf(b, sizeof b, "%.2g", ratio);
      res.warnings.push_back(
          std::string("the foils cannot separate the fitted parameters (smallest/largest "
                      "singular value ") +
          b + "): " + (names.empty() ? "their combinations" : names) +
          " stay near their start values; image foils of a second material or at a second tube "
          "voltage to tell them apart. Depths through the fitted path are still reliable for "
          "the foils' material and range.");
    }
  }
  res.fitted_thickness_um = t;
  res.foils = static_cast<int>(n);
  res.beam = PathFor(start, o.parameters, p.data(), std::numeric_limits<double>::quiet_NaN());
  if (!summary.IsSolutionUsable()) res.warnings.push_back("Ceres: " + summary.message);
  return res;
}

double DepthFromTransmission(const xray::BeamOptions& beam, const std::string& layer, double t) {
  const xray::TransmissionModel m(beam, beam.materials.Get(layer));
  if (!(t > 0 && t <= 1.0)) throw InputError("transmission must be in (0, 1] to invert");
  double lo = 0.0, hi = 1.0;
  while (m.Transmission(hi) > t && hi < 1e5) hi *= 2.0;
  for (int i = 0; i < 100 && hi - lo > 1e-9; ++i) {
    const double mid = 0.5 * (lo + hi);
    (m.Transmission(mid) > t ? lo : hi) = mid;
  }
  return 0.5 * (lo + hi);
}

double DepthSigma(const BeamFitResult& fit, const std::vector<xray::BeamParameter>& parameters,
                  const std::string& layer, double t) {
  const auto k = static_cast<Eigen::Index>(parameters.size());
  Eigen::VectorXd g(k);
  for (Eigen::Index j = 0; j < k; ++j) {
    const double h = std::max(1e-4, 1e-3 * std::abs(fit.value(j)));
    std::vector<double> p(fit.value.data(), fit.value.data() + k);
    p[static_cast<std::size_t>(j)] = fit.value(j) + h;
    const double dp = DepthFromTransmission(
        PathFor(fit.beam, parameters, p.data(), fit.beam.spectrum.kv), layer, t);
    p[static_cast<std::size_t>(j)] = fit.value(j) - h;
    const double dm = DepthFromTransmission(
        PathFor(fit.beam, parameters, p.data(), fit.beam.spectrum.kv), layer, t);
    g(j) = (dp - dm) / (2 * h);
  }
  return std::sqrt(std::max(0.0, g.dot(fit.covariance * g)));
}

}  // namespace spreadlab::calibration
