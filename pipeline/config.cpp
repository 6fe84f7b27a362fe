#include "pipeline/config.h"

#include <openssl/evp.h>

#include <cctype>
#include <fstream>
#include <sstream>

#include "layer/error.h"
#include "layer/hdf5_util.h"

namespace spreadlab::pipeline {

namespace {

std::string ParseErrorText(const toml::parse_error& e, const std::string& name) {
  std::ostringstream os;
  os << name << ":" << e.source().begin.line << ":" << e.source().begin.column
     << ": TOML syntax error: " << e.description() << " (fix the file at that line)";
  return os.str();
}

std::string ToHex(const unsigned char* md, unsigned int len) {
  static const char* hex = "0123456789abcdef";
  std::string out;
  for (unsigned int i = 0; i < len; ++i) {
    out += hex[md[i] >> 4];
    out += hex[md[i] & 15];
  }
  return out;
}

}  // namespace

toml::table ParseTomlFile(const std::filesystem::path& path) {
  std::error_code ec;
  if (!std::filesystem::is_regular_file(path, ec)) {
    throw InputError("config file not found: '" + path.string() + "' (check the path)");
  }
  // An empty file is a failed copy or the wrong file, not a request for every default.
  {
    std::ifstream in(path, std::ios::binary);
    char c = 0;
    bool blank = true;
    while (blank && in.get(c)) blank = std::isspace(static_cast<unsigned char>(c)) != 0;
    if (blank) {
      throw InputError("config file '" + path.string() +
                       "' is empty (copy it again; spreadlab config defaults KIND prints every "
                       "key)");
    }
  }
  try {
    return toml::parse_file(path.string());
  } catch (const toml::parse_error& e) {
    throw InputError(ParseErrorText(e, path.string()));
  }
}

toml::table ParseTomlText(const std::string& text, const std::string& name) {
  try {
    return toml::parse(text, name);
  } catch (const toml::parse_error& e) {
    throw InputError(ParseErrorText(e, name));
  }
}

TomlTable::TomlTable(const toml::table& table, std::string file, std::string prefix)
    : table_(&table), file_(std::move(file)), prefix_(std::move(prefix)) {}

std::string TomlTable::Where(const std::string& key) const {
  const toml::node* n = table_->get(key);
  const auto line = n ? n->source().begin.line : table_->source().begin.line;
  return file_ + ":" + std::to_string(line);
}

void TomlTable::Fail(const std::string& key, const std::string& message) const {
  const std::string full = prefix_.empty() ? key : prefix_ + "." + key;
  throw InputError(Where(key) + ": key '" + full + "': " + message);
}

const toml::node* TomlTable::Node(const std::string& key) {
  known_.insert(key);
  return table_->get(key);
}

double TomlTable::GetDouble(const std::string& key, double fallback) {
  const toml::node* n = Node(key);
  if (!n) return fallback;
  if (auto v = n->value_exact<double>()) return *v;
  if (auto v = n->value_exact<std::int64_t>()) return static_cast<double>(*v);
  Fail(key, "must be a number");
}

std::int64_t TomlTable::GetInt(const std::string& key, std::int64_t fallback) {
  const toml::node* n = Node(key);
  if (!n) return fallback;
  if (auto v = n->value_exact<std::int64_t>()) return *v;
  Fail(key, "must be an integer");
}

bool TomlTable::GetBool(const std::string& key, bool fallback) {
  const toml::node* n = Node(key);
  if (!n) return fallback;
  if (auto v = n->value_exact<bool>()) return *v;
  Fail(key, "must be true or false");
}

std::string TomlTable::GetString(const std::string& key, const std::string& fallback) {
  const toml::node* n = Node(key);
  if (!n) return fallback;
  if (auto v = n->value_exact<std::string>()) return *v;
  Fail(key, "must be a string (in quotes)");
}

// Applies "table.key=value" (value in TOML syntax; a bare word is taken as a string).
void ApplyTomlOverride(toml::table& root, const std::string& text) {
  const auto eq = text.find('=');
  const auto dot = text.find('.');
  if (eq == std::string::npos || dot == std::string::npos || dot > eq) {
    throw InputError("--set '" + text + "' must be table.key=value, e.g. dem.surface_energy=0.32");
  }
  // table[.subtable …].key: every part but the last names a table (created when missing).
  std::vector<std::string> path;
  for (std::size_t b = 0;;) {
    const std::size_t e = text.find('.', b);
    if (e == std::string::npos || e > eq) {
      path.push_back(text.substr(b, eq - b));
      break;
    }
    path.push_back(text.substr(b, e - b));
    b = e + 1;
  }
  for (const std::string& part : path) {
    if (part.empty()) throw InputError("--set '" + text + "': an empty table or key name");
  }
  std::string value = text.substr(eq + 1);
  toml::table parsed;
  try {
    parsed = toml::parse("v = " + value);
  } catch (const toml::parse_error&) {
    parsed = toml::parse("v = \"" + value + "\"");
  }
  toml::table* t = &root;
  for (std::size_t i = 0; i + 1 < path.size(); ++i) {
    if (!t->contains(path[i])) t->insert(path[i], toml::table{});
    t = (*t)[path[i]].as_table();
    if (!t) throw InputError("--set '" + text + "': '" + path[i] + "' is not a table");
  }
  t->insert_or_assign(path.back(), *parsed["v"].node());
}

std::string RelativeTo(const std::string& file, const std::string& path) {
  const std::filesystem::path q(path);
  return (q.is_absolute() ? q : std::filesystem::path(file).parent_path() / q)
      .lexically_normal()
      .string();
}

std::vector<std::string> TomlTable::GetStringArray(const std::string& key,
                                                   const std::vector<std::string>& fallback) {
  const toml::node* n = Node(key);
  if (!n) return fallback;
  const toml::array* arr = n->as_array();
  if (!arr) Fail(key, "must be an array of strings, e.g. [\"a\", \"b\"]");
  std::vector<std::string> out;
  for (const toml::node& e : *arr) {
    auto v = e.value_exact<std::string>();
    if (!v) Fail(key, "must be an array of strings, e.g. [\"a\", \"b\"]");
    out.push_back(*v);
  }
  return out;
}

std::vector<std::int64_t> TomlTable::GetIntArray(const std::string& key,
                                                 const std::vector<std::int64_t>& fallback) {
  const toml::node* n = Node(key);
  if (!n) return fallback;
  const toml::array* arr = n->as_array();
  if (!arr) Fail(key, "must be an array of integers, e.g. [1, 2]");
  std::vector<std::int64_t> out;
  for (const toml::node& e : *arr) {
    auto v = e.value_exact<std::int64_t>();
    if (!v) Fail(key, "must be an array of integers, e.g. [1, 2]");
    out.push_back(*v);
  }
  return out;
}

std::optional<TomlTable> TomlTable::Table(const std::string& key) {
  const toml::node* n = Node(key);
  if (!n) return std::nullopt;
  if (!n->is_table()) Fail(key, "must be a table");
  return TomlTable(*n->as_table(), file_, prefix_.empty() ? key : prefix_ + "." + key);
}

std::vector<TomlTable> TomlTable::ArrayOfTables(const std::string& key) {
  const toml::node* n = Node(key);
  std::vector<TomlTable> out;
  if (!n) return out;
  const toml::array* arr = n->as_array();
  if (!arr) Fail(key, "must be an array of tables ([[" + key + "]])");
  for (std::size_t i = 0; i < arr->size(); ++i) {
    const toml::table* t = (*arr)[i].as_table();
    if (!t) Fail(key, "item " + std::to_string(i + 1) + " must be a table");
    out.emplace_back(
        *t, file_,
        (prefix_.empty() ? key : prefix_ + "." + key) + "[" + std::to_string(i + 1) + "]");
  }
  return out;
}

std::vector<std::string> TomlTable::Keys() const {
  std::vector<std::string> keys;
  for (const auto& [k, v] : *table_) keys.emplace_back(k.str());
  return keys;
}

void TomlTable::CheckNoUnknownKeys() const {
  for (const auto& [k, v] : *table_) {
    const std::string key(k.str());
    if (known_.count(key)) continue;
    std::string allowed;
    for (const std::string& a : known_) allowed += (allowed.empty() ? "" : ", ") + a;
    const std::string full = prefix_.empty() ? key : prefix_ + "." + key;
    throw InputError(file_ + ":" + std::to_string(v.source().begin.line) + ": unknown key '" +
                     full + "' (allowed here: " + allowed + ")");
  }
}

std::string Sha256Hex(const std::string& bytes) {
  unsigned char md[EVP_MAX_MD_SIZE];
  unsigned int len = 0;
  if (EVP_Digest(bytes.data(), bytes.size(), md, &len, EVP_sha256(), nullptr) != 1) {
    throw std::runtime_error("SHA-256 failed");
  }
  return ToHex(md, len);
}

std::string ReadTextFile(const std::filesystem::path& path) {
  std::ifstream f(path, std::ios::binary);
  if (!f) throw InputError("cannot read '" + path.string() + "' (check the path and permissions)");
  std::ostringstream ss;
  ss << f.rdbuf();
  return ss.str();
}

void WriteTextFile(const std::filesystem::path& path, const std::string& text) {
  h5::WriteFileAtomically(path, text.data(), text.size());
}

std::string Sha256File(const std::filesystem::path& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) throw InputError("cannot read '" + path.string() + "' (check the path and permissions)");
  EVP_MD_CTX* ctx = EVP_MD_CTX_new();
  EVP_DigestInit_ex(ctx, EVP_sha256(), nullptr);
  std::vector<char> buf(1 << 20);
  while (in) {
    in.read(buf.data(), static_cast<std::streamsize>(buf.size()));
    EVP_DigestUpdate(ctx, buf.data(), static_cast<std::size_t>(in.gcount()));
  }
  unsigned char md[EVP_MAX_MD_SIZE];
  unsigned int len = 0;
  EVP_DigestFinal_ex(ctx, md, &len);
  EVP_MD_CTX_free(ctx);
  return ToHex(md, len);
}

std::string Canonical(const nlohmann::json& j) { return j.dump(); }

}  // namespace spreadlab::pipeline
