// Spreading: what freezing costs in accuracy and saves in time. For the quick 45° scene
// (examples/spread_blade45_ti64_quick.toml) at γ = 0.08 and 0.64 mJ/m² (--gammas), N seeds (5),
// each seed spread from its own bed with freezing on and off: the layer's mean depth and variance,
// the wall time of each run, and per γ the mean difference over seeds (paired: both runs of a seed
// start from the same bed) with its standard error, against the pass rule
//   |Δ mean| < 0.5 µm + 2 SE,   |Δ variance| / variance < 5 % + 2 SE,
// and the seed-to-seed scatter. Section `full`: the full 21 000-particle scene at 50 mm/s, one
// seed, with and without freezing (wall time, mean depth). Sections `tools` and `tools-full`:
// every tool's quick (full) variant at γ = 0.04 (flowable): a layer is deposited (particles,
// mean depth, coverage), the vertical force on the tool, the wall time. Usage:
//   bench_spread [--quick] [--section freeze|full|tools|tools-full|all] [--seeds N] [--threads T]
//                [--gammas G,G,...]
//   --quick: the tiny scene, 2 seeds, γ = 0.08 only (under a minute).
// Beds are kept in a folder under the system's temporary directory (bench_spread_beds).

#include <omp.h>

#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <string>
#include <thread>
#include <vector>

#include "bench/summary.h"
#include "dem/spread.h"
#include "layer/moments.h"
#include "pipeline/config.h"
#include "pipeline/run_record.h"
#include "pipeline/scene_config.h"

using namespace spreadlab;

namespace {

struct Run {
  double mean_um = 0, variance_um2 = 0, coverage = 0, wall_s = 0, force_z_n = 0;
  std::int64_t deposited = 0, removed = 0;
};

Run Spread(const std::string& scene, double gamma_mj, std::uint64_t seed, bool freeze) {
  const pipeline::SceneConfig c =
      pipeline::LoadScene(scene, {"dem.surface_energy=" + std::to_string(gamma_mj),
                                  "scene.seed=" + std::to_string(seed),
                                  std::string("scene.freeze=") + (freeze ? "true" : "false")});
  const std::filesystem::path beds = std::filesystem::temp_directory_path() / "bench_spread_beds";
  const std::string key =
      pipeline::Sha256Hex(pipeline::Canonical(pipeline::BedKeyJson(c)) + pipeline::CodeVersion());
  dem::Engine e = dem::PrepareBed(c.spread, c.dem, beds / ("bed-" + key.substr(0, 24) + ".h5"));
  const auto t0 = std::chrono::steady_clock::now();
  const dem::SpreadReport r = dem::RunSpread(c.spread, e);
  Run out;
  out.wall_s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  const layer::Moments m = layer::ComputeMoments(r.map);
  out.mean_um = m.mean_um;
  out.variance_um2 = m.variance_um2;
  out.coverage = m.coverage;
  out.deposited = r.deposited;
  out.removed = r.removed;
  out.force_z_n = r.mean_force_z_n;
  return out;
}

double Mean(const std::vector<double>& v) {
  double s = 0;
  for (double x : v) s += x;
  return v.empty() ? 0 : s / static_cast<double>(v.size());
}
double Sd(const std::vector<double>& v) {
  if (v.size() < 2) return 0;
  const double m = Mean(v);
  double s = 0;
  for (double x : v) s += (x - m) * (x - m);
  return std::sqrt(s / static_cast<double>(v.size() - 1));
}

std::string g_speed = "—", g_error = "—";  // the summary line

bool FreezeSection(const std::string& scene, const std::vector<double>& gammas, int seeds) {
  bool pass = true;
  std::printf("freezing against none: %s, %d seeds\n", scene.c_str(), seeds);
  std::printf("  %8s %5s %10s %10s %10s %10s %8s %8s\n", "γ mJ/m²", "seed", "mean off", "mean on",
              "var off", "var on", "s off", "s on");
  for (double g : gammas) {
    std::vector<double> m_off, m_on, v_off, v_on, d_mean, d_var, t_off, t_on;
    for (int k = 0; k < seeds; ++k) {
      const auto seed = static_cast<std::uint64_t>(k + 1);
      const Run off = Spread(scene, g, seed, false);
      const Run on = Spread(scene, g, seed, true);
      std::printf("  %8.2f %5d %10.3f %10.3f %10.2f %10.2f %8.1f %8.1f\n", g, k + 1, off.mean_um,
                  on.mean_um, off.variance_um2, on.variance_um2, off.wall_s, on.wall_s);
      std::fflush(stdout);
      m_off.push_back(off.mean_um);
      m_on.push_back(on.mean_um);
      v_off.push_back(off.variance_um2);
      v_on.push_back(on.variance_um2);
      d_mean.push_back(on.mean_um - off.mean_um);
      d_var.push_back(on.variance_um2 - off.variance_um2);
      t_off.push_back(off.wall_s);
      t_on.push_back(on.wall_s);
    }
    const double n = static_cast<double>(seeds);
    const double dm = Mean(d_mean), se_m = Sd(d_mean) / std::sqrt(n);
    const double var0 = Mean(v_off);
    const double dv = Mean(d_var) / var0, se_v = Sd(d_var) / std::sqrt(n) / var0;
    const bool ok_m = std::abs(dm) < 0.5 + 2 * se_m, ok_v = std::abs(dv) < 0.05 + 2 * se_v;
    pass = pass && ok_m && ok_v;
    g_speed =
        bench::Format("%.1f s per run frozen, %.2fx faster", Mean(t_on), Mean(t_off) / Mean(t_on));
    g_error = bench::Format("Δmean %+.3f µm, Δvar %+.1f %% (γ = %.2f)", dm, 100 * dv, g);
    std::printf(
        "  γ = %.2f: Δmean %+.3f µm (SE %.3f; limit %.3f) %s; Δvar %+.2f %% (SE %.2f %%; limit "
        "%.2f %%) %s\n",
        g, dm, se_m, 0.5 + 2 * se_m, ok_m ? "pass" : "FAIL", 100 * dv, 100 * se_v,
        100 * (0.05 + 2 * se_v), ok_v ? "pass" : "FAIL");
    std::printf(
        "             seed-to-seed scatter (sd): mean %.3f / %.3f µm, variance %.2f / %.2f µm² "
        "(off / on); wall %.1f / %.1f s per run (%.2fx)\n",
        Sd(m_off), Sd(m_on), Sd(v_off), Sd(v_on), Mean(t_off), Mean(t_on),
        Mean(t_off) / Mean(t_on));
  }
  return pass;
}

void FullSection(const std::string& scene) {
  std::printf("\nfull scene %s, γ = 0.08 mJ/m², seed 1\n", scene.c_str());
  std::printf("  %-10s %10s %12s %10s %10s\n", "freezing", "wall s", "deposited", "mean µm",
              "var µm²");
  for (bool freeze : {false, true}) {
    const Run r = Spread(scene, 0.08, 1, freeze);
    std::printf("  %-10s %10.1f %12lld %10.3f %10.2f\n", freeze ? "on" : "off", r.wall_s,
                static_cast<long long>(r.deposited), r.mean_um, r.variance_um2);
    std::fflush(stdout);
  }
}

void ToolsSection(const std::string& dir, const std::string& variant) {
  std::printf("\nevery tool, %s variants, γ = 0.04 mJ/m², seed 1\n", variant.c_str());
  std::printf("  %-14s %10s %9s %10s %10s %9s %12s %8s\n", "tool", "particles", "removed",
              "mean µm", "var µm²", "coverage", "Fz tool N", "wall s");
  for (const char* t : {"blade45", "blade90", "vblade", "vblade_rigid", "cylinder"}) {
    const std::string suffix = variant == "full" ? "" : "_" + variant;
    const Run r = Spread(dir + "spread_" + t + "_ti64" + suffix + ".toml", 0.04, 1, true);
    std::printf("  %-14s %10lld %9lld %10.3f %10.2f %9.3f %12.4g %8.1f\n", t,
                static_cast<long long>(r.deposited), static_cast<long long>(r.removed), r.mean_um,
                r.variance_um2, r.coverage, r.force_z_n, r.wall_s);
    std::fflush(stdout);
  }
}

}  // namespace

