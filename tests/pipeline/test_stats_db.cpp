// `spreadlab stats`, the statistics in the database, and the database's guarantees under
// concurrency and kill -9.
#include <signal.h>
#include <sqlite3.h>
#include <sys/wait.h>
#include <unistd.h>
#include <catch2/catch.hpp>

#include <chrono>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <sstream>
#include <thread>

#include "cli_helpers.h"
#include "layer/depth_map.h"
#include "layer/random_layer.h"
#include "temp_dir.h"

using namespace spreadlab;
using testing::Query;
using testing::Result;
using testing::Slurp;

namespace {

std::filesystem::path Dir() { return testing::TempDir("statsdb"); }

testing::Result Run(const std::string& args) { return testing::RunSpreadlab(Dir(), args); }

std::filesystem::path Map(int i, int n = 96) {
  const auto p = Dir() / ("map" + std::to_string(i) + "_" + std::to_string(n) + ".h5");
  if (!std::filesystem::exists(p)) {
    layer::RandomLayerOptions o;
    o.nx = o.ny = n;
    o.seed = static_cast<std::uint64_t>(i + 1);
    layer::DepthMap m = layer::MakeRandomLayer(o);
    m.tool = "blade45";
    for (std::size_t k = static_cast<std::size_t>(i); k < m.size();
         k += 97) {  // some masked pixels
      m.mask[k] = 0;
      m.depth_um[k] = std::nanf("");
    }
    layer::WriteDepthMap(m, p);
  }
  return p;
}

}  // namespace

TEST_CASE("stats --json has the shape DESIGN.md fixes, and everything is in the database") {
  const auto db = Dir() / "shape.sqlite";
  const auto json = Dir() / "shape.json";
  const Result r = Run("stats " + Map(0).string() + " " + Map(1).string() + " " + Map(2).string() +
                       " --db " + db.string() + " --json " + json.string() + " --material ti64");
  INFO(r.err);
  REQUIRE(r.code == 0);
  const auto j = nlohmann::json::parse(Slurp(json));
  REQUIRE(j["layers"].size() == 3);
  for (const auto& l : j["layers"]) {
    for (const char* key : {"file", "mean_um", "variance_um2", "packing_fraction", "coverage",
                            "n_valid", "masked_fraction", "cdf", "psd"}) {
      CHECK(l.contains(key));
    }
    CHECK(l["cdf"]["depth_um"].size() == l["cdf"]["p"].size());
    for (const char* key : {"k_lo_per_mm", "k_hi_per_mm", "all", "spreading", "transverse",
                            "all_density", "spreading_density", "transverse_density"}) {
      CHECK(l["psd"].contains(key));
    }
    double sum = 0;
    for (double v : l["psd"]["all"]) sum += v;
    CHECK(sum ==
          Approx(l["variance_um2"].get<double>()).epsilon(1e-10));  // `all` sums to the variance
  }
  CHECK(j["set"]["layer_to_layer_variance_um2"].is_number());
  // The database: three layers with statistics, CDF and PSD rows; one set of three members.
  CHECK(Query(db, "SELECT count(*) FROM layers") == std::vector<std::string>{"3"});
  CHECK(Query(db, "SELECT count(*) FROM layer_stats") == std::vector<std::string>{"3"});
  CHECK(Query(db, "SELECT count(DISTINCT layer_id) FROM layer_cdf") ==
        std::vector<std::string>{"3"});
  CHECK(Query(db, "SELECT count(DISTINCT sector) FROM layer_psd") == std::vector<std::string>{"3"});
  CHECK(Query(db, "SELECT group_concat(layer_id) FROM layer_set_members") ==
        std::vector<std::string>{"1,2,3"});
  CHECK(Query(db, "SELECT material || '/' || tool FROM layers WHERE id = 1") ==
        std::vector<std::string>{"ti64/blade45"});
  const auto mean = Query(db, "SELECT mean_um FROM layer_stats WHERE layer_id = 1");
  CHECK(std::stod(mean[0]) == Approx(j["layers"][0]["mean_um"].get<double>()).epsilon(1e-12));
  // One map: no set.
  const Result one = Run("stats " + Map(0).string() + " --db " + db.string() + " --json -");
  REQUIRE(one.code == 0);
  CHECK(nlohmann::json::parse(one.out)["set"].is_null());
  // A contradicting material is refused.
  const Result bad = Run("stats " + Map(0).string() + " --tool cylinder --db " + db.string());
  CHECK(bad.code != 0);
  CHECK(bad.err.find("contradicts") != std::string::npos);
}

