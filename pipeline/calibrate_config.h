#pragma once
// The config of `spreadlab calibrate` (and of a pipeline's calibration stages): read from TOML,
// checked, and stored as canonical JSON.
//
// A [calibration] table holds the loop's options, the detector PSF and the noise correction's
// uncertainty; an optional [calibration.second] table a second free parameter, calibrated
// jointly with γ. One [[condition]] per measured condition of the powder (a tool, a speed)
// names its spread scene (relative to the config) with overrides, and its measured layers:
// depth-map files, a layer set of the database, or a [condition.synthetic] table (layers the
// DEM makes at a given γ, with seeds the calibration does not use). In a pipeline file the
// measured layers are the pipeline's [[layer]] tables instead.
//
// Errors are InputErrors naming the file, line and key, and the fix.

#include <cstdint>
#include <limits>
#include <optional>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "calibration/calibrate.h"
#include "calibration/joint.h"
#include "xray/synth.h"

namespace spreadlab::pipeline {

// Measured layers made by the DEM at a known γ, passed through synthetic frames and the
// inversion (tests, demos): the ground truth the calibration should recover.
struct SyntheticLayersConfig {
  double gamma_mj_m2 = 0.11;  // the truth, mJ/m², not told to the calibration
  // The second parameter's value, in its own unit; NaN: the scene's own.
  double second_value = std::numeric_limits<double>::quiet_NaN();
  std::vector<std::uint64_t> seeds = {101, 102, 103};  // one layer per bed; none of calibration's
  xray::SynthOptions synth;  // photons per pixel per frame and frames per image (seed unused)
};

// One measured condition of the powder (a tool, a speed): its scene and its measured layers.
struct ConditionConfig {
  std::string name;                       // in records and messages; default "conditionN"
  std::string scene;                      // the spread scene file, resolved against the config
  std::vector<std::string> sets;          // table.key=value overrides of the scene
  std::vector<std::string> measured;      // measured depth-map files, resolved against the config
  std::optional<std::int64_t> layer_set;  // or a layer set of the database (its id)
  std::optional<SyntheticLayersConfig> synthetic;  // or layers the DEM makes
  // With μ_R as the second parameter: the scene's own μ_R, at which every bed of the condition
  // is settled (settle.rolling_friction), so that points differing in μ_R share beds; < 0: the
  // scene sets the pile's μ_R itself.
  double bed_rolling_friction = -1.0;
  std::vector<std::string> layer_names;  // in a pipeline: the names of its [[layer]] tables
};

struct CalibrationConfig {
  calibration::CalibrationOptions options;  // the one-parameter loop (γ range mJ/m², budget, …)
  double psf_sigma_um = 0.0;                // detector PSF, Gaussian σ in µm (0 = off)
  double noise_rel_uncertainty = 0.1;       // of the subtracted inversion noise, fraction in [0, 1]
  int threads = 0;  // OpenMP threads per DEM run; 0: --threads, else cores / ranks
  std::optional<calibration::SecondParameter> second;  // a second free parameter, joint with γ
  std::vector<ConditionConfig> conditions;             // at least one
  nlohmann::json json;  // canonical config (scene and measured files by content hash)

  // The options of the joint loop (with `second` set).
  calibration::JointOptions Joint() const;
};

// Reads and checks calibration config `file` with `sets` (table.key=value) applied. With
// `pipeline_tables` the file is a pipeline's: those tables are left to the caller, and each
// condition names its measured layers by the pipeline's [[layer]] names.
CalibrationConfig LoadCalibrationConfig(const std::string& file,
                                        const std::vector<std::string>& sets,
                                        const std::vector<std::string>* pipeline_tables = nullptr);

// Declared where their callers find them: CalibrateConfigJson and DefaultCalibrateToml in
// cli.h, LoadPipelineCalibration in calibrate_stage.h.

}  // namespace spreadlab::pipeline
