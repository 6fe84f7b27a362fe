// `spreadlab sweep` end to end on the tiny 45° scene: seven surface energies run in turn and
// under `mpirun -n 2` give the same layers, every case a child run in the database; a rerun
// skips what is done; a failing case is recorded as failed and the sweep goes on.
#include <catch2/catch.hpp>

#include <filesystem>
#include <nlohmann/json.hpp>

#include "cli_helpers.h"
#include "temp_dir.h"

namespace testing = spreadlab::testing;
using testing::Query;

namespace {

std::filesystem::path Dir() { return testing::TempDir("sweep"); }
const std::string kScene =
    std::string(SPREADLAB_SOURCE_DIR) + "/examples/spread_blade45_ti64_tiny.toml";
const std::string kGammas = " --set dem.surface_energy=0.02,0.04,0.08,0.16,0.32,0.64,1.28";
// Open MPI refuses root without these, and two ranks on a small machine need oversubscription.
const std::string kMpirun =
    "env OMPI_ALLOW_RUN_AS_ROOT=1 OMPI_ALLOW_RUN_AS_ROOT_CONFIRM=1 "
    "OMPI_MCA_rmaps_base_oversubscribe=1 mpirun -n 2";

// The layer file hash of each case, by surface energy.
std::vector<std::string> LayerHashes(const std::filesystem::path& db) {
  return Query(db,
               "SELECT d.surface_energy_mj_m2 || ':' || l.sha256 FROM dem_runs d JOIN layers l ON "
               "l.id = d.layer_id ORDER BY d.surface_energy_mj_m2");
}

}  // namespace

TEST_CASE("a 7-case sweep gives the same layers in turn and under mpirun -n 2, all recorded",
          "[slow]") {
  const auto seq_dir = Dir() / "seq", mpi_dir = Dir() / "mpi";
  std::filesystem::create_directories(seq_dir);
  std::filesystem::create_directories(mpi_dir);
  const testing::Result seq = testing::RunSpreadlab(
      seq_dir, "sweep " + kScene + kGammas + " --threads 1 --db seq.sqlite --json -");
  INFO(seq.err);
  REQUIRE(seq.code == 0);
  const testing::Result mpi = testing::RunSpreadlab(
      mpi_dir, "sweep " + kScene + kGammas + " --threads 1 --db mpi.sqlite --json -", kMpirun);
  INFO(mpi.err);
  REQUIRE(mpi.code == 0);
  for (const auto& db : {seq_dir / "seq.sqlite", mpi_dir / "mpi.sqlite"}) {
    CHECK(Query(db, "SELECT command || ':' || status FROM runs WHERE parent_id IS NULL") ==
          std::vector<std::string>{"sweep:done"});
    CHECK(Query(db,
                "SELECT count(*) FROM runs WHERE parent_id = 1 AND command = 'simulate' AND "
                "status = 'done'") == std::vector<std::string>{"7"});
    CHECK(Query(db, "SELECT count(*) FROM dem_runs WHERE tool = 'blade45' AND deposited > 0") ==
          std::vector<std::string>{"7"});
  }
  const std::vector<std::string> a = LayerHashes(seq_dir / "seq.sqlite");
  REQUIRE(a.size() == 7);
  CHECK(a == LayerHashes(mpi_dir / "mpi.sqlite"));
  // The summary lists every case; more cohesion, a sparser layer at the ends of the range.
  const auto j = nlohmann::json::parse(seq.out);
  REQUIRE(j["cases"].size() == 7);
  CHECK(j["cases"][0]["mean_um"].get<double>() > j["cases"][6]["mean_um"].get<double>());

  // The same command again: every case is done, nothing runs.
  const testing::Result again = testing::RunSpreadlab(
      seq_dir, "sweep " + kScene + kGammas + " --threads 1 --db seq.sqlite --json -");
  REQUIRE(again.code == 0);
  CHECK(again.err.find("7 already done") != std::string::npos);
  CHECK(Query(seq_dir / "seq.sqlite", "SELECT count(*) FROM runs WHERE command = 'simulate'") ==
        std::vector<std::string>{"7"});

  // A case that cannot run (a step above the critical one) fails alone; the other (the
  // default, done above) is skipped; the sweep reports the failure.
  const testing::Result bad = testing::RunSpreadlab(
      seq_dir, "sweep " + kScene + " --set dem.surface_energy=0.04 --set dem.dt_factor=0.9,0.165" +
                   " --threads 1 --db seq.sqlite");
  CHECK(bad.code != 0);
  CHECK((bad.out + bad.err).find("critical step") != std::string::npos);
  CHECK(Query(seq_dir / "seq.sqlite",
              "SELECT status FROM runs WHERE command = 'sweep' ORDER BY id") ==
        std::vector<std::string>{"done", "done", "failed"});
  CHECK(Query(seq_dir / "seq.sqlite",
              "SELECT count(*) FROM runs WHERE command = 'simulate' AND status = 'failed'") ==
        std::vector<std::string>{"1"});
}
