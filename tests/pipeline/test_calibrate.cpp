// `spreadlab calibrate` end to end on the tiny 45° scene: synthetic measured layers (DEM at a
// hidden γ, frames, inversion), a calibration of 6 DEM runs, everything recorded; the same
// answer under `mpirun -n 2`, on a rerun (which runs nothing again), and after kill -9 in the
// middle and a rerun; a budget too small is refused before any run; γ and μ_R calibrated
// jointly (8 runs), every run on one bed.
#include <catch2/catch.hpp>

#include <signal.h>

#include <chrono>
#include <filesystem>
#include <nlohmann/json.hpp>
#include <thread>

#include "cli_helpers.h"
#include "pins.h"
#include "temp_dir.h"

namespace testing = spreadlab::testing;
using testing::Query;

namespace {

std::filesystem::path Dir() { return testing::TempDir("calibrate"); }
const std::string kConfig = std::string(SPREADLAB_SOURCE_DIR) + "/examples/calib_blade45_tiny.toml";
// Six runs with one seed: the smallest loop that exercises every stage.
const std::string kSmall =
    kConfig + " --set calibration.budget=6 --threads 1 --json - --db c.sqlite";
const std::string kMpirun =
    "env OMPI_ALLOW_RUN_AS_ROOT=1 OMPI_ALLOW_RUN_AS_ROOT_CONFIRM=1 "
    "OMPI_MCA_rmaps_base_oversubscribe=1 mpirun -n 2";

// (condition, γ, seed, mean, variance) of every evaluation, in order.
std::vector<std::string> Evaluations(const nlohmann::json& j) {
  std::vector<std::string> e;
  for (const auto& x : j["evaluations"])
    e.push_back(x["condition"].get<std::string>() + " " + x["gamma_mj_m2"].dump() + " " +
                x["seed"].dump() + " " + x["mean_um"].dump() + " " + x["variance_um2"].dump());
  return e;
}

// The answer of a calibration without what differs from run to run (times, run ids, paths and
// what was reused), as canonical JSON: a regression pin (tests/pins.h).
std::string StableAnswer(nlohmann::json j) {
  for (const char* k : {"wall_s", "run_id", "reused_evaluations"}) j.erase(k);
  for (auto& e : j["evaluations"]) e.erase("run_id");
  for (auto& t : j["targets"])
    for (auto& l : t["layers"]) l.erase("path");
  return j.dump() + "\n";
}

}  // namespace

