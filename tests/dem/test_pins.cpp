// Regression pins of the DEM's bits (tests/pins.h): the fingerprint of the final state of the
// tiny 45° spread (γ = 0 and 0.64 mJ/m², 1 and 2 threads, the pile settled fresh each time) and
// of the tiny settle. They hold the engine to the same bits through refactors; a change of the
// physics on purpose re-pins them in one commit that says why.

#include <omp.h>
#include <catch2/catch.hpp>

#include <string>

#include "dem/scene.h"
#include "dem/spread.h"
#include "pins.h"
#include "pipeline/scene_config.h"
#include "temp_dir.h"

using namespace spreadlab;

namespace {

void AddParticles(testing::Fingerprint& f, const dem::Particles& p) {
  f.AddArray(p.x);
  f.AddArray(p.v);
  f.AddArray(p.w);
  f.AddArray(p.f);
  f.AddArray(p.t);
  f.AddArray(p.r);
  f.AddArray(p.id);
}

std::string SpreadFingerprint(const std::string& gamma, int threads) {
  const pipeline::SceneConfig c = pipeline::LoadScene(
      std::string(SPREADLAB_SOURCE_DIR) + "/examples/spread_blade45_ti64_tiny.toml",
      {"dem.surface_energy=" + gamma});
  omp_set_num_threads(threads);
  // A bed file of its own for each run: the pile is settled with this thread count too.
  const auto bed = testing::TempDir("pins") / ("bed_" + gamma + "_" + std::to_string(threads));
  dem::PileReport pile;
  dem::Engine e = dem::PrepareBed(c.spread, c.dem, bed.string() + ".h5", &pile);
  REQUIRE_FALSE(pile.reused);
  testing::Fingerprint f;
  f.AddValue(pile.steps);
  f.AddValue(pile.height_m);
  AddParticles(f, e.particles());
  const dem::SpreadReport r = dem::RunSpread(c.spread, e);
  for (std::int64_t v :
       {r.steps, r.settle_steps, r.removed, r.ejected, r.deposited, r.frozen_at_end, r.unfrozen})
    f.AddValue(v);
  f.AddValue(r.settled);
  for (const dem::ForceSample& s : r.force) {
    for (double v : {s.time_s, s.tool_x_m, s.force_x_n, s.force_z_n, s.max_deflection_m})
      f.AddValue(v);
  }
  f.AddValue(r.mean_force_x_n);
  f.AddValue(r.mean_force_z_n);
  AddParticles(f, r.layer);
  AddParticles(f, e.particles());
  f.AddArray(r.map.depth_um);
  const dem::Diagnostics d = e.Diagnose();
  for (double v : {d.kinetic_j, d.elastic_j, d.max_overlap_ratio}) f.AddValue(v);
  for (std::int64_t v : {d.step, d.contacts, d.rebuilds, d.list_pairs}) f.AddValue(v);
  return f.Hex();
}

}  // namespace

TEST_CASE("pin: the tiny 45° spread's final state, gamma 0 and 0.64, 1 and 2 threads", "[slow]") {
  std::string text;
  for (const std::string gamma : {"0", "0.64"}) {
    const std::string one = SpreadFingerprint(gamma, 1);
    const std::string two = SpreadFingerprint(gamma, 2);
    CHECK(one == two);  // (the engine's determinism, whatever the pins say)
    text += "spread_blade45_ti64_tiny gamma=" + gamma + " threads=1 " + one + "\n";
    text += "spread_blade45_ti64_tiny gamma=" + gamma + " threads=2 " + two + "\n";
  }
  testing::CheckPin("dem_spread_tiny.txt", text);
}

TEST_CASE("pin: the tiny settle's final state, 1 and 2 threads") {
  const pipeline::SceneConfig c = pipeline::LoadScene(
      std::string(SPREADLAB_SOURCE_DIR) + "/examples/settle_ti64_tiny.toml", {});
  std::string text;
  for (int threads : {1, 2}) {
    omp_set_num_threads(threads);
    dem::Engine e = dem::BuildScene(c.scene, c.dem);
    const dem::SceneReport r = dem::RunScene(c.scene, e);
    testing::Fingerprint f;
    f.AddValue(r.steps);
    f.AddValue(r.converged);
    f.AddValue(r.packing_fraction);
    f.AddValue(r.bed_height_m);
    f.AddValue(r.max_overlap_ratio_seen);
    AddParticles(f, e.particles());
    const dem::Diagnostics d = e.Diagnose();
    for (double v : {d.kinetic_j, d.elastic_j, d.max_overlap_ratio}) f.AddValue(v);
    for (std::int64_t v : {d.step, d.contacts, d.rebuilds, d.list_pairs}) f.AddValue(v);
    text += "settle_ti64_tiny threads=" + std::to_string(threads) + " " + f.Hex() + "\n";
  }
  testing::CheckPin("dem_settle_tiny.txt", text);
}
