// `spreadlab invert --transmission T.h5`: a transmission map inverted pixel by pixel — depths
// back from the forward model's T(d) within the table's error, σ_d = σ_T / |dT/dd| (the slope
// by central differences of T(d), not the inversion's own), defects masked and counted, and
// malformed files refused with one message naming the file.
#include <catch2/catch.hpp>

#include <H5Cpp.h>

#include <cmath>
#include <filesystem>
#include <nlohmann/json.hpp>
#include <vector>

#include "cli_helpers.h"
#include "layer/depth_map.h"
#include "temp_dir.h"
#include "xray/beam.h"
#include "xray/forward_model.h"

namespace testing = spreadlab::testing;
namespace fs = std::filesystem;
using namespace spreadlab;

namespace {

void WriteT(const fs::path& p, const std::vector<double>& t, const std::vector<double>& s,
            hsize_t ny, hsize_t nx, int rank = 2) {
  H5::H5File f(p.string(), H5F_ACC_TRUNC);
  const hsize_t dims3[3] = {1, ny, nx};
  const hsize_t dims2[2] = {ny, nx};
  H5::DataSpace space(rank, rank == 3 ? dims3 : dims2);
  f.createDataSet("transmission", H5::PredType::NATIVE_DOUBLE, space)
      .write(t.data(), H5::PredType::NATIVE_DOUBLE);
  if (!s.empty())
    f.createDataSet("sigma", H5::PredType::NATIVE_DOUBLE, space)
        .write(s.data(), H5::PredType::NATIVE_DOUBLE);
}

}  // namespace

TEST_CASE("invert --transmission: depths and σ from a T map, defects masked and counted") {
  const fs::path dir = testing::TempDir("transmission") / "good";
  fs::create_directories(dir);
  const xray::BeamOptions beam = xray::BeamOptions::Default();
  const xray::TransmissionModel model(beam, beam.materials.Get("ti64"));
  const int nx = 16, ny = 8;
  std::vector<double> t(nx * ny), s(nx * ny, 2e-3), d(nx * ny);
  for (int i = 0; i < nx * ny; ++i) {
    d[i] = 0.8 * i;  // 0 … 101.6 µm
    t[i] = model.Transmission(d[i]);
  }
  t[5] = std::nan("");
  t[6] = -0.1;
  WriteT(dir / "T.h5", t, s, ny, nx);
  const testing::Result r = testing::RunSpreadlab(
      dir, "invert --transmission T.h5 --material ti64 -o d.h5 --db t.sqlite --json - --quiet");
  INFO(r.err);
  REQUIRE(r.code == 0);
  const nlohmann::json j = nlohmann::json::parse(r.out);
  CHECK(j["masked"]["nan"] == 1);
  CHECK(j["masked"]["t_nonpositive"] == 1);
  const layer::DepthMap m = layer::ReadDepthMap(dir / "d.h5");
  REQUIRE(m.nx == nx);
  REQUIRE(m.ny == ny);
  CHECK(m.mask[5] == 0);
  CHECK(m.mask[6] == 0);
  double worst = 0, worst_sigma = 0;
  for (int i = 0; i < nx * ny; ++i) {
    if (i == 5 || i == 6) continue;
    REQUIRE(m.mask[i] == 1);
    worst = std::max(worst, std::abs(m.depth_um[i] - d[i]));
    const double h = 0.01;
    const double dt_dd =
        (model.Transmission(d[i] + h) - model.Transmission(std::max(0.0, d[i] - h))) /
        (d[i] + h - std::max(0.0, d[i] - h));
    const double expected = s[i] / std::abs(dt_dd);
    worst_sigma = std::max(worst_sigma, std::abs(m.sigma_um[i] / expected - 1));
  }
  CHECK(worst < 0.05);        // the table's error bound at the default step
  CHECK(worst_sigma < 0.01);  // σ_d = σ_T / |dT/dd|
}

TEST_CASE("invert --transmission refuses files without a 2-D /transmission, naming the file") {
  const fs::path dir = testing::TempDir("transmission") / "bad";
  fs::create_directories(dir);
  WriteT(dir / "rank3.h5", std::vector<double>(12, 0.5), {}, 3, 4, 3);
  {
    H5::H5File f((dir / "other.h5").string(), H5F_ACC_TRUNC);
    const hsize_t dims[2] = {2, 2};
    const std::vector<double> v(4, 0.5);
    f.createDataSet("depth", H5::PredType::NATIVE_DOUBLE, H5::DataSpace(2, dims))
        .write(v.data(), H5::PredType::NATIVE_DOUBLE);
  }
  for (const auto& [file, needle] : std::vector<std::pair<std::string, std::string>>{
           {"rank3.h5", "2-D"}, {"other.h5", "/transmission"}, {"missing.h5", "missing.h5"}}) {
    const testing::Result r =
        testing::RunSpreadlab(dir, "invert --transmission " + file + " --db b.sqlite -o o.h5");
    INFO(file << ": " << r.err);
    CHECK(r.code != 0);
    CHECK(std::count(r.err.begin(), r.err.end(), '\n') == 1);
    CHECK_THAT(r.err, Catch::Contains(file) && Catch::Contains(needle));
    CHECK_FALSE(fs::exists(dir / "o.h5"));
  }
}
