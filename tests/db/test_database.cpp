#include <sqlite3.h>
#include <sys/wait.h>
#include <unistd.h>
#include <catch2/catch.hpp>

#include <filesystem>

#include "db/database.h"
#include "temp_dir.h"

using namespace spreadlab;

namespace {
std::filesystem::path FreshDb(const std::string& name) {
  auto p = testing::TempDir("db") / name;
  for (const char* ext : {"", "-wal", "-shm"}) std::filesystem::remove(p.string() + ext);
  return p;
}
db::NewRun Run(const std::string& command) {
  db::NewRun r;
  r.command = command;
  r.config_json = "{}";
  r.config_sha256 = "abc";
  r.code_version = "test";
  return r;
}
}  // namespace

TEST_CASE("a new database is migrated to the latest version in WAL mode") {
  const auto path = FreshDb("new.sqlite");
  db::Database d = db::Database::Open(path);
  CHECK(d.SchemaVersion() == db::LatestSchemaVersion());
  CHECK(db::LatestSchemaVersion() >= 1);
  sqlite3* raw = nullptr;
  sqlite3_open(path.c_str(), &raw);
  sqlite3_stmt* st = nullptr;
  sqlite3_prepare_v2(raw, "PRAGMA journal_mode", -1, &st, nullptr);
  REQUIRE(sqlite3_step(st) == SQLITE_ROW);
  CHECK(std::string(reinterpret_cast<const char*>(sqlite3_column_text(st, 0))) == "wal");
  sqlite3_finalize(st);
  sqlite3_close(raw);
}

TEST_CASE("a run is recorded running, then done with its files and wall time") {
  db::Database d = db::Database::Open(FreshDb("runs.sqlite"));
  db::NewRun nr = Run("invert");
  nr.seed = 42;
  const db::RunId id = d.BeginRun(nr);
  CHECK(d.GetRun(id)->status == db::RunStatus::kRunning);
  d.AddRunFile(id, {"bare", db::Direction::kIn, "/x/bare.h5", 123, "deadbeef"});
  d.FinishRun(id, db::RunStatus::kDone);
  const auto r = d.GetRun(id);
  CHECK(r->status == db::RunStatus::kDone);
  CHECK(r->seed == 42);
  CHECK(r->pid == ::getpid());
  CHECK(!r->ended_at.empty());
  CHECK(r->wall_s >= 0);
  const auto files = d.ListRunFiles(id);
  REQUIRE(files.size() == 1);
  CHECK(files[0].bytes == 123);
  CHECK(files[0].sha256 == "deadbeef");
}

TEST_CASE("a run left running by a killed process is marked interrupted on the next open") {
  const auto path = FreshDb("killed.sqlite");
  { db::Database d = db::Database::Open(path); }
  const pid_t child = ::fork();
  if (child == 0) {
    db::Database d = db::Database::Open(path);
    d.BeginRun(Run("simulate"));
    ::_exit(0);  // no FinishRun: as if killed
  }
  int status = 0;
  ::waitpid(child, &status, 0);
  db::Database d = db::Database::Open(path);
  const auto runs = d.ListRuns();
  REQUIRE(runs.size() == 1);
  CHECK(runs[0].status == db::RunStatus::kInterrupted);
  // Our own running run is left alone.
  const db::RunId mine = d.BeginRun(Run("invert"));
  CHECK(d.MarkInterruptedRuns() == 0);
  CHECK(d.GetRun(mine)->status == db::RunStatus::kRunning);
}

TEST_CASE("a transaction that is not committed leaves nothing behind") {
  db::Database d = db::Database::Open(FreshDb("tx.sqlite"));
  const db::RunId id = d.BeginRun(Run("stats"));
  {
    db::Database::Transaction tx(d);
    d.AddRunFile(id, {"out", db::Direction::kOut, "/x", 1, "aa"});
    d.FinishRun(id, db::RunStatus::kDone);
  }  // rolled back
  CHECK(d.ListRunFiles(id).empty());
  CHECK(d.GetRun(id)->status == db::RunStatus::kRunning);
}

