// `spreadlab calibrate calib.toml [--set table.key=value …]`: the surface energy γ at which
// simulated layers match measured ones, with intervals (and a second scene parameter, jointly,
// with [calibration.second]). The config's format is in calibrate_config.h, the run — measured
// layers, the loop over DEM runs fanned out over MPI ranks, the record and the summary — in
// calibrate_run.h.

#include <memory>

#include "pipeline/calibrate_run.h"
#include "pipeline/cli.h"

namespace spreadlab::pipeline {

void RegisterCalibrateCommand(CLI::App& app) {
  auto a = std::make_shared<CalibrateArgs>();
  CLI::App* s = app.add_subcommand(
      "calibrate", "the surface energy at which simulated layers match measured ones");
  AddCommonOptions(s, a->common, false);
  s->add_option("config", a->config, "calibration config (TOML)")->required();
  s->add_option("--set", a->sets, "table.key=value override of the config (repeatable)");
  s->callback([a] { RunCalibration(*a); });
}

}  // namespace spreadlab::pipeline
