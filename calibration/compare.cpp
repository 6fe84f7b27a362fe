#include "calibration/compare.h"

#include <cmath>

#include <Eigen/Dense>

#include "layer/error.h"
#include "layer/moments.h"

namespace spreadlab::calibration {

layer::DepthMap BlurDepthMap(const layer::DepthMap& map, double sigma_um) {
  map.CheckShape("depth map to blur");
  if (!(sigma_um >= 0) || !std::isfinite(sigma_um)) {
    throw InputError("PSF σ must be a finite value ≥ 0 µm (0 = no blur)");
  }
  if (sigma_um == 0.0 || map.size() == 0) return map;
  const double s = sigma_um / map.pixel_um;
  const int rad = std::max(1, static_cast<int>(std::ceil(4.0 * s)));
  std::vector<double> k(static_cast<std::size_t>(2 * rad + 1));
  for (int i = -rad; i <= rad; ++i)
    k[static_cast<std::size_t>(i + rad)] = std::exp(-0.5 * i * i / (s * s));
  const int nx = map.nx, ny = map.ny;
  const bool along_x = map.spreading_axis == layer::SpreadingAxis::kX;
  std::vector<double> val(map.size()), wt(map.size());
  for (std::size_t i = 0; i < map.size(); ++i) {
    const bool ok = map.mask[i] && std::isfinite(map.depth_um[i]);
    val[i] = ok ? map.depth_um[i] : 0.0;
    wt[i] = ok ? 1.0 : 0.0;
  }
  // One pass along an axis; `periodic` wraps, otherwise the kernel is cut at the edges.
  auto pass = [&](bool x_axis, bool periodic) {
    std::vector<double> v2(map.size(), 0.0), w2(map.size(), 0.0);
    const int n = x_axis ? nx : ny;
    for (int r = 0; r < ny; ++r) {
      for (int c = 0; c < nx; ++c) {
        const int p = x_axis ? c : r;
        double sv = 0.0, sw = 0.0;
        for (int d = -rad; d <= rad; ++d) {
          int q = p + d;
          if (periodic) {
            q = ((q % n) + n) % n;
          } else if (q < 0 || q >= n) {
            continue;
          }
          const std::size_t j =
              x_axis ? static_cast<std::size_t>(r) * nx + q : static_cast<std::size_t>(q) * nx + c;
          const double kk = k[static_cast<std::size_t>(d + rad)];
          sv += kk * val[j];
          sw += kk * wt[j];
        }
        const std::size_t i = static_cast<std::size_t>(r) * nx + c;
        v2[i] = sv;
        w2[i] = sw;
      }
    }
    val.swap(v2);
    wt.swap(w2);
  };
  pass(true, !along_x);
  pass(false, along_x);
  layer::DepthMap out = map;
  for (std::size_t i = 0; i < map.size(); ++i) {
    if (out.mask[i]) out.depth_um[i] = static_cast<float>(val[i] / wt[i]);
  }
  return out;
}

std::vector<std::string> DefaultStatistics() { return {"mean_um", "variance_um2"}; }

std::vector<double> SimulatedStatistics(const layer::DepthMap& map, double psf_sigma_um) {
  const layer::Moments m = layer::ComputeMoments(BlurDepthMap(map, psf_sigma_um));
  return {m.mean_um, m.variance_um2};
}

MeasuredLayer MeasureLayer(const layer::DepthMap& map) {
  const layer::Moments m = layer::ComputeMoments(map);
  MeasuredLayer l;
  l.mean_um = m.mean_um;
  l.variance_um2 = m.variance_um2;
  if (!map.sigma_um.empty()) {
    double s2 = 0.0;
    std::int64_t n = 0;
    for (std::size_t i = 0; i < map.size(); ++i) {
      if (!map.mask[i] || !std::isfinite(map.depth_um[i]) || !std::isfinite(map.sigma_um[i]))
        continue;
      s2 += static_cast<double>(map.sigma_um[i]) * map.sigma_um[i];
      ++n;
    }
    if (n > 0) l.noise_variance_um2 = s2 / static_cast<double>(n);
  }
  return l;
}

Condition TargetsFromLayers(const std::string& name, const std::vector<MeasuredLayer>& layers,
                            double noise_rel_uncertainty) {
  if (layers.size() < 2) {
    throw InputError("condition \"" + name + "\": calibration needs at least 2 measured layers " +
                     "(their spread is the target's uncertainty); " +
                     std::to_string(layers.size()) + " given");
  }
  const auto n = static_cast<Eigen::Index>(layers.size());
  Eigen::MatrixXd x(n, 2);
  double noise = 0.0;
  for (Eigen::Index i = 0; i < n; ++i) {
    const MeasuredLayer& l = layers[static_cast<std::size_t>(i)];
    x(i, 0) = l.mean_um;
    x(i, 1) = l.variance_um2 - l.noise_variance_um2;
    noise += l.noise_variance_um2;
  }
  noise /= static_cast<double>(n);
  Condition c;
  c.name = name;
  c.statistics = DefaultStatistics();
  c.target = x.colwise().mean().transpose();
  const Eigen::MatrixXd d = x.rowwise() - c.target.transpose();
  c.target_cov = (d.transpose() * d) / static_cast<double>(n - 1) / static_cast<double>(n);
  c.target_cov(1, 1) += std::pow(noise_rel_uncertainty * noise, 2);
  c.target_dof = static_cast<double>(n - 1);
  return c;
}

}  // namespace spreadlab::calibration
