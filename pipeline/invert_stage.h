#pragma once
// The invert stage: frames → dark-corrected sums → effective-depth map with σ and mask (or a
// transmission map → depth map),
// written to HDF5 with a PNG quick-look, its files in the run record. Shared by `invert` and
// the demo of `run`. Fails (InputError) when the masked fraction exceeds its limit.

#include <filesystem>
#include <optional>

#include <nlohmann/json.hpp>

#include "layer/depth_map.h"
#include "layer/moments.h"
#include "layer/stats.h"
#include "pipeline/run_record.h"
#include "xray/beam.h"
#include "xray/ingest.h"
#include "xray/inversion.h"

namespace spreadlab::pipeline {

struct InvertStageOptions {
  xray::IngestOptions ingest;
  std::string material = "ti64";
  double pixel_um = 74.8;     // detector pitch / magnification, µm
  double nominal_um = 100.0;  // nominal layer thickness, µm
  layer::SpreadingAxis spreading_axis = layer::SpreadingAxis::kX;
  std::string tool;
  double speed_mm_s = std::numeric_limits<double>::quiet_NaN();
  layer::LayerSource source = layer::LayerSource::kMeasured;  // recorded on the map
  double max_masked_fraction = 0.05;  // the run fails above this share of masked pixels
  std::filesystem::path output;       // depth map (.h5); the PNG goes beside it
  // A transmission map instead of frames: HDF5 /transmission float or double [ny][nx] (T, 1 =
  // bare plate), optionally /sigma (σ_T, same shape) for the depths' σ and the T > 1 + 5σ mask.
  std::filesystem::path transmission;

  void Check() const;
};

// Which of the optional roles a frame file holds (DESIGN.md, "Frame files").
struct FrameFileRoles {
  bool dark_after = true;
  bool flat = false;
};

// Points `ingest` at one HDF5 frame file holding every role, each in the dataset named after
// it: bare, layer and dark_before, and dark_after and flat where `roles` says the file has them.
// No acquisition time is set (the datasets' time_s attributes give them).
void UseFrameFile(const std::filesystem::path& file, const FrameFileRoles& roles,
                  xray::IngestOptions& ingest);

struct InvertStageResult {
  layer::DepthMap map;
  xray::PixelCounts counts;
  layer::Moments moments;
  layer::LayerStats stats;  // recorded with the layer in the run's final transaction
  xray::IngestReport ingest;
  double read_noise_adc = 0.0;
  double gain_adc_per_photon = 0.0;
  int n_bare = 0, n_layer = 0, n_dark = 0;  // frames read per role
  int table_nodes = 0;
  int spectral_bins = 0;
  std::filesystem::path depth_path, png_path;
};

nlohmann::json InvertConfigJson(const InvertStageOptions& options, const xray::BeamOptions& beam);
InvertStageResult RunInvertStage(const InvertStageOptions& options, const xray::BeamOptions& beam,
                                 RunRecorder& record);
// Inverts a transmission map file (see InvertStageOptions::transmission) into `map` (its
// grid, depth, σ and mask; the attributes are the caller's); returns the masked counts.
xray::PixelCounts InvertTransmissionFile(const std::filesystem::path& path,
                                         const xray::InversionTable& table, layer::DepthMap& map);
// The result as JSON (for --json and logs).
nlohmann::json InvertResultJson(const InvertStageResult& result);

}  // namespace spreadlab::pipeline
