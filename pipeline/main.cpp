// spreadlab: X-ray effective-depth maps, DEM spreading and surface-energy calibration.

#include <filesystem>
#include <iostream>

#include "db/database.h"
#include "layer/error.h"
#include "pipeline/cli.h"
#include "pipeline/run_record.h"
#include "pipeline/stats_stage.h"

int main(int argc, char** argv) {
  using namespace spreadlab;
  CLI::App app{"spreadlab — powder layers from X-ray images and DEM spreading"};
  app.require_subcommand(1);
  // A bad command line is one line too, like every other refusal.
  app.failure_message([](const CLI::App*, const CLI::Error& e) {
    return "spreadlab: error: " + std::string(e.what()) + " (run with --help for the options)\n";
  });
  app.set_version_flag("--version", std::string(pipeline::CodeVersion()));
  pipeline::SetArgv(argc, argv);
  pipeline::RegisterXrayCommands(app);
  pipeline::RegisterInvertCommand(app);
  pipeline::RegisterRunCommand(app);
  pipeline::RegisterStatsCommand(app);
  pipeline::RegisterSimulateCommand(app);
  pipeline::RegisterSweepCommand(app);
  pipeline::RegisterCalibrateCommand(app);
  pipeline::RegisterCalibrateBeamCommand(app);
  pipeline::RegisterConfigCommands(app);
  pipeline::RegisterDbCommands(app);
  pipeline::RegisterCacheCommands(app);
  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    return app.exit(e);
  } catch (const pipeline::Interrupted&) {
    std::cerr << "spreadlab: interrupted; the run is marked interrupted (run it again to go on)\n";
    return 130;
  } catch (const InputError& e) {
    std::cerr << "spreadlab: error: " << e.what() << "\n";
    return 2;
  } catch (const std::filesystem::filesystem_error& e) {
    std::cerr << "spreadlab: error: " << e.code().message() << ": '" << e.path1().string()
              << "' (check the path, free space and permissions)\n";
    return 2;
  } catch (const db::Error& e) {
    std::cerr << "spreadlab: database error: " << e.what() << "\n";
    return 3;
  } catch (const std::exception& e) {
    std::cerr << "spreadlab: internal error: " << e.what() << "\n";
    return 4;
  }
  return pipeline::ExitCode();
}
