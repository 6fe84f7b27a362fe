#pragma once
// Helpers of the end-to-end tests: run the spreadlab binary in a scratch folder and read what it
// printed and recorded.

#include <sqlite3.h>
#include <sys/wait.h>

#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <sstream>
#include <stdexcept>
#include <string>
#include <vector>

namespace spreadlab::testing {

struct Result {
  int code;
  std::string out, err;
};

inline std::string Slurp(const std::filesystem::path& p) {
  std::ifstream in(p);
  std::stringstream ss;
  ss << in.rdbuf();
  return ss.str();
}

// Runs `spreadlab ARGS` (a shell command line) with `dir` as working folder, behind `launcher`
// (e.g. "mpirun -n 2") if given.
inline Result RunSpreadlab(const std::filesystem::path& dir, const std::string& args,
                           const std::string& launcher = "") {
  const auto out = dir / "stdout.txt", err = dir / "stderr.txt";
  const std::string cmd = "cd '" + dir.string() + "' && " + launcher + " '" + SPREADLAB_EXE + "' " +
                          args + " >'" + out.string() + "' 2>'" + err.string() + "'";
  const int status = std::system(cmd.c_str());
  Result r{WEXITSTATUS(status), Slurp(out), Slurp(err)};
  // A sanitizer build's report (tests/sanitizer_options.cpp: exit status 86) fails the test
  // whatever exit status it expected.
  if (r.code == 86 || r.err.find("Sanitizer") != std::string::npos ||
      r.err.find("runtime error: ") != std::string::npos) {
    throw std::runtime_error("sanitizer report from 'spreadlab " + args + "':\n" + r.err);
  }
  return r;
}

// Rows of a one-column query, opened read-only (empty if the database or table is missing).
inline std::vector<std::string> Query(const std::filesystem::path& db, const std::string& sql) {
  sqlite3* h = nullptr;
  sqlite3_open_v2(db.c_str(), &h, SQLITE_OPEN_READONLY, nullptr);
  sqlite3_stmt* st = nullptr;
  std::vector<std::string> rows;
  if (sqlite3_prepare_v2(h, sql.c_str(), -1, &st, nullptr) == SQLITE_OK) {
    while (sqlite3_step(st) == SQLITE_ROW) {
      const unsigned char* t = sqlite3_column_text(st, 0);
      rows.emplace_back(t ? reinterpret_cast<const char*>(t) : "");
    }
  }
  sqlite3_finalize(st);
  sqlite3_close(h);
  return rows;
}

}  // namespace spreadlab::testing
