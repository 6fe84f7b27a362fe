#pragma once
// The calibration as two stages of `spreadlab run` (pipeline.h): the sweep — the initial design
// of the calibration, which depends on the scene, the prior range and the seeds but not on the
// measured layers — and the calibration proper, whose loop finds the sweep's runs done and adds
// the points the measured layers call for. Both read the [calibration] and [[condition]] tables
// of the pipeline file, in the format of `spreadlab calibrate` (each condition names its
// measured layers by the pipeline's [[layer]] names instead of files).

#include <functional>
#include <map>
#include <optional>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "db/database.h"
#include "pipeline/case_runner.h"
#include "pipeline/cli.h"

namespace spreadlab::pipeline {

struct PipelineCondition {
  std::string name, scene;          // scene: the spread scene file
  std::vector<std::string> sets;    // overrides of the scene
  std::vector<std::string> layers;  // names of the pipeline's [[layer]] tables
};

struct PipelineCalibration {
  std::vector<PipelineCondition> conditions;
  std::vector<std::uint64_t> seeds;  // the calibration's beds (validation must use others)
  int design_runs = 0;               // DEM runs of the initial design (the sweep)
  nlohmann::json design;             // its points: [condition, γ mJ/m², seed]
  int budget_runs = 0;               // DEM runs in all
  nlohmann::json json;               // canonical (scenes by SHA-256)
};

// Reads and checks the [calibration] and [[condition]] tables of pipeline file `file`; the
// other tables (`allowed`) are left to the caller. Errors name the file, line and key.
PipelineCalibration LoadPipelineCalibration(const std::string& file,
                                            const std::vector<std::string>& sets,
                                            const std::vector<std::string>& allowed);

// The case the calibration runs for `condition` at γ and `seed`, its layer projected at
// `pixel_um` (the validation runs the same cases at γ̂ with other seeds).
CaseSpec EvaluationCaseSpec(const PipelineCondition& condition, double pixel_um, double gamma_mj_m2,
                            std::uint64_t seed);

struct CalibrateStageCall {
  std::string config;  // the pipeline file
  std::vector<std::string> sets;
  std::vector<std::string> allowed;  // its tables besides [calibration] and [[condition]]
  CommonOptions common;              // db, threads; output = the stage's folder
  std::optional<db::RunId> parent;   // the pipeline's run
  bool fresh = false;                // reuse no run done before (a rerun)
  // The measured depth maps of each condition (by name), or, for the sweep (design_only), the
  // pixel size its layers are projected at.
  std::map<std::string, std::vector<std::string>> measured;
  bool design_only = false;
  std::map<std::string, double> pixel_um;
  std::function<void(const std::string&)> log;  // progress lines
};

// Runs the sweep (design_only: writes sweep.json) or the calibration (writes calibration.json,
// with no wall time, run id or path in it, so that a rerun writes the same bytes) into
// call.common.output, recorded as a child run of call.parent. Returns what it wrote as JSON,
// with "run_id" added.
nlohmann::json RunCalibrateStage(const CalibrateStageCall& call);

}  // namespace spreadlab::pipeline
