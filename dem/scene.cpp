#include "dem/scene.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <numbers>

#include "dem/contact/adhesion.h"
#include "layer/enum_names.h"
#include "layer/error.h"

namespace spreadlab::dem {

namespace {
constexpr EnumNames<SceneKind, 4> kSceneKindNames = {{{SceneKind::kCollision, "collision"},
                                                      {SceneKind::kPullOff, "pulloff"},
                                                      {SceneKind::kSettle, "settle"},
                                                      {SceneKind::kSpread, "spread"}}};
}  // namespace

std::string ToString(SceneKind kind) { return NameOf(kSceneKindNames, kind); }

SceneKind ParseSceneKind(const std::string& text, const std::string& what) {
  if (const auto k = ValueNamed(kSceneKindNames, text)) return *k;
  throw InputError(what + ": scene '" + text + "' is not " + NameList(kSceneKindNames));
}

void SceneOptions::Check() const {
  sizes.Check();
  if (kind == SceneKind::kSettle && !(particles >= 1 && particles <= 10'000'000)) {
    throw InputError("scene.particles must be in 1..1e7");
  }
  if (!(width_x_m > 0 && width_y_m > 0)) throw InputError("scene widths must be > 0");
  if (!(speed_m_s > 0 && speed_m_s < 100))
    throw InputError("scene.speed_mm_s must be in (0, 1e5) mm/s");
  if (!(impact_angle_deg >= 0 && impact_angle_deg < 90))
    throw InputError("scene.impact_angle_deg must be in [0, 90)");
  if (!(ke_per_particle_j > 0)) throw InputError("settle.ke_per_particle must be > 0 J");
  if (!(max_time_s > 0)) throw InputError("settle.max_time_s must be > 0 s");
}

double SlabPackingFraction(const Particles& p, double z_lo, double z_hi, double area_m2) {
  if (!(z_hi > z_lo) || !(area_m2 > 0)) return 0.0;
  // Volume of a sphere (centre c, radius r) below height h: the cap formula.
  auto below = [](double c, double r, double h) {
    const double t = std::clamp(h - (c - r), 0.0, 2 * r);
    return std::numbers::pi * t * t * (3 * r - t) / 3.0;
  };
  double v = 0.0;
  for (std::size_t i = 0; i < p.size(); ++i) {
    v += below(p.x[i].z(), p.r[i], z_hi) - below(p.x[i].z(), p.r[i], z_lo);
  }
  return v / (area_m2 * (z_hi - z_lo));
}

SceneOptions FlatBedScene(std::int64_t particles) {
  SceneOptions s;
  s.kind = SceneKind::kSettle;
  s.particles = particles;
  s.width_x_m = 1e-3;
  s.width_y_m = 1e-3 * std::max(0.3, static_cast<double>(particles) / 5000.0);
  return s;
}

Engine AgitatedBox(int per_side, double speed_m_s, const DemOptions& o, std::uint64_t seed,
                   bool floor) {
  const double spacing = 60e-6;
  Box box;
  box.hi = Vec3::Constant(per_side * spacing);
  box.periodic = {true, true, !floor};
  const auto n = static_cast<std::size_t>(per_side) * per_side * per_side;
  const std::vector<double> r = DrawRadii({}, n, seed);
  Particles p;
  std::size_t k = 0;
  for (int z = 0; z < per_side; ++z) {
    for (int y = 0; y < per_side; ++y) {
      for (int x = 0; x < per_side; ++x, ++k) {
        const Vec3 v(CounterUniform(seed, 2, 3 * k) - 0.5, CounterUniform(seed, 2, 3 * k + 1) - 0.5,
                     CounterUniform(seed, 2, 3 * k + 2) - 0.5);
        p.Add(Vec3((x + 0.5) * spacing, (y + 0.5) * spacing, (z + 0.5) * spacing),
              2 * speed_m_s * v, r[k], o.density_kg_m3);
      }
    }
  }
  std::vector<Plane> walls;
  if (floor) walls.push_back({Vec3(0, 0, 1), 0.0, Vec3::Zero()});
  return Engine(o, box, walls, std::move(p));
}

BedPacking MeasureBed(const Particles& p, double area_m2, double median_radius_m) {
  BedPacking bed;
  if (p.size() == 0) return bed;
  std::vector<double> tops;
  tops.reserve(p.size());
  for (std::size_t i = 0; i < p.size(); ++i) tops.push_back(p.x[i].z() + p.r[i]);
  const auto k = static_cast<std::size_t>(0.95 * static_cast<double>(tops.size() - 1));
  std::nth_element(tops.begin(), tops.begin() + static_cast<std::ptrdiff_t>(k), tops.end());
  bed.height_m = tops[k];
  const double margin = 4 * median_radius_m;
  bed.packing_fraction = SlabPackingFraction(p, margin, bed.height_m - margin, area_m2);
  return bed;
}

Engine BuildScene(const SceneOptions& s, const DemOptions& o) {
  s.Check();
  if (s.kind == SceneKind::kSpread)
    throw InputError("the spread scene is built by dem::PrepareBed (dem/spread.h)");
  Particles p;
  Box box;
  std::vector<Plane> walls;
  if (s.kind == SceneKind::kCollision) {
    const double r = s.sizes.median_m;
    const double a = s.impact_angle_deg * std::numbers::pi / 180.0;
    box.hi = Vec3::Constant(20 * r);
    const Vec3 c = 0.5 * box.hi;
    // Particle 1 offset sideways so that the centre line meets the velocity at the angle.
    const double b = 2 * r * std::sin(a);  // impact parameter
    p.Add(c - Vec3(r + 0.01 * r, 0, 0) * std::cos(a) - Vec3(0, 0.5 * b, 0),
          Vec3(0.5 * s.speed_m_s, 0, 0), r, o.density_kg_m3);
    p.Add(c + Vec3(r + 0.01 * r, 0, 0) * std::cos(a) + Vec3(0, 0.5 * b, 0),
          Vec3(-0.5 * s.speed_m_s, 0, 0), r, o.density_kg_m3);
  } else if (s.kind == SceneKind::kPullOff) {
    const double r = s.sizes.median_m;
    box.hi = Vec3::Constant(20 * r);
    walls.push_back({Vec3(0, 0, 1), 0.0, Vec3::Zero()});
    const double f_po = contact::PullOffForce(o.surface_energy_j_m2, r);
    p.Add(Vec3(10 * r, 10 * r, r - f_po / o.stiffness_n_m), Vec3::Zero(), r, o.density_kg_m3);
  } else {
    // Settle: a jittered lattice above the plate, spacing beyond the largest diameter, so that
    // no two particles overlap; the box is periodic in x and y.
    const std::vector<double> radii =
        DrawRadii(s.sizes, static_cast<std::size_t>(s.particles), s.seed);
    const double r_max = *std::max_element(radii.begin(), radii.end());
    const double spacing = 2.2 * r_max;
    const int nx = std::max(1, static_cast<int>(std::floor(s.width_x_m / spacing)));
    const int ny = std::max(1, static_cast<int>(std::floor(s.width_y_m / spacing)));
    const double sx = s.width_x_m / nx, sy = s.width_y_m / ny;
    const std::int64_t layers = (s.particles + nx * ny - 1) / (nx * ny);
    box.lo = Vec3(0, 0, 0);
    box.hi = Vec3(s.width_x_m, s.width_y_m, (layers + 2) * spacing + r_max);
    box.periodic = {true, true, false};
    walls.push_back({Vec3(0, 0, 1), 0.0, Vec3::Zero()});
    for (std::int64_t k = 0; k < s.particles; ++k) {
      const std::int64_t layer = k / (nx * ny), in = k % (nx * ny);
      const double jitter = 0.5 * (spacing - 2 * r_max);
      const auto u = [&](int c) {
        return 2 * CounterUniform(s.seed, 3, 3 * static_cast<std::uint64_t>(k) + c) - 1;
      };
      const Vec3 x((in % nx + 0.5) * sx + jitter * u(0), (in / nx + 0.5) * sy + jitter * u(1),
                   (layer + 0.5) * spacing + r_max + jitter * u(2));
      p.Add(x, Vec3::Zero(), radii[static_cast<std::size_t>(k)], o.density_kg_m3);
    }
  }
  return Engine(o, box, walls, std::move(p));
}

SceneReport RunScene(const SceneOptions& s, Engine& e,
                     const std::function<void(double)>& progress) {
  SceneReport rep;
  const auto t0 = std::chrono::steady_clock::now();
  const double dt = e.time_step().dt_s;
  const std::int64_t start = e.step();
  if (s.kind == SceneKind::kCollision) {
    const double v0 = (e.particles().v[1] - e.particles().v[0]).norm();
    const Vec3 n0 = (e.particles().x[1] - e.particles().x[0]).normalized();
    // The undamped spring's largest compression, v·√(m_eff/k_N), bounds the overlap: past the
    // smaller radius the pair would pass through each other and "rebound" on the far side.
    {
      const auto& q = e.particles();
      const double m_eff = q.m[0] * q.m[1] / (q.m[0] + q.m[1]);
      const double k = e.options().stiffness_n_m;
      const double delta = v0 * std::sqrt(m_eff / k), r_min = std::min(q.r[0], q.r[1]);
      if (delta > r_min) {
        char buf[320];
        std::snprintf(buf, sizeof buf,
                      "collision: at %.3g m/s the contact would compress by up to %.3g µm "
                      "(v·√(m_eff/k_N)), more than the radius %.3g µm: raise dem.stiffness_n_m "
                      "above %.3g N/m or lower scene.speed_mm_s below %.3g",
                      v0, 1e6 * delta, 1e6 * r_min, k * (delta / r_min) * (delta / r_min),
                      1e3 * r_min / std::sqrt(m_eff / k));
        throw InputError(buf);
      }
    }
    // Run until the pair has separated again.
    for (int chunk = 0; chunk < 100000; ++chunk) {
      e.Run(50);
      const Vec3 d = e.particles().x[1] - e.particles().x[0];
      const double gap = d.norm() - e.particles().r[0] - e.particles().r[1];
      const double vn = (e.particles().v[1] - e.particles().v[0]).dot(d.normalized());
      if (e.step() > start + 100 && gap > 0.005 * e.particles().r[0] && vn > 0) break;
    }
    const Vec3 d = (e.particles().x[1] - e.particles().x[0]).normalized();
    rep.restitution = (e.particles().v[1] - e.particles().v[0]).dot(d) / (v0 * std::abs(n0.x()));
  } else if (s.kind == SceneKind::kPullOff) {
    const auto& q0 = e.particles();
    const double r = q0.r[0], m = q0.m[0];
    const double gamma = e.options().surface_energy_j_m2;
    if (!(gamma > 0)) throw InputError("the pulloff scene needs dem.surface_energy > 0");
    const double f_po = contact::PullOffForce(gamma, r);
    const double g0 = contact::AdhesionJoinGap(e.options().hamaker_j, gamma);
    const double rate =
        s.pull_rate_n_s > 0 ? s.pull_rate_n_s : std::sqrt(std::pow(1e-3 * f_po, 3) / (6 * m * g0));
    for (std::int64_t k = 1; k < 100'000'000; ++k) {
      const double f = rate * k * dt;
      e.mutable_particles().f_ext[0] = Vec3(0, 0, f);
      e.Run(1);
      if (e.particles().x[0].z() - r > g0) {
        rep.pull_off_ratio = f / f_po;
        break;
      }
      if (progress && k % 100000 == 0) progress(std::min(1.0, f / (1.2 * f_po)));
    }
  } else {
    const std::int64_t max_steps =
        s.max_steps > 0 ? s.max_steps : static_cast<std::int64_t>(s.max_time_s / dt);
    rep.converged = false;
    // Not at rest before the particles have had the time to fall the box's height: with stiff
    // contacts (a small step) the first thousands of steps hardly move them.
    const double g = e.options().gravity.norm(), h = e.box().hi.z() - e.box().lo.z();
    const std::int64_t min_steps =
        g > 0 ? std::max<std::int64_t>(2000, std::llround(std::sqrt(2 * h / g) / dt)) : 2000;
    while (e.step() - start < max_steps) {
      e.Run(std::min<std::int64_t>(500, max_steps - (e.step() - start)));
      const Diagnostics d = e.Diagnose();
      RefuseOverlapBeyondRadius(d, "settle");
      rep.max_overlap_ratio_seen = std::max(rep.max_overlap_ratio_seen, d.max_overlap_ratio);
      if (progress)
        progress(static_cast<double>(e.step() - start) / static_cast<double>(max_steps));
      if (d.kinetic_j / static_cast<double>(e.particles().size()) < s.ke_per_particle_j &&
          e.step() - start > min_steps) {
        rep.converged = true;
        break;
      }
    }
    const BedPacking bed = MeasureBed(e.particles(), s.width_x_m * s.width_y_m, s.sizes.median_m);
    rep.bed_height_m = bed.height_m;
    rep.packing_fraction = bed.packing_fraction;
  }
  rep.steps = e.step() - start;
  rep.simulated_s = static_cast<double>(rep.steps) * dt;
  rep.wall_s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  rep.particle_steps_per_s =
      rep.wall_s > 0
          ? static_cast<double>(rep.steps) * static_cast<double>(e.particles().size()) / rep.wall_s
          : 0;
  rep.last = e.Diagnose();
  return rep;
}

}  // namespace spreadlab::dem
