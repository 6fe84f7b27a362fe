// The spreading scene on its tiny variants (examples/spread_*_ti64_tiny.toml, 1 400
// particles): a layer is deposited by every tool for a flowable powder (γ = 0.04 mJ/m²), the
// same bits for one and two threads, a stored bed gives the same run as a fresh one, and the
// cylinder presses down on the powder harder than the 45° blade.

#include <omp.h>
#include <catch2/catch.hpp>

#include <cstring>

#include "dem/projection.h"
#include "dem/spread.h"
#include "layer/moments.h"
#include "pipeline/scene_config.h"
#include "temp_dir.h"

using namespace spreadlab;

namespace {

pipeline::SceneConfig TinyScene(const std::string& tool) {
  return pipeline::LoadScene(
      std::string(SPREADLAB_SOURCE_DIR) + "/examples/spread_" + tool + "_ti64_tiny.toml",
      {"dem.surface_energy=0.04"});
}

dem::SpreadReport Spread(const pipeline::SceneConfig& c, const std::filesystem::path& bed,
                         int threads, bool* reused = nullptr) {
  omp_set_num_threads(threads);
  dem::PileReport pile;
  dem::Engine e = dem::PrepareBed(c.spread, c.dem, bed, &pile);
  if (reused) *reused = pile.reused;
  return dem::RunSpread(c.spread, e);
}

bool SameBits(const std::vector<dem::Vec3>& a, const std::vector<dem::Vec3>& b) {
  return a.size() == b.size() && std::memcmp(a.data(), b.data(), a.size() * sizeof(dem::Vec3)) == 0;
}

void CheckLayerAndDeterminism(const std::string& tool) {
  const pipeline::SceneConfig c = TinyScene(tool);
  const std::filesystem::path bed = testing::TempDir("spread") / (tool + "_bed.h5");
  bool first_reused = true, second_reused = false;
  const dem::SpreadReport one = Spread(c, bed, 1, &first_reused);
  const dem::SpreadReport two = Spread(c, bed, 2, &second_reused);
  CHECK_FALSE(first_reused);  // settled and stored, then read back
  CHECK(second_reused);
  // A layer: most of the build area covered, its mean depth a good part of the gap, and a
  // surplus pushed off the far end.
  const layer::Moments m = layer::ComputeMoments(one.map);
  INFO(tool << ": deposited " << one.deposited << ", removed " << one.removed << ", mean "
            << m.mean_um << " µm, coverage " << m.coverage);
  CHECK(one.deposited > 300);
  CHECK(m.mean_um > 10.0);
  CHECK(m.mean_um < 100.0);
  CHECK(m.coverage > 0.5);
  CHECK(one.removed > 0);
  CHECK(one.settled);
  // The supply lasted: a heap was pushed past the build area, and no warning.
  INFO("supply: slope " << one.trend.slope_um_per_mm << " ± " << one.trend.slope_se_um_per_mm
                        << " µm/mm, heap " << one.heap_particles);
  CHECK(one.heap_particles >= dem::SpreadReport::kHeapFraction * c.spread.particles);
  CHECK_FALSE(one.starved);
  // The map holds the volume of the spheres' parts over the grid (with their images across the
  // periodic seam), to float32 rounding.
  const dem::ProjectionGrid g = dem::LayerGrid(c.spread);
  double expect = 0, total = 0;
  for (std::size_t i = 0; i < one.layer.size(); ++i) {
    for (double shift : {0.0, g.period_y_m, -g.period_y_m}) {
      expect += dem::SphereColumnVolume(one.layer.x[i].x(), one.layer.x[i].y() + shift,
                                        one.layer.r[i], g.x0_m, g.x0_m + g.nx * g.pixel_m, g.y0_m,
                                        g.y0_m + g.ny * g.pixel_m);
    }
  }
  for (float d : one.map.depth_um) total += 1e-6 * d * g.pixel_m * g.pixel_m;
  CHECK(total == Approx(expect).epsilon(1e-6));
  // One thread and two: the same bits.
  CHECK(SameBits(one.layer.x, two.layer.x));
  CHECK(one.steps == two.steps);
  CHECK(one.removed == two.removed);
  REQUIRE(one.map.depth_um.size() == two.map.depth_um.size());
  CHECK(std::memcmp(one.map.depth_um.data(), two.map.depth_um.data(),
                    one.map.depth_um.size() * sizeof(float)) == 0);
  REQUIRE(one.force.size() == two.force.size());
  bool same_force = true;
  for (std::size_t k = 0; k < one.force.size(); ++k) {
    same_force = same_force && one.force[k].force_x_n == two.force[k].force_x_n &&
                 one.force[k].force_z_n == two.force[k].force_z_n;
  }
  CHECK(same_force);
}

}  // namespace

TEST_CASE("blade45 deposits a layer, bit-identical for 1 and 2 threads", "[slow]") {
  CheckLayerAndDeterminism("blade45");
}
TEST_CASE("blade90 deposits a layer, bit-identical for 1 and 2 threads", "[slow]") {
  CheckLayerAndDeterminism("blade90");
}
TEST_CASE("vblade deposits a layer, bit-identical for 1 and 2 threads", "[slow]") {
  CheckLayerAndDeterminism("vblade");
}
TEST_CASE("vblade_rigid deposits a layer, bit-identical for 1 and 2 threads", "[slow]") {
  CheckLayerAndDeterminism("vblade_rigid");
}
TEST_CASE("cylinder deposits a layer, bit-identical for 1 and 2 threads", "[slow]") {
  CheckLayerAndDeterminism("cylinder");
}

TEST_CASE("an under-dosed supply is reported as starved, a fed one is not") {
  // 600 particles (the tiny scene has 1 400) cover the first part of the build area only: the
  // layer thins out to nothing and few particles are pushed past its end.
  const pipeline::SceneConfig c = pipeline::LoadScene(
      std::string(SPREADLAB_SOURCE_DIR) + "/examples/spread_blade45_ti64_tiny.toml",
      {"dem.surface_energy=0.04", "scene.particles=600"});
  const dem::SpreadReport r = Spread(c, testing::TempDir("spread") / "starved_bed.h5", 2);
  INFO("slope " << r.trend.slope_um_per_mm << " ± " << r.trend.slope_se_um_per_mm
                << " µm/mm, thirds " << r.trend.first_third_um << " / " << r.trend.last_third_um
                << " µm, heap " << r.heap_particles);
  CHECK(r.trend.last_third_um < 0.5 * r.trend.first_third_um);
  CHECK(r.trend.slope_um_per_mm < -2 * r.trend.slope_se_um_per_mm);
  CHECK(r.heap_particles < dem::SpreadReport::kHeapFraction * 600);
  CHECK(r.starved);
  // (The fed tiny scenes are checked in "… deposits a layer" above.)
}

TEST_CASE("the cylinder's vertical force on the powder exceeds the 45° blade's", "[slow]") {
  const std::filesystem::path bed = testing::TempDir("spread") / "force_bed.h5";
  const dem::SpreadReport blade = Spread(TinyScene("blade45"), bed, 2);
  const dem::SpreadReport cylinder = Spread(TinyScene("cylinder"), bed, 2);
  INFO("vertical force on the tool over the build area: blade45 "
       << blade.mean_force_z_n << " N, cylinder " << cylinder.mean_force_z_n << " N");
  // Upwards on the tool = downwards on the powder; the curved profile rides up on the pile.
  CHECK(cylinder.mean_force_z_n > 0);
  CHECK(cylinder.mean_force_z_n > 3 * std::abs(blade.mean_force_z_n));
}