TEST_CASE("calibrate on the tiny scene: recorded whole, the same in turn, under MPI, on rerun",
          "[slow]") {
  const auto seq_dir = Dir() / "seq", mpi_dir = Dir() / "mpi", kill_dir = Dir() / "kill";
  // One store of beds for the three databases (beds are keyed by their config and the code).
  std::filesystem::create_directories(seq_dir / "spreadlab-cache");
  for (const auto& d : {mpi_dir, kill_dir}) {
    std::filesystem::create_directories(d);
    std::filesystem::create_directory_symlink(seq_dir / "spreadlab-cache", d / "spreadlab-cache");
  }
  const testing::Result seq = testing::RunSpreadlab(seq_dir, "calibrate " + kSmall);
  INFO(seq.err);
  REQUIRE(seq.code == 0);
  const auto j = nlohmann::json::parse(seq.out);
  const auto db = seq_dir / "c.sqlite";
  // Every DEM run of the budget, and only those, is an evaluation; the 2 measured layers were
  // made and inverted by child runs that do not count.
  const int n = j["dem_runs"].get<int>();
  CHECK(n == 6);  // the whole budget: 3 initial points, then 3 placed one by one
  testing::CheckPin("calibrate_tiny.json", StableAnswer(j));
  CHECK(Query(db, "SELECT command || ':' || status FROM runs WHERE parent_id IS NULL") ==
        std::vector<std::string>{"calibrate:done"});
  CHECK(Query(db,
              "SELECT count(*) FROM runs WHERE parent_id = 1 AND command = 'simulate' AND "
              "status = 'done'") == std::vector<std::string>{std::to_string(n + 2)});
  CHECK(Query(db,
              "SELECT count(*) FROM runs WHERE parent_id = 1 AND command = 'invert' AND "
              "status = 'done'") == std::vector<std::string>{"2"});
  CHECK(Query(db,
              "SELECT count(*) FROM calibration_evaluations e JOIN runs r ON r.id = e.run_id "
              "WHERE r.command = 'simulate' AND r.status = 'done'") ==
        std::vector<std::string>{std::to_string(n)});
  CHECK(Query(db, "SELECT dem_runs_used FROM calibrations") ==
        std::vector<std::string>{std::to_string(n)});
  // The measured layers' γ never appears among the evaluations, nor their seeds.
  CHECK(Query(db, "SELECT count(*) FROM calibration_evaluations WHERE seed >= 100") ==
        std::vector<std::string>{"0"});
  // A result: γ̂ within the prior range, nested intervals, the 95 % one's nature recorded.
  const double g = j["gamma_hat_mj_m2"].get<double>();
  CHECK(g >= 0.02);
  CHECK(g <= 1.28);
  REQUIRE(j["intervals"].size() == 3);
  CHECK(j["intervals"][0]["lo_mj_m2"].get<double>() >= j["intervals"][1]["lo_mj_m2"].get<double>());
  CHECK(j["intervals"][1]["hi_mj_m2"].get<double>() <= j["intervals"][2]["hi_mj_m2"].get<double>());
  CHECK(Query(db, "SELECT status FROM calibrations") ==
        std::vector<std::string>{j["intervals"][1]["kind"].get<std::string>()});
  CHECK(std::filesystem::exists(seq_dir / "spreadlab-out" / "1" / "calibration.json"));
  {  // The listing shows it.
    const testing::Result l =
        testing::RunSpreadlab(seq_dir, "db calibrations --db c.sqlite --format csv");
    CHECK(l.code == 0);
    CHECK_THAT(l.out, Catch::Contains(j["intervals"][1]["kind"].get<std::string>()));
  }

  {  // Under mpirun -n 2: the same evaluations and the same answer.
    const testing::Result mpi = testing::RunSpreadlab(mpi_dir, "calibrate " + kSmall, kMpirun);
    INFO(mpi.err);
    REQUIRE(mpi.code == 0);
    const auto m = nlohmann::json::parse(mpi.out);
    CHECK(Evaluations(m) == Evaluations(j));
    CHECK(m["gamma_hat_mj_m2"] == j["gamma_hat_mj_m2"]);
    CHECK(m["intervals"] == j["intervals"]);
  }
  {  // A rerun finds every evaluation done and gives the same answer.
    const testing::Result again = testing::RunSpreadlab(seq_dir, "calibrate " + kSmall);
    INFO(again.err);
    REQUIRE(again.code == 0);
    const auto k = nlohmann::json::parse(again.out);
    CHECK(k["reused_evaluations"].get<int>() == n);
    CHECK(Evaluations(k) == Evaluations(j));
    CHECK(k["intervals"] == j["intervals"]);
    CHECK(Query(db, "SELECT count(*) FROM calibrations") == std::vector<std::string>{"2"});
  }
  {  // Killed in the middle, the rerun resumes and reaches the same answer.
    const std::string cmd = "cd '" + kill_dir.string() + "' && ('" + SPREADLAB_EXE +
                            "' calibrate " + kSmall + " >/dev/null 2>&1 & echo $! > pid)";
    REQUIRE(std::system(cmd.c_str()) == 0);
    std::this_thread::sleep_for(std::chrono::milliseconds(300));
    const int pid = std::stoi(testing::Slurp(kill_dir / "pid"));
    // Kill once the first evaluation is committed (the measured layers come before it).
    const auto kdb = kill_dir / "c.sqlite";
    for (int i = 0; i < 1200; ++i) {
      const auto q = Query(kdb,
                           "SELECT count(*) FROM runs WHERE command = 'simulate' AND "
                           "status = 'done'");
      if (!q.empty() && std::stoi(q[0]) >= 3) break;
      std::this_thread::sleep_for(std::chrono::milliseconds(100));
    }
    REQUIRE(::kill(pid, SIGKILL) == 0);
    std::this_thread::sleep_for(std::chrono::milliseconds(300));
    const testing::Result resumed = testing::RunSpreadlab(kill_dir, "calibrate " + kSmall);
    INFO(resumed.err);
    REQUIRE(resumed.code == 0);
    const auto k = nlohmann::json::parse(resumed.out);
    CHECK(k["reused_evaluations"].get<int>() >= 1);
    CHECK(Evaluations(k) == Evaluations(j));
    CHECK(k["intervals"] == j["intervals"]);
    // The killed run is marked interrupted, and nothing of its calibration was written.
    CHECK(Query(kdb, "SELECT status FROM runs WHERE id = 1") ==
          std::vector<std::string>{"interrupted"});
    CHECK(Query(kdb, "SELECT count(*) FROM calibrations") == std::vector<std::string>{"1"});
  }
}

TEST_CASE("calibrate refuses a budget too small for its initial design, before any run") {
  const auto dir = Dir() / "small";
  std::filesystem::create_directories(dir);
  const testing::Result r = testing::RunSpreadlab(
      dir, "calibrate " + kConfig + " --set calibration.budget=4 --db c.sqlite");
  CHECK(r.code != 0);
  CHECK_THAT(r.err, Catch::Contains("calibration.budget"));
  CHECK(Query(dir / "c.sqlite", "SELECT status FROM runs") == std::vector<std::string>{"failed"});
  CHECK(Query(dir / "c.sqlite", "SELECT count(*) FROM calibrations") ==
        std::vector<std::string>{"0"});
}

