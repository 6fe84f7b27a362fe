// The DEM engine against closed forms, and its determinism.
#include <omp.h>
#include <unistd.h>
#include <catch2/catch.hpp>

#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <numbers>
#include <random>
#include <string>
#include <utility>
#include <vector>

#include "dem/contact/adhesion.h"
#include "dem/contact/batch.h"
#include "dem/contact/normal.h"
#include "dem/contact/oblique_reference.h"
#include "dem/contact/tangential.h"
#include "dem/engine.h"
#include "dem/scene.h"
#include "dem/size_distribution.h"
#include "layer/error.h"

using namespace spreadlab;
using dem::Vec3;

namespace {

double Energy(const dem::Engine& e) {
  const dem::Diagnostics d = e.Diagnose();
  return d.kinetic_j + d.elastic_j;
}

}  // namespace

namespace {

// SPREADLAB_DEM_ISA set to `isa` (null: left as it was) while in scope, then restored: the
// engine reads it when it is made.
class IsaOverride {
 public:
  explicit IsaOverride(const char* isa) {
    const char* now = std::getenv("SPREADLAB_DEM_ISA");
    had_ = now != nullptr;
    if (had_) was_ = now;
    if (isa) setenv("SPREADLAB_DEM_ISA", isa, 1);
  }
  ~IsaOverride() {
    if (had_)
      setenv("SPREADLAB_DEM_ISA", was_.c_str(), 1);
    else
      unsetenv("SPREADLAB_DEM_ISA");
  }
  IsaOverride(const IsaOverride&) = delete;
  IsaOverride& operator=(const IsaOverride&) = delete;

 private:
  bool had_ = false;
  std::string was_;
};

}  // namespace

TEST_CASE("radii follow the truncated log-normal and do not depend on the draw order") {
  const dem::SizeDistribution d;
  const std::vector<double> r = dem::DrawRadii(d, 200000, 5);
  double lo = 1, hi = 0;
  for (double x : r) {
    lo = std::min(lo, x);
    hi = std::max(hi, x);
  }
  CHECK(lo >= d.min_m);
  CHECK(hi <= d.max_m);
  CHECK(d.KeptFraction() == Approx(0.899).margin(0.002));  // the lower cut removes about 10 %
  // The median of the truncated draw: the untruncated quantile at (F(min) + ½ kept).
  std::vector<double> sorted = r;
  std::nth_element(sorted.begin(), sorted.begin() + 100000, sorted.end());
  CHECK(sorted[100000] == Approx(d.Quantile(0.5)).epsilon(0.003));
  // P(r > 22 µm) ≈ 1.5 % (DESIGN.md), of the truncated distribution.
  std::size_t big = 0;
  for (double x : r) big += x > 22e-6;
  CHECK(double(big) / r.size() == Approx(0.015).margin(0.002));
  // Counter-based: radius k is the same whether 10 or 200000 are drawn.
  const std::vector<double> few = dem::DrawRadii(d, 10, 5);
  for (int k = 0; k < 10; ++k) CHECK(few[k] == r[k]);
  CHECK(dem::DrawRadii(d, 10, 6) != few);
}

TEST_CASE("a time step above the critical one is refused with the limit in the message") {
  dem::DemOptions o;
  const dem::TimeStep t = dem::ChooseTimeStep(o, 10.1117e-6);
  CHECK(t.t0_s == Approx(7.5e-6).margin(0.05e-6));
  CHECK(t.dt_s == Approx(0.165 * t.t0_s));
  CHECK(t.critical_s > t.dt_s);
  o.dt_s = 1.01 * t.critical_s;
  CHECK_THROWS_WITH(dem::ChooseTimeStep(o, 10.1117e-6),
                    Catch::Contains("critical step") && Catch::Contains("dem.dt"));
  o.dt_s = 0.99 * t.critical_s;
  CHECK_NOTHROW(dem::ChooseTimeStep(o, 10.1117e-6));
}

