// The DEM side of calibration's Simulator seam (pipeline/dem_simulator.h), in one process: a
// batch evaluated on the tiny 45° scene gives the statistics of the layers its runs recorded,
// and evaluated again runs nothing and gives the same bits; a batch crosses between ranks
// unchanged.
#include <catch2/catch.hpp>

#include <omp.h>

#include <cmath>
#include <filesystem>
#include <limits>
#include <string>
#include <vector>

#include "calibration/compare.h"
#include "cli_helpers.h"
#include "layer/depth_map.h"
#include "pipeline/calibrate_config.h"
#include "pipeline/case_runner.h"
#include "pipeline/dem_simulator.h"
#include "pipeline/run_record.h"
#include "temp_dir.h"

namespace cal = spreadlab::calibration;
namespace pipeline = spreadlab::pipeline;
namespace testing = spreadlab::testing;
using testing::Query;

namespace {

std::filesystem::path Dir() { return testing::TempDir("dem_simulator"); }
const std::string kConfig = std::string(SPREADLAB_SOURCE_DIR) + "/examples/calib_blade45_tiny.toml";

cal::Request MakeRequest(int condition, double gamma_mj_m2, std::uint64_t seed,
                         double theta = std::numeric_limits<double>::quiet_NaN()) {
  cal::Request r;
  r.condition = condition;
  r.gamma_mj_m2 = gamma_mj_m2;
  r.seed = seed;
  r.theta = theta;
  return r;
}

}  // namespace

TEST_CASE("dem simulator: a batch gives its layers' statistics, recorded, and reruns nothing",
          "[slow]") {
  omp_set_num_threads(1);
  // The PSF on, so that the statistics are the blurred layer's, as calibration compares them.
  const pipeline::CalibrationConfig config =
      pipeline::LoadCalibrationConfig(kConfig, {"calibration.psf_sigma_um=40"});
  REQUIRE(config.conditions.size() == 1);
  pipeline::CommonOptions common;
  common.db = (Dir() / "sim.sqlite").string();
  common.output = (Dir() / "out").string();
  common.quiet = true;
  pipeline::Mpi mpi;  // one rank: not under mpirun
  pipeline::RunRecorder parent(common.db, "calibrate", pipeline::ArgvJson());
  pipeline::CaseRunner runner(mpi, common, &parent);
  const double pixel_um = 50.0;  // not the scene's 74.8 µm: the layers follow the request
  pipeline::DemSimulator sim(mpi, runner, config, {pixel_um}, {});
  // One bed for both (the tiny scene settles its pile at γ = 0 whatever the case's γ).
  const std::vector<cal::Request> batch = {MakeRequest(0, 0.08, 1), MakeRequest(0, 0.32, 1)};

  const std::vector<std::vector<double>> first = sim.Evaluate(batch);
  REQUIRE(first.size() == 2);
  REQUIRE(sim.run_ids().size() == 2);
  CHECK(sim.reused() == 0);
  CHECK(sim.run_ids()[0] != sim.run_ids()[1]);
  for (std::size_t i = 0; i < batch.size(); ++i) {
    const std::string id = std::to_string(sim.run_ids()[i]);
    INFO("run " << id);
    // Recorded as a done child run `simulate` of the parent, with the case's γ and seed.
    CHECK(Query(common.db,
                "SELECT command || ' ' || status || ' ' || parent_id || ' ' || seed "
                "FROM runs WHERE id = " +
                    id) ==
          std::vector<std::string>{"simulate done " + std::to_string(parent.id()) + " 1"});
    CHECK(Query(common.db,
                "SELECT json_extract(config_json, '$.dem.surface_energy') FROM runs "
                "WHERE id = " +
                    id) == std::vector<std::string>{i == 0 ? "0.08" : "0.32"});
    // The statistics are those of the layer the run recorded, computed here on their own.
    const std::vector<std::string> path = Query(
        common.db,
        "SELECT l.path FROM dem_runs d JOIN layers l ON l.id = d.layer_id WHERE d.run_id = " + id);
    REQUIRE(path.size() == 1);
    const spreadlab::layer::DepthMap map = spreadlab::layer::ReadDepthMap(path[0]);
    CHECK(map.pixel_um == Approx(pixel_um));
    const std::vector<double> expected = cal::SimulatedStatistics(map, 40.0);
    CHECK(first[i] == expected);
    const pipeline::SimulatedLayerStatistics named = pipeline::NamedStatistics(first[i]);
    CHECK(named.mean_um == expected[0]);
    CHECK(named.variance_um2 == expected[1]);
    CHECK(named.mean_um > 0.0);
    CHECK(named.variance_um2 > 0.0);
  }
  // γ changes the layer (else this test would not tell the requests apart).
  CHECK(first[0] != first[1]);

  // The same batch again: read back, not run, the same runs and the same bits.
  const std::string runs_before = Query(common.db, "SELECT count(*) FROM runs")[0];
  const std::vector<std::vector<double>> second = sim.Evaluate(batch);
  CHECK(sim.reused() == 2);
  REQUIRE(sim.run_ids().size() == 4);
  CHECK(sim.run_ids()[2] == sim.run_ids()[0]);
  CHECK(sim.run_ids()[3] == sim.run_ids()[1]);
  CHECK(Query(common.db, "SELECT count(*) FROM runs")[0] == runs_before);
  CHECK(second == first);
  parent.Done();
}

TEST_CASE("dem simulator: a batch crosses between ranks with named keys, bit for bit") {
  pipeline::EvaluationBatch b;
  b.requests = {MakeRequest(0, 0.1 + 0.2, 18446744073709551615ull),
                MakeRequest(2, 1.0 / 3.0, 7, std::nextafter(0.07, 1.0))};
  const std::string wire = b.Serialise();
  CHECK(wire.find("\"gamma_mj_m2\"") != std::string::npos);
  CHECK(wire.find("\"theta\":null") != std::string::npos);
  const pipeline::EvaluationBatch back = pipeline::EvaluationBatch::Parse(wire);
  CHECK_FALSE(back.stop);
  REQUIRE(back.requests.size() == 2);
  for (std::size_t i = 0; i < 2; ++i) {
    CHECK(back.requests[i].condition == b.requests[i].condition);
    CHECK(back.requests[i].gamma_mj_m2 == b.requests[i].gamma_mj_m2);
    CHECK(back.requests[i].seed == b.requests[i].seed);
  }
  CHECK(std::isnan(back.requests[0].theta));
  CHECK(back.requests[1].theta == b.requests[1].theta);

  pipeline::EvaluationBatch stop;
  stop.stop = true;
  CHECK(pipeline::EvaluationBatch::Parse(stop.Serialise()).stop);
  CHECK_THROWS_WITH(pipeline::EvaluationBatch::Parse("[0, 0.08, 1]"),
                    Catch::Contains("malformed evaluation batch between ranks"));
}
