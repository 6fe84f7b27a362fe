#pragma once
// The run record of one command invocation. Created when the command starts (status running,
// committed at once), it records the input files with size and SHA-256, and at the end — in
// one transaction — the output files and the final status. If the command throws, the
// destructor (or Fail) marks the run failed with the message; a killed process is marked
// interrupted by the next open of the database.

#include <filesystem>
#include <functional>
#include <optional>
#include <stdexcept>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "db/database.h"

namespace spreadlab::pipeline {

const char* CodeVersion();

class RunRecorder {
 public:
  // `argv_json` is the raw command line, the provisional config until SetConfig.
  RunRecorder(const std::filesystem::path& db_path, const std::string& command,
              const nlohmann::json& argv_json, std::optional<std::int64_t> seed = std::nullopt,
              std::optional<db::RunId> parent = std::nullopt);
  RunRecorder(const RunRecorder&) = delete;
  RunRecorder& operator=(const RunRecorder&) = delete;
  ~RunRecorder();

  // Stores the effective configuration (canonical JSON and hash).
  void SetConfig(const nlohmann::json& config);
  void AddInput(const std::string& role, const std::filesystem::path& path);
  // Outputs are hashed and written with the final status.
  void AddOutput(const std::string& role, const std::filesystem::path& path);
  // Queues an action for after the final commit (printing, the --json file).
  void AfterCommit(std::function<void()> action) { after_commit_.push_back(std::move(action)); }
  void RunAfterCommit();
  // Queues a write (layers, statistics) for the run's final transaction.
  void AddFinalWrite(std::function<void(db::Database&, db::RunId)> write);
  // Commits the outputs, the queued writes and status `done` in one transaction: a run's
  // statistics are there whole or not at all.
  void Done();
  // Marks the run failed with `message`; does nothing once the run is finished.
  void Fail(const std::string& message);

  db::RunId id() const { return id_; }
  db::Database& database() { return db_; }
  const std::string& config_sha256() const { return sha_; }

 private:
  db::Database db_;
  db::RunId id_ = 0;
  std::string sha_;
  std::vector<db::RunFile> outputs_;
  std::vector<std::function<void(db::Database&, db::RunId)>> final_writes_;
  std::vector<std::function<void()>> after_commit_;
  bool finished_ = false;
};

// Ctrl-C (SIGINT, or SIGTERM): the first asks the command to stop — long loops call
// ThrowIfInterrupted, and every run then ended by the exception is marked interrupted, not
// failed — a second ends the process at once (its runs are marked interrupted by the next open
// of the database).
void InstallInterruptHandler();
bool InterruptRequested();
struct Interrupted : std::runtime_error {
  Interrupted() : std::runtime_error("interrupted (Ctrl-C)") {}
};
void ThrowIfInterrupted();

// Runs `body` and records its outcome: done if it and the final commit succeed, failed with the
// exception's message otherwise (the exception then goes on to the caller, which prints it).
// What the body hands to record.AfterCommit (the summary, the --json file) runs only once the
// run is committed, so nothing reports a run that is not in the database.
template <typename Body>
void RecordOutcome(RunRecorder& record, Body&& body) {
  try {
    body();
    record.Done();
  } catch (const std::exception& e) {
    record.Fail(e.what());
    throw;
  }
  record.RunAfterCommit();
}

}  // namespace spreadlab::pipeline
