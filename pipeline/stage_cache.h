#pragma once
// The content-addressed cache of pipeline stages. A stage's outputs are kept under the key
// SHA-256(canonical {stage, config, inputs, code version}), where the config is the stage's
// canonical section with every input file named by its SHA-256 instead of its path, in a folder
// beside the database (spreadlab-cache/stages/<key>/), indexed in the database (stage_cache).
// A run records which entry each of its stages used and whether it computed it or found it
// (run_stages); `spreadlab cache gc` removes the entries no run refers to, and folders the
// index does not know (a stage killed while writing). An entry whose files are missing or no
// longer have their recorded SHA-256 is dropped, and the stage runs again.

#include <filesystem>
#include <optional>
#include <string>
#include <utility>
#include <vector>

#include <nlohmann/json.hpp>

#include "db/database.h"

namespace spreadlab::pipeline {

struct StageFile {
  std::string role;
  std::filesystem::path path;  // inside the entry's folder
  std::int64_t bytes = 0;
  std::string sha256;
};

class StageCache {
 public:
  explicit StageCache(const std::filesystem::path& db_path);

  // The key of `stage` with `config` (any "path" string in it replaced by that file's SHA-256).
  static std::string Key(const std::string& stage, const nlohmann::json& config);
  // The folder of an entry (for the stage to write its outputs into, before Store).
  std::filesystem::path EntryDir(const std::string& key) const { return dir_ / key; }
  // Makes an empty folder for the entry (removing what a killed stage left there).
  std::filesystem::path Prepare(const std::string& key) const;
  // The entry's files, if it is indexed and every file is intact; a broken entry is dropped.
  std::optional<std::vector<StageFile>> Find(db::Database& db, const std::string& key) const;
  // Indexes the files (role, file inside EntryDir) a stage wrote; commits at once.
  std::vector<StageFile> Store(db::Database& db, const std::string& key, const std::string& stage,
                               std::optional<db::RunId> run,
                               const std::vector<std::pair<std::string, std::string>>& files) const;
  // Removes entries no run refers to, and unindexed folders — including the folder of a stage
  // still writing, so not while a run is in progress; returns (entries, bytes).
  std::pair<int, std::int64_t> CollectGarbage(db::Database& db) const;
  const std::filesystem::path& dir() const { return dir_; }

 private:
  std::filesystem::path dir_;
};

// A stage's output file with its size and SHA-256; throws if it is missing.
StageFile DescribeStageFile(const std::string& role, const std::filesystem::path& path);
// `file`'s path in an entry's file list, by role; throws if the role is not there.
std::filesystem::path FileOf(const std::vector<StageFile>& files, const std::string& role);

}  // namespace spreadlab::pipeline