namespace {

// Sphere a (15 µm, +0.05 m/s) and sphere b (radius r_b, velocity v_b along x) 0.1 µm apart,
// frictionless, without gravity, with restitution e; with b frozen if asked. `exact` is the
// clipped linear dashpot on the contact's mass (the reduced mass, or a's own against a frozen
// b) with its dashpot set from that mass; the time step is 1/500 of its duration.
struct HeadOn {
  dem::Engine engine;
  dem::contact::ClippedCollision exact;
  std::int64_t steps;  // three contact durations
};
HeadOn MakeHeadOn(double e, double r_b, double v_b, bool b_frozen) {
  dem::DemOptions o;
  o.restitution = e;
  o.gravity.setZero();
  o.friction = 0;
  o.rolling_friction = 0;
  const double r = 15e-6;
  dem::Particles p;
  p.Add(Vec3(100e-6 - r - 0.1e-6, 100e-6, 100e-6), Vec3(0.05, 0, 0), r, o.density_kg_m3);
  p.Add(Vec3(100e-6 + r_b + 0.1e-6, 100e-6, 100e-6), Vec3(v_b, 0, 0), r_b, o.density_kg_m3);
  const double m = b_frozen ? p.m[0] : p.m[0] * p.m[1] / (p.m[0] + p.m[1]);
  const double d = dem::contact::DampingFromRestitution(e, o.stiffness_n_m, m);
  const dem::contact::ClippedCollision exact =
      dem::contact::ClippedLinearDashpot(o.stiffness_n_m, d, m);
  o.dt_s = exact.duration_s / 500;
  dem::Box box;
  box.hi = Vec3::Constant(200e-6);
  dem::Engine eng(o, box, {}, std::move(p));
  if (b_frozen) eng.SetFrozen(1, 1);
  return {std::move(eng), exact, static_cast<std::int64_t>(3 * exact.duration_s / o.dt_s)};
}

}  // namespace

TEST_CASE("engine: a head-on collision realises the clipped dashpot's restitution") {
  for (double e : {0.1, 0.4, 0.9}) {
    HeadOn h = MakeHeadOn(e, 15e-6, -0.05, false);
    h.engine.Run(h.steps);
    const double realised = (h.engine.particles().v[1].x() - h.engine.particles().v[0].x()) / 0.1;
    INFO("e " << e << ": " << realised << " vs " << h.exact.restitution);
    CHECK(realised == Approx(h.exact.restitution).epsilon(0.005));
  }
}

TEST_CASE("engine: a sphere hitting a frozen one rebounds as from a wall (the moving mass damps)") {
  // A frozen particle is immovable: the contact's mass is the moving sphere's own, m, and its
  // dashpots are set from m as a plane wall's are. The closed form is the clipped dashpot on
  // mass m with d from m; damped from the reduced mass instead (m/2 for equal spheres, less
  // for a small frozen one), the contact would be under-damped by sqrt(1 + m/m_frozen) and the
  // rebound higher.
  for (double e : {0.1, 0.4, 0.9}) {
    for (double r_frozen : {15e-6, 7.5e-6, 30e-6}) {
      HeadOn h = MakeHeadOn(e, r_frozen, 0.0, true);
      h.engine.Run(h.steps);
      const double realised = -h.engine.particles().v[0].x() / 0.05;
      INFO("e " << e << ", frozen radius " << r_frozen * 1e6 << " µm: " << realised << " vs "
                << h.exact.restitution);
      CHECK(realised == Approx(h.exact.restitution).epsilon(0.005));
      CHECK(h.engine.particles().x[1].x() == 100e-6 + r_frozen + 0.1e-6);  // it never moved
    }
  }
}

TEST_CASE("engine: energy is conserved to second order in dt without dissipation") {
  dem::DemOptions o;
  o.restitution = 1.0;
  o.friction = 0;
  o.rolling_friction = 0;
  o.gravity.setZero();
  std::vector<double> err;
  for (double f : {0.165, 0.0825}) {
    o.dt_factor = f;
    dem::Engine e = dem::AgitatedBox(6, 0.05, o, 3, false);
    const double e0 = e.Diagnose().kinetic_j;
    const double sim_time = 2e-3;
    const auto steps = static_cast<std::int64_t>(sim_time / e.time_step().dt_s);
    double worst = 0;
    for (int chunk = 0; chunk < 40; ++chunk) {
      e.Run(steps / 40);
      worst = std::max(worst, std::abs(Energy(e) - e0));
    }
    INFO("f " << f << ": max |ΔE|/KE0 " << worst / e0 << ", contacts now "
              << e.Diagnose().contacts);
    CHECK(worst / e0 < 1e-3);
    err.push_back(worst / e0);
  }
  CHECK(err[0] / err[1] > 2.5);  // halving dt cuts the error about 4×
}

