#pragma once
// Inversion of transmission to effective depth. The inverse d(u), u = −ln T, is tabulated on a
// grid uniform in u (O(1) lookup, no search); each node is solved by Newton's method on the
// forward model, and the table also holds dd/du for the per-pixel σ. Between nodes d is
// interpolated linearly; below u = 0 (T > 1, noise on bare regions) it is extrapolated with the
// slope at 0, so such pixels get a small negative depth and the mean stays unbiased.
//
// InvertCounts turns dark-corrected frame sums into a DepthMap with σ from counting statistics
// and a mask, counting every defect: dead (bare signal at or below the dead threshold),
// saturated (a frame at the ADC maximum), T ≤ 0, T above 1 by more than 5 σ_T, NaN, beyond the
// table's maximum depth. OpenMP over pixels; integer counts only, so results do not depend on
// the thread count.

#include <cstdint>
#include <string>
#include <vector>

#include "layer/depth_map.h"
#include "xray/forward_model.h"

namespace spreadlab::xray {

class InversionTable {
 public:
  // Tabulates 0..max_depth_um with a depth step nowhere larger than step_um.
  InversionTable(const TransmissionModel& model, double max_depth_um, double step_um);

  // Depth (µm) for u = −ln T; linear in each cell; below u = 0 extrapolated with the slope at
  // 0, beyond the end with the last cell's.
  double Depth(double u) const {
    if (u < 0) return u * nodes_[0].slope;
    double x = u * inv_du_;
    int k = static_cast<int>(x);
    k = k < 0 ? 0 : (k > last_cell_ ? last_cell_ : k);
    const Node& a = nodes_[static_cast<std::size_t>(k)];
    return a.depth + (x - k) * a.depth_step;
  }
  // dd/du (µm) at u, interpolated the same way.
  double Slope(double u) const {
    double x = u * inv_du_;
    int k = static_cast<int>(x);
    k = k < 0 ? 0 : (k > last_cell_ ? last_cell_ : k);
    const Node& a = nodes_[static_cast<std::size_t>(k)];
    const double f = std::min(std::max(x - k, 0.0), 1.0);
    return a.slope + f * a.slope_step;
  }
  // Depth and dd/du at once (one index computation), for the per-pixel loop.
  void Lookup(double u, double& depth, double& slope) const {
    const double x = u * inv_du_;
    int k = static_cast<int>(x);
    k = k < 0 ? 0 : (k > last_cell_ ? last_cell_ : k);
    const Node& a = nodes_[static_cast<std::size_t>(k)];
    const double f = x - k;
    depth = u < 0 ? u * nodes_[0].slope : a.depth + f * a.depth_step;
    slope = a.slope + std::min(std::max(f, 0.0), 1.0) * a.slope_step;
  }
  double u_max() const { return u_max_; }
  double max_depth_um() const { return max_depth_um_; }
  int size() const { return static_cast<int>(nodes_.size()); }

 private:
  struct Node {
    double depth;       // d at u_k
    double depth_step;  // d(u_{k+1}) − d(u_k)
    double slope;       // dd/du at u_k
    double slope_step;  // slope(u_{k+1}) − slope(u_k)
  };
  std::vector<Node> nodes_;
  double inv_du_ = 1.0;
  double u_max_ = 0.0;
  double max_depth_um_ = 0.0;
  int last_cell_ = 0;
};

// Dark-corrected sums of the bare and layer images, with what the σ model needs.
struct CountImages {
  int nx = 0;
  int ny = 0;
  std::vector<double> bare;   // Σ frames (bare − dark), ADC; NaN where a frame saturated
  std::vector<double> layer;  // Σ frames (layer − dark), ADC; NaN where a frame saturated
  int n_bare = 0;             // frames summed
  int n_layer = 0;
  int n_dark = 1;  // frames of dark read (for the record)
  // The dark estimate's noise in units of σ_r²: its variance in the bare and layer sums and
  // their covariance (the same dark frames are subtracted from both).
  double dark_var_bare = 0.0;
  double dark_var_layer = 0.0;
  double dark_cov = 0.0;
  double gain_adc_per_photon = 1.0;
  double read_noise_adc = 0.0;      // per frame
  double dead_threshold_adc = 0.0;  // per frame; bare at or below it is dead
  // After registration: 1 where the resampled layer value was lost (empty = none).
  std::vector<std::uint8_t> registration_lost;
};

struct InvertOptions {
  double above_one_sigmas = 5.0;  // mask T > 1 + this many σ_T
};

struct PixelCounts {
  std::int64_t dead = 0;
  std::int64_t saturated = 0;
  std::int64_t t_nonpositive = 0;
  std::int64_t t_above_one = 0;
  std::int64_t not_a_number = 0;  // NaN or +inf (T, or its σ in a transmission map)
  std::int64_t beyond_table = 0;
  std::int64_t registration = 0;  // lost to the shift of a registered layer image
  std::int64_t masked() const {
    return dead + saturated + t_nonpositive + t_above_one + not_a_number + beyond_table +
           registration;
  }
};

// "dead 3, saturated 2, …" — the non-zero categories, for messages ("none" if all are 0).
std::string DescribeMasked(const PixelCounts& counts);

// Fills map.depth_um, sigma_um and mask (resized to the images' shape); returns the counts.
PixelCounts InvertCounts(const InversionTable& table, const CountImages& images,
                         const InvertOptions& options, layer::DepthMap& map);

// Inverts a transmission map directly (no σ): for tests, round trips and benchmarks.
PixelCounts InvertTransmissionMap(const InversionTable& table, const std::vector<double>& t,
                                  std::vector<float>& depth_um, std::vector<std::uint8_t>& mask);

}  // namespace spreadlab::xray
