#include "pipeline/quicklook.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "layer/error.h"
#include "layer/hdf5_util.h"

namespace spreadlab::pipeline {

void WriteQuickLook(const layer::DepthMap& map, const std::filesystem::path& png_path) {
  map.CheckShape(png_path.string());
  // Percentiles from at most ~1 M valid pixels (a regular subsample), not a full copy.
  const std::size_t stride = std::max<std::size_t>(1, map.size() / (1u << 20));
  std::vector<float> valid;
  valid.reserve(map.size() / stride + 1);
  for (std::size_t i = 0; i < map.size(); i += stride) {
    if (map.mask[i]) valid.push_back(map.depth_um[i]);
  }
  double lo = 0.0, hi = 1.0;
  if (!valid.empty()) {
    auto at = [&](double q) {
      auto it =
          valid.begin() + static_cast<std::ptrdiff_t>(q * static_cast<double>(valid.size() - 1));
      std::nth_element(valid.begin(), it, valid.end());
      return static_cast<double>(*it);
    };
    lo = at(0.01);
    hi = at(0.99);
    if (!(hi > lo)) hi = lo + 1.0;
  }
  // Scale so that the picture is at least 400 px high.
  const int scale = std::max(1, 400 / std::max(1, map.ny));
  cv::Mat gray(map.ny, map.nx, CV_8UC1);
  for (int y = 0; y < map.ny; ++y) {
    for (int x = 0; x < map.nx; ++x) {
      const std::size_t i = static_cast<std::size_t>(y) * map.nx + x;
      const double v =
          map.mask[i] ? (map.depth_um[i] - lo) / (hi - lo) : 0.0;  // masked: grey below
      gray.at<std::uint8_t>(y, x) =
          static_cast<std::uint8_t>(std::clamp(std::isfinite(v) ? v : 0.0, 0.0, 1.0) * 255.0 + 0.5);
    }
  }
  cv::Mat color;
  cv::applyColorMap(gray, color, cv::COLORMAP_VIRIDIS);
  for (int y = 0; y < map.ny; ++y) {
    for (int x = 0; x < map.nx; ++x) {
      if (!map.mask[static_cast<std::size_t>(y) * map.nx + x])
        color.at<cv::Vec3b>(y, x) = {128, 128, 128};
    }
  }
  gray.release();
  cv::Mat big = color;
  if (scale > 1)
    cv::resize(color, big, cv::Size(map.nx * scale, map.ny * scale), 0, 0, cv::INTER_NEAREST);
  const int bar_w = 24, label_w = 100, pad = 10;
  cv::Mat canvas(big.rows + 2 * pad, big.cols + 3 * pad + bar_w + label_w, CV_8UC3,
                 cv::Scalar(255, 255, 255));
  big.copyTo(canvas(cv::Rect(pad, pad, big.cols, big.rows)));
  const int big_rows = big.rows, big_cols = big.cols;
  big.release();
  color.release();
  cv::Mat ramp(big_rows, 1, CV_8UC1);
  for (int r = 0; r < big_rows; ++r) {
    ramp.at<std::uint8_t>(r, 0) =
        static_cast<std::uint8_t>(255 - (255 * r) / std::max(1, big_rows - 1));
  }
  cv::Mat ramp_color, bar;
  cv::applyColorMap(ramp, ramp_color, cv::COLORMAP_VIRIDIS);
  cv::resize(ramp_color, bar, cv::Size(bar_w, big_rows), 0, 0, cv::INTER_NEAREST);
  const int bar_x = big_cols + 2 * pad;
  bar.copyTo(canvas(cv::Rect(bar_x, pad, bar_w, big_rows)));
  for (int k = 0; k <= 4; ++k) {
    const double v = hi - (hi - lo) * k / 4.0;
    const int y = pad + (big_rows - 1) * k / 4;
    char label[32];
    std::snprintf(label, sizeof label, "%.1f um", v);
    cv::line(canvas, {bar_x + bar_w, y}, {bar_x + bar_w + 5, y}, cv::Scalar(0, 0, 0));
    cv::putText(canvas, label, {bar_x + bar_w + 8, y + 5}, cv::FONT_HERSHEY_SIMPLEX, 0.45,
                cv::Scalar(0, 0, 0), 1, cv::LINE_AA);
  }
  // Encoded in memory and written whole by our checked writer (libpng would print its own
  // error for a full disk).
  std::vector<unsigned char> png;
  if (!cv::imencode(".png", canvas, png)) {
    throw InputError("cannot encode '" + png_path.string() + "' as PNG");
  }
  h5::WriteFileAtomically(png_path, png.data(), png.size());
}

}  // namespace spreadlab::pipeline