TEST_CASE("engine: bit-identical for 1 and 2 threads, friction, rolling and adhesion on") {
  dem::DemOptions o;
  o.surface_energy_j_m2 = 0.32e-3;
  auto run = [&](int threads) {
    omp_set_num_threads(threads);
    dem::Engine e = dem::AgitatedBox(8, 0.05, o, 11, true);  // 512: above the threads' threshold
    e.Run(2000);
    return e.particles();
  };
  const dem::Particles a = run(1), b = run(2);
  omp_set_num_threads(2);
  for (std::size_t i = 0; i < a.size(); ++i) {
    CHECK(a.x[i] == b.x[i]);
    CHECK(a.v[i] == b.v[i]);
    CHECK(a.w[i] == b.w[i]);
  }
}

TEST_CASE("engine: the same bits whatever the threads' shares of the work") {
  // The threads' shares follow their measured speeds, so the blocks are cut anew at every
  // rebuild; here fixed, lopsided shares for 2 and 3 threads against one thread.
  dem::DemOptions o;
  o.surface_energy_j_m2 = 0.32e-3;
  auto run = [&](std::vector<double> shares) {
    omp_set_num_threads(shares.empty() ? 1 : static_cast<int>(shares.size()));
    dem::Engine e = dem::AgitatedBox(8, 0.05, o, 11, true);
    e.FixThreadShares(shares);
    e.Run(1500);
    return e.particles();
  };
  const dem::Particles a = run({});
  for (const std::vector<double>& shares :
       {std::vector<double>{0.15, 0.85}, std::vector<double>{0.8, 0.2},
        std::vector<double>{0.5, 0.1, 0.4}}) {
    const dem::Particles b = run(shares);
    bool same = true;
    for (std::size_t i = 0; i < a.size(); ++i) {
      same = same && a.x[i] == b.x[i] && a.v[i] == b.v[i] && a.w[i] == b.w[i];
    }
    INFO("shares " << shares[0] << ", " << shares[1] << " of " << shares.size());
    CHECK(same);
  }
  omp_set_num_threads(2);
  // Shares for another number of threads are refused.
  dem::Engine e = dem::AgitatedBox(8, 0.05, o, 11, true);
  e.FixThreadShares({0.5, 0.25, 0.25});
  CHECK_THROWS_WITH(e.Run(1), Catch::Contains("3 threads"));
}

TEST_CASE("engine: the same bits with the vectorised search and drift as with the scalar ones") {
  // The neighbour search and the drift test and move eight particles at a time where the CPU
  // has AVX-512 (BestBatchIsa), one by one otherwise (SPREADLAB_DEM_ISA=base). Here with
  // adhesion, frozen particles (their rows, and the lanes drift must leave alone) and one
  // particle flying two periods and 0.1 µm a step along x (Wrap's rarely taken branch).
  dem::DemOptions o;
  o.surface_energy_j_m2 = 0.32e-3;
  auto run = [&](const char* isa) {
    omp_set_num_threads(2);
    dem::Engine e = [&] {
      const IsaOverride use(isa);  // read when the engine is made
      return dem::AgitatedBox(8, 0.05, o, 11, true);
    }();
    for (std::size_t i = 3; i < e.particles().size(); i += 5) e.SetFrozen(i, 1);
    dem::Particles& p = e.mutable_particles();
    p.v[7] = Vec3((2 * (e.box().hi.x() - e.box().lo.x()) + 0.1e-6) / e.time_step().dt_s, 0, 0);
    e.Run(1200);
    return std::make_pair(e.particles(), e.Diagnose().rebuilds);
  };
  const auto [a, rebuilds_a] = run("base");
  const auto [b, rebuilds_b] = run(nullptr);
  INFO("vectorised: " << dem::contact::BatchIsaName(dem::contact::BestBatchIsa()));
  CHECK(rebuilds_a == rebuilds_b);
  bool same = a.size() == b.size();
  for (std::size_t i = 0; same && i < a.size(); ++i)
    same = a.x[i] == b.x[i] && a.v[i] == b.v[i] && a.w[i] == b.w[i];
  CHECK(same);
}

TEST_CASE("engine: a particle that stops being finite is reported by id") {
  dem::DemOptions o;
  dem::Particles p;
  p.Add(Vec3(50e-6, 50e-6, 50e-6), Vec3(NAN, 0, 0), 15e-6, o.density_kg_m3);
  dem::Box box;
  box.hi = Vec3::Constant(100e-6);
  dem::Engine e(o, box, {}, std::move(p));
  CHECK_THROWS_WITH(e.Run(1), Catch::Contains("particle 0"));
}

