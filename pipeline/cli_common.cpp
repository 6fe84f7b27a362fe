#include <omp.h>

#include <cstdarg>
#include <cstdio>
#include <fstream>
#include <iostream>

#include "layer/error.h"
#include "pipeline/cli.h"
#include "pipeline/config.h"
#include "pipeline/run_record.h"

namespace spreadlab::pipeline {

namespace {
std::vector<std::string>& Argv() {
  static std::vector<std::string> argv;
  return argv;
}
}  // namespace

int& ExitCode() {
  static int code = 0;
  return code;
}

void SetArgv(int argc, char** argv) { Argv().assign(argv + 1, argv + argc); }

nlohmann::json ArgvJson() { return {{"argv", Argv()}}; }

void AddCommonOptions(CLI::App* sub, CommonOptions& c, bool with_seed) {
  sub->add_option("--db", c.db, "SQLite database of runs")->capture_default_str();
  sub->add_option("--threads", c.threads, "OpenMP threads (0 = all cores)")
      ->check(CLI::Range(0, 1024));
  if (with_seed) sub->add_option("--seed", c.seed, "random seed");
  sub->add_option("-o,--output", c.output, "output file or folder");
  sub->add_flag("--quiet", c.quiet, "print nothing but errors");
  sub->add_option("--json", c.json, "write the result as JSON to this file ('-' = stdout)");
}

void ApplyThreads(const CommonOptions& c) {
  if (c.threads > 0) omp_set_num_threads(c.threads);
}

std::filesystem::path RunDir(std::int64_t run_id) {
  return std::filesystem::path("spreadlab-out") / std::to_string(run_id);
}

void WriteJsonResult(const CommonOptions& c, const nlohmann::json& j) {
  if (c.json.empty()) return;
  if (c.json == "-") {
    std::cout << j.dump(2) << "\n";
    return;
  }
  const std::string text = j.dump(2) + "\n";
  std::error_code ec;
  if (std::filesystem::exists(c.json, ec) && !std::filesystem::is_regular_file(c.json, ec)) {
    // A pipe or a device (/dev/stdout): written in place, not replaced by a file.
    std::ofstream out(c.json, std::ios::binary);
    out << text;
    out.flush();
    if (!out) throw InputError("cannot write --json '" + c.json + "'");
    return;
  }
  WriteTextFile(c.json, text);  // whole or not at all
}

void CheckJsonTarget(const CommonOptions& c) {
  if (c.json.empty() || c.json == "-") return;
  const std::filesystem::path p = std::filesystem::absolute(c.json);
  std::error_code ec;
  if (std::filesystem::is_directory(p, ec)) {
    throw InputError("--json '" + c.json + "' is a folder (give a file name)");
  }
  if (!std::filesystem::is_directory(p.parent_path(), ec)) {
    throw InputError("--json '" + c.json + "': folder '" + p.parent_path().string() +
                     "' does not exist (create it or choose another path)");
  }
}

std::FILE* SummaryStream(const CommonOptions& c) { return c.json == "-" ? stderr : stdout; }

void ReportAfterCommit(RunRecorder& record, const CommonOptions& c, std::string summary,
                       nlohmann::json json) {
  record.AfterCommit([&c, summary = std::move(summary), json = std::move(json)] {
    if (!c.quiet) std::fputs(summary.c_str(), SummaryStream(c));
    WriteJsonResult(c, json);
  });
}

void CheckOutputFile(const std::filesystem::path& path, const std::string& extension,
                     const std::string& flag) {
  std::error_code ec;
  if (std::filesystem::is_directory(path, ec)) {
    throw InputError(flag + " '" + path.string() +
                     "' is an existing folder (give a file name ending in " + extension + ")");
  }
  std::string ext = path.extension().string();
  if (ext != extension && !(extension == ".h5" && ext == ".hdf5")) {
    throw InputError(flag + " '" + path.string() + "' must end in " + extension +
                     " (the quick-look PNG is written beside it)");
  }
}

}  // namespace spreadlab::pipeline
