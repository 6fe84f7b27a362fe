#include "pipeline/run_record.h"

#include <atomic>
#include <csignal>
#include <cstdlib>

#include <unistd.h>

#include <chrono>
#include <cstdlib>
#include <exception>
#include <fstream>
#include <thread>

#include "layer/error.h"
#include "pipeline/cli.h"
#include "pipeline/config.h"

namespace spreadlab::pipeline {

RunRecorder::RunRecorder(const std::filesystem::path& db_path, const std::string& command,
                         const nlohmann::json& argv_json, std::optional<std::int64_t> seed,
                         std::optional<db::RunId> parent)
    : db_(db::Database::Open(db_path)) {
  db::NewRun run;
  run.command = command;
  run.config_json = Canonical(argv_json);
  run.config_sha256 = Sha256Hex(run.config_json);
  run.code_version = CodeVersion();
  run.seed = seed;
  run.parent_id = parent;
  sha_ = run.config_sha256;
  id_ = db_.BeginRun(run);
}

RunRecorder::~RunRecorder() {
  if (finished_) return;
  try {
    Fail(std::uncaught_exceptions() > 0 ? "command ended by an error" : "command ended early");
  } catch (...) {
  }
}

void RunRecorder::SetConfig(const nlohmann::json& config) {
  const std::string text = Canonical(config);
  sha_ = Sha256Hex(text);
  db_.UpdateRunConfig(id_, text, sha_);
}

void RunRecorder::AddInput(const std::string& role, const std::filesystem::path& path) {
  db::RunFile f;
  f.role = role;
  f.direction = db::Direction::kIn;
  f.path = std::filesystem::absolute(path).lexically_normal().string();
  f.bytes = static_cast<std::int64_t>(std::filesystem::file_size(path));
  f.sha256 = Sha256File(path);
  db_.AddRunFile(id_, f);
}

void RunRecorder::AddOutput(const std::string& role, const std::filesystem::path& path) {
  db::RunFile f;
  f.role = role;
  f.direction = db::Direction::kOut;
  f.path = std::filesystem::absolute(path).lexically_normal().string();
  f.bytes = static_cast<std::int64_t>(std::filesystem::file_size(path));
  f.sha256 = Sha256File(path);
  outputs_.push_back(f);
}

void RunRecorder::AddFinalWrite(std::function<void(db::Database&, db::RunId)> write) {
  final_writes_.push_back(std::move(write));
}

void RunRecorder::RunAfterCommit() {
  auto actions = std::move(after_commit_);
  after_commit_.clear();
  try {
    for (const auto& action : actions) action();
  } catch (const InputError& e) {
    // The run is in the database whole; only its report (the --json file) is missing.
    throw InputError("run " + std::to_string(id_) + " is recorded as done, but " + e.what());
  }
}

void RunRecorder::Done() {
  db::Database::Transaction tx(db_);
  for (const db::RunFile& f : outputs_) db_.AddRunFile(id_, f);
  for (const auto& write : final_writes_) write(db_, id_);
  // Fault-injection seam for the tests of atomicity: with SPREADLAB_FAULT_PAUSE_BEFORE_COMMIT=F
  // the process writes F and waits, everything written but not committed, to be killed there.
  if (const char* marker = std::getenv("SPREADLAB_FAULT_PAUSE_BEFORE_COMMIT")) {
    std::ofstream(marker) << ::getpid() << "\n";
    std::this_thread::sleep_for(std::chrono::seconds(60));
  }
  db_.FinishRun(id_, db::RunStatus::kDone);
  tx.Commit();
  finished_ = true;
}

void RunRecorder::Fail(const std::string& message) {
  if (finished_) return;
  finished_ = true;
  // A run that wrote nothing leaves no folder (only an empty one is removed).
  std::error_code ec;
  if (std::filesystem::is_empty(RunDir(id_), ec) && !ec) {
    std::filesystem::remove(RunDir(id_), ec);
    if (std::filesystem::is_empty(RunDir(id_).parent_path(), ec) && !ec)
      std::filesystem::remove(RunDir(id_).parent_path(), ec);
  }
  if (InterruptRequested())
    db_.FinishRun(id_, db::RunStatus::kInterrupted, "interrupted (Ctrl-C)");
  else
    db_.FinishRun(id_, db::RunStatus::kFailed, message);
}

namespace {
std::atomic<int> g_interrupts{0};
extern "C" void OnInterrupt(int) {
  if (g_interrupts.fetch_add(1) > 0) std::_Exit(130);  // a second Ctrl-C: at once
}
}  // namespace

void InstallInterruptHandler() {
  struct sigaction sa {};
  sa.sa_handler = OnInterrupt;
  sigemptyset(&sa.sa_mask);
  sigaction(SIGINT, &sa, nullptr);
  sigaction(SIGTERM, &sa, nullptr);
}

bool InterruptRequested() { return g_interrupts.load(std::memory_order_relaxed) > 0; }

void ThrowIfInterrupted() {
  if (InterruptRequested()) throw Interrupted();
}

}  // namespace spreadlab::pipeline
