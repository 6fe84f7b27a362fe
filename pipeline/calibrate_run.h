#pragma once
// One calibration run, as `spreadlab calibrate` and the calibration stages of `spreadlab run`
// (calibrate_stage.h) do it: the surface energy γ — and a second scene parameter with
// [calibration.second] — at which simulated layers match measured ones (calibration/), with
// intervals.
//
// The run is recorded (a run `calibrate`, or `sweep` for a stage's initial design) with its
// config and inputs. The measured layers of each condition are read from depth-map files or a
// layer set, or made by the DEM at a hidden γ through synthetic frames and the inversion (child
// runs `simulate`, `xray synth` and `invert`, not counted in the budget); simulated layers are
// projected at the measured pixel size. Each evaluation is a child run `simulate`, committed as
// it ends; run again with the same config, a calibration finds its evaluations done and reruns
// none of them (an interrupted calibration resumes and reaches the same answer). Under mpirun
// the evaluations of each batch are spread over the ranks (case_runner.h); rank 0 runs the
// loop. The calibration, its targets, result and evaluations are written with the run's final
// commit, calibration.json in its folder, and a summary is printed.

#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "pipeline/calibrate_stage.h"
#include "pipeline/cli.h"

namespace spreadlab::pipeline {

struct CalibrateArgs {
  CommonOptions common;                       // --db, --threads, -o, --quiet, --json, …
  std::string config;                         // the calibration config file (TOML)
  std::vector<std::string> sets;              // table.key=value overrides of the config
  const CalibrateStageCall* stage = nullptr;  // a stage of `run`, not the command
  nlohmann::json* result_out = nullptr;       // receives the result (rank 0)
};

// Runs the calibration (or a stage's sweep) on every rank of the job. Throws on bad input or a
// failed run, after recording the run failed; under mpirun with several ranks an error aborts
// the whole job instead (Mpi::AbortOnError).
void RunCalibration(const CalibrateArgs& args);

}  // namespace spreadlab::pipeline