TEST_CASE("a database at migration 1 opens and migrates and a newer one is refused") {
  const auto path = FreshDb("old.sqlite");
  {
    db::Database d = db::Database::OpenAtVersion(path, 1);
    CHECK(d.SchemaVersion() == 1);
    // A run as the first schema recorded it.
    d.Execute(
        "INSERT INTO runs (command, status, config_json, config_sha256, code_version, host, pid,"
        " started_at) VALUES ('invert', 'done', '{}', 'abc', 'old', 'h', 1, "
        "'2026-01-01T00:00:00Z')");
  }
  {
    db::Database d = db::Database::Open(path);
    CHECK(d.SchemaVersion() == db::LatestSchemaVersion());
    CHECK(d.ListRuns().size() == 1);
    // The tables of the later migrations are there and take rows for the old run.
    db::LayerRow l;
    l.run_id = d.ListRuns()[0].id;
    l.source = "measured";
    l.nominal_um = 100;
    l.pixel_um = 74.8;
    l.nx = l.ny = 4;
    l.path = "/x/depth.h5";
    const db::LayerId id = d.InsertLayer(l);
    d.InsertLayerStats(id, {});
    CHECK(d.QueryReadOnly("SELECT count(*) FROM layer_stats").rows[0][0] ==
          std::optional<std::string>("1"));
    d.Execute("PRAGMA user_version = " + std::to_string(db::LatestSchemaVersion() + 5));
  }
  CHECK_THROWS_WITH(db::Database::Open(path), Catch::Contains("newer than this code"));
}

TEST_CASE("QueryReadOnly refuses writing statements even on a read-write connection") {
  db::Database d = db::Database::Open(FreshDb("rw.sqlite"));
  d.BeginRun(Run("stats"));
  for (const char* sql :
       {"DELETE FROM runs", "UPDATE runs SET status = 'done'", "DROP TABLE layers",
        "CREATE TABLE t (x)", "PRAGMA user_version = 7", "SELECT 1; DELETE FROM runs", "VACUUM"}) {
    INFO(sql);
    CHECK_THROWS_AS(d.QueryReadOnly(sql), db::Error);
  }
  CHECK(d.ListRuns().size() == 1);
  CHECK(d.SchemaVersion() == db::LatestSchemaVersion());
  const db::QueryResult ok =
      d.QueryReadOnly("SELECT count(*) AS n, 1.5 AS f, 'x' AS s, NULL AS z; -- fine");
  REQUIRE(ok.rows.size() == 1);
  CHECK(ok.rows[0][0] == std::optional<std::string>("1"));
  CHECK(ok.types[0] == std::vector<int>{SQLITE_INTEGER, SQLITE_FLOAT, SQLITE_TEXT, SQLITE_NULL});
}

TEST_CASE("read-only open of a missing database says so") {
  CHECK_THROWS_WITH(db::Database::Open(FreshDb("missing.sqlite"), db::Database::Mode::kReadOnly),
                    Catch::Contains("does not exist"));
}

TEST_CASE("a running run whose pid now belongs to another process is marked interrupted") {
  const auto path = FreshDb("reused.sqlite");
  db::Database d = db::Database::Open(path);
  const db::RunId id = d.BeginRun(Run("simulate"));
  // Pretend the run was started by a process that has since ended and whose pid is now ours.
  d.Execute("UPDATE runs SET process_start = 'another-boot:12345' WHERE id = " +
            std::to_string(id));
  CHECK(d.MarkInterruptedRuns() == 1);
  CHECK(d.GetRun(id)->status == db::RunStatus::kInterrupted);
  CHECK(!d.GetRun(id)->ended_at.empty());
}

namespace {
db::LayerRow Layer(db::RunId run, const std::string& path) {
  db::LayerRow l;
  l.run_id = run;
  l.source = "simulated";
  l.nominal_um = 100;
  l.pixel_um = 25;
  l.nx = l.ny = 4;
  l.path = path;
  return l;
}
}  // namespace

