#include "layer/trend.h"

#include <algorithm>
#include <cmath>
#include <vector>

namespace spreadlab::layer {

DepthTrend ComputeDepthTrend(const DepthMap& map, double block_um) {
  DepthTrend t;
  const bool along_x = map.spreading_axis == SpreadingAxis::kX;
  const int lines = along_x ? map.nx : map.ny;   // positions along the spreading direction
  const int across = along_x ? map.ny : map.nx;  // pixels in a line
  if (lines == 0 || across == 0) return t;
  auto at = [&](int line, int k) {
    const std::size_t i = along_x ? static_cast<std::size_t>(k) * map.nx + line
                                  : static_cast<std::size_t>(line) * map.nx + k;
    return map.mask.empty() || map.mask[i] ? map.depth_um[i] : std::nanf("");
  };
  // Per line, the sum and count of its valid depths.
  std::vector<double> sum(static_cast<std::size_t>(lines), 0.0);
  std::vector<int> count(static_cast<std::size_t>(lines), 0);
  for (int line = 0; line < lines; ++line) {
    for (int k = 0; k < across; ++k) {
      const float d = at(line, k);
      if (std::isnan(d)) continue;
      sum[static_cast<std::size_t>(line)] += d;
      ++count[static_cast<std::size_t>(line)];
    }
  }
  // The thirds.
  auto mean_of = [&](int lo, int hi) {
    double s = 0;
    int c = 0;
    for (int line = lo; line < hi; ++line) {
      s += sum[static_cast<std::size_t>(line)];
      c += count[static_cast<std::size_t>(line)];
    }
    return c > 0 ? s / c : std::numeric_limits<double>::quiet_NaN();
  };
  t.first_third_um = mean_of(0, lines / 3);
  t.last_third_um = mean_of(lines - lines / 3, lines);
  // Blocks of whole lines, at least block_um wide.
  t.lines_per_block = std::max(1, static_cast<int>(std::ceil(block_um / map.pixel_um - 1e-9)));
  std::vector<double> xb, yb;
  for (int lo = 0; lo + t.lines_per_block <= lines; lo += t.lines_per_block) {
    const double y = mean_of(lo, lo + t.lines_per_block);
    if (std::isnan(y)) continue;
    xb.push_back(1e-3 * map.pixel_um * (lo + 0.5 * t.lines_per_block));  // mm
    yb.push_back(y);
  }
  t.blocks = static_cast<int>(xb.size());
  if (t.blocks < 2) return t;
  double mx = 0, my = 0;
  for (int b = 0; b < t.blocks; ++b) {
    mx += xb[static_cast<std::size_t>(b)];
    my += yb[static_cast<std::size_t>(b)];
  }
  mx /= t.blocks;
  my /= t.blocks;
  double sxx = 0, sxy = 0;
  for (int b = 0; b < t.blocks; ++b) {
    const double dx = xb[static_cast<std::size_t>(b)] - mx;
    sxx += dx * dx;
    sxy += dx * (yb[static_cast<std::size_t>(b)] - my);
  }
  t.slope_um_per_mm = sxy / sxx;
  if (t.blocks < 3) return t;
  double rss = 0;
  for (int b = 0; b < t.blocks; ++b) {
    const double r = yb[static_cast<std::size_t>(b)] - my -
                     t.slope_um_per_mm * (xb[static_cast<std::size_t>(b)] - mx);
    rss += r * r;
  }
  t.slope_se_um_per_mm = std::sqrt(rss / (t.blocks - 2) / sxx);
  return t;
}

}  // namespace spreadlab::layer
