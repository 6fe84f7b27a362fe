#pragma once
// The CLI: one registration function per subcommand group; each subcommand parses its flags,
// builds the options of its stage, runs it and returns an exit code. No physics here.

#include <CLI/CLI.hpp>

#include <cstdio>
#include <filesystem>
#include <optional>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "db/database.h"
#include "layer/text.h"  // Appendf

namespace spreadlab::pipeline {

class RunRecorder;

// Flags every computing command shares (DESIGN.md, "Common flags").
struct CommonOptions {
  std::string db = "spreadlab.sqlite";
  int threads = 0;  // 0 = OpenMP's default
  std::optional<std::int64_t> seed;
  std::string output;
  bool quiet = false;
  std::string json;                         // write the result as JSON to this file ("-" = stdout)
  bool fresh = false;                       // reuse no case done before (a rerun) …
  std::optional<std::int64_t> fresh_after;  // … but those done after this run id (by the rerun)
  std::string bed_dir;  // where prepared beds are kept; empty: beside the database
};

void AddCommonOptions(CLI::App* sub, CommonOptions& common, bool with_seed);
// Applies --threads.
void ApplyThreads(const CommonOptions& common);
// The default output folder of a run: ./spreadlab-out/<run id>/.
std::filesystem::path RunDir(std::int64_t run_id);
// The raw command line as JSON (the provisional config of a run).
nlohmann::json ArgvJson();
void SetArgv(int argc, char** argv);
// Writes `j` to the --json target if any.
void WriteJsonResult(const CommonOptions& common, const nlohmann::json& j);
// Refuses, before any work, a --json file whose folder does not exist.
void CheckJsonTarget(const CommonOptions& common);
// Where the human-readable summary goes: stderr when the JSON goes to stdout (--json -).
std::FILE* SummaryStream(const CommonOptions& common);
// After the run's final commit: prints `summary` (unless --quiet) and writes `json` (if --json).
void ReportAfterCommit(RunRecorder& record, const CommonOptions& common, std::string summary,
                       nlohmann::json json);
// Refuses an output path that is an existing folder or lacks the expected extension.
void CheckOutputFile(const std::filesystem::path& path, const std::string& extension,
                     const std::string& flag);

void RegisterXrayCommands(CLI::App& app);
void RegisterInvertCommand(CLI::App& app);
void RegisterRunCommand(CLI::App& app);
void RegisterConfigCommands(CLI::App& app);
void RegisterDbCommands(CLI::App& app);
void RegisterCacheCommands(CLI::App& app);
void RegisterSimulateCommand(CLI::App& app);
void RegisterSweepCommand(CLI::App& app);
void RegisterCalibrateCommand(CLI::App& app);
void RegisterCalibrateBeamCommand(CLI::App& app);
// The default configs of `calibrate` and `calibrate-beam` (`spreadlab config defaults KIND`),
// and the canonical config JSON each command records for a config file.
const std::string& DefaultCalibrateToml();
const std::string& DefaultFoilsToml();
nlohmann::json CalibrateConfigJson(const std::string& file, const std::vector<std::string>& sets);
nlohmann::json CalibrateBeamConfigJson(const std::string& file,
                                       const std::vector<std::string>& sets);
// `calibrate-beam FOILS` as a stage of `run` (a child run of `parent`, its files in
// common.output); returns the fitted beam file and the run.
std::pair<std::filesystem::path, db::RunId> RunBeamCalibrationStage(const std::string& foils,
                                                                    const CommonOptions& common,
                                                                    db::RunId parent);

// Set by a subcommand's callback.
int& ExitCode();

}  // namespace spreadlab::pipeline