namespace {

// Pulls a particle off a plate (or two particles apart) with a slow force ramp, gravity off;
// returns the applied force at which the gap first exceeds the join gap g₀, over F_po.
double PullOffRatio(double gamma_mj, bool pair) {
  dem::DemOptions o;
  o.surface_energy_j_m2 = gamma_mj * 1e-3;
  o.gravity.setZero();
  const double r = 13.5e-6;
  dem::Particles p;
  dem::Box box;
  box.hi = Vec3::Constant(200e-6);
  std::vector<dem::Plane> walls;
  const double r_eff = pair ? r / 2 : r;
  const double f_po = dem::contact::PullOffForce(o.surface_energy_j_m2, r_eff);
  // Start at the adhesive equilibrium overlap F_po / k, at rest.
  const double overlap = f_po / o.stiffness_n_m;
  if (pair) {
    p.Add(Vec3(100e-6, 100e-6, 100e-6 - r + overlap / 2), Vec3::Zero(), r, o.density_kg_m3);
    p.Add(Vec3(100e-6, 100e-6, 100e-6 + r - overlap / 2), Vec3::Zero(), r, o.density_kg_m3);
  } else {
    walls.push_back({Vec3(0, 0, 1), 0.0, Vec3::Zero()});
    p.Add(Vec3(100e-6, 100e-6, r - overlap), Vec3::Zero(), r, o.density_kg_m3);
  }
  const double m = pair ? p.m[0] / 2 : p.m[0];
  const double g0 = dem::contact::AdhesionJoinGap(o.hamaker_j, o.surface_energy_j_m2);
  // Ramp slow enough that the dynamic overshoot (6 m g₀ Ḟ²)^⅓ is 0.1 % of F_po.
  const double rate = std::sqrt(std::pow(1e-3 * f_po, 3) / (6 * m * g0));
  dem::Engine e(o, box, walls, std::move(p));
  const double dt = e.time_step().dt_s;
  for (std::int64_t s = 1; s < 50'000'000; ++s) {
    const double f = rate * s * dt;
    auto& q = e.mutable_particles();
    if (pair) {
      q.f_ext[0] = Vec3(0, 0, -f);
      q.f_ext[1] = Vec3(0, 0, f);
    } else {
      q.f_ext[0] = Vec3(0, 0, f);
    }
    e.Run(1);
    const auto& x = e.particles().x;
    const double gap = pair ? (x[1] - x[0]).norm() - 2 * r : x[0].z() - r;
    if (gap > g0) return f / f_po;
  }
  return NAN;
}

}  // namespace

TEST_CASE("pull-off: the force that opens the gap past g0 is 4 pi gamma r_eff within 1 %") {
  for (double gamma : {0.02, 0.16, 1.28}) {
    for (bool pair : {false, true}) {
      const double ratio = PullOffRatio(gamma, pair);
      INFO("γ " << gamma << " mJ/m², " << (pair ? "pair" : "plate") << ": F/F_po = " << ratio);
      CHECK(ratio == Approx(1.0).margin(0.01));
    }
  }
}

TEST_CASE("settle (tiny): a bed forms with the packing of a random frictional packing") {
  dem::SceneOptions s;
  s.kind = dem::SceneKind::kSettle;
  s.particles = 1000;
  dem::DemOptions o;
  dem::Engine e = dem::BuildScene(s, o);
  const dem::SceneReport r = dem::RunScene(s, e);
  INFO("packing " << r.packing_fraction << ", bed " << r.bed_height_m * 1e6 << " µm, steps "
                  << r.steps << ", " << r.particle_steps_per_s << " particle-steps/s, converged "
                  << r.converged);
  CHECK(r.converged);
  // Random packings of frictional spheres lie between random loose (≈ 0.55) and random close
  // (≈ 0.64) packing; polydispersity raises the close limit slightly.
  CHECK(r.packing_fraction > 0.50);
  CHECK(r.packing_fraction < 0.66);
  CHECK(r.last.max_overlap_ratio < 0.05);
}

