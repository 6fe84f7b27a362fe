// DEM accuracy against run time: the tables the defaults are chosen from (DESIGN.md,
// "Fast and accurate, measured together").
//   1. Time-step safety factor f (dt = f·t₀): head-on restitution against the closed form of the
//      clipped dashpot, an oblique impact against the converged ODE solve, the pull-off force
//      against 4πγr, the packing fraction of a settled bed against the finest f, energy drift.
//   2. Neighbour skin: settle time, steps per rebuild, cost per particle-step of a settled bed,
//      and the packing fraction against the smallest skin (the list is exact for any skin, so
//      only round-off order differences are expected).
//   3. Energy conservation without dissipation: 3 seeds × 3 steps, the observed order.
//   4. Oblique impacts at the default f over impact angles, against the ODE and the gross-sliding
//      closed form.
//   5. Packing of settled beds of the Ti-6Al-4V distribution without and with cohesion.
// Usage: bench_dem_accuracy [--quick] [--section timestep|skin|energy|oblique|packing]
//   --quick: small beds and fewer rows (under a minute).

#include <omp.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <numbers>
#include <string>
#include <thread>
#include <vector>

#include "bench/summary.h"
#include "dem/contact/adhesion.h"
#include "dem/contact/normal.h"
#include "dem/contact/oblique_reference.h"
#include "dem/contact/tangential.h"
#include "dem/scene.h"
#include "layer/counter_rng.h"
#include "layer/error.h"
#include "pipeline/run_record.h"

using namespace spreadlab;
using dem::Vec3;

