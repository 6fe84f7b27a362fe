// libFuzzer target for `db sql TEXT`: the text runs as a read-only query on a database that
// holds a run. Oracle: the query returns or throws db::Error or InputError, and the database
// file is byte for byte what it was (a query cannot write); a runaway query (an endless
// recursive CTE) must stop at its row, size or time limit instead of hanging.

#include <openssl/sha.h>

#include "db/database.h"
#include "fuzz_common.h"
#include "layer/error.h"
#include "pipeline/cli.h"

namespace {

std::string Digest(const std::filesystem::path& p) {
  std::ifstream in(p, std::ios::binary);
  std::string bytes((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  unsigned char md[SHA256_DIGEST_LENGTH];
  SHA256(reinterpret_cast<const unsigned char*>(bytes.data()), bytes.size(), md);
  return std::string(reinterpret_cast<const char*>(md), sizeof md);
}

const std::filesystem::path& Db() {
  static const std::filesystem::path db = [] {
    const auto p = spreadlab::fuzz::ScratchDir() / "runs.sqlite";
    auto d = spreadlab::db::Database::Open(p);
    spreadlab::db::NewRun run;
    run.command = "invert";
    run.config_json = "{}";
    const auto id = d.BeginRun(run);
    d.FinishRun(id, spreadlab::db::RunStatus::kDone);
    return p;
  }();
  return db;
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  using namespace spreadlab;
  static const std::string before = Digest(Db());
  const std::string sql(reinterpret_cast<const char*>(data), size);
  try {
    auto d = db::Database::Open(Db(), db::Database::Mode::kReadOnly);
    (void)d.QueryReadOnly(sql, 100000, std::int64_t{1} << 26, 1.0);  // runaway queries stop
  } catch (const db::Error& e) {
    fuzz::Refused(e);
  } catch (const InputError& e) {
    fuzz::Refused(e);
  }
  if (Digest(Db()) != before) {
    std::fprintf(stderr, "db sql changed the database\n");
    std::abort();
  }
  return 0;
}
