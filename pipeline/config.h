#pragma once
// Configuration plumbing: TOML files parsed with toml++ into tables that remember where each
// key stands (file, line) and which keys were read, so that an unknown key, a wrong type or an
// out-of-range value is reported as "FILE:LINE: key 'table.key': problem (fix)". Configs are
// stored as canonical JSON (sorted keys, no whitespace) with their SHA-256.

#include <filesystem>
#include <optional>
#include <set>
#include <string>
#include <vector>

#include <toml++/toml.h>
#include <nlohmann/json.hpp>

namespace spreadlab::pipeline {

// Parses a TOML file; throws InputError "FILE:LINE:COL: …" on a syntax error or missing file.
toml::table ParseTomlFile(const std::filesystem::path& path);
// Parses TOML text (for built-in defaults and tests); `name` stands for the file in messages.
toml::table ParseTomlText(const std::string& text, const std::string& name);

// A view of one TOML table with typed getters. Every getter marks its key as known; call
// CheckNoUnknownKeys() when done to refuse typos.
class TomlTable {
 public:
  TomlTable(const toml::table& table, std::string file, std::string prefix);

  double GetDouble(const std::string& key, double fallback);
  std::int64_t GetInt(const std::string& key, std::int64_t fallback);
  bool GetBool(const std::string& key, bool fallback);
  std::string GetString(const std::string& key, const std::string& fallback);
  std::vector<std::string> GetStringArray(const std::string& key,
                                          const std::vector<std::string>& fallback);
  std::vector<std::int64_t> GetIntArray(const std::string& key,
                                        const std::vector<std::int64_t>& fallback);
  bool Has(const std::string& key) const { return table_->contains(key); }
  std::optional<TomlTable> Table(const std::string& key);
  std::vector<TomlTable> ArrayOfTables(const std::string& key);
  // Keys of the table (for tables of user-named entries such as [materials.NAME]).
  std::vector<std::string> Keys() const;

  // Marks `key` as known without reading it (a table another reader handles).
  void Allow(const std::string& key) { known_.insert(key); }
  void CheckNoUnknownKeys() const;
  // Throws InputError "FILE:LINE: key 'prefix.key': message".
  [[noreturn]] void Fail(const std::string& key, const std::string& message) const;
  std::string Where(const std::string& key) const;
  const std::string& file() const { return file_; }
  const std::string& prefix() const { return prefix_; }

 private:
  const toml::node* Node(const std::string& key);
  const toml::table* table_;
  std::string file_;
  std::string prefix_;
  std::set<std::string> known_;
};

// Applies "table.key=value" to `root` (value in TOML syntax; a bare word is taken as a
// string); throws InputError naming the override if it is malformed.
void ApplyTomlOverride(toml::table& root, const std::string& text);

// `path` as given in config file `file`: relative paths are relative to the file's folder.
std::string RelativeTo(const std::string& file, const std::string& path);

// A whole file as bytes; throws InputError naming it if it cannot be read.
std::string ReadTextFile(const std::filesystem::path& path);
// Writes `text` to `path` whole or not at all (a temporary beside it, then a rename); throws
// InputError naming the file.
void WriteTextFile(const std::filesystem::path& path, const std::string& text);

// Hex SHA-256 of bytes, and of a file's contents (streamed).
std::string Sha256Hex(const std::string& bytes);
std::string Sha256File(const std::filesystem::path& path);
// Canonical text of a JSON value: sorted keys, no whitespace.
std::string Canonical(const nlohmann::json& j);

}  // namespace spreadlab::pipeline
