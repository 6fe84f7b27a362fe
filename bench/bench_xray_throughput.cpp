// Inversion throughput and ingest memory.
// 1. InvertCounts on a 2048×2048 map at the default beam and table (σ and mask included, I/O
//    excluded) with 1 and 2 threads: Mpixel/s and Mpixel/s per core (floor 50 per core).
// 2. Ingest: 52 frames of 2048×2048 per image, as one HDF5 file and as multi-page TIFFs, through
//    `spreadlab invert` under /usr/bin/time -v: peak RSS less that of `spreadlab --version`,
//    against the budget of four float64 images plus one uint16 frame.
// --inversion-only: part 1 only, one repeat per thread count (for callgrind's instruction count).
// --quick: the same 2048×2048 frames but 4 per image and 2 per dark (peak memory does not
// depend on the frame count). Usage: bench_xray_throughput [--quick]

#include <omp.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <string>
#include <thread>

#include "bench/summary.h"
#include "layer/random_layer.h"
#include "pipeline/run_record.h"
#include "xray/beam.h"
#include "xray/forward_model.h"
#include "xray/inversion.h"

using namespace spreadlab;

namespace {

long PeakRssKb(const std::string& cmd, double* wall_s) {
  const std::string log =
      (std::filesystem::temp_directory_path() / "spreadlab_bench_time.txt").string();
  const auto t0 = std::chrono::steady_clock::now();
  const std::string full = "/usr/bin/time -v " + cmd + " >/dev/null 2>" + log;
  if (std::system(full.c_str()) != 0) {
    std::fprintf(stderr, "command failed: %s\n", cmd.c_str());
    std::system(("cat " + log).c_str());
    std::exit(1);
  }
  if (wall_s)
    *wall_s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  std::ifstream in(log);
  std::string line;
  while (std::getline(in, line)) {
    const auto p = line.find("Maximum resident set size (kbytes):");
    if (p != std::string::npos) return std::atol(line.c_str() + p + 36);
  }
  return -1;
}

}  // namespace