TEST_CASE("GetDemRunLayer reads back a DEM run's layer, deposited count and wall time") {
  db::Database d = db::Database::Open(FreshDb("dem_layer.sqlite"));
  const db::RunId run = d.BeginRun(Run("simulate"));
  const db::RunId bare = d.BeginRun(Run("simulate"));
  const db::LayerId layer = d.InsertLayer(Layer(run, "/x/layer.h5"));
  db::DemRunRow row;
  row.run_id = run;
  row.scene = "spread";
  row.wall_s = 12.375;
  row.deposited = 4321;
  row.layer_id = layer;
  d.InsertDemRun(row);
  row.run_id = bare;  // a DEM run without a layer
  row.layer_id.reset();
  d.InsertDemRun(row);
  const std::optional<db::DemRunLayerRow> got = d.GetDemRunLayer(run);
  REQUIRE(got);
  CHECK(got->layer_path == "/x/layer.h5");
  CHECK(got->deposited == 4321);
  CHECK(got->wall_s == 12.375);
  CHECK(!d.GetDemRunLayer(bare));
  CHECK(!d.GetDemRunLayer(run + 100));
}

TEST_CASE("ListLayerSetMembers gives a set's layers and files in the set's order") {
  db::Database d = db::Database::Open(FreshDb("set_members.sqlite"));
  const db::RunId run = d.BeginRun(Run("stats"));
  const db::LayerId a = d.InsertLayer(Layer(run, "/x/a.h5"));
  const db::LayerId b = d.InsertLayer(Layer(run, "/x/b.h5"));
  const db::LayerId c = d.InsertLayer(Layer(run, "/x/c.h5"));
  db::LayerSetRow set;
  set.run_id = run;
  set.name = "set";
  set.n_layers = 3;
  const db::LayerSetId id = d.InsertLayerSet(set, {c, a, b});
  const std::vector<db::LayerSetMemberRow> m = d.ListLayerSetMembers(id);
  REQUIRE(m.size() == 3);
  CHECK(m[0].layer_id == c);
  CHECK(m[0].path == "/x/c.h5");
  CHECK(m[1].path == "/x/a.h5");
  CHECK(m[2].path == "/x/b.h5");
  CHECK(m[0].position < m[1].position);
  CHECK(m[1].position < m[2].position);
  CHECK(d.ListLayerSetMembers(id + 1).empty());
}

TEST_CASE("ListRunStages gives a run's stages, the cache entry filling what the run lacks") {
  db::Database d = db::Database::Open(FreshDb("run_stages.sqlite"));
  const db::RunId run = d.BeginRun(Run("run"));
  const db::RunId maker = d.BeginRun(Run("stats"));
  const db::RunId other = d.BeginRun(Run("run"));
  d.PutStageEntry({"k-stats", "stats", maker, "", R"([{"role":"stats"}])"});
  d.AddRunStage(run, "stats", "k-stats", "cached");  // from the cache entry
  d.AddRunStage(run, "invert:a", "k-inv", "ran", maker, R"([{"role":"depth_map"}])");
  d.AddRunStage(run, "beam", "k-beam", "ran");  // neither recorded nor cached
  d.AddRunStage(other, "stats", "k-stats", "cached");
  const std::vector<db::RunStageRow> s = d.ListRunStages(run);
  REQUIRE(s.size() == 3);
  CHECK(s[0].stage == "beam");
  CHECK(!s[0].created_run_id);
  CHECK(!s[0].files_json);
  CHECK(s[1].stage == "invert:a");
  CHECK(s[1].key == "k-inv");
  CHECK(s[1].created_run_id == maker);
  CHECK(s[1].files_json == std::optional<std::string>(R"([{"role":"depth_map"}])"));
  CHECK(s[2].stage == "stats");
  CHECK(s[2].created_run_id == maker);
  CHECK(s[2].files_json == std::optional<std::string>(R"([{"role":"stats"}])"));
  CHECK(d.ListRunStages(maker).empty());
}