int main(int argc, char** argv) {
  bool quick = false;
  std::string section = "freeze";
  int seeds = 5, threads = 0;
  std::vector<double> gammas = {0.08, 0.64};
  for (int a = 1; a < argc; ++a) {
    if (std::strcmp(argv[a], "--quick") == 0) {
      quick = true;
    } else if (std::strcmp(argv[a], "--section") == 0 && a + 1 < argc) {
      section = argv[++a];
    } else if (std::strcmp(argv[a], "--seeds") == 0 && a + 1 < argc) {
      seeds = std::atoi(argv[++a]);
    } else if (std::strcmp(argv[a], "--threads") == 0 && a + 1 < argc) {
      threads = std::atoi(argv[++a]);
    } else if (std::strcmp(argv[a], "--gammas") == 0 && a + 1 < argc) {
      gammas.clear();
      for (char* t = std::strtok(argv[++a], ","); t; t = std::strtok(nullptr, ","))
        gammas.push_back(std::atof(t));
    } else {
      std::fprintf(
          stderr,
          "usage: bench_spread [--quick] [--section freeze|full|tools|tools-full|all] [--seeds N] "
          "[--threads T] [--gammas G,G,...]\n");
      return 2;
    }
  }
  if (threads > 0) omp_set_num_threads(threads);
  const std::string ex = std::string(SPREADLAB_SOURCE_DIR) + "/examples/";
  std::printf("bench_spread  commit %s  cores %u  threads %d\n\n", pipeline::CodeVersion(),
              std::thread::hardware_concurrency(), omp_get_max_threads());
  bool pass = true;
  if (quick) {
    pass = FreezeSection(ex + "spread_blade45_ti64_tiny.toml", {0.08}, 2);
  } else {
    if (section == "freeze" || section == "all")
      pass = FreezeSection(ex + "spread_blade45_ti64_quick.toml", gammas, seeds);
    if (section == "full" || section == "all") FullSection(ex + "spread_blade45_ti64.toml");
    if (section == "tools" || section == "all") ToolsSection(ex, "quick");
    if (section == "tools-full" || section == "all") ToolsSection(ex, "full");
  }
  std::printf("\n%s\n", pass ? "freezing within the limits" : "freezing OUTSIDE the limits");
  bench::Summary("spreading, freezing", g_speed, g_error);
  return 0;
}