TEST_CASE("rolling resistance decelerates a sphere rolling on a plate at (5/7) mu_R g") {
  // A sphere resting on the plate, set rolling along x without slip; once the rolling spring
  // is saturated the resisting torque is μ_R r F_N with F_N = m g, so v drops at (5/7) μ_R g.
  dem::DemOptions o;
  const double r = 15e-6, v0 = 0.01;
  dem::Particles p;
  const double m = 4.0 / 3.0 * std::numbers::pi * r * r * r * o.density_kg_m3;
  const double sink = m * 9.81 / o.stiffness_n_m;  // static overlap
  p.Add(Vec3(50e-6, 50e-6, r - sink), Vec3(v0, 0, 0), r, o.density_kg_m3);
  p.w[0] = Vec3(0, v0 / r, 0);
  dem::Box box;
  box.hi = Vec3(100e-6, 100e-6, 100e-6);
  box.periodic = {true, true, false};
  dem::Engine e(o, box, {dem::Plane{Vec3(0, 0, 1), 0.0, Vec3::Zero()}}, std::move(p));
  e.Run(500);  // the rolling spring saturates
  const double t1 = e.time_s(), v1 = e.particles().v[0].x();
  e.Run(4000);  // 9 ms: the sphere slows by about 0.0045 of its 0.01 m/s
  const double t2 = e.time_s(), v2 = e.particles().v[0].x();
  const double decel = (v1 - v2) / (t2 - t1);
  INFO("deceleration " << decel << " m/s², expected " << 5.0 / 7.0 * 0.07 * 9.81);
  CHECK(v2 > 0);
  CHECK(decel == Approx(5.0 / 7.0 * 0.07 * 9.81).epsilon(0.02));
}

TEST_CASE("numerical stress: bounded and finite, or a clear error naming the particle") {
  auto pair_at = [](double distance, double speed, dem::DemOptions o) {
    o.gravity.setZero();
    dem::Particles p;
    const double r = 15e-6;
    p.Add(Vec3(100e-6 - distance / 2, 100e-6, 100e-6), Vec3(speed, 0, 0), r, o.density_kg_m3);
    p.Add(Vec3(100e-6 + distance / 2, 100e-6, 100e-6), Vec3(-speed, 0, 0), r, o.density_kg_m3);
    dem::Box box;
    box.hi = Vec3::Constant(200e-6);
    box.periodic = {true, true, true};
    return dem::Engine(o, box, {}, std::move(p));
  };
  auto bounded = [](const dem::Engine& e) {
    for (std::size_t i = 0; i < e.particles().size(); ++i) {
      if (!e.particles().x[i].allFinite() || !e.particles().v[i].allFinite()) return false;
      if (e.particles().v[i].norm() > 100.0) return false;  // no blow-up
    }
    return true;
  };
  dem::DemOptions o;
  {  // large initial overlap (half a radius): pushed apart, finite
    dem::Engine e = pair_at(22.5e-6, 0.0, o);
    e.Run(5000);
    CHECK(bounded(e));
  }
  {  // stiffness 100× at its own stable step
    dem::DemOptions stiff = o;
    stiff.stiffness_n_m *= 100;
    dem::Engine e = pair_at(31e-6, 0.05, stiff);
    e.Run(5000);
    CHECK(bounded(e));
  }
  {  // γ = 100 mJ/m²: at k_N = 0.34 N/m the adhesion alone would squeeze a contact by 3.7
     // radii (4πγ/k_N), refused; 100× stiffer the pair sticks and stays finite
    dem::DemOptions sticky = o;
    sticky.surface_energy_j_m2 = 0.1;
    CHECK_THROWS_WITH(pair_at(30.5e-6, 0.05, sticky),
                      Catch::Contains("3.70 radii") && Catch::Contains("raise dem.stiffness_n_m"));
    sticky.stiffness_n_m *= 100;
    dem::Engine e = pair_at(30.5e-6, 0.05, sticky);
    e.Run(5000);
    CHECK(bounded(e));
  }
  {  // faster than a skin per step: still finite (the list is rebuilt every step)
    dem::Engine e = pair_at(60e-6, 5.0, o);
    e.Run(2000);
    CHECK(bounded(e));
  }
  {  // two particles at zero distance: separated along a fixed direction, finite
    dem::Engine e = pair_at(0.0, 0.0, o);
    e.Run(5000);
    CHECK(bounded(e));
    CHECK((e.particles().x[1] - e.particles().x[0]).norm() > 0);
  }
}