namespace {

double Seconds(std::chrono::steady_clock::time_point t0) {
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
}

constexpr double kMedianRadius = 13.4968e-6;

// Realised head-on restitution of the collision scene against the clipped dashpot's closed form.
double RestitutionError(const dem::DemOptions& base) {
  dem::DemOptions o = base;
  o.gravity.setZero();
  o.friction = 0;
  o.rolling_friction = 0;
  dem::SceneOptions s;
  s.kind = dem::SceneKind::kCollision;
  s.sizes.median_m = kMedianRadius;
  dem::Engine e = dem::BuildScene(s, o);
  const double realised = dem::RunScene(s, e).restitution;
  const double m_eff = 0.5 * e.particles().m[0];
  const double d = 2 * dem::DampingRatio(o) * std::sqrt(o.stiffness_n_m * m_eff);
  return realised / dem::contact::ClippedLinearDashpot(o.stiffness_n_m, d, m_eff).restitution - 1;
}

// Slip ratio of a sphere hitting the plate at `deg` against the converged ODE solve.
struct ObliqueRow {
  double engine = 0, ode = 0;
};
ObliqueRow ObliqueOnPlate(const dem::DemOptions& base, double deg) {
  dem::DemOptions o = base;
  o.gravity.setZero();
  o.rolling_friction = 0;
  o.tangential_damping = false;
  const double r = kMedianRadius, speed = 0.1, a = deg * std::numbers::pi / 180;
  dem::Particles p;
  p.Add(Vec3(100e-6, 100e-6, r + 0.05e-6), speed * Vec3(std::sin(a), 0, -std::cos(a)), r,
        o.density_kg_m3);
  const double m = p.m[0];
  dem::Box box;
  box.hi = Vec3::Constant(200e-6);
  box.periodic = {true, true, false};
  dem::Engine e(o, box, {dem::Plane{Vec3(0, 0, 1), 0.0, Vec3::Zero()}}, std::move(p));
  const double t_contact = std::numbers::pi * std::sqrt(m / o.stiffness_n_m);
  e.Run(static_cast<std::int64_t>(3 * t_contact / e.time_step().dt_s) + 10);
  const Vec3 v = e.particles().v[0], w = e.particles().w[0];
  ObliqueRow row;
  row.engine = (v.x() - r * w.y()) / (speed * std::sin(a));
  const double d_n = 2 * dem::DampingRatio(o) * std::sqrt(o.stiffness_n_m * m);
  const double k_t = o.stiffness_n_m * dem::contact::TangentialStiffnessRatio(o.poisson);
  row.ode =
      dem::contact::ObliqueImpactOde(a, speed, m, o.stiffness_n_m, d_n, k_t, o.friction, 20000)
          .slip_ratio;
  return row;
}

// Applied force at separation / 4πγr for a particle on the plate (the pulloff scene).
double PullOffError(const dem::DemOptions& base) {
  dem::DemOptions o = base;
  o.gravity.setZero();
  o.surface_energy_j_m2 = 0.32e-3;
  dem::SceneOptions s;
  s.kind = dem::SceneKind::kPullOff;
  s.sizes.median_m = kMedianRadius;
  dem::Engine e = dem::BuildScene(s, o);
  return dem::RunScene(s, e).pull_off_ratio - 1;
}

// Max |ΔE|/KE₀ over 2 ms of an agitated periodic box (216 particles, ≈ 0.05 m/s, no
// dissipation, friction, rolling or adhesion, no gravity).
double EnergyError(const dem::DemOptions& base, std::uint64_t seed) {
  dem::DemOptions o = base;
  o.restitution = 1.0;
  o.friction = 0;
  o.rolling_friction = 0;
  o.surface_energy_j_m2 = 0;
  o.gravity.setZero();
  dem::Engine e = dem::AgitatedBox(6, 0.05, o, seed, false);
  auto energy = [&] {
    const dem::Diagnostics d = e.Diagnose();
    return d.kinetic_j + d.elastic_j;
  };
  const double e0 = e.Diagnose().kinetic_j;
  const auto steps = static_cast<std::int64_t>(2e-3 / e.time_step().dt_s);
  double worst = 0;
  for (int chunk = 0; chunk < 40; ++chunk) {
    e.Run(std::max<std::int64_t>(1, steps / 40));
    worst = std::max(worst, std::abs(energy() - e0));
  }
  return worst / e0;
}

dem::SceneOptions Bed(std::int64_t n) { return dem::FlatBedScene(n); }

struct SettleRow {
  dem::SceneReport rep;
  double wall_s = 0;
};
SettleRow Settle(const dem::SceneOptions& s, const dem::DemOptions& o) {
  const auto t0 = std::chrono::steady_clock::now();
  dem::Engine e = dem::BuildScene(s, o);
  SettleRow row;
  row.rep = dem::RunScene(s, e);
  row.wall_s = Seconds(t0);
  return row;
}

std::string g_speed = "—", g_error = "—";  // the summary line

void TimeStepTable(bool quick) {
  std::printf(
      "\n1. Time-step safety factor f (dt = f t0); reference: closed forms, the ODE, "
      "and the finest f for the packing fraction\n");
  std::printf("%6s %8s %12s %14s %12s %10s %10s %9s %10s %9s\n", "f", "dt_us", "e_real_err",
              "oblique45_err", "pulloff_err", "energy", "phi", "dphi", "settle_s", "steps");
  const std::vector<double> fs = quick
                                     ? std::vector<double>{0.05, 0.165, 0.35}
                                     : std::vector<double>{0.02, 0.05, 0.1, 0.165, 0.25, 0.35, 0.5};
  const dem::SceneOptions bed = Bed(quick ? 300 : 2000);
  double phi_ref = NAN;
  for (double f : fs) {
    dem::DemOptions o;
    o.dt_factor = f;
    try {
      const double dt = dem::ChooseTimeStep(o, bed.sizes.min_m).dt_s;
      const double e_err = RestitutionError(o);
      const ObliqueRow ob = ObliqueOnPlate(o, 45);
      const double po = PullOffError(o);
      const double en = EnergyError(o, 1);
      const SettleRow st = Settle(bed, o);
      if (std::isnan(phi_ref)) phi_ref = st.rep.packing_fraction;
      if (f == 0.165) {
        g_speed = bench::Format("settle %lld steps in %.1f s (f = 0.165)",
                                static_cast<long long>(st.rep.steps), st.wall_s);
        g_error = bench::Format("restitution %.2f %%, pull-off %.2f %%", 100 * e_err, 100 * po);
      }
      std::printf("%6.3f %8.3f %11.3f%% %14.4f %11.3f%% %10.2e %10.4f %9.4f %10.1f %9lld%s\n", f,
                  1e6 * dt, 100 * e_err, ob.engine - ob.ode, 100 * po, en, st.rep.packing_fraction,
                  st.rep.packing_fraction - phi_ref, st.wall_s,
                  static_cast<long long>(st.rep.steps), st.rep.converged ? "" : " (not settled)");
    } catch (const InputError& e) {
      std::printf("%6.3f refused: %s\n", f, e.what());
    }
    std::fflush(stdout);
  }
  std::printf(
      "(e_real_err: head-on e = 0.4 against the clipped closed form; oblique45_err: "
      "slip ratio minus the ODE's at 45 degrees on the plate; pulloff_err: gamma = 0.32 "
      "mJ/m2 on the plate; energy: max |dE|/KE0 of an agitated box; phi: packing of a "
      "%lld-particle settled bed)\n",
      static_cast<long long>(bed.particles));
}

void SkinTable(bool quick) {
  std::printf(
      "\n2. Neighbour skin at the default f: settle from the inserted state, then a "
      "settled bed run on one thread\n");
  std::printf("%8s %10s %14s %10s %10s %14s %16s\n", "skin_um", "settle_s", "steps/rebuild", "phi",
              "dphi", "bed_run_ns/ps", "bed_steps/rebld");
  const std::vector<double> skins =
      quick ? std::vector<double>{1, 2, 6} : std::vector<double>{0.5, 1, 2, 4, 6, 8, 12};
  const dem::SceneOptions settle = Bed(quick ? 300 : 2000);
  const dem::SceneOptions big = Bed(quick ? 2000 : 21000);
  const auto restart =
      (std::filesystem::temp_directory_path() / "spreadlab_bench_dem_accuracy_bed.h5").string();
  {
    dem::Engine e = dem::BuildScene(big, dem::DemOptions{});
    dem::SceneOptions s = big;
    s.ke_per_particle_j = 1e-15;
    dem::RunScene(s, e);
    e.WriteRestart(restart);
  }
  double phi_ref = NAN;
  omp_set_num_threads(1);
  for (double skin : skins) {
    dem::DemOptions o;
    o.skin_m = skin * 1e-6;
    const auto t0 = std::chrono::steady_clock::now();
    dem::Engine e = dem::BuildScene(settle, o);
    const dem::SceneReport rep = dem::RunScene(settle, e);
    const double wall = Seconds(t0);
    if (std::isnan(phi_ref)) phi_ref = rep.packing_fraction;
    const double per_rebuild = static_cast<double>(rep.steps) /
                               static_cast<double>(std::max<std::int64_t>(1, rep.last.rebuilds));
    dem::Engine b = dem::Engine::ReadRestart(restart, o);
    const std::int64_t steps = quick ? 200 : 600, r0 = b.Diagnose().rebuilds;
    const auto t1 = std::chrono::steady_clock::now();
    b.Run(steps);
    const double ns = 1e9 * Seconds(t1) /
                      static_cast<double>(steps * static_cast<std::int64_t>(b.particles().size()));
    const double bed_per_rebuild =
        static_cast<double>(steps) /
        static_cast<double>(std::max<std::int64_t>(1, b.Diagnose().rebuilds - r0));
    std::printf("%8.1f %10.2f %14.1f %10.4f %10.1e %14.1f %16.1f\n", skin, wall, per_rebuild,
                rep.packing_fraction, rep.packing_fraction - phi_ref, ns, bed_per_rebuild);
    std::fflush(stdout);
  }
  omp_set_num_threads(static_cast<int>(std::thread::hardware_concurrency()));
  std::filesystem::remove(restart);
  std::printf("(settle: %lld particles; bed run: %lld particles settled to 1e-15 J each)\n",
              static_cast<long long>(settle.particles), static_cast<long long>(big.particles));
}

void EnergyTable(bool quick) {
  std::printf(
      "\n3. Energy without dissipation (216 particles, 2 ms, ~0.05 m/s): max |dE|/KE0, "
      "mean of 3 seeds\n");
  std::printf("%8s %12s %12s %12s %12s %8s\n", "f", "seed 1", "seed 2", "seed 3", "mean", "order");
  const double f0 = dem::DemOptions{}.dt_factor;
  double last = NAN;
  // The error is a maximum over samples, so single halvings are noisy: the fitted slope over
  // all steps is the order.
  std::vector<double> log_f, log_e;
  for (int h = 0; h < (quick ? 3 : 5); ++h) {
    dem::DemOptions o;
    o.dt_factor = f0 / std::pow(2.0, h);
    double sum = 0, e[3];
    for (std::uint64_t seed = 1; seed <= 3; ++seed) sum += (e[seed - 1] = EnergyError(o, seed));
    const double mean = sum / 3;
    std::printf("%8.4f %12.3e %12.3e %12.3e %12.3e %8.2f\n", o.dt_factor, e[0], e[1], e[2], mean,
                std::isnan(last) ? NAN : std::log2(last / mean));
    last = mean;
    log_f.push_back(std::log(o.dt_factor));
    log_e.push_back(std::log(mean));
  }
  double mf = 0, me = 0;
  for (std::size_t k = 0; k < log_f.size(); ++k)
    mf += log_f[k] / log_f.size(), me += log_e[k] / log_e.size();
  double num = 0, den = 0;
  for (std::size_t k = 0; k < log_f.size(); ++k) {
    num += (log_f[k] - mf) * (log_e[k] - me);
    den += (log_f[k] - mf) * (log_f[k] - mf);
  }
  std::printf("(fitted order over all steps: %.2f)\n", num / den);
}

void ObliqueTable(bool quick) {
  dem::DemOptions o;
  std::printf(
      "\n4. Oblique impact on the plate at f = %.3f (mu = %.2f, tangential dashpot off, "
      "no rolling): slip ratio u'/u against the ODE\n",
      o.dt_factor, o.friction);
  std::printf("%8s %12s %12s %12s %14s\n", "angle", "engine", "ODE", "difference", "gross slide");
  const double m = 4.0 / 3.0 * std::numbers::pi * std::pow(kMedianRadius, 3) * o.density_kg_m3;
  const double d = 2 * dem::DampingRatio(o) * std::sqrt(o.stiffness_n_m * m);
  const double e_n = dem::contact::ClippedLinearDashpot(o.stiffness_n_m, d, m).restitution;
  const std::vector<double> angles =
      quick ? std::vector<double>{15, 45, 80} : std::vector<double>{5, 15, 30, 45, 60, 70, 80, 85};
  for (double deg : angles) {
    const ObliqueRow row = ObliqueOnPlate(o, deg);
    const double a = deg * std::numbers::pi / 180;
    const bool sliding = std::tan(a) > 3.5 * o.friction * (1 + e_n);
    const double closed = 1 - 3.5 * o.friction * (1 + e_n) / std::tan(a);
    if (sliding)
      std::printf("%8.0f %12.4f %12.4f %12.4f %14.4f\n", deg, row.engine, row.ode,
                  row.engine - row.ode, closed);
    else
      std::printf("%8.0f %12.4f %12.4f %12.4f %14s\n", deg, row.engine, row.ode,
                  row.engine - row.ode, "-");
  }
  std::printf(
      "(gross slide: 1 - 3.5 mu (1 + e_n) / tan a with the realised e_n = %.4f, where "
      "tan a > 3.5 mu (1 + e_n))\n",
      e_n);
}

void PackingTable(bool quick) {
  const dem::SceneOptions bed = Bed(quick ? 2000 : 21000);
  std::printf(
      "\n5. Settled beds of %lld particles (Ti-6Al-4V distribution, default contact law), "
      "packing fraction of the bed away from its top and bottom\n",
      static_cast<long long>(bed.particles));
  std::printf("%14s %10s %12s %10s %10s %10s\n", "gamma_mJ_m2", "phi", "height_um", "steps",
              "wall_s", "settled");
  for (double gamma : {0.0, 0.32, 1.28}) {
    dem::DemOptions o;
    o.surface_energy_j_m2 = gamma * 1e-3;
    const SettleRow row = Settle(bed, o);
    std::printf("%14.2f %10.4f %12.1f %10lld %10.1f %10s\n", gamma, row.rep.packing_fraction,
                1e6 * row.rep.bed_height_m, static_cast<long long>(row.rep.steps), row.wall_s,
                row.rep.converged ? "yes" : "no");
    std::fflush(stdout);
  }
  std::printf(
      "(band of random packings of frictional spheres: 0.55 (random loose, Onoda & "
      "Liniger 1990) to 0.64 (random close, Scott & Kilgour 1969))\n");
}

}  // namespace

int main(int argc, char** argv) {
  bool quick = false;
  std::string section;
  for (int a = 1; a < argc; ++a) {
    if (std::strcmp(argv[a], "--quick") == 0) {
      quick = true;
    } else if (std::strcmp(argv[a], "--section") == 0 && a + 1 < argc) {
      section = argv[++a];
    } else {
      std::fprintf(stderr,
                   "usage: bench_dem_accuracy [--quick] "
                   "[--section timestep|skin|energy|oblique|packing]\n");
      return 2;
    }
  }
  std::printf("bench_dem_accuracy  commit %s  cores %u%s\n", pipeline::CodeVersion(),
              std::thread::hardware_concurrency(), quick ? "  (quick)" : "");
  const auto t0 = std::chrono::steady_clock::now();
  if (section.empty() || section == "timestep") TimeStepTable(quick);
  if (section.empty() || section == "skin") SkinTable(quick);
  if (section.empty() || section == "energy") EnergyTable(quick);
  if (section.empty() || section == "oblique") ObliqueTable(quick);
  if (section.empty() || section == "packing") PackingTable(quick);
  std::printf("\ntotal %.0f s\n", Seconds(t0));
  bench::Summary("DEM accuracy", g_speed, g_error);
  return 0;
}
