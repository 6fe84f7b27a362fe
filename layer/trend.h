#pragma once
// The trend of a layer's depth along its spreading direction: does the layer thin out towards
// the end of the build area, as it does when the supply runs out? The map's lines across the
// spreading direction are grouped into blocks at least `block_um` wide along it — lines closer
// than a few particle diameters are correlated by the same particles and streaks, so single
// lines would understate the noise — and a straight line is fitted by least squares to the
// blocks' mean depths against their positions. The slope's standard error is the ordinary one
// from the blocks' scatter about the line, s / √Σ(x_b − x̄)², s² = Σ residual² / (B − 2), which
// treats the blocks as independent.

#include <limits>

#include "layer/depth_map.h"

namespace spreadlab::layer {

struct DepthTrend {
  double slope_um_per_mm = std::numeric_limits<double>::quiet_NaN();
  double slope_se_um_per_mm = std::numeric_limits<double>::quiet_NaN();  // NaN: < 3 blocks
  int blocks = 0;
  int lines_per_block = 0;
  // Mean depth of the first and the last third of the map along the spreading direction (µm).
  double first_third_um = std::numeric_limits<double>::quiet_NaN();
  double last_third_um = std::numeric_limits<double>::quiet_NaN();
};

// Masked pixels are left out; a block without a valid pixel is left out of the fit.
DepthTrend ComputeDepthTrend(const DepthMap& map, double block_um);

}  // namespace spreadlab::layer