TEST_CASE(
    "restart: a run continued from its restart file is bit-identical to the uninterrupted one") {
  dem::DemOptions o;
  o.surface_energy_j_m2 = 0.16e-3;
  dem::SceneOptions s;
  s.particles = 400;
  s.width_x_m = s.width_y_m = 0.2e-3;
  dem::Engine whole = dem::BuildScene(s, o);
  whole.Run(4000);
  dem::Engine first = dem::BuildScene(s, o);
  first.Run(1500);
  const auto path = (std::filesystem::temp_directory_path() /
                     ("spreadlab_restart_" + std::to_string(::getpid()) + ".h5"))
                        .string();
  first.WriteRestart(path);
  dem::Engine resumed = dem::Engine::ReadRestart(path, o);
  std::filesystem::remove(path);
  resumed.Run(2500);
  REQUIRE(resumed.step() == whole.step());
  for (std::size_t i = 0; i < whole.particles().size(); ++i) {
    CHECK(resumed.particles().x[i] == whole.particles().x[i]);
    CHECK(resumed.particles().v[i] == whole.particles().v[i]);
    CHECK(resumed.particles().w[i] == whole.particles().w[i]);
  }
  CHECK(resumed.Diagnose().rebuilds == whole.Diagnose().rebuilds);
  // The same seed twice gives the same bits; a restart under another time step is refused.
  dem::Engine again = dem::BuildScene(s, o);
  again.Run(4000);
  CHECK(again.particles().x == whole.particles().x);
  first.WriteRestart(path);
  dem::DemOptions other = o;
  other.dt_factor = 0.1;
  CHECK_THROWS_WITH(dem::Engine::ReadRestart(path, other), Catch::Contains("time step"));
  std::filesystem::remove(path);
  CHECK_THROWS_WITH(dem::Engine::ReadRestart(path, o), Catch::Contains("not found"));
}

TEST_CASE(
    "oblique impacts with friction match a converged ODE solve, gross sliding in closed form") {
  dem::DemOptions o;
  o.gravity.setZero();
  o.rolling_friction = 0;
  o.tangential_damping = false;
  o.dt_factor = 0.005;  // about 1/600 of the contact time: the error is first order in dt
  const double r = 13.5e-6,
               k_t = o.stiffness_n_m * dem::contact::TangentialStiffnessRatio(o.poisson);
  const double m = 4.0 / 3.0 * std::numbers::pi * r * r * r * o.density_kg_m3;
  for (const bool plate : {true, false}) {
    // Sphere on a plate at 0.1 m/s; two equal spheres at 0.1 mm/s, slow enough that the normal
    // turns by under 0.2 mrad during the contact (the ODE keeps it fixed).
    const double speed = plate ? 0.1 : 1e-4, m_eff = plate ? m : 0.5 * m;
    const double d_n = dem::contact::DampingFromRestitution(o.restitution, o.stiffness_n_m, m_eff);
    const double e_n = dem::contact::ClippedLinearDashpot(o.stiffness_n_m, d_n, m_eff).restitution;
    for (double deg : {5.0, 15.0, 30.0, 45.0, 60.0, 70.0, 80.0, 85.0}) {
      const double a = deg * std::numbers::pi / 180;
      const dem::contact::Oblique ode = dem::contact::ObliqueImpactOde(
          a, speed, m_eff, o.stiffness_n_m, d_n, k_t, o.friction, 20000);
      const dem::contact::Oblique finer = dem::contact::ObliqueImpactOde(
          a, speed, m_eff, o.stiffness_n_m, d_n, k_t, o.friction, 40000);
      REQUIRE(std::abs(ode.slip_ratio - finer.slip_ratio) < 1e-4);  // converged
      REQUIRE(ode.normal_restitution == Approx(e_n).epsilon(1e-4));
      double slip = 0, spin = 0, spin_ode = 0, normal = 0;
      if (plate) {
        dem::Particles p;
        p.Add(Vec3(100e-6, 100e-6, r + 0.05e-6), speed * Vec3(std::sin(a), 0, -std::cos(a)), r,
              o.density_kg_m3);
        dem::Box box;
        box.hi = Vec3::Constant(200e-6);
        box.periodic = {true, true, false};
        dem::Engine e(o, box, {dem::Plane{Vec3(0, 0, 1), 0.0, Vec3::Zero()}}, std::move(p));
        e.Run(4000);
        const Vec3 v = e.particles().v[0], w = e.particles().w[0];
        normal = v.z() / (speed * std::cos(a));
        slip = (v.x() - r * w.y()) / (speed * std::sin(a));
        // ω_y = −r J_T / I with J_T = m Δv_x = m_eff Δu / 3.5.
        spin = w.y() * r / speed;
        spin_ode = -(ode.slip_ratio - 1) * std::sin(a) / (3.5 * 0.4);
      } else {
        dem::SceneOptions s;
        s.kind = dem::SceneKind::kCollision;
        s.sizes.median_m = r;
        s.speed_m_s = speed;
        s.impact_angle_deg = deg;
        dem::Engine e = dem::BuildScene(s, o);
        e.Run(60000);  // 0.27 µm of approach, then the contact
        const auto& p = e.particles();
        // Against the normal at impact, (cos a, sin a, 0) (the spheres fly apart along a
        // different line afterwards), with the relative velocity before it (V, 0, 0).
        const Vec3 n(std::cos(a), std::sin(a), 0), t(std::sin(a), -std::cos(a), 0);
        const Vec3 rel = p.v[0] - p.v[1];  // of 0 relative to 1
        const Vec3 urel = rel + (r * p.w[0] + r * p.w[1]).cross(n);
        normal = -rel.dot(n) / (speed * std::cos(a));
        slip = urel.dot(t) / (speed * std::sin(a));
        spin = p.w[0].z() * r / speed;
        // Each sphere: I Δω = r n × J_T; |Δω_z| r / V = (m_eff Δu / 3.5) r² / (I V).
        spin_ode = (1 - ode.slip_ratio) * std::sin(a) * 0.5 / (3.5 * 0.4);
      }
      INFO((plate ? "plate " : "pair ")
           << deg << "°: slip ratio " << slip << " vs ODE " << ode.slip_ratio << ", spin " << spin
           << " vs " << spin_ode << ", normal " << normal << " vs " << e_n);
      CHECK(std::abs(slip - ode.slip_ratio) < 0.005);
      CHECK(std::abs(spin - spin_ode) < 0.01 * std::abs(spin_ode) + 1e-4);
      CHECK(normal == Approx(e_n).epsilon(0.01));
      // Gross sliding (tan a > 3.5 μ (1 + e_n)): the tangential impulse is at most μ times the
      // normal one (the dashpot counts in the cap), so u after ≥ u before − 3.5 μ (1 + e_n) V
      // cos a, with equality in the limit of large angles; the spring's short stick phase at the
      // onset of contact (it starts from zero) keeps the impulse just below the limit.
      if (std::tan(a) > 3.5 * o.friction * (1 + e_n)) {
        const double closed = 1 - 3.5 * o.friction * (1 + e_n) / std::tan(a);
        INFO("closed form " << closed);
        CHECK(ode.slip_ratio > closed);
        CHECK(slip > closed - 0.002);
        if (deg >= 80) {
          CHECK(ode.slip_ratio - closed < 0.005);
          CHECK(std::abs(slip - closed) < 0.005);
        }
      }
    }
  }
}

