// The OpenMP paths under ThreadSanitizer (README, "Hardening"): a small cohesive pile settled
// and spread by the 45° blade (neighbour search, contact forces with adhesion and rolling,
// integration, freezing, projection), and synthetic frames ingested and inverted (synthesis,
// dark and flat sums, per-pixel inversion). Each runs with 1 and with 2 threads, and the two
// must agree bit for bit; a race is reported by TSan (exit 86, tests/sanitizer_options.cpp).
// Built only by a SPREADLAB_SANITIZE=thread build; run it with
//   OMP_TOOL_LIBRARIES=/usr/lib/llvm-14/lib/libarcher.so (Archer tells TSan about OpenMP's own
//   synchronisation, which libomp is not instrumented for).

#include <omp.h>

#include <cstdio>
#include <cstring>
#include <filesystem>

#include "dem/spread.h"
#include "layer/depth_map.h"
#include "layer/random_layer.h"
#include "xray/beam.h"
#include "xray/forward_model.h"
#include "xray/ingest.h"
#include "xray/inversion.h"
#include "xray/synth.h"

namespace {

using namespace spreadlab;

std::vector<float> Spread(int threads) {
  omp_set_num_threads(threads);
  dem::SpreadOptions s;
  s.particles = 500;
  s.width_y_m = 0.3e-3;
  s.supply_length_m = 0.5e-3;
  s.build_length_m = 0.8e-3;
  s.runout_m = 0.2e-3;
  s.margin_m = 0.1e-3;
  s.pile_max_time_s = 0.01;
  s.final_max_time_s = 0.005;
  dem::DemOptions o;
  o.surface_energy_j_m2 = 0.16e-3;
  dem::Engine e = dem::BuildPile(s, o);
  (void)dem::SettlePile(s, e);
  const dem::SpreadReport r = dem::RunSpread(s, e);
  std::printf("spread, %d threads: %lld deposited\n", threads,
              static_cast<long long>(r.layer.r.size()));
  return r.map.depth_um;
}

std::vector<float> Invert(int threads, const std::filesystem::path& dir) {
  omp_set_num_threads(threads);
  const xray::BeamOptions beam = xray::BeamOptions::Default();
  const xray::TransmissionModel model(beam, beam.materials.Get("ti64"));
  layer::DepthMap truth;
  truth.Resize(96, 64, false);
  for (std::size_t i = 0; i < truth.size(); ++i)
    truth.depth_um[i] = 30.0f + static_cast<float>((i * 7919) % 41);
  xray::SynthOptions so;
  so.frames = 6;
  const auto frames = dir / ("frames" + std::to_string(threads) + ".h5");
  xray::SynthesizeFrames(model, truth, so, frames, xray::FrameFormat::kHdf5);
  xray::IngestOptions io;
  io.bare = {frames, "bare", std::nullopt};
  io.layer = {frames, "layer", std::nullopt};
  io.dark_before = {frames, "dark_before", std::nullopt};
  io.dark_after = xray::FrameSpec{frames, "dark_after", std::nullopt};
  const xray::CountImages counts = xray::Ingest(io);
  const xray::InversionTable table(model, beam.max_depth_um, beam.table_step_um);
  layer::DepthMap map;
  (void)xray::InvertCounts(table, counts, {}, map);
  std::printf("inversion, %d threads: %zu pixels\n", threads, map.size());
  return map.depth_um;
}

bool Same(const std::vector<float>& a, const std::vector<float>& b) {
  return a.size() == b.size() && std::memcmp(a.data(), b.data(), a.size() * sizeof(float)) == 0;
}

}  // namespace

int main() {
  const auto dir = std::filesystem::temp_directory_path() / "spreadlab_tsan_omp_paths";
  std::filesystem::create_directories(dir);
  const bool spread_same = Same(Spread(1), Spread(2));
  const bool invert_same = Same(Invert(1, dir), Invert(2, dir));
  std::filesystem::remove_all(dir);
  std::printf("1 and 2 threads: spread %s, inversion %s\n", spread_same ? "identical" : "DIFFER",
              invert_same ? "identical" : "DIFFER");
  return spread_same && invert_same ? 0 : 1;
}
