// `spreadlab simulate` end to end on the tiny and two-particle scenes.
#include <catch2/catch.hpp>

#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>

#include "cli_helpers.h"
#include "temp_dir.h"

namespace testing = spreadlab::testing;
using testing::Query;

namespace {

std::filesystem::path Dir() { return testing::TempDir("simulate"); }
testing::Result Run(const std::string& args) { return testing::RunSpreadlab(Dir(), args); }
std::string Example(const std::string& name) {
  return std::string(SPREADLAB_SOURCE_DIR) + "/examples/" + name;
}

}  // namespace

TEST_CASE("simulate the tiny settle scene: recorded, with a snapshot ParaView can open") {
  const auto db = Dir() / "settle.sqlite";
  const auto out = Dir() / "bed.h5";
  const testing::Result r = Run("simulate " + Example("settle_ti64_tiny.toml") + " --db " +
                                db.string() + " -o " + out.string() + " --json -");
  INFO(r.err);
  REQUIRE(r.code == 0);
  const auto j = nlohmann::json::parse(r.out);
  CHECK(j["converged"] == true);
  CHECK(j["packing_fraction"].get<double>() > 0.5);
  CHECK(j["packing_fraction"].get<double>() < 0.66);
  CHECK(std::filesystem::exists(out));
  CHECK(testing::Slurp(Dir() / "bed.xdmf").find("bed.h5:/position_m") != std::string::npos);
  CHECK(Query(db, "SELECT scene || ':' || particles FROM dem_runs") ==
        std::vector<std::string>{"settle:1000"});
  CHECK(Query(db, "SELECT status FROM runs") == std::vector<std::string>{"done"});
  CHECK(Query(db, "SELECT count(*) FROM run_files WHERE direction = 'out'") ==
        std::vector<std::string>{"2"});
}

TEST_CASE("simulate a spread: layer, statistics and DEM row in the database, the bed reused",
          "[slow]") {
  const auto db = Dir() / "spread.sqlite";
  const std::string scene = Example("spread_blade45_ti64_tiny.toml");
  const testing::Result a =
      Run("simulate " + scene + " --db " + db.string() + " --set dem.surface_energy=0.04 --json -");
  INFO(a.err);
  REQUIRE(a.code == 0);
  const auto ja = nlohmann::json::parse(a.out);
  CHECK(ja["bed_reused"] == false);
  CHECK(ja["deposited"].get<int>() > 300);
  CHECK(std::filesystem::exists(ja["layer_path"].get<std::string>()));
  // A second case at another γ starts from the same stored bed.
  const testing::Result b =
      Run("simulate " + scene + " --db " + db.string() + " --set dem.surface_energy=0.32 --json -");
  REQUIRE(b.code == 0);
  const auto jb = nlohmann::json::parse(b.out);
  CHECK(jb["bed_reused"] == true);
  CHECK(jb["bed_sha256"] == ja["bed_sha256"]);
  CHECK(Query(db,
              "SELECT tool || ':' || speed_mm_s || ':' || surface_energy_mj_m2 FROM dem_runs "
              "ORDER BY run_id") ==
        std::vector<std::string>{"blade45:50.0:0.04", "blade45:50.0:0.32"});
  CHECK(Query(db,
              "SELECT count(*) FROM dem_runs d JOIN layers l ON l.id = d.layer_id JOIN "
              "layer_stats s ON s.layer_id = l.id WHERE l.source = 'simulated' AND "
              "l.tool = 'blade45' AND s.mean_um > 0") == std::vector<std::string>{"2"});
  CHECK(Query(db, "SELECT count(*) FROM run_files WHERE role = 'bed' AND direction = 'in'") ==
        std::vector<std::string>{"2"});
  CHECK(Query(db, "SELECT deposited = " + std::to_string(ja["deposited"].get<int>()) +
                      " FROM dem_runs WHERE run_id = 1") == std::vector<std::string>{"1"});
}

TEST_CASE(
    "simulate collision and pulloff: restitution and pull-off from the scene files, --set "
    "applies") {
  const auto db = Dir() / "two.sqlite";
  const testing::Result c =
      Run("simulate " + Example("collision.toml") + " --db " + db.string() + " --json -");
  REQUIRE(c.code == 0);
  // Closed form of the clipped dashpot at e = 0.4: 0.4720; first order in dt at f = 0.005.
  CHECK(nlohmann::json::parse(c.out)["restitution"].get<double>() == Approx(0.4720).epsilon(0.003));
  const testing::Result e9 = Run("simulate " + Example("collision.toml") +
                                 " --set dem.restitution=0.9 --db " + db.string() + " --json -");
  REQUIRE(e9.code == 0);
  CHECK(nlohmann::json::parse(e9.out)["restitution"].get<double>() ==
        Approx(0.9020).epsilon(0.003));
  const testing::Result p = Run("simulate " + Example("pulloff.toml") +
                                " --set dem.surface_energy=1.28 --db " + db.string() + " --json -");
  REQUIRE(p.code == 0);
  CHECK(nlohmann::json::parse(p.out)["pull_off_ratio"].get<double>() == Approx(1.0).margin(0.01));
  CHECK(Query(db,
              "SELECT json_extract(config_json, '$.dem.surface_energy') FROM runs WHERE id = 3") ==
        std::vector<std::string>{"1.28"});
}