TEST_CASE("calibrate with a second parameter: γ and μ_R jointly, every run on one bed", "[slow]") {
  const auto dir = Dir() / "joint";
  std::filesystem::create_directories(dir);
  const std::string config =
      std::string(SPREADLAB_SOURCE_DIR) + "/examples/calib_blade45_rolling_tiny.toml";
  const testing::Result r =
      testing::RunSpreadlab(dir, "calibrate " + config + " --threads 1 --json - --db c.sqlite");
  INFO(r.err);
  REQUIRE(r.code == 0);
  const auto j = nlohmann::json::parse(r.out);
  const auto db = dir / "c.sqlite";
  CHECK(j["dem_runs"].get<int>() == 8);
  testing::CheckPin("calibrate_joint_tiny.json", StableAnswer(j));
  CHECK(j["second"]["key"] == "dem.rolling_friction");
  REQUIRE(j["second"]["intervals"].size() == 3);
  REQUIRE(j["intervals"].size() == 3);
  CHECK(j["covariance"]["parameters"] == nlohmann::json({"ln_gamma", "ln dem.rolling_friction"}));
  CHECK(j["covariance"]["matrix"].size() == 2);
  CHECK(j["identifiable"].is_boolean());
  CHECK(j["singular_values"].size() == 2);
  // Unidentifiable answers say so.
  if (!j["identifiable"].get<bool>()) {
    bool warned = false;
    for (const auto& w : j["warnings"])
      warned =
          warned || w.get<std::string>().find("not separately identifiable") != std::string::npos;
    CHECK(warned);
  }
  // The intervals are ordered and hold the estimates.
  for (std::size_t k = 0; k < 3; ++k) {
    const auto& g = j["intervals"][k];
    const auto& t = j["second"]["intervals"][k];
    CHECK(g["lo"].get<double>() <= j["gamma_hat_mj_m2"].get<double>());
    CHECK(g["hi"].get<double>() >= j["gamma_hat_mj_m2"].get<double>());
    CHECK(t["lo"].get<double>() <= j["second"]["hat"].get<double>());
    CHECK(t["hi"].get<double>() >= j["second"]["hat"].get<double>());
  }
  // The design spans both axes, and every DEM run used the μ_R recorded for it...
  CHECK(Query(db,
              "SELECT count(DISTINCT gamma_mj_m2) >= 3 AND count(DISTINCT parameters_json) >= 3 "
              "FROM calibration_evaluations") == std::vector<std::string>{"1"});
  CHECK(Query(db,
              "SELECT count(*) FROM calibration_evaluations e JOIN runs r ON r.id = e.run_id "
              "WHERE abs(json_extract(r.config_json, '$.dem.rolling_friction') - "
              "json_extract(e.parameters_json, '$.\"dem.rolling_friction\"')) < 1e-12 AND "
              "abs(json_extract(r.config_json, '$.dem.surface_energy') - e.gamma_mj_m2) < 1e-12") ==
        std::vector<std::string>{"8"});
  // ... starting from one and the same bed (common random numbers across γ and μ_R).
  CHECK(Query(db,
              "SELECT count(DISTINCT d.bed_sha256) FROM calibration_evaluations e JOIN dem_runs d "
              "ON d.run_id = e.run_id") == std::vector<std::string>{"1"});
  CHECK(Query(db, "SELECT count(*) FROM calibrations WHERE covariance_json LIKE '%correlation%'") ==
        std::vector<std::string>{"1"});
  // The summary (stdout carries the JSON) names both parameters with their intervals.
  CHECK_THAT(r.err, Catch::Contains("joint calibration run"));
  CHECK_THAT(r.err, Catch::Contains("95 %: γ"));
  CHECK_THAT(r.err, Catch::Contains("dem.rolling_friction = "));
}

TEST_CASE("calibrate refuses a second parameter without its range or with one-parameter options") {
  const auto dir = Dir() / "joint_bad";
  std::filesystem::create_directories(dir);
  const std::string config =
      std::string(SPREADLAB_SOURCE_DIR) + "/examples/calib_blade45_rolling_tiny.toml";
  for (const auto& [set, names] : std::vector<std::pair<std::string, std::string>>{
           {"calibration.grid_points=5", "grid_points"},
           {"calibration.second.key=dem.no_such_key", "no_such_key"},
           {"calibration.second.key=dem.surface_energy", "set by the calibration"},
           {"calibration.second.min=0", "above 0 on a log scale"}}) {
    const testing::Result r =
        testing::RunSpreadlab(dir, "calibrate " + config + " --set " + set + " --db c.sqlite");
    INFO(set << ": " << r.err);
    CHECK(r.code != 0);
    CHECK_THAT(r.err, Catch::Contains(names));
  }
  CHECK(Query(dir / "c.sqlite", "SELECT count(*) FROM runs WHERE status != 'failed'") ==
        std::vector<std::string>{"0"});
  CHECK(Query(dir / "c.sqlite", "SELECT count(*) FROM calibrations") ==
        std::vector<std::string>{"0"});
}