TEST_CASE("the skin changes no force: runs with a 1 and a 10 micron skin are bit-identical") {
  // Without reordering, the forces on a particle are summed over the same contacts in the same
  // order whatever the skin (slots without force are skipped), so the trajectories agree to
  // the bit while the lists and their rebuild counts differ.
  std::vector<dem::Particles> out;
  std::vector<std::int64_t> rebuilds;
  for (double skin : {1e-6, 10e-6}) {
    dem::DemOptions o;
    o.skin_m = skin;
    o.sort_interval = 0;
    o.surface_energy_j_m2 = 0.32e-3;
    dem::Engine e = dem::AgitatedBox(6, 0.05, o, 5, true);
    e.Run(3000);
    out.push_back(e.particles());
    rebuilds.push_back(e.Diagnose().rebuilds);
    CHECK(e.Diagnose().contacts > 0);
  }
  CHECK(rebuilds[0] > 3 * rebuilds[1]);
  bool identical = true;
  for (std::size_t i = 0; i < out[0].size(); ++i)
    identical = identical && out[0].x[i] == out[1].x[i] && out[0].w[i] == out[1].w[i];
  CHECK(identical);
}

TEST_CASE("a restart read with adhesion on rebuilds a list written without its range") {
  // Two spheres 6.5 µm apart closing slowly: outside the 6 µm skin of a γ = 0 list, inside its
  // reach once the 1 µm adhesion range is added. Read back with γ > 0, the pair must attract
  // exactly as in a run that had adhesion from the start.
  const auto dir = std::filesystem::temp_directory_path() /
                   ("spreadlab_restart_reach_" + std::to_string(::getpid()));
  std::filesystem::create_directories(dir);
  const std::string path = (dir / "r.h5").string();
  dem::DemOptions plain;
  plain.gravity.setZero();
  const double r = 13.5e-6, gap = 6.5e-6;
  dem::Particles p;
  p.Add(Vec3(100e-6 - r - gap / 2, 100e-6, 100e-6), Vec3(1e-3, 0, 0), r, plain.density_kg_m3);
  p.Add(Vec3(100e-6 + r + gap / 2, 100e-6, 100e-6), Vec3(-1e-3, 0, 0), r, plain.density_kg_m3);
  dem::Box box;
  box.hi = Vec3::Constant(200e-6);
  dem::DemOptions sticky = plain;
  sticky.surface_energy_j_m2 = 0.32e-3;
  dem::Engine reference(sticky, box, {}, p);
  dem::Engine(plain, box, {}, p).WriteRestart(path);
  dem::Engine restarted = dem::Engine::ReadRestart(path, sticky);
  const auto steps = static_cast<std::int64_t>(6e-6 / 2e-3 / reference.time_step().dt_s);
  reference.Run(steps);
  restarted.Run(steps);
  INFO("closing speed " << reference.particles().v[0].x() << " vs "
                        << restarted.particles().v[0].x());
  CHECK(reference.particles().v[0].x() > 1.001e-3);  // adhesion has pulled them together
  CHECK(restarted.particles().v[0].x() == reference.particles().v[0].x());
  std::filesystem::remove_all(dir);
}