TEST_CASE("db queries: layers with filters, formats, and sql refuses to write") {
  const auto db = Dir() / "queries.sqlite";
  REQUIRE(Run("stats " + Map(3).string() + " --material ti64 --db " + db.string()).code == 0);
  REQUIRE(Run("stats " + Map(4).string() + " --db " + db.string()).code ==
          0);  // material from the file
  const Result csv = Run("db layers --material ti64 --format csv --db " + db.string());
  REQUIRE(csv.code == 0);
  CHECK(csv.out.rfind("id,run_id,source,material", 0) == 0);
  const Result js = Run("db layers --source synthetic --format json --db " + db.string());
  REQUIRE(js.code == 0);
  CHECK(nlohmann::json::parse(js.out).size() == 2);
  const Result none = Run("db layers --tool cylinder --format json --db " + db.string());
  CHECK(nlohmann::json::parse(none.out).empty());
  for (const char* sql :
       {"DELETE FROM runs", "UPDATE runs SET status = 'done'", "DROP TABLE layers",
        "INSERT INTO runs (command) VALUES ('x')", "SELECT 1; DELETE FROM runs"}) {
    const Result r = Run(std::string("db sql \"") + sql + "\" --db " + db.string());
    INFO(sql << ": " << r.err);
    CHECK(r.code != 0);
    CHECK(Query(db, "SELECT count(*) FROM runs") == std::vector<std::string>{"2"});
  }
  const Result ok = Run(
      "db sql \"SELECT count(*) AS n FROM layer_psd WHERE sector = 'all'\" --format json --db " +
      db.string());
  REQUIRE(ok.code == 0);
  CHECK(nlohmann::json::parse(ok.out)[0]["n"].get<int>() > 10);
  CHECK(Run("db runs --db " + (Dir() / "missing.sqlite").string()).code != 0);
}

TEST_CASE("kill -9 while the statistics are being written leaves no partial statistics") {
  const auto db = Dir() / "killed.sqlite";
  const auto marker = Dir() / "paused.txt";
  std::filesystem::remove(marker);
  const pid_t child = ::fork();
  if (child == 0) {
    ::setenv("SPREADLAB_FAULT_PAUSE_BEFORE_COMMIT", marker.c_str(), 1);
    const std::string exe = SPREADLAB_EXE;
    ::execl(exe.c_str(), exe.c_str(), "stats", Map(5).c_str(), Map(6).c_str(), "--quiet", "--db",
            db.c_str(), static_cast<char*>(nullptr));
    ::_exit(127);
  }
  // Wait until every row is written but not committed, then kill.
  for (int i = 0; i < 600 && !std::filesystem::exists(marker); ++i) {
    std::this_thread::sleep_for(std::chrono::milliseconds(50));
  }
  REQUIRE(std::filesystem::exists(marker));
  ::kill(child, SIGKILL);
  int status = 0;
  ::waitpid(child, &status, 0);
  CHECK(WIFSIGNALED(status));
  // The next open (any command) marks the run interrupted; nothing of its statistics exists.
  REQUIRE(Run("stats " + Map(7).string() + " --quiet --db " + db.string()).code == 0);
  CHECK(Query(db, "PRAGMA integrity_check") == std::vector<std::string>{"ok"});
  CHECK(Query(db, "SELECT status FROM runs ORDER BY id") ==
        std::vector<std::string>{"interrupted", "done"});
  CHECK(Query(db, "SELECT count(*) FROM layers WHERE run_id = 1") == std::vector<std::string>{"0"});
  CHECK(Query(db, "SELECT count(*) FROM layer_stats") == std::vector<std::string>{"1"});
  CHECK(Query(db, "SELECT count(*) FROM layer_sets") == std::vector<std::string>{"0"});
  CHECK(Query(db, "SELECT count(*) FROM run_files WHERE run_id = 1 AND direction = 'out'") ==
        std::vector<std::string>{"0"});
}

TEST_CASE("two processes writing runs to one database at the same time both land") {
  const auto db = Dir() / "shared.sqlite";
  const std::string exe = SPREADLAB_EXE;
  // Two shells, each running stats 8 times in a row, started together.
  const std::string loop = "for i in 1 2 3 4 5 6 7 8; do '" + exe + "' stats " +
                           Map(8, 64).string() + " " + Map(9, 64).string() + " --quiet --db " +
                           db.string() + " || echo FAIL; done";
  // Both shells in the test's folder (the braces keep the cd for the second one too).
  const std::string cmd = "cd '" + Dir().string() + "' && { ( " + loop + " ) > a.txt 2>&1 & ( " +
                          loop + " ) > b.txt 2>&1; wait; }";
  REQUIRE(std::system(cmd.c_str()) == 0);
  REQUIRE(std::filesystem::exists(Dir() / "a.txt"));
  REQUIRE(std::filesystem::exists(Dir() / "b.txt"));
  const std::string logs = Slurp(Dir() / "a.txt") + Slurp(Dir() / "b.txt");
  INFO(logs);
  CHECK(logs.find("FAIL") == std::string::npos);
  CHECK(logs.find("locked") == std::string::npos);
  CHECK(Query(db, "SELECT count(*) FROM runs WHERE status = 'done'") ==
        std::vector<std::string>{"16"});
  CHECK(Query(db, "SELECT count(*) FROM layers") == std::vector<std::string>{"32"});
  CHECK(Query(db, "SELECT count(*) FROM layer_sets") == std::vector<std::string>{"16"});
  CHECK(Query(db, "PRAGMA integrity_check") == std::vector<std::string>{"ok"});
}