TEST_CASE(
    "simulate refuses bad scenes with the file, line and key, recording only the failed run") {
  const auto bad = Dir() / "bad.toml";
  std::ofstream(bad) << "[scene]\nkind = \"settle\"\nparticles = 10\n\n[dem]\nstifness_n_m = 1.0\n";
  struct Case {
    std::string args, must;
  };
  const std::vector<Case> cases = {
      {"simulate " + bad.string(), "bad.toml:6: unknown key 'dem.stifness_n_m'"},
      {"simulate " + Example("settle_ti64_tiny.toml") + " --set dem.dt_s=1e-5", "critical step"},
      {"simulate " + Example("settle_ti64_tiny.toml") + " --set dem.restitution=2",
       "dem.restitution"},
      {"simulate " + Example("settle_ti64_tiny.toml") + " --set scene.kind=pour",
       "not collision, pulloff, settle or spread"},
      {"simulate " + Example("spread_blade45_ti64_tiny.toml") + " --set tool.shape=knife",
       "is not blade45, blade90, vblade, vblade_rigid or cylinder"},
      {"simulate " + Example("spread_blade45_ti64_tiny.toml") + " --set tool.gap_um=-5",
       "tool.gap_um"},
      {"simulate " + Example("spread_blade45_ti64_tiny.toml") + " --set tool.blade=1",
       "tool.blade"},
      {"simulate " + Example("spread_blade45_ti64_tiny.toml") + " --set scene.margin_um=900",
       "scene.margin_um"},
      {"simulate " + Example("settle_ti64_tiny.toml") + " --set tool.gap_um=100", "tool"},
      {"simulate " + (Dir() / "none.toml").string(), "none.toml"},
  };
  for (std::size_t i = 0; i < cases.size(); ++i) {
    const auto dbi = Dir() / ("bad" + std::to_string(i) + ".sqlite");
    const testing::Result r =
        Run(cases[i].args + " --db " + dbi.string() + " -o " + (Dir() / "x.h5").string());
    INFO(cases[i].args << "\n" << r.err);
    CHECK(r.code != 0);
    CHECK(r.err.find(cases[i].must) != std::string::npos);
    CHECK(Query(dbi, "SELECT status FROM runs") == std::vector<std::string>{"failed"});
    CHECK(Query(dbi, "SELECT count(*) FROM dem_runs") == std::vector<std::string>{"0"});
    CHECK(!std::filesystem::exists(Dir() / "x.h5"));
  }
}

TEST_CASE("simulate writes a restart file and continues from it to the same bed") {
  const auto db = Dir() / "restart.sqlite";
  const std::string scene = Example("settle_ti64_tiny.toml");
  const testing::Result whole =
      Run("simulate " + scene +
          " --set settle.max_steps=3000 --set settle.ke_per_particle_j=1e-30 --db " + db.string() +
          " -o " + (Dir() / "whole.h5").string() + " --json -");
  const testing::Result part =
      Run("simulate " + scene +
          " --set settle.max_steps=1500 --set settle.ke_per_particle_j=1e-30 --set "
          "output.restart=true --db " +
          db.string() + " -o " + (Dir() / "part.h5").string() + " --json -");
  REQUIRE(whole.code == 0);
  REQUIRE(part.code == 0);
  REQUIRE(std::filesystem::exists(Dir() / "part.restart.h5"));
  const testing::Result rest =
      Run("simulate " + scene +
          " --set settle.max_steps=1500 --set settle.ke_per_particle_j=1e-30 --restart-from " +
          (Dir() / "part.restart.h5").string() + " --db " + db.string() + " -o " +
          (Dir() / "rest.h5").string() + " --json -");
  INFO(rest.err);
  REQUIRE(rest.code == 0);
  // 3000 steps in one go, or 1500 + 1500 through the restart file: the same bits.
  CHECK(Query(db, "SELECT sha256 FROM run_files WHERE role = 'restart' AND direction = 'in'")
            .size() == 1);
  const auto steps = Query(db, "SELECT steps FROM dem_runs ORDER BY run_id");
  REQUIRE(steps.size() == 3);
  CHECK(std::stoll(steps[1]) + std::stoll(steps[2]) == std::stoll(steps[0]));
  CHECK(nlohmann::json::parse(rest.out)["packing_fraction"] ==
        nlohmann::json::parse(whole.out)["packing_fraction"]);
  CHECK(nlohmann::json::parse(rest.out)["bed_height_um"] ==
        nlohmann::json::parse(whole.out)["bed_height_um"]);
}