TEST_CASE("the neighbour list holds exactly the pairs within reach + skin as a search of all") {
  // Random centres in a box periodic in x and y (the pairs across the seams) and closed in z,
  // radii spread over the distribution's range with a quarter of them equal (the search finds a
  // pair from its larger particle, by index between equal radii); a narrow box too, with fewer
  // cells across its period than a large particle's reach spans (the same cell twice). Each
  // with the candidates tested one by one and, where the CPU has AVX-512, eight at a time.
  std::vector<std::string> isas = {"base"};
  if (dem::contact::BatchIsaAvailable(dem::contact::BatchIsa::kV4)) isas.push_back("v4");
  for (const std::string& isa : isas) {
    for (const double width : {400e-6, 60e-6}) {
      for (const double gamma : {0.0, 0.32e-3}) {
        dem::DemOptions o;
        o.surface_energy_j_m2 = gamma;
        dem::Box box;
        box.hi = Vec3(width, width, 300e-6);
        box.periodic = {true, true, false};
        std::mt19937_64 rng(7);
        std::uniform_real_distribution<double> u(0.0, 1.0);
        dem::Particles p;
        const int n = width > 100e-6 ? 500 : 12;  // packing fractions about 0.35 and 0.4
        for (int k = 0; k < n; ++k) {
          const double r = k % 4 == 0 ? 15e-6 : 10e-6 + 34e-6 * u(rng) * u(rng);
          p.Add(Vec3(width * u(rng), width * u(rng), 50e-6 + 200e-6 * u(rng)), Vec3::Zero(), r,
                o.density_kg_m3);
        }
        const dem::Engine e = [&] {
          const IsaOverride use(isa.c_str());
          return dem::Engine(o, box, {}, p);  // the list is built from these positions
        }();
        const double extra = o.skin_m + (gamma > 0 ? o.adhesion_cutoff_m : 0.0);
        const dem::Particles& q = e.particles();
        std::vector<std::pair<std::int64_t, std::int64_t>> all;
        for (std::size_t i = 0; i < q.size(); ++i) {
          for (std::size_t j = i + 1; j < q.size(); ++j) {
            Vec3 d = q.x[j] - q.x[i];
            for (int a = 0; a < 2; ++a) d[a] -= width * std::round(d[a] / width);
            const double lim = q.r[i] + q.r[j] + extra;
            if (d.squaredNorm() < lim * lim)
              all.emplace_back(static_cast<std::int64_t>(i), static_cast<std::int64_t>(j));
          }
        }
        const dem::Engine::NeighborList list = e.neighbor_list();
        std::vector<std::pair<std::int64_t, std::int64_t>> found;
        REQUIRE(list.start.size() == q.size() + 1);
        for (std::size_t i = 0; i < q.size(); ++i) {
          for (std::int64_t k = list.start[i]; k < list.start[i + 1]; ++k)
            found.emplace_back(static_cast<std::int64_t>(i),
                               list.partners[static_cast<std::size_t>(k)]);
        }
        INFO(isa << ", width " << width << " m, gamma " << gamma);
        CHECK(all.size() > 2 * q.size() / 3);  // the case has pairs to find
        CHECK(e.Diagnose().list_pairs == static_cast<std::int64_t>(all.size()));
        CHECK(found == all);  // (both by row, each row ascending)
      }
    }
  }
}
