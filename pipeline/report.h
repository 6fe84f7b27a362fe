#pragma once
// The report of a pipeline run: one HTML page (report.html) with its pictures beside it —
// measured and simulated depth maps side by side on one colour scale with a colour bar, the
// CDFs (the measured mean with its ±3σ band, the simulated one), the PSD band variances in the
// spreading and transverse sectors, the response curves of mean and variance over γ with the
// measured band and the calibrated 95 % interval, the tool force over time, and the table of
// the stages with the runs that computed them and their files' SHA-256. Pictures are drawn with
// gnuplot (pngcairo); a picture that is missing or does not decode is an error, and no page is
// written. Everything on the page comes from the stages' files, so the same inputs give the
// same bytes.

#include <filesystem>
#include <optional>
#include <string>
#include <utility>
#include <vector>

#include <CLI/CLI.hpp>
#include <nlohmann/json.hpp>

#include "db/database.h"

namespace spreadlab::pipeline {

struct ReportFile {
  std::string role, name, sha256;
};

struct ReportStage {
  std::string name, key;
  std::optional<db::RunId> run_id;  // the run that computed the stage's files
  std::vector<ReportFile> files;
};

// The order of the stages in a report's table: by their place in the graph, then by name.
void SortStages(std::vector<ReportStage>& stages);

struct ReportInputs {
  std::filesystem::path stats, sweep, calibration, validation;
  std::vector<std::pair<std::string, std::filesystem::path>> measured;   // name, depth map
  std::vector<std::pair<std::string, std::filesystem::path>> simulated;  // tag, depth map
  std::vector<std::pair<std::string, std::filesystem::path>> spread;     // tag, spread.h5
  std::vector<ReportStage> stages;
  // The inputs as config JSON (files as {"path": …}, so the cache keys them by content).
  nlohmann::json ToJson() const;
};

// Writes report.html and its pictures into `dir`; returns their (role, file name).
std::vector<std::pair<std::string, std::string>> WriteReport(const ReportInputs& inputs,
                                                             const std::filesystem::path& dir);

// The inputs of run `run`'s report from its record (its output files and stages).
ReportInputs ReportInputsOfRun(db::Database& db, db::RunId run);

void RegisterReportCommand(CLI::App& app);

}  // namespace spreadlab::pipeline