int main(int argc, char** argv) {
  const bool quick = argc > 1 && std::strcmp(argv[1], "--quick") == 0;
  // --inversion-only: part 1 only, one repeat (for valgrind --tool=callgrind).
  const bool inversion_only = argc > 1 && std::strcmp(argv[1], "--inversion-only") == 0;
  const int n = 2048;
  const int frames = quick ? 4 : 52;
  const int dark_frames = quick ? 2 : 16;
  const unsigned cores = std::thread::hardware_concurrency();
  std::printf("bench_xray_throughput  commit %s  cores %u  map %d×%d  frames %d\n\n",
              pipeline::CodeVersion(), cores, n, n, frames);

  // 1. Inversion throughput.
  const xray::BeamOptions beam = xray::BeamOptions::Default();
  const xray::TransmissionModel model(beam, beam.materials.Get("ti64"));
  const xray::InversionTable table(model, beam.max_depth_um, beam.table_step_um);
  layer::RandomLayerOptions lo;
  lo.nx = lo.ny = 2048;
  const layer::DepthMap truth = layer::MakeRandomLayer(lo);
  xray::CountImages im;
  im.nx = im.ny = 2048;
  im.n_bare = im.n_layer = 52;
  im.n_dark = 32;
  im.gain_adc_per_photon = 4;
  im.read_noise_adc = 3;
  im.dead_threshold_adc = 1000;
  im.bare.assign(truth.size(), 52 * 8000.0);
  im.layer.resize(truth.size());
  for (std::size_t i = 0; i < truth.size(); ++i)
    im.layer[i] = im.bare[i] * model.Transmission(truth.depth_um[i]);
  layer::DepthMap out;
  // Shared virtual machines vary by up to 2× between repeats: the floor is judged on the best
  // repeat (what the code does on a quiet core); the median is printed beside it.
  std::printf("%-30s %7s %9s %9s %12s %12s\n", "inversion (sigma + mask)", "threads", "best_ms",
              "median_ms", "Mpx/s best", "per core");
  bool pass = true;
  double best_mpx = 0;
  for (int threads : {1, 2}) {
    omp_set_num_threads(threads);
    std::vector<double> ms;
    for (int rep = 0; rep < (inversion_only ? 1 : quick ? 7 : 15); ++rep) {
      const auto t0 = std::chrono::steady_clock::now();
      xray::InvertCounts(table, im, {}, out);
      ms.push_back(
          std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count());
    }
    std::sort(ms.begin(), ms.end());
    const double best = ms.front(), med = ms[ms.size() / 2];
    const double mpx = truth.size() / best / 1e3;
    best_mpx = std::max(best_mpx, mpx);
    const double per_core = mpx / std::min<unsigned>(threads, cores);
    pass = pass && per_core >= 50;
    std::printf("%-30s %7d %9.2f %9.2f %12.1f %12.1f\n", "2048x2048, default table", threads, best,
                med, mpx, per_core);
  }
  double err = 0;
  for (std::size_t i = 0; i < truth.size(); i += 97)
    err = std::max(err, std::abs(double(out.depth_um[i]) - truth.depth_um[i]));
  std::printf("noise-free max depth error of that inversion: %.5f um\n\n", err);
  bench::Summary("xray inversion 2048²", bench::Format("%.1f Mpixel/s", best_mpx),
                 bench::Format("max depth error %.4f µm", err));
  if (inversion_only) return 0;

  // 2. Ingest peak memory through the CLI.
  const auto dir = std::filesystem::temp_directory_path() / "spreadlab_bench_ingest";
  std::filesystem::remove_all(dir);
  std::filesystem::create_directories(dir);
  const std::string exe = SPREADLAB_EXE;
  const std::string db = (dir / "bench.sqlite").string();
  const std::string synth = exe + " xray synth --random --nx " + std::to_string(n) + " --ny " +
                            std::to_string(n) + " --frames " + std::to_string(frames) +
                            " --dark-frames " + std::to_string(dark_frames) + " --quiet --db " + db;
  std::printf("synthesising frames ...\n");
  if (std::system((synth + " -o " + (dir / "frames.h5").string()).c_str()) != 0 ||
      std::system((synth + " --format tiff -o " + (dir / "tiff").string()).c_str()) != 0) {
    std::fprintf(stderr, "synthesis failed\n");
    return 1;
  }
  const long base = PeakRssKb(exe + " --version", nullptr);
  const double budget_mib = (4.0 * 8 + 2) * n * n / 1048576.0;
  const std::string t = (dir / "tiff").string();
  const std::string inv_h5 = exe + " invert --frames " + (dir / "frames.h5").string() +
                             " --quiet --db " + db + " -o " + (dir / "d1.h5").string();
  const std::string inv_tif = exe + " invert --bare " + t + "/bare.tif --layer " + t +
                              "/layer.tif --dark " + t + "/dark_before.tif --dark-after " + t +
                              "/dark_after.tif --bare-time-s 1200 "
                              "--layer-time-s 2400 --dark-time-s 0 --dark-after-time-s 3600 "
                              "--gain-adc-per-photon 4 --quiet --db " +
                              db + " -o " + (dir / "d2.h5").string();
  std::printf("%-34s %12s %12s %12s %8s\n", "ingest + invert (CLI)", "wall_s", "peak-base MiB",
              "budget MiB", "result");
  for (const auto& [name, cmd] : {std::pair<std::string, std::string>{"HDF5, one file", inv_h5},
                                  {"TIFF, one file per role", inv_tif}}) {
    double wall = 0;
    const long rss = PeakRssKb(cmd, &wall);
    const double mib = (rss - base) / 1024.0;
    const bool ok = mib < budget_mib;
    pass = pass && ok;
    std::printf("%-34s %12.2f %12.1f %12.1f %8s\n", name.c_str(), wall, mib, budget_mib,
                ok ? "PASS" : "FAIL");
  }
  std::printf("(baseline `spreadlab --version` peak RSS %.1f MiB)\n", base / 1024.0);
  std::filesystem::remove_all(dir);
  std::printf("\n%s\n", pass ? "all floors met" : "a floor was missed");
  return pass ? 0 : 1;
}
