#include "pipeline/stage_cache.h"

#include <set>
#include <stdexcept>
#include <system_error>

#include "layer/error.h"
#include "pipeline/config.h"
#include "pipeline/run_record.h"

namespace spreadlab::pipeline {

namespace {

// Replaces every string member named "path" by the SHA-256 of that file.
nlohmann::json WithInputHashes(const nlohmann::json& j) {
  if (j.is_object()) {
    nlohmann::json out = nlohmann::json::object();
    for (const auto& [k, v] : j.items()) {
      if (k == "path" && v.is_string()) {
        out["sha256"] = Sha256File(v.get<std::string>());
      } else {
        out[k] = WithInputHashes(v);
      }
    }
    return out;
  }
  if (j.is_array()) {
    nlohmann::json out = nlohmann::json::array();
    for (const auto& v : j) out.push_back(WithInputHashes(v));
    return out;
  }
  return j;
}

}  // namespace

StageCache::StageCache(const std::filesystem::path& db_path) {
  const std::filesystem::path parent = db_path.parent_path();
  dir_ = (parent.empty() ? std::filesystem::path(".") : parent) / "spreadlab-cache" / "stages";
}

std::string StageCache::Key(const std::string& stage, const nlohmann::json& config) {
  return Sha256Hex(Canonical(nlohmann::json{
      {"stage", stage}, {"config", WithInputHashes(config)}, {"code", CodeVersion()}}));
}

std::filesystem::path StageCache::Prepare(const std::string& key) const {
  const std::filesystem::path d = EntryDir(key);
  std::error_code ec;
  std::filesystem::remove_all(d, ec);
  std::filesystem::create_directories(d, ec);
  if (ec) {
    throw InputError("cannot create the cache folder '" + d.string() + "' (" + ec.message() +
                     "); check that the database's folder is writable");
  }
  return d;
}

std::optional<std::vector<StageFile>> StageCache::Find(db::Database& db,
                                                       const std::string& key) const {
  const std::optional<db::StageEntryRow> e = db.GetStageEntry(key);
  if (!e) return std::nullopt;
  std::vector<StageFile> files;
  bool intact = true;
  for (const auto& f : nlohmann::json::parse(e->files_json)) {
    StageFile s{f["role"].get<std::string>(), EntryDir(key) / f["name"].get<std::string>(),
                f["bytes"].get<std::int64_t>(), f["sha256"].get<std::string>()};
    std::error_code ec;
    if (!std::filesystem::is_regular_file(s.path, ec) ||
        static_cast<std::int64_t>(std::filesystem::file_size(s.path, ec)) != s.bytes ||
        Sha256File(s.path) != s.sha256) {
      intact = false;
      break;
    }
    files.push_back(s);
  }
  if (!intact) {  // changed or lost: forget it, the stage runs again
    db.DeleteStageEntry(key);
    return std::nullopt;
  }
  return files;
}

std::vector<StageFile> StageCache::Store(
    db::Database& db, const std::string& key, const std::string& stage,
    std::optional<db::RunId> run,
    const std::vector<std::pair<std::string, std::string>>& files) const {
  std::vector<StageFile> out;
  nlohmann::json list = nlohmann::json::array();
  for (const auto& [role, name] : files) {
    StageFile f;
    try {
      f = DescribeStageFile(role, EntryDir(key) / name);
    } catch (const std::runtime_error& e) {
      throw std::runtime_error("stage " + stage + ": " + e.what());
    }
    list.push_back({{"role", role}, {"name", name}, {"bytes", f.bytes}, {"sha256", f.sha256}});
    out.push_back(f);
  }
  db::StageEntryRow row;
  row.key = key;
  row.stage = stage;
  row.created_run_id = run;
  row.files_json = Canonical(list);
  db.PutStageEntry(row);
  return out;
}

std::pair<int, std::int64_t> StageCache::CollectGarbage(db::Database& db) const {
  const std::vector<std::string> used = db.StageKeysInUse();
  const std::set<std::string> in_use(used.begin(), used.end());
  std::set<std::string> indexed;
  int removed = 0;
  std::int64_t bytes = 0;
  auto remove_dir = [&](const std::filesystem::path& d) {
    std::error_code ec;
    for (const auto& f : std::filesystem::recursive_directory_iterator(d, ec))
      if (f.is_regular_file(ec)) bytes += static_cast<std::int64_t>(f.file_size(ec));
    std::filesystem::remove_all(d, ec);
  };
  for (const db::StageEntryRow& e : db.ListStageEntries()) {
    if (in_use.count(e.key)) {
      indexed.insert(e.key);
      continue;
    }
    db.DeleteStageEntry(e.key);
    remove_dir(EntryDir(e.key));
    ++removed;
  }
  std::error_code ec;
  if (std::filesystem::is_directory(dir_, ec)) {
    for (const auto& d : std::filesystem::directory_iterator(dir_, ec)) {
      if (d.is_directory(ec) && !indexed.count(d.path().filename().string())) {
        remove_dir(d.path());
        ++removed;
      }
    }
  }
  return {removed, bytes};
}

StageFile DescribeStageFile(const std::string& role, const std::filesystem::path& path) {
  std::error_code ec;
  const auto bytes = std::filesystem::file_size(path, ec);
  if (ec) throw std::runtime_error("output '" + path.string() + "' missing");
  return {role, path, static_cast<std::int64_t>(bytes), Sha256File(path)};
}

std::filesystem::path FileOf(const std::vector<StageFile>& files, const std::string& role) {
  for (const StageFile& f : files)
    if (f.role == role) return f.path;
  throw std::runtime_error("stage cache: no output '" + role + "'");
}

}  // namespace spreadlab::pipeline
