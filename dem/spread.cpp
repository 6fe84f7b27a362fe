#include "dem/spread.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <limits>
#include <numbers>
#include <unordered_map>

#include "layer/error.h"

namespace spreadlab::dem {

namespace {

constexpr std::size_t kWallPlate = 0, kWallBack = 1, kWallGate = 2;

double Seconds(std::chrono::steady_clock::time_point t0) {
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
}

// Translational: a sphere spinning about its contact normal is never slowed (dem/engine.h).
// Also refuses a state with an overlap beyond a radius (dem/engine.h).
double MeanKinetic(const Engine& e) {
  if (e.particles().size() == 0) return 0.0;
  const Diagnostics d = e.Diagnose();
  RefuseOverlapBeyondRadius(d, "spread");
  return d.translational_j / static_cast<double>(e.particles().size());
}

}  // namespace

void SpreadOptions::Check() const {
  sizes.Check();
  tool.Check();
  auto need = [](bool ok, const std::string& message) {
    if (!ok) throw InputError(message);
  };
  need(particles >= 1 && particles <= 10'000'000, "scene.particles must be in 1..1e7");
  need(width_y_m > 0 && width_y_m <= 0.1, "scene.width_y_um must be in (0, 1e5] µm");
  need(supply_length_m > 2 * sizes.max_m && supply_length_m <= 0.5,
       "scene.supply_length_um must exceed the largest particle diameter (and be ≤ 5e5 µm)");
  need(build_length_m > 0 && build_length_m <= 1, "scene.build_length_um must be in (0, 1e6] µm");
  need(runout_m >= 0 && runout_m <= 0.1, "scene.runout_um must be in [0, 1e5] µm");
  need(margin_m >= 0 && 2 * margin_m < build_length_m,
       "scene.margin_um must be ≥ 0 and leave part of the build area (2 × margin < build length)");
  need(pixel_m > 0 && pixel_m <= width_y_m && pixel_m <= build_length_m - 2 * margin_m,
       "scene.pixel_um must be > 0 and fit the build area less its margins and the width");
  need(pile_ke_per_particle_j > 0, "settle.ke_per_particle_j must be > 0 J");
  need(pile_max_time_s > 0, "settle.max_time_s must be > 0 s");
  need(pile_max_steps >= 0, "settle.max_steps must be >= 0");
  need(pile_surface_energy_j_m2 >= 0 && pile_surface_energy_j_m2 < 1,
       "settle.surface_energy must be in [0, 1000) mJ/m²");
  need(pile_rolling_friction < 0 || pile_rolling_friction < 10,
       "settle.rolling_friction must be < 10 (< 0: dem.rolling_friction)");
  need(final_ke_per_particle_j > 0, "scene.final_ke_per_particle_j must be > 0 J");
  need(final_max_time_s > 0, "scene.final_max_time_s must be > 0 s");
  need(force_interval_s > 0 && force_interval_s < 1, "scene.force_interval_s must be in (0, 1) s");
  need(freeze_behind_m >= 0 && freeze_behind_m <= 1,
       "scene.freeze_behind_um must be in [0, 1e6] µm");
  need(freeze_ahead_m >= 0 && freeze_ahead_m <= 1, "scene.freeze_ahead_um must be in [0, 1e6] µm");
  need(freeze_rest_speed_m_s > 0 && freeze_rest_speed_m_s < 1,
       "scene.freeze_rest_speed_mm_s must be in (0, 1000) mm/s");
  need(freeze_rest_s >= 0 && freeze_rest_s < 1, "scene.freeze_rest_s must be in [0, 1) s");
}

Engine BuildPile(const SpreadOptions& s, const DemOptions& o) {
  s.Check();
  const auto n = static_cast<std::size_t>(s.particles);
  const std::vector<double> radii = DrawRadii(s.sizes, n, s.seed);
  std::vector<std::size_t> order(n);
  for (std::size_t k = 0; k < n; ++k) order[k] = k;
  std::stable_sort(order.begin(), order.end(),
                   [&](std::size_t a, std::size_t b) { return radii[a] > radii[b]; });
  const double r_max = radii[order[0]];
  double volume = 0;
  for (double r : radii) volume += 4.0 / 3.0 * std::numbers::pi * r * r * r;
  const double ls = s.supply_length_m, w = s.width_y_m;
  // Random sequential insertion at about 30 % solid: a loose pile that settles in a few
  // centimetres of fall. The region grows upwards when a particle finds no room.
  double height = volume / (0.3 * ls * w) + 2 * r_max;
  const double cell = 2 * r_max;
  const int ncy = std::max(1, static_cast<int>(std::floor(w / cell)));
  const double cell_y = w / ncy;
  auto key = [&](int ix, int iy, int iz) {
    return (static_cast<std::uint64_t>(ix) << 42) | (static_cast<std::uint64_t>(iy) << 21) |
           static_cast<std::uint64_t>(iz);
  };
  std::unordered_map<std::uint64_t, std::vector<std::size_t>> grid;
  Particles p;
  constexpr std::uint64_t kAttempts = 1u << 20;
  for (std::size_t q = 0; q < n; ++q) {
    const std::size_t k = order[q];
    const double r = radii[k];
    for (std::uint64_t a = 0;; ++a) {
      if (a >= kAttempts) throw InputError("the pile found no room (scene.supply_length_um?)");
      if (a > 0 && a % 200 == 0) height *= 1.1;
      auto u = [&](std::uint64_t c) {
        return CounterUniform(s.seed, 7, (k * kAttempts + a) * 3 + c);
      };
      const Vec3 x(r + u(0) * (ls - 2 * r), u(1) * w, r + u(2) * std::max(0.0, height - 2 * r));
      const int ix = static_cast<int>(x.x() / cell), iy = static_cast<int>(x.y() / cell_y) % ncy,
                iz = static_cast<int>(x.z() / cell);
      bool free = true;
      for (int dz = -1; dz <= 1 && free; ++dz) {
        for (int dy = -1; dy <= 1 && free; ++dy) {
          for (int dx = -1; dx <= 1 && free; ++dx) {
            if (ix + dx < 0 || iz + dz < 0) continue;
            const auto it = grid.find(key(ix + dx, (iy + dy + ncy) % ncy, iz + dz));
            if (it == grid.end()) continue;
            for (std::size_t j : it->second) {
              Vec3 d = p.x[j] - x;
              if (d.y() > 0.5 * w) d.y() -= w;
              if (d.y() < -0.5 * w) d.y() += w;
              const double lim = r + p.r[j];
              if (d.squaredNorm() < lim * lim) {
                free = false;
                break;
              }
            }
          }
        }
      }
      if (!free) continue;
      grid[key(ix, iy, iz)].push_back(p.size());
      p.Add(x, Vec3::Zero(), r, o.density_kg_m3);
      break;
    }
  }
  Box box;
  box.lo = Vec3(-0.5e-3, 0, 0);
  box.hi = Vec3(s.sink_m() + 1e-3, w, height + 4 * r_max);
  box.periodic = {false, true, false};
  std::vector<Plane> walls(3);
  walls[kWallPlate] = {Vec3(0, 0, 1), 0.0, Vec3::Zero()};
  walls[kWallBack] = {Vec3(1, 0, 0), 0.0, Vec3::Zero()};
  walls[kWallGate] = {Vec3(-1, 0, 0), -ls, Vec3::Zero()};
  return Engine(o, box, walls, std::move(p));
}

PileReport SettlePile(const SpreadOptions& s, Engine& e,
                      const std::function<void(double)>& progress) {
  PileReport rep;
  const auto t0 = std::chrono::steady_clock::now();
  const std::int64_t start = e.step();
  const std::int64_t max_steps =
      s.pile_max_steps > 0 ? s.pile_max_steps
                           : static_cast<std::int64_t>(s.pile_max_time_s / e.time_step().dt_s);
  while (e.step() - start < max_steps) {
    e.Run(std::min<std::int64_t>(500, max_steps - (e.step() - start)));
    if (progress) progress(static_cast<double>(e.step() - start) / static_cast<double>(max_steps));
    if (MeanKinetic(e) < s.pile_ke_per_particle_j && e.step() - start > 2000) {
      rep.converged = true;
      break;
    }
  }
  rep.steps = e.step() - start;
  rep.simulated_s = static_cast<double>(rep.steps) * e.time_step().dt_s;
  rep.wall_s = Seconds(t0);
  for (std::size_t i = 0; i < e.particles().size(); ++i)
    rep.height_m = std::max(rep.height_m, e.particles().x[i].z() + e.particles().r[i]);
  return rep;
}

Engine PrepareBed(const SpreadOptions& s, const DemOptions& o, const std::filesystem::path& bed,
                  PileReport* report, const std::function<void(double)>& progress) {
  PileReport rep;
  if (std::filesystem::exists(bed)) {
    rep.reused = true;
  } else {
    DemOptions pile = o;
    pile.surface_energy_j_m2 = s.pile_surface_energy_j_m2;
    if (s.pile_rolling_friction >= 0) pile.rolling_friction = s.pile_rolling_friction;
    Engine e = BuildPile(s, pile);
    rep = SettlePile(s, e, progress);
    if (!bed.parent_path().empty()) std::filesystem::create_directories(bed.parent_path());
    e.WriteRestart(bed.string());
  }
  Engine e = Engine::ReadRestart(bed.string(), o);
  if (e.walls().size() != 3) {
    throw InputError("bed '" + bed.string() +
                     "' is not a spreading pile (it has no gate); remove it to have it rebuilt");
  }
  if (rep.reused) {
    for (std::size_t i = 0; i < e.particles().size(); ++i)
      rep.height_m = std::max(rep.height_m, e.particles().x[i].z() + e.particles().r[i]);
  }
  if (report) *report = rep;
  return e;
}

ProjectionGrid LayerGrid(const SpreadOptions& s) {
  ProjectionGrid g;
  g.pixel_m = s.pixel_m;
  g.x0_m = s.build_start_m() + s.margin_m;
  g.y0_m = 0.0;
  g.nx = static_cast<int>(std::floor((s.build_length_m - 2 * s.margin_m) / s.pixel_m + 1e-9));
  g.ny = static_cast<int>(std::floor(s.width_y_m / s.pixel_m + 1e-9));
  g.period_y_m = s.width_y_m;
  return g;
}

double ToolStart(const SpreadOptions& s, const Particles& p) {
  double r_max = 0, top = 0;
  for (std::size_t i = 0; i < p.size(); ++i) {
    r_max = std::max(r_max, p.r[i]);
    top = std::max(top, p.x[i].z() + p.r[i]);
  }
  return -ToolProfile(s.tool).FrontExtent(top) - 0.25 * r_max;
}

SpreadReport RunSpread(const SpreadOptions& s, Engine& e,
                       const std::function<void(double)>& progress) {
  s.Check();
  SpreadReport rep;
  const auto t0 = std::chrono::steady_clock::now();
  const double dt = e.time_step().dt_s;
  const std::int64_t start = e.step();
  const auto particles_at_start = static_cast<double>(e.particles().size());
  double r_max = 0;
  for (double r : e.particles().r) r_max = std::max(r_max, r);
  e.RemoveWall(kWallGate);
  const ToolProfile profile(s.tool);
  const double x_start = ToolStart(s, e.particles());
  Tool tool(s.tool, x_start, s.width_y_m, 0.0);
  tool.x_stop_m = s.sink_m() + 2 * r_max;
  e.SetTool(std::move(tool));
  e.SetSink(s.sink_m());
  // Half a domain height above its top: a particle thrown that high by a fast tool is removed
  // (and counted) before it reaches the engine's limit of lost particles, one height above.
  e.SetCeiling(e.box().hi.z() + 0.5 * (e.box().hi.z() - e.box().lo.z()));
  bool back_wall = true;
  const auto chunk = std::max<std::int64_t>(1, std::llround(s.force_interval_s / dt));
  // Freezing: rest counted in checks, per particle id (indices change with reordering).
  constexpr std::uint8_t kBehind = 1, kAhead = 2;
  std::int64_t max_id = 0;
  for (std::int64_t id : e.particles().id) max_id = std::max(max_id, id);
  std::vector<int> rest(static_cast<std::size_t>(max_id) + 1, 0);
  const int rest_checks = static_cast<int>(std::ceil(s.freeze_rest_s / (chunk * dt)));
  const double back = profile.BackExtent(s.tool.gap_m + 2 * r_max);
  auto freeze_pass = [&](bool tool_gone) {
    if (!s.freeze) return;
    const Particles& p = e.particles();
    const double vr = s.freeze_rest_speed_m_s, vr2 = vr * vr;
    const double tool_x = e.tool()->x_m;
    // The pile's front: the leading edge of the active particles in contact with others, moving
    // or not (a cohesive pile is pushed as a block, its front feeling the tool at once); only
    // loose particles beyond it freeze ahead.
    const std::vector<std::uint32_t> touch = e.TouchCounts();
    double front = tool_x;
    for (std::size_t i = 0; i < p.size(); ++i) {
      if (!e.frozen(i) && (touch[i] > 0 || p.v[i].squaredNorm() >= vr2))
        front = std::max(front, p.x[i].x());
    }
    const double behind =
        tool_gone ? std::numeric_limits<double>::infinity() : tool_x - back - s.freeze_behind_m;
    const double ahead =
        tool_gone ? std::numeric_limits<double>::infinity() : front + s.freeze_ahead_m;
    for (std::size_t i = 0; i < p.size(); ++i) {
      int& r = rest[static_cast<std::size_t>(p.id[i])];
      const std::uint8_t f = e.frozen(i);
      if (f == kAhead && p.x[i].x() < ahead) {
        e.SetFrozen(i, 0);
        r = 0;
        ++rep.unfrozen;
        continue;
      }
      if (f) continue;
      const bool still = p.v[i].squaredNorm() < vr2 && p.w[i].squaredNorm() * p.r[i] * p.r[i] < vr2;
      r = still ? r + 1 : 0;
      if (r < rest_checks) continue;
      if (p.x[i].x() < behind) {
        e.SetFrozen(i, kBehind);
      } else if (p.x[i].x() > ahead) {
        e.SetFrozen(i, kAhead);
      }
    }
  };
  const double path = e.tool()->x_stop_m - x_start;
  std::int64_t particle_steps = 0;
  double sum_fx = 0, sum_fz = 0;
  int n_build = 0;
  while (e.tool()->active) {
    particle_steps += chunk * static_cast<std::int64_t>(e.particles().size() - e.frozen_count());
    e.Run(chunk);
    Tool& t = *e.mutable_tool();
    ForceSample f;
    f.time_s = e.time_s();
    f.tool_x_m = t.x_m;
    const Vec3 mean = t.force_sum / static_cast<double>(std::max(1LL, t.force_steps));
    f.force_x_n = mean.x();
    f.force_z_n = mean.z();
    f.max_deflection_m = t.max_deflection_m;
    t.force_sum.setZero();
    t.force_steps = 0;
    rep.force.push_back(f);
    if (t.x_m >= s.build_start_m() && t.x_m <= s.build_end_m()) {
      sum_fx += f.force_x_n;
      sum_fz += f.force_z_n;
      ++n_build;
    }
    if (back_wall && t.x_m >= 0) {
      e.RemoveWall(kWallBack);
      back_wall = false;
    }
    freeze_pass(false);
    if (progress) progress(0.95 * std::clamp((t.x_m - x_start) / path, 0.0, 1.0));
  }
  rep.max_deflection_m = e.tool()->max_deflection_m;
  if (n_build > 0) {
    rep.mean_force_x_n = sum_fx / n_build;
    rep.mean_force_z_n = sum_fz / n_build;
  }
  const std::int64_t settle_start = e.step();
  const auto max_settle = static_cast<std::int64_t>(s.final_max_time_s / dt);
  while (e.step() - settle_start < max_settle) {
    const std::int64_t k = std::min<std::int64_t>(500, max_settle - (e.step() - settle_start));
    particle_steps += k * static_cast<std::int64_t>(e.particles().size() - e.frozen_count());
    e.Run(k);
    freeze_pass(true);
    if (e.step() - settle_start >= 1000 && MeanKinetic(e) < s.final_ke_per_particle_j) {
      rep.settled = true;
      break;
    }
  }
  if (progress) progress(1.0);
  rep.steps = e.step() - start;
  rep.settle_steps = e.step() - settle_start;
  rep.simulated_s = static_cast<double>(rep.steps) * dt;
  rep.wall_s = Seconds(t0);
  rep.particle_steps_per_s = rep.wall_s > 0 ? static_cast<double>(particle_steps) / rep.wall_s : 0;
  rep.removed = e.removed();
  rep.ejected = e.ejected();
  rep.frozen_at_end = static_cast<std::int64_t>(e.frozen_count());
  const Particles& p = e.particles();
  for (std::size_t i = 0; i < p.size(); ++i) {
    if (p.x[i].x() < s.build_start_m() || p.x[i].x() >= s.build_end_m()) continue;
    Particles& l = rep.layer;
    l.x.push_back(p.x[i]);
    l.v.push_back(p.v[i]);
    l.w.push_back(p.w[i]);
    l.f.push_back(p.f[i]);
    l.t.push_back(p.t[i]);
    l.f_ext.push_back(p.f_ext[i]);
    l.r.push_back(p.r[i]);
    l.m.push_back(p.m[i]);
    l.inv_m.push_back(p.inv_m[i]);
    l.inv_i.push_back(p.inv_i[i]);
    l.id.push_back(p.id[i]);
  }
  rep.deposited = static_cast<std::int64_t>(rep.layer.size());
  rep.map = ProjectToDepthMap(p, LayerGrid(s));
  rep.map.nominal_um = 1e6 * s.tool.gap_m;
  rep.map.material = s.material;
  rep.map.tool = ToString(s.tool.shape);
  rep.map.speed_mm_s = 1e3 * s.tool.speed_m_s;
  // The supply check (spread.h).
  std::vector<double> radii = p.r;
  if (!radii.empty()) {
    const auto mid = radii.begin() + static_cast<std::ptrdiff_t>(radii.size() / 2);
    std::nth_element(radii.begin(), mid, radii.end());
    rep.trend =
        layer::ComputeDepthTrend(rep.map, 1e6 * SpreadReport::kTrendBlockDiameters * 2 * *mid);
  }
  rep.heap_particles = rep.removed - rep.ejected;
  for (std::size_t i = 0; i < p.size(); ++i) rep.heap_particles += p.x[i].x() >= s.build_end_m();
  const bool heap_left =
      static_cast<double>(rep.heap_particles) >= SpreadReport::kHeapFraction * particles_at_start;
  const bool thins_out = rep.trend.slope_um_per_mm < 0 &&
                         -rep.trend.slope_um_per_mm > 2 * rep.trend.slope_se_um_per_mm;
  rep.starved = !heap_left && (thins_out || rep.deposited == 0);
  return rep;
}

}  // namespace spreadlab::dem
