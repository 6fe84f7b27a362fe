// `spreadlab calibrate-beam` end to end: foil images synthesised through a hidden path, the fit,
// the fitted beam file (which reads back and is recorded), and a bad foil table refused.
#include <catch2/catch.hpp>

#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>

#include "cli_helpers.h"
#include "temp_dir.h"

namespace testing = spreadlab::testing;
using testing::Query;

namespace {
const std::string kFoils =
    std::string(SPREADLAB_SOURCE_DIR) + "/examples/foils_ti64_synthetic.toml";
}

TEST_CASE("calibrate-beam: the hidden path's depths recovered from foil images, and recorded") {
  const auto dir = testing::TempDir("beam") / "ok";
  std::filesystem::create_directories(dir);
  const testing::Result r =
      testing::RunSpreadlab(dir, "calibrate-beam " + kFoils + " --db b.sqlite --json -");
  INFO(r.err);
  REQUIRE(r.code == 0);
  const auto j = nlohmann::json::parse(r.out);
  REQUIRE(j["synthetic_check"].size() == 4);
  for (const auto& c : j["synthetic_check"]) {
    CHECK(std::abs(c["fitted_error_um"].get<double>()) < 0.3);
  }
  CHECK(std::abs(j["synthetic_check"][3]["start_error_um"].get<double>()) > 2.0);
  // One material at one voltage: the warning, and not every parameter determined.
  REQUIRE(j["warnings"].size() >= 1);
  CHECK_THAT(j["warnings"][0].get<std::string>(), Catch::Contains("cannot separate"));
  CHECK(Query(dir / "b.sqlite", "SELECT count(*) FROM beam_calibrations") ==
        std::vector<std::string>{"1"});
  CHECK(Query(dir / "b.sqlite", "SELECT count(*) FROM run_files WHERE role = 'beam'") ==
        std::vector<std::string>{"1"});
  // The fitted path is a beam file the other commands take.
  const std::string beam = (dir / j["beam_file"].get<std::string>()).string();
  const testing::Result curve = testing::RunSpreadlab(dir, "xray curve --beam '" + beam + "'");
  INFO(curve.err);
  CHECK(curve.code == 0);
}

TEST_CASE("calibrate-beam refuses a foil without its thickness tolerance") {
  const auto dir = testing::TempDir("beam") / "bad";
  std::filesystem::create_directories(dir);
  const auto cfg = dir / "foils.toml";
  std::ofstream(cfg) << "[[foil]]\nmaterial = \"ti64\"\nthickness_um = 10\ntransmission = 0.9\n"
                        "sigma = 0.001\n";
  const testing::Result r = testing::RunSpreadlab(dir, "calibrate-beam foils.toml --db b.sqlite");
  CHECK(r.code != 0);
  CHECK_THAT(r.err, Catch::Contains("tolerance_um"));
  CHECK(Query(dir / "b.sqlite", "SELECT status FROM runs") == std::vector<std::string>{"failed"});
  CHECK(Query(dir / "b.sqlite", "SELECT count(*) FROM beam_calibrations") ==
        std::vector<std::string>{"0"});
}
