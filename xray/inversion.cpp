#include "xray/inversion.h"

#include <algorithm>
#include <cmath>
#include <limits>

#include "layer/error.h"

namespace spreadlab::xray {

namespace {

// Solves u(d) = target for d by Newton's method from `guess` (u is increasing, concave).
double SolveDepth(const TransmissionModel& model, double target, double guess) {
  double d = guess;
  for (int it = 0; it < 60; ++it) {
    const double u = -std::log(model.Transmission(d));
    const double step = (u - target) / model.LogSlope(d);
    d -= step;
    if (std::abs(step) < 1e-11) break;
  }
  return d;
}

}  // namespace

InversionTable::InversionTable(const TransmissionModel& model, double max_depth_um,
                               double step_um) {
  if (!(max_depth_um > 0) || !(step_um > 0)) {
    throw InputError("inversion table: max_depth_um and table_step_um must be > 0");
  }
  max_depth_um_ = max_depth_um;
  u_max_ = -std::log(model.Transmission(max_depth_um));
  // u is concave, so its slope is smallest at the deepest point: a u step of
  // step_um · u'(max) keeps every depth step ≤ step_um.
  const double du = step_um * model.LogSlope(max_depth_um);
  const double wanted = std::ceil(u_max_ / du);
  if (!(wanted <= 2e7)) {
    throw InputError("inversion table: model.max_depth_um / model.table_step_um asks for " +
                     std::to_string(static_cast<long long>(wanted)) +
                     " nodes, more than 2e7 (raise table_step_um or lower max_depth_um)");
  }
  const int cells = std::max(1, static_cast<int>(wanted));
  const double du_exact = u_max_ / cells;
  inv_du_ = 1.0 / du_exact;
  last_cell_ = cells - 1;
  std::vector<double> d(static_cast<std::size_t>(cells) + 1), slope(d.size());
  d[0] = 0.0;
  for (int k = 1; k <= cells; ++k) {
    d[static_cast<std::size_t>(k)] =
        k == cells ? max_depth_um
                   : SolveDepth(model, k * du_exact, d[static_cast<std::size_t>(k - 1)]);
  }
  for (std::size_t k = 0; k < d.size(); ++k) slope[k] = 1.0 / model.LogSlope(d[k]);
  nodes_.resize(static_cast<std::size_t>(cells));
  for (std::size_t k = 0; k < nodes_.size(); ++k) {
    nodes_[k] = {d[k], d[k + 1] - d[k], slope[k], slope[k + 1] - slope[k]};
  }
}

std::string DescribeMasked(const PixelCounts& c) {
  const std::pair<const char*, std::int64_t> parts[] = {{"dead", c.dead},
                                                        {"saturated", c.saturated},
                                                        {"T<=0", c.t_nonpositive},
                                                        {"T>1 by more than 5 sigma", c.t_above_one},
                                                        {"NaN/Inf", c.not_a_number},
                                                        {"beyond the table", c.beyond_table},
                                                        {"lost to registration", c.registration}};
  std::string out;
  for (const auto& [name, n] : parts) {
    if (n == 0) continue;
    out += (out.empty() ? "" : ", ") + std::string(name) + " " + std::to_string(n);
  }
  return out.empty() ? "none" : out;
}

PixelCounts InvertCounts(const InversionTable& table, const CountImages& im,
                         const InvertOptions& options, layer::DepthMap& map) {
  const std::size_t n = static_cast<std::size_t>(im.nx) * static_cast<std::size_t>(im.ny);
  if (im.bare.size() != n || im.layer.size() != n) {
    throw InputError("bare and layer images differ in size from nx × ny");
  }
  map.Resize(im.nx, im.ny, true);
  float* depth = map.depth_um.data();
  float* sigma = map.sigma_um.data();
  std::uint8_t* mask = map.mask.data();
  const double nb = im.n_bare, nl = im.n_layer;
  const double g = im.gain_adc_per_photon;
  const double r2 = im.read_noise_adc * im.read_noise_adc;
  const double dead_b = im.dead_threshold_adc * nb;
  const double ratio = nb / nl;  // per-frame normalisation when frame counts differ
  const double fixed_b = nb * r2 + im.dark_var_bare * r2;
  const double fixed_l = nl * r2 + im.dark_var_layer * r2;
  const double cov = im.dark_cov * r2;
  const double u_max = table.u_max();
  const double k_sig = options.above_one_sigmas;
  const float fnan = std::numeric_limits<float>::quiet_NaN();
  std::int64_t dead = 0, sat = 0, nonpos = 0, above = 0, nan_count = 0, beyond = 0, lost = 0;
  const std::uint8_t* reg_lost =
      im.registration_lost.empty() ? nullptr : im.registration_lost.data();

#pragma omp parallel for schedule(static) \
    reduction(+ : dead, sat, nonpos, above, nan_count, beyond, lost)
  for (std::size_t i = 0; i < n; ++i) {
    const double b = im.bare[i];
    const double l = im.layer[i];
    int reason = 0;  // 0 valid, 1 dead, 2 saturated, 3 T<=0, 4 T>1, 5 NaN, 6 beyond, 7 lost
    double d = 0.0, s = 0.0;
    if (std::isnan(b)) {
      reason = 2;
    } else if (!(b > dead_b)) {
      reason = 1;
    } else if (reg_lost && reg_lost[i]) {
      reason = 7;
    } else if (std::isnan(l)) {
      reason = 2;
    } else {
      const double inv_b = 1.0 / b;
      const double t = ratio * l * inv_b;
      if (!(t > 0)) {
        reason = std::isnan(t) ? 5 : 3;
      } else {
        // var(T)/T² = var(L)/L² + var(B)/B² − 2 cov(L, B)/(L B).
        const double inv_l = 1.0 / l;
        const double rel2 = (g * l + fixed_l) * inv_l * inv_l + (g * b + fixed_b) * inv_b * inv_b -
                            2.0 * cov * inv_l * inv_b;
        const double rel = std::sqrt(std::max(0.0, rel2));
        if (std::isnan(rel)) {
          reason = 5;
        } else if (t > 1.0 + k_sig * t * rel) {
          reason = 4;
        } else {
          const double u = -std::log(t);
          if (u > u_max) {
            reason = 6;
          } else {
            double slope = 0.0;
            table.Lookup(u, d, slope);
            s = rel * slope;
          }
        }
      }
    }
    if (reason == 0) {
      depth[i] = static_cast<float>(d);
      sigma[i] = static_cast<float>(s);
      mask[i] = 1;
    } else {
      depth[i] = fnan;
      sigma[i] = fnan;
      mask[i] = 0;
      dead += reason == 1;
      sat += reason == 2;
      nonpos += reason == 3;
      above += reason == 4;
      nan_count += reason == 5;
      beyond += reason == 6;
      lost += reason == 7;
    }
  }
  PixelCounts c;
  c.registration = lost;
  c.dead = dead;
  c.saturated = sat;
  c.t_nonpositive = nonpos;
  c.t_above_one = above;
  c.not_a_number = nan_count;
  c.beyond_table = beyond;
  return c;
}

PixelCounts InvertTransmissionMap(const InversionTable& table, const std::vector<double>& t,
                                  std::vector<float>& depth_um, std::vector<std::uint8_t>& mask) {
  depth_um.resize(t.size());
  mask.resize(t.size());
  std::int64_t nonpos = 0, nan_count = 0, beyond = 0;
  const double u_max = table.u_max();
#pragma omp parallel for schedule(static) reduction(+ : nonpos, nan_count, beyond)
  for (std::size_t i = 0; i < t.size(); ++i) {
    const double ti = t[i];
    const double u = -std::log(ti);
    // NaN and +inf are not a transmission (−inf counts as T ≤ 0).
    const bool finite = std::isfinite(ti);
    const bool ok = finite && ti > 0 && u <= u_max;
    nan_count += !finite && !(ti < 0);
    nonpos += ti <= 0;
    beyond += finite && ti > 0 && u > u_max;
    depth_um[i] = ok ? static_cast<float>(table.Depth(u)) : std::numeric_limits<float>::quiet_NaN();
    mask[i] = ok;
  }
  PixelCounts c;
  c.t_nonpositive = nonpos;
  c.not_a_number = nan_count;
  c.beyond_table = beyond;
  return c;
}

}  // namespace spreadlab::xray
