// Run time against depth error for the X-ray knife-edges: spectral bin width (step_kev) ×
// inversion table step (table_step_um), and the spectral-bin skip threshold (min_bin_share).
// Reference: the finest setting (0.05 keV bins, 0.001 µm table, no skipping). Error: the
// largest |d − d_ref| over 0–200 µm Ti-6Al-4V when transmissions of the reference model are
// inverted with the setting's model and table. Time: model + table build, and inversion per
// pixel. Usage: bench_xray_accuracy [--quick]

#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <thread>
#include <vector>

#include <omp.h>

#include "bench/summary.h"
#include "pipeline/run_record.h"
#include "xray/beam.h"
#include "xray/forward_model.h"
#include "xray/inversion.h"

using namespace spreadlab;
using Clock = std::chrono::steady_clock;

namespace {

double Ms(Clock::time_point a, Clock::time_point b) {
  return std::chrono::duration<double, std::milli>(b - a).count();
}

struct Row {
  double step_kev, table_um, share;
  int bins, nodes;
  double build_ms, ns_per_px, err_um;
};

Row Measure(double step_kev, double table_um, double share, const std::vector<double>& depths,
            const std::vector<double>& t_ref) {
  xray::BeamOptions b = xray::BeamOptions::Default();
  b.spectrum.step_kev = step_kev;
  b.table_step_um = table_um;
  b.min_bin_share = share;
  const auto t0 = Clock::now();
  const xray::TransmissionModel model(b, b.materials.Get("ti64"));
  const xray::InversionTable table(model, b.max_depth_um, b.table_step_um);
  const auto t1 = Clock::now();
  std::vector<float> d;
  std::vector<std::uint8_t> mask;
  // Inversion cost on 4 Mpixel (single thread, I/O excluded).
  std::vector<double> tmap(1 << 22);
  for (std::size_t i = 0; i < tmap.size(); ++i) tmap[i] = t_ref[i % t_ref.size()];
  const auto t2 = Clock::now();
  xray::InvertTransmissionMap(table, tmap, d, mask);
  const auto t3 = Clock::now();
  double err = 0;
  for (std::size_t i = 0; i < depths.size(); ++i) {
    err = std::max(err, std::abs(table.Depth(-std::log(t_ref[i])) - depths[i]));
  }
  return {step_kev,
          table_um,
          share,
          model.kept_bins(),
          table.size(),
          Ms(t0, t1),
          1e6 * Ms(t2, t3) / static_cast<double>(tmap.size()),
          err};
}

}  // namespace

int main(int argc, char** argv) {
  const bool quick = argc > 1 && std::strcmp(argv[1], "--quick") == 0;
  omp_set_num_threads(1);
  xray::BeamOptions ref = xray::BeamOptions::Default();
  ref.spectrum.step_kev = 0.05;
  ref.min_bin_share = 0.0;
  const xray::TransmissionModel ref_model(ref, ref.materials.Get("ti64"));
  std::vector<double> depths, t_ref;
  for (double d = 0.0; d <= 200.0; d += 0.25) {
    depths.push_back(d);
    t_ref.push_back(ref_model.Transmission(d));
  }
  std::printf(
      "bench_xray_accuracy  commit %s  cores %u  (1 thread; ti64, default path, 0-200 um)\n",
      pipeline::CodeVersion(), std::thread::hardware_concurrency());
  std::printf("reference: step_kev 0.05, table_step_um 0.001, min_bin_share 0\n\n");
  std::printf("%9s %10s %10s %6s %8s %10s %9s %12s\n", "step_keV", "table_um", "bin_share", "bins",
              "nodes", "build_ms", "ns/px", "max_err_um");
  const std::vector<double> steps = quick ? std::vector<double>{0.1, 0.5, 2.0}
                                          : std::vector<double>{0.05, 0.1, 0.2, 0.5, 1.0, 2.0};
  const std::vector<double> tables = quick ? std::vector<double>{0.01, 0.05, 1.0}
                                           : std::vector<double>{0.001, 0.01, 0.05, 0.1, 0.5, 1.0};
  for (double s : steps) {
    for (double t : tables) {
      const Row r = Measure(s, t, s == 0.05 && t == 0.001 ? 0.0 : 1e-6, depths, t_ref);
      const bool is_default = s == 0.5 && t == 0.05;
      std::printf("%9.2f %10.3f %10.0e %6d %8d %10.1f %9.2f %12.5f%s\n", r.step_kev, r.table_um,
                  r.share, r.bins, r.nodes, r.build_ms, r.ns_per_px, r.err_um,
                  is_default ? "  <- default" : "");
    }
  }
  std::printf("\nspectral-bin skip threshold at the defaults (0.5 keV, 0.05 um):\n");
  for (double share : {0.0, 1e-6, 1e-5, 1e-4, 1e-3}) {
    const Row r = Measure(0.5, 0.05, share, depths, t_ref);
    std::printf("%9.2f %10.3f %10.0e %6d %8d %10.1f %9.2f %12.5f%s\n", r.step_kev, r.table_um,
                r.share, r.bins, r.nodes, r.build_ms, r.ns_per_px, r.err_um,
                share == 1e-6 ? "  <- default" : "");
  }
  const Row def = Measure(0.5, 0.05, 1e-6, depths, t_ref);
  std::printf("\ndefault max error %.5f um (floor 0.05 um): %s\n", def.err_um,
              def.err_um <= 0.05 ? "PASS" : "FAIL");
  bench::Summary("xray T(d) table, defaults", bench::Format("%.2f ns/pixel", def.ns_per_px),
                 bench::Format("max depth error %.4f µm", def.err_um));
  return def.err_um <= 0.05 ? 0 : 1;
}
