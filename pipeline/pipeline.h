#pragma once
// `spreadlab run pipeline.toml`: the stage graph from measured frames to a calibrated powder.
//
//   beam (with foils) → invert:NAME (each [[layer]] given as frames or transmission) ─┐
//   [[layer]] given as a depth map ───────────────┴→ stats ─┐
//   sweep (the calibration's initial design; scene, range, seeds) ──→ calibrate ─→ validate ─→
//   report
//
// Each stage is keyed in the stage cache (stage_cache.h) by its canonical config, its input
// files' SHA-256 and the code version, so a run with nothing changed runs no stage, and a
// change reruns exactly the stages downstream of it: the sweep depends on the scene, the prior
// range, the seeds and the pixel size, not on the measured layers; the calibration on the sweep
// and the layers; the validation on the calibration; the report on everything. Each stage that
// runs is a child run of the `run` record. The run's outputs are placed in its folder (hard
// links to the cache's files) and recorded with their SHA-256, so `rerun` can compare them.
//
// The file (every key checked; errors name the file, line and key):
//   [[layer]]       name, frames = "F.h5" (a frame file with every role), transmission = "T.h5"
//                   (a transmission map) or depth_map = "D.h5",
//                   material, pixel_um, nominal_um, tool, speed_mm_s, max_masked_fraction
//   [beam]          file = "beam.toml" (the beam path the inversion uses; default built in), or
//                   foils = "foils.toml" (`calibrate-beam`'s config: a `beam` stage fits the
//                   path first, and the inversions use the fitted file)
//   [calibration]   as in `spreadlab calibrate` (no [calibration.second] yet)
//   [[condition]]   name, scene, set, layers = [names of its [[layer]] tables] (default all)
//   [validation]    seeds = [...] (fresh beds, not the calibration's), noise = true
//
// The built-in demo (`spreadlab run` with no file) makes its measured layers first — the DEM at
// a hidden γ, then synthetic detector frames — writes the pipeline file for them in the run's
// folder (inputs/), and runs it.

#include <cstdint>
#include <filesystem>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "pipeline/calibrate_stage.h"
#include "pipeline/cli.h"
#include "pipeline/run_record.h"

namespace spreadlab::pipeline {

struct LayerInput {
  std::string name;
  std::string frames;        // a frame file holding every role, or
  std::string transmission;  // a transmission map (invert --transmission), or
  std::string depth_map;     // a depth map (no inversion)
  std::string material = "ti64";
  double pixel_um = 74.8, nominal_um = 100.0;
  std::string tool;
  double speed_mm_s = std::numeric_limits<double>::quiet_NaN();
  double max_masked_fraction = 0.05;
  bool has_dark_after = true, has_flat = false;  // datasets of the frame file
};

struct PipelineSpec {
  std::string file;  // the pipeline file
  std::vector<std::string> sets;
  std::vector<LayerInput> layers;
  std::string beam_file;   // empty: the built-in beam (or the one fitted to the foils)
  std::string foils_file;  // a foil config: the beam-path calibration runs first
  PipelineCalibration calibration;
  std::vector<std::uint64_t> validation_seeds = {201, 202};
  bool validation_noise = true;  // add the measured maps' noise to the simulated ones
  nlohmann::json json;           // canonical (input files by path; the cache hashes them)
};

// Reads and checks a pipeline file; throws InputError "FILE:LINE: key 'table.key': …".
PipelineSpec LoadPipeline(const std::string& file, const std::vector<std::string>& sets);

struct PipelineRunOptions {
  CommonOptions common;
  bool fresh = false;  // a rerun: take nothing from the stage cache, reuse no case, new beds
};

struct PipelineOutcome {
  double gamma_hat_mj_m2 = 0, lo95_mj_m2 = 0, hi95_mj_m2 = 0;
  std::string interval95;  // the 95 % interval in words
  std::filesystem::path dir, report;
  std::vector<std::pair<std::string, bool>> stages;  // name, taken from the cache
  nlohmann::json validation;
};

// Runs the stage graph of `spec` as run `record` (its outputs are placed in `dir`).
PipelineOutcome RunPipeline(const PipelineSpec& spec, const PipelineRunOptions& options,
                            RunRecorder& record, const std::filesystem::path& dir);

// The built-in demo ("default": the quick 45° scene, or "tiny"), as run `record`.
PipelineOutcome RunDemoPipeline(const std::string& demo, const PipelineRunOptions& options,
                                RunRecorder& record, const std::filesystem::path& dir,
                                nlohmann::json& config);
// The hidden γ of the demo (mJ/m²), printed at the end with the answer.
double DemoTruthMjM2();
// The text of the demo's scene files (the examples' quick and tiny 45° scenes; a test keeps
// them equal).
const std::string& DemoSceneToml(const std::string& demo);

// `spreadlab run` and `spreadlab rerun` share this: runs `config` (a run's stored config:
// {"demo": …} or {"pipeline": {"file", "sets"}}) as a new run `command` and prints its summary.
// Returns the new run's id.
db::RunId ExecuteRun(const nlohmann::json& config, const PipelineRunOptions& options,
                     const std::string& command, std::optional<db::RunId> rerun_of);

}  // namespace spreadlab::pipeline
