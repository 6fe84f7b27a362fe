// Layer statistics speed: moments + CDF + PSD with sectors of an n×n map on one core, for
// n = 512 … 4096 (the floor: 2048² in under 0.5 s), next to the Parseval error (|Σ bands −
// variance| / variance) as the accuracy check. Best of repeats (shared machines vary), median
// beside it. Usage: bench_layer_stats [--quick]   (--quick: up to 2048², fewer repeats)

#include <omp.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <thread>

#include "bench/summary.h"
#include "layer/random_layer.h"
#include "layer/stats.h"
#include "pipeline/run_record.h"

using namespace spreadlab;
using Clock = std::chrono::steady_clock;

int main(int argc, char** argv) {
  const bool quick = argc > 1 && std::strcmp(argv[1], "--quick") == 0;
  omp_set_num_threads(1);
  std::printf("bench_layer_stats  commit %s  cores %u  (1 thread)\n\n", pipeline::CodeVersion(),
              std::thread::hardware_concurrency());
  std::printf("%6s %10s %10s %10s %10s %10s %12s %8s\n", "n", "moments_ms", "cdf_ms", "psd_ms",
              "total_ms", "median_ms", "ns/pixel", "parseval");
  bool pass = true;
  std::string last, last_err;
  for (int n :
       quick ? std::vector<int>{512, 1024, 2048} : std::vector<int>{512, 1024, 2048, 4096}) {
    layer::RandomLayerOptions o;
    o.nx = o.ny = n;
    o.corr_along_um = o.corr_across_um = 100;
    const layer::DepthMap map = layer::MakeRandomLayer(o);
    const layer::StatsOptions so;
    std::vector<double> total;
    double best_m = 1e30, best_c = 1e30, best_p = 1e30;
    double parseval = 0;
    const int reps = quick ? 3 : (n >= 4096 ? 3 : 7);
    for (int r = 0; r < reps; ++r) {
      const auto t0 = Clock::now();
      const layer::Moments m = layer::ComputeMoments(map);
      const auto t1 = Clock::now();
      const layer::Cdf c = layer::ComputeCdf(map, so);
      const auto t2 = Clock::now();
      const layer::Psd p = layer::ComputePsd(map, so);
      const auto t3 = Clock::now();
      auto ms = [](Clock::time_point a, Clock::time_point b) {
        return std::chrono::duration<double, std::milli>(b - a).count();
      };
      best_m = std::min(best_m, ms(t0, t1));
      best_c = std::min(best_c, ms(t1, t2));
      best_p = std::min(best_p, ms(t2, t3));
      total.push_back(ms(t0, t3));
      double sum = 0;
      for (double v : p.all) sum += v;
      parseval = std::abs(sum - m.variance_um2) / m.variance_um2;
      (void)c;
    }
    std::sort(total.begin(), total.end());
    const double best = total.front();
    if (n == 2048) pass = pass && best < 500.0;
    pass = pass && parseval < 1e-10;
    std::printf("%6d %10.1f %10.1f %10.1f %10.1f %10.1f %12.1f %8.1e%s\n", n, best_m, best_c,
                best_p, best, total[total.size() / 2], 1e6 * best / (double(n) * n), parseval,
                n == 2048 ? (best < 500.0 ? "  floor 500 ms: PASS" : "  floor 500 ms: FAIL") : "");
    if (!(parseval < 1e-10)) std::printf("  Parseval error above 1e-10: FAIL\n");
    last = bench::Format("%d² map in %.1f ms", n, best);
    last_err = bench::Format("Parseval error %.1e", parseval);
  }
  bench::Summary("layer statistics", last, last_err);
  return pass ? 0 : 1;
}
