#include "layer/stats.h"

#include <fftw3.h>

#include <algorithm>
#include <cmath>
#include <map>
#include <mutex>
#include <numbers>

#include "layer/error.h"

namespace spreadlab::layer {

void StatsOptions::Check() const {
  auto bad = [](const std::string& field, const std::string& range) {
    throw InputError("stats: " + field + " must be " + range);
  };
  if (!(coverage_threshold_fraction >= 0 && coverage_threshold_fraction <= 10)) {
    bad("coverage threshold", "in 0..10 (a fraction of the nominal thickness)");
  }
  if (!(cdf_step_um > 0 && cdf_step_um <= 1000)) bad("cdf step", "in (0, 1000] µm");
  if (!(cdf_max_factor > 0 && cdf_max_factor <= 100)) bad("cdf range factor", "in (0, 100]");
  if (!std::isfinite(cdf_min_um)) bad("cdf start", "a number");
  if (!(cdf_max_factor * 1e5 / cdf_step_um <= 1e7)) {
    bad("cdf step", "large enough for at most 1e7 grid points up to the range (nominal ≤ 1e5 µm)");
  }
  if (!(sector_half_angle_deg > 0 && sector_half_angle_deg < 45)) {
    bad("sector half-angle", "in (0, 45) degrees");
  }
}

std::vector<double> Psd::Density(const std::vector<double>& band) const {
  std::vector<double> d(band.size());
  for (std::size_t i = 0; i < band.size(); ++i) d[i] = band[i] / dk_per_mm;
  return d;
}

std::vector<double> Psd::Density2d(const std::vector<double>& band,
                                   const std::vector<std::int64_t>& bins) const {
  std::vector<double> d(band.size());
  for (std::size_t i = 0; i < band.size(); ++i) {
    d[i] = bins[i] > 0 ? band[i] / (static_cast<double>(bins[i]) * bin_area_per_mm2) : 0.0;
  }
  return d;
}

namespace {

// The grids and frequencies assume a thickness and a pixel of laboratory size.
void CheckScales(const DepthMap& map) {
  if (!(map.nominal_um > 0 && map.nominal_um < 1e5)) {
    throw InputError("stats: nominal thickness " + std::to_string(map.nominal_um) +
                     " µm is not in (0, 1e5) µm (give --nominal-um)");
  }
  if (!(map.pixel_um > 0 && map.pixel_um < 1e5)) {
    throw InputError("stats: pixel size " + std::to_string(map.pixel_um) +
                     " µm is not in (0, 1e5) µm (fix the map's pixel_um)");
  }
}

}  // namespace

Cdf ComputeCdf(const DepthMap& map, const StatsOptions& o) {
  CheckScales(map);
  Cdf c;
  const double x0 = o.cdf_min_um, step = o.cdf_step_um;
  const double x1 = o.cdf_max_factor * map.nominal_um;
  const auto n = static_cast<std::size_t>(std::max(0.0, std::floor((x1 - x0) / step + 1e-9))) + 1;
  c.depth_um.resize(n);
  for (std::size_t j = 0; j < n; ++j) c.depth_um[j] = x0 + static_cast<double>(j) * step;
  // counts[j]: pixels whose first grid point at or above their depth is j (n: above the grid).
  std::vector<std::int64_t> counts(n + 1, 0);
  std::int64_t valid = 0;
  for (std::size_t i = 0; i < map.size(); ++i) {
    const double d = map.depth_um[i];
    if (!map.mask[i] || !std::isfinite(d)) continue;
    ++valid;
    double jf = std::ceil((d - x0) / step);
    std::size_t j = jf <= 0 ? 0 : (jf >= static_cast<double>(n) ? n : static_cast<std::size_t>(jf));
    // Exact placement against the grid values themselves (the division can round).
    while (j > 0 && c.depth_um[j - 1] >= d) --j;
    while (j < n && c.depth_um[j] < d) ++j;
    ++counts[j];
  }
  c.p.resize(n);
  std::int64_t cum = 0;
  for (std::size_t j = 0; j < n; ++j) {
    cum += counts[j];
    c.p[j] = valid ? static_cast<double>(cum) / static_cast<double>(valid) : std::nan("");
  }
  return c;
}

namespace {

// FFTW plans by shape, made once (the planner is not thread-safe, hence the lock). Executed with
// the new-array interface on buffers from fftw_malloc, so any buffer of the shape works.
fftw_plan R2cPlan(int nx, int ny) {
  static std::mutex mutex;
  static std::map<std::pair<int, int>, fftw_plan> plans;
  std::lock_guard<std::mutex> lock(mutex);
  auto it = plans.find({nx, ny});
  if (it != plans.end()) return it->second;
  double* in = fftw_alloc_real(static_cast<std::size_t>(nx) * ny);
  fftw_complex* out = fftw_alloc_complex(static_cast<std::size_t>(nx / 2 + 1) * ny);
  fftw_plan p = fftw_plan_dft_r2c_2d(ny, nx, in, out, FFTW_ESTIMATE);
  fftw_free(in);
  fftw_free(out);
  if (!p)
    throw InputError("FFTW could not plan a " + std::to_string(nx) + "×" + std::to_string(ny) +
                     " transform");
  plans[{nx, ny}] = p;
  return p;
}

struct FftwReal {
  double* p;
  explicit FftwReal(std::size_t n) : p(fftw_alloc_real(n)) {}
  ~FftwReal() { fftw_free(p); }
};
struct FftwComplex {
  fftw_complex* p;
  explicit FftwComplex(std::size_t n) : p(fftw_alloc_complex(n)) {}
  ~FftwComplex() { fftw_free(p); }
};

}  // namespace

Psd ComputePsd(const DepthMap& map, const StatsOptions& o) {
  map.CheckShape("psd");
  const int nx = map.nx, ny = map.ny;
  const std::size_t n = map.size();
  Psd psd;
  double sum = 0.0;
  std::int64_t valid = 0;
  for (std::size_t i = 0; i < n; ++i) {
    if (map.mask[i]) {
      sum += map.depth_um[i];
      ++valid;
    }
  }
  if (valid == 0) throw InputError("psd: the depth map has no valid pixel");
  const double mean = sum / static_cast<double>(valid);
  psd.filled_fraction = 1.0 - static_cast<double>(valid) / static_cast<double>(n);
  // Periodic Hann window per axis (an axis of length 1 is left unwindowed).
  std::vector<double> wx(static_cast<std::size_t>(nx), 1.0), wy(static_cast<std::size_t>(ny), 1.0);
  if (o.hann_window) {
    if (nx > 1) {
      for (int x = 0; x < nx; ++x) wx[x] = 0.5 * (1.0 - std::cos(2.0 * std::numbers::pi * x / nx));
    }
    if (ny > 1) {
      for (int y = 0; y < ny; ++y) wy[y] = 0.5 * (1.0 - std::cos(2.0 * std::numbers::pi * y / ny));
    }
  }
  // Σ over valid pixels of w²: the normalisation that makes the bands sum to the variance of
  // the valid pixels (exactly without a window; filled pixels contribute nothing).
  double valid_w2 = 0.0;
  for (int y = 0; y < ny; ++y) {
    for (int x = 0; x < nx; ++x) {
      if (map.mask[static_cast<std::size_t>(y) * nx + x]) valid_w2 += wx[x] * wx[x] * wy[y] * wy[y];
    }
  }
  psd.window_power = valid_w2 / static_cast<double>(valid);
  FftwReal in(n);
  const int nkx = nx / 2 + 1;
  FftwComplex out(static_cast<std::size_t>(nkx) * ny);
  for (int y = 0; y < ny; ++y) {
    for (int x = 0; x < nx; ++x) {
      const std::size_t i = static_cast<std::size_t>(y) * nx + x;
      in.p[i] = map.mask[i] ? (map.depth_um[i] - mean) * wx[x] * wy[y] : 0.0;
    }
  }
  fftw_execute_dft_r2c(R2cPlan(nx, ny), in.p, out.p);

  const double dx_mm = map.pixel_um * 1e-3;
  const double fx_step = 1.0 / (nx * dx_mm), fy_step = 1.0 / (ny * dx_mm);
  psd.dk_per_mm = std::max(fx_step, fy_step);
  const double fx_max = (nx / 2) * fx_step, fy_max = (ny / 2) * fy_step;
  const auto bands =
      static_cast<std::size_t>(std::floor(std::hypot(fx_max, fy_max) / psd.dk_per_mm + 1e-9)) + 1;
  psd.all.assign(bands, 0.0);
  psd.spreading.assign(bands, 0.0);
  psd.transverse.assign(bands, 0.0);
  psd.bins_all.assign(bands, 0);
  psd.bins_spreading.assign(bands, 0);
  psd.bins_transverse.assign(bands, 0);
  psd.bin_area_per_mm2 = fx_step * fy_step;
  for (std::size_t b = 0; b < bands; ++b) {
    psd.k_lo_per_mm.push_back(static_cast<double>(b) * psd.dk_per_mm);
    psd.k_hi_per_mm.push_back(static_cast<double>(b + 1) * psd.dk_per_mm);
  }
  const double norm = 1.0 / (static_cast<double>(n) * valid_w2);
  const double tan_half = std::tan(o.sector_half_angle_deg * std::numbers::pi / 180.0);
  const bool x_spreads = map.spreading_axis == SpreadingAxis::kX;
  const double inv_dk = 1.0 / psd.dk_per_mm;
  for (int ky = 0; ky < ny; ++ky) {
    const double fy = (ky <= ny / 2 ? ky : ky - ny) * fy_step;
    for (int kx = 0; kx < nkx; ++kx) {
      const fftw_complex& c = out.p[static_cast<std::size_t>(ky) * nkx + kx];
      // Bins with a conjugate twin in the missing half-plane count twice.
      const double twin = (kx == 0 || (nx % 2 == 0 && kx == nx / 2)) ? 1.0 : 2.0;
      const double p = twin * (c[0] * c[0] + c[1] * c[1]) * norm;
      const double fx = kx * fx_step;
      const double f = std::sqrt(fx * fx + fy * fy);
      const auto b = std::min(bands - 1, static_cast<std::size_t>(f * inv_dk + 1e-9));
      const auto nb = static_cast<std::int64_t>(twin);
      psd.all[b] += p;
      psd.bins_all[b] += nb;
      if (kx == 0 && ky == 0) continue;
      const double along = std::abs(x_spreads ? fx : fy), across = std::abs(x_spreads ? fy : fx);
      if (across <= tan_half * along) {
        psd.spreading[b] += p;
        psd.bins_spreading[b] += nb;
      }
      if (along <= tan_half * across) {
        psd.transverse[b] += p;
        psd.bins_transverse[b] += nb;
      }
    }
  }
  return psd;
}

LayerStats ComputeLayerStats(const DepthMap& map, const StatsOptions& o) {
  o.Check();
  map.CheckShape("stats");
  CheckScales(map);
  LayerStats s;
  MomentOptions mo;
  mo.coverage_threshold_fraction = o.coverage_threshold_fraction;
  s.moments = ComputeMoments(map, mo);
  s.coverage_threshold_um = o.coverage_threshold_fraction * map.nominal_um;
  s.cdf = ComputeCdf(map, o);
  if (s.moments.n_valid > 0) {
    s.psd = ComputePsd(map, o);
  } else {
    s.psd.filled_fraction = 1.0;  // nothing to transform
  }
  return s;
}

namespace {

void MeanSd(const std::vector<double>& v, double& mean, double& sd) {
  mean = 0;
  for (double x : v) mean += x;
  mean /= static_cast<double>(v.size());
  double ss = 0;
  for (double x : v) ss += (x - mean) * (x - mean);
  sd = v.size() > 1 ? std::sqrt(ss / static_cast<double>(v.size() - 1)) : 0.0;
}

}  // namespace

SetStats ComputeSetStats(const std::vector<const DepthMap*>& maps,
                         const std::vector<LayerStats>& per_layer) {
  if (maps.size() < 2) throw InputError("a layer set needs at least 2 maps");
  if (maps.size() != per_layer.size())
    throw InputError("layer set: maps and statistics differ in number");
  const DepthMap& first = *maps[0];
  for (std::size_t m = 0; m < maps.size(); ++m) {
    if (per_layer[m].moments.n_valid == 0) {
      throw InputError("layer set: map " + std::to_string(m + 1) + " has no valid pixel");
    }
    if (maps[m]->nominal_um != first.nominal_um ||
        maps[m]->spreading_axis != first.spreading_axis) {
      throw InputError(
          "layer set: map " + std::to_string(m + 1) +
          " differs from map 1 in nominal thickness or spreading axis (a set shares both)");
    }
  }
  for (std::size_t m = 1; m < maps.size(); ++m) {
    if (maps[m]->nx != first.nx || maps[m]->ny != first.ny ||
        std::abs(maps[m]->pixel_um - first.pixel_um) > 1e-9 * first.pixel_um) {
      throw InputError("layer set: map " + std::to_string(m + 1) + " is " +
                       std::to_string(maps[m]->nx) + "×" + std::to_string(maps[m]->ny) + " at " +
                       std::to_string(maps[m]->pixel_um) + " µm, map 1 is " +
                       std::to_string(first.nx) + "×" + std::to_string(first.ny) + " at " +
                       std::to_string(first.pixel_um) + " µm (co-registered maps share one grid)");
    }
  }
  SetStats s;
  s.n_layers = static_cast<int>(maps.size());
  std::vector<double> means, vars, pfs, covs;
  for (const LayerStats& l : per_layer) {
    means.push_back(l.moments.mean_um);
    vars.push_back(l.moments.variance_um2);
    pfs.push_back(l.moments.packing_fraction);
    covs.push_back(l.moments.coverage);
  }
  MeanSd(means, s.mean_of_means_um, s.sd_of_means_um);
  MeanSd(vars, s.mean_of_variances_um2, s.sd_of_variances_um2);
  MeanSd(pfs, s.mean_packing_fraction, s.sd_packing_fraction);
  MeanSd(covs, s.mean_coverage, s.sd_coverage);

  // Per-pixel mean and variance across layers (Welford), over pixels valid in every layer; the
  // spatial variance of the per-pixel mean map (two passes).
  const std::size_t n = first.size();
  const double nl = static_cast<double>(maps.size());
  double total = 0.0, sum_mean = 0.0;
  std::vector<double> pixel_mean(n, std::nan(""));
  for (std::size_t i = 0; i < n; ++i) {
    bool ok = true;
    for (const DepthMap* m : maps) ok = ok && m->mask[i];
    if (!ok) continue;
    double mean = 0, m2 = 0, k = 0;
    for (const DepthMap* m : maps) {
      k += 1;
      const double x = m->depth_um[i];
      const double delta = x - mean;
      mean += delta / k;
      m2 += delta * (x - mean);
    }
    total += m2 / (nl - 1);
    pixel_mean[i] = mean;
    sum_mean += mean;
    ++s.n_common_valid;
  }
  if (s.n_common_valid == 0) throw InputError("layer set: no pixel is valid in every map");
  const double nc = static_cast<double>(s.n_common_valid);
  s.layer_to_layer_variance_um2 = total / nc;
  const double grand = sum_mean / nc;
  double ss = 0.0;
  for (double m : pixel_mean) {
    if (!std::isnan(m)) ss += (m - grand) * (m - grand);
  }
  s.mean_map_variance_um2 = ss / nc;
  // The mean map keeps the fixed pattern and 1/N of the random part.
  s.systematic_variance_um2 = s.mean_map_variance_um2 - s.layer_to_layer_variance_um2 / nl;

  // Mean CDF with its ±3σ band; mean PSD.
  s.mean_cdf.depth_um = per_layer[0].cdf.depth_um;
  const std::size_t g = s.mean_cdf.depth_um.size();
  s.mean_cdf.p.assign(g, 0);
  s.cdf_sd.assign(g, 0);
  s.cdf_lo.assign(g, 0);
  s.cdf_hi.assign(g, 0);
  for (std::size_t j = 0; j < g; ++j) {
    std::vector<double> v;
    for (const LayerStats& l : per_layer)
      v.push_back(j < l.cdf.p.size() ? l.cdf.p[j] : std::nan(""));
    MeanSd(v, s.mean_cdf.p[j], s.cdf_sd[j]);
    s.cdf_lo[j] = std::clamp(s.mean_cdf.p[j] - 3 * s.cdf_sd[j], 0.0, 1.0);
    s.cdf_hi[j] = std::clamp(s.mean_cdf.p[j] + 3 * s.cdf_sd[j], 0.0, 1.0);
  }
  s.mean_psd = per_layer[0].psd;
  for (std::vector<double> Psd::*band : {&Psd::all, &Psd::spreading, &Psd::transverse}) {
    std::vector<double>& dst = s.mean_psd.*band;
    for (std::size_t b = 0; b < dst.size(); ++b) {
      double acc = 0;
      for (const LayerStats& l : per_layer) acc += (l.psd.*band)[b];
      dst[b] = acc / nl;
    }
  }
  double filled = 0;
  for (const LayerStats& l : per_layer) filled += l.psd.filled_fraction;
  s.mean_psd.filled_fraction = filled / nl;
  return s;
}

}  // namespace spreadlab::layer
