// The stage cache of `spreadlab run`: a second run with nothing changed runs no stage and says so
// (same outputs, no child runs); a changed seed reruns every stage; a cached file changed on disk
// is noticed and only its stage reruns; `cache gc` removes the entries no run refers to (and
// folders the index does not know) and keeps the rest.
#include <catch2/catch.hpp>

#include <sqlite3.h>

#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <string>

#include "cli_helpers.h"
#include "temp_dir.h"

namespace testing = spreadlab::testing;
using testing::Query;

namespace {

void Exec(const std::filesystem::path& db, const std::string& sql) {
  sqlite3* h = nullptr;
  REQUIRE(sqlite3_open(db.c_str(), &h) == SQLITE_OK);
  char* err = nullptr;
  const int rc = sqlite3_exec(h, sql.c_str(), nullptr, nullptr, &err);
  INFO((err ? err : ""));
  sqlite3_free(err);
  sqlite3_close(h);
  REQUIRE(rc == SQLITE_OK);
}

nlohmann::json RunDemo(const std::filesystem::path& dir, const std::string& extra = "") {
  const testing::Result r =
      testing::RunSpreadlab(dir, "run --demo tiny --db c.sqlite --json - --quiet " + extra);
  INFO(r.err);
  REQUIRE(r.code == 0);
  return nlohmann::json::parse(r.out);
}

std::string Stages(const nlohmann::json& j) {
  return j["stages"]["synth"].get<std::string>() + "," + j["stages"]["invert"].get<std::string>();
}

}  // namespace

TEST_CASE("run: nothing changed runs no stage, a changed seed or cached file reruns what it must") {
  const auto dir = testing::TempDir("cache") / "run";
  std::filesystem::create_directories(dir);
  const auto db = dir / "c.sqlite";
  const nlohmann::json first = RunDemo(dir);
  CHECK(Stages(first) == "ran,ran");
  const std::string id1 = first["run_id"].dump();
  CHECK(Query(db, "SELECT count(*) FROM runs WHERE parent_id = " + id1) ==
        std::vector<std::string>{"2"});
  // Again: every stage from the cache, no child run, the same outputs and answer.
  const testing::Result again =
      testing::RunSpreadlab(dir, "run --demo tiny --db c.sqlite --json second.json");
  REQUIRE(again.code == 0);
  CHECK_THAT(again.out + again.err, Catch::Contains("nothing changed"));
  std::ifstream f(dir / "second.json");
  const nlohmann::json second = nlohmann::json::parse(f);
  CHECK(Stages(second) == "cached,cached");
  CHECK(second["rms_error_um"] == first["rms_error_um"]);
  CHECK(second["mean_um"] == first["mean_um"]);
  const std::string id2 = second["run_id"].dump();
  CHECK(id2 != id1);
  CHECK(Query(db, "SELECT count(*) FROM runs WHERE parent_id = " + id2) ==
        std::vector<std::string>{"0"});
  CHECK(Query(db,
              "SELECT count(*) FROM run_files a JOIN run_files b ON a.role = b.role AND "
              "a.sha256 = b.sha256 WHERE a.run_id = " +
                  id1 + " AND b.run_id = " + id2 + " AND a.direction = 'out'") ==
        std::vector<std::string>{"3"});
  auto outcomes = [&](const std::string& id) {
    return Query(db,
                 "SELECT group_concat(outcome) FROM (SELECT outcome FROM run_stages WHERE "
                 "run_id = " +
                     id + " ORDER BY stage)")
        .at(0);
  };
  CHECK(outcomes(id1) == "ran,ran");
  CHECK(outcomes(id2) == "cached,cached");
  // The run's folder holds the outputs.
  CHECK(std::filesystem::exists(dir / "spreadlab-out" / id2 / "depth.h5"));
  // A changed seed: the frames differ, so both stages run.
  CHECK(Stages(RunDemo(dir, "--seed 2")) == "ran,ran");
  // A cached depth map changed on disk: its stage runs again, the frames still come cached.
  const std::string key =
      Query(db, "SELECT key FROM run_stages WHERE run_id = " + id1 + " AND stage = 'invert'").at(0);
  const auto depth = dir / "spreadlab-cache" / "stages" / key / "depth.h5";
  REQUIRE(std::filesystem::exists(depth));
  {
    std::ofstream g(depth, std::ios::app | std::ios::binary);
    g << 'x';
  }
  const nlohmann::json healed = RunDemo(dir);
  CHECK(Stages(healed) == "cached,ran");
  CHECK(healed["rms_error_um"] == first["rms_error_um"]);
  CHECK(Stages(RunDemo(dir)) == "cached,cached");
}

TEST_CASE("cache gc removes the entries no run refers to and keeps the others") {
  const auto dir = testing::TempDir("cache") / "gc";
  std::filesystem::create_directories(dir);
  const auto db = dir / "c.sqlite";
  RunDemo(dir);              // run 1 (its stages are runs 2 and 3)
  RunDemo(dir, "--seed 2");  // run 4
  const auto stages = dir / "spreadlab-cache" / "stages";
  CHECK(Query(db, "SELECT count(*) FROM stage_cache") == std::vector<std::string>{"4"});
  // Nothing unreferenced yet: gc removes nothing.
  testing::Result r = testing::RunSpreadlab(dir, "cache gc --db c.sqlite");
  REQUIRE(r.code == 0);
  CHECK_THAT(r.out, Catch::Contains("removed 0 cache entries"));
  // Forget the seed-2 run's use of its entries, and leave a stray folder (a stage killed while
  // writing): gc removes those three.
  const std::string seed2 = Query(db, "SELECT max(run_id) FROM run_stages").at(0);
  const auto keys = Query(db, "SELECT key FROM run_stages WHERE run_id = " + seed2);
  REQUIRE(keys.size() == 2);
  Exec(db, "DELETE FROM run_stages WHERE run_id = " + seed2);
  std::filesystem::create_directories(stages / "stray");
  r = testing::RunSpreadlab(dir, "cache gc --db c.sqlite");
  REQUIRE(r.code == 0);
  CHECK_THAT(r.out, Catch::Contains("removed 3 cache entries"));
  for (const std::string& k : keys) CHECK_FALSE(std::filesystem::exists(stages / k));
  CHECK_FALSE(std::filesystem::exists(stages / "stray"));
  CHECK(Query(db, "SELECT count(*) FROM stage_cache") == std::vector<std::string>{"2"});
  // The seed-1 entries are still there and still used.
  CHECK(Stages(RunDemo(dir)) == "cached,cached");
  CHECK(Stages(RunDemo(dir, "--seed 2")) == "ran,ran");
}
