// DEM speed: particle-steps per second against particle count (settled beds of the Ti-6Al-4V
// distribution, about four particles deep), 1 and 2 threads, and the speed of the parts each run
// can skip (no adhesion pass when γ = 0, no rolling history when μ_R = 0: exact skips, error 0 by
// construction — the same code path without the term). Best of 3 repeats of a fixed step count
// on the settled bed (settled once per size, reloaded from a restart file for each variant). Usage:
// bench_dem [--quick] [--sizes N,N,...] [--skin-um S] [--threads T] [--keep-beds]
//   --quick: 2000 particles only; --keep-beds: keep the settled beds in the temporary folder and
//   reuse them on the next run (for profiling; the beds depend on the code version).

#include <omp.h>

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <sstream>
#include <string>
#include <thread>

#include "bench/summary.h"
#include "dem/scene.h"
#include "pipeline/run_record.h"

using namespace spreadlab;

namespace {

struct Variant {
  const char* name;
  double gamma_j_m2;
  double rolling;
};

// Particle-steps per second of `steps` steps (best of 3) on `e` with `threads` threads.
double Measure(dem::Engine& e, int threads, std::int64_t steps, double& steps_per_rebuild) {
  omp_set_num_threads(threads);
  const std::int64_t rebuilds0 = e.Diagnose().rebuilds;
  double best = 1e30;
  for (int rep = 0; rep < 3; ++rep) {
    const auto t0 = std::chrono::steady_clock::now();
    e.Run(steps);
    best = std::min(best,
                    std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count());
  }
  steps_per_rebuild =
      3.0 * static_cast<double>(steps) /
      static_cast<double>(std::max<std::int64_t>(1, e.Diagnose().rebuilds - rebuilds0));
  return static_cast<double>(e.particles().size()) * static_cast<double>(steps) / best;
}

}  // namespace

int main(int argc, char** argv) {
  bool quick = false, keep_beds = false;
  double skin_m = dem::DemOptions{}.skin_m;
  std::vector<int> thread_counts{1, 2};
  std::vector<std::int64_t> sizes{2000, 21000, 100000};
  for (int a = 1; a < argc; ++a) {
    if (std::strcmp(argv[a], "--quick") == 0) {
      quick = true;
      sizes = {2000};
    } else if (std::strcmp(argv[a], "--skin-um") == 0 && a + 1 < argc) {
      skin_m = 1e-6 * std::stod(argv[++a]);
    } else if (std::strcmp(argv[a], "--threads") == 0 && a + 1 < argc) {
      thread_counts = {std::stoi(argv[++a])};
    } else if (std::strcmp(argv[a], "--keep-beds") == 0) {
      keep_beds = true;
    } else if (std::strcmp(argv[a], "--sizes") == 0 && a + 1 < argc) {
      sizes.clear();
      std::stringstream list(argv[++a]);
      for (std::string item; std::getline(list, item, ',');) sizes.push_back(std::stoll(item));
    } else {
      std::fprintf(stderr,
                   "usage: bench_dem [--quick] [--sizes N,N,...] [--skin-um S] [--threads T] "
                   "[--keep-beds]\n");
      return 2;
    }
  }
  double best_ps = 0;
  std::string best;
  std::printf("bench_dem  commit %s  cores %u\n\n", pipeline::CodeVersion(),
              std::thread::hardware_concurrency());
  std::printf("%9s %-28s %7s %16s %18s %10s %13s %7s\n", "particles", "variant", "threads",
              "particle-steps/s", "core-ns/particle-step", "contacts/p", "steps/rebuild", "list/p");
  const Variant variants[] = {{"friction+rolling (default)", 0.0, 0.07},
                              {"friction, no rolling term", 0.0, 0.0},
                              {"+ adhesion, γ = 0.32 mJ/m²", 0.32e-3, 0.07}};
  for (std::int64_t n : sizes) {
    const auto restart = (std::filesystem::temp_directory_path() /
                          ("spreadlab_bench_dem_bed_" + std::to_string(n) + ".h5"))
                             .string();
    // A settled bed (a layer about four particles deep), reused by every variant.
    dem::SceneOptions s = dem::FlatBedScene(n);
    s.ke_per_particle_j = 1e-15;
    const auto t0 = std::chrono::steady_clock::now();
    if (!keep_beds || !std::filesystem::exists(restart)) {
      dem::Engine bed = dem::BuildScene(s, dem::DemOptions{});
      dem::RunScene(s, bed);
      bed.WriteRestart(restart);
    }
    const double settle_s =
        std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    const std::int64_t steps = quick ? 300 : std::max<std::int64_t>(300, 6'000'000 / n);
    for (const Variant& v : variants) {
      dem::DemOptions o;
      o.surface_energy_j_m2 = v.gamma_j_m2;
      o.rolling_friction = v.rolling;
      o.skin_m = skin_m;
      dem::Engine e = dem::Engine::ReadRestart(restart, o);
      for (int threads : thread_counts) {
        double steps_per_rebuild = 0;
        const double ps = Measure(e, threads, steps, steps_per_rebuild);
        const dem::Diagnostics d = e.Diagnose();
        if (ps > best_ps) {
          best_ps = ps;
          best = bench::Format("%.3g particle-steps/s (%lld particles, %s, %d threads)", ps,
                               static_cast<long long>(n), v.name, threads);
        }
        std::printf("%9lld %-28s %7d %16.3g %18.1f %10.2f %13.0f %7.2f\n",
                    static_cast<long long>(n), v.name, threads, ps, 1e9 * threads / ps,
                    2.0 * static_cast<double>(d.contacts) / static_cast<double>(n),
                    steps_per_rebuild, static_cast<double>(d.list_pairs) / static_cast<double>(n));
      }
    }
    std::printf("%9s (settling the bed took %.1f s)\n", "", settle_s);
    if (!keep_beds) std::filesystem::remove(restart);
  }
  std::printf("\nskips are exact (the term is absent from the code path), so their error is 0\n");
  bench::Summary("DEM engine", best, "skips exact (0)");
  return 0;
}
