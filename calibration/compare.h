#pragma once
// Comparing like with like: what calibration takes from measured and simulated depth maps.
//
// Simulated maps are projected at the measured pixel size (the scene's job) and blurred here
// with the detector's point spread function, a Gaussian of σ µm (0 = off), before statistics
// are taken. The blur is a normalised convolution over valid pixels, periodic across the
// spreading direction (the simulated plate is periodic across) and truncated along it.
//
// Measured maps carry the inversion's noise: their spatial variance is the layer's plus the
// mean of σ² over the valid pixels (white, independent per pixel). We subtract that mean from
// each measured variance — rather than add simulated noise to the simulation, which would add
// noise to every DEM run — and carry an uncertainty of the subtraction (a stated fraction of
// it, since σ comes from a model). The target is the mean over the measured layers of (mean,
// noise-corrected variance), its covariance the layers' sample covariance / N plus that term,
// with N − 1 degrees of freedom.

#include <string>
#include <vector>

#include "calibration/calibrate.h"
#include "layer/depth_map.h"

namespace spreadlab::calibration {

layer::DepthMap BlurDepthMap(const layer::DepthMap& map, double sigma_um);

// Mean depth (µm) and spatial variance (µm²) of a simulated map after the PSF blur: the
// statistics a DEM run gives calibration, in the order of DefaultStatistics().
std::vector<double> SimulatedStatistics(const layer::DepthMap& map, double psf_sigma_um);
std::vector<std::string> DefaultStatistics();  // {"mean_um", "variance_um2"}

struct MeasuredLayer {
  double mean_um = 0.0, variance_um2 = 0.0;  // as measured
  double noise_variance_um2 = 0.0;           // mean σ² over valid pixels (0 if no σ)
};
MeasuredLayer MeasureLayer(const layer::DepthMap& map);

// The target of a condition from ≥ 2 measured layers. Throws InputError naming `name` if fewer.
Condition TargetsFromLayers(const std::string& name, const std::vector<MeasuredLayer>& layers,
                            double noise_rel_uncertainty = 0.1);

}  // namespace spreadlab::calibration
