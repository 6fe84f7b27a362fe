#pragma once
// The spreading scene (DESIGN.md, Apparatus and DEM): along x, a supply region [0, L_s] holding
// the pile, the build area [L_s, L_s + L_b] and a run-out beyond it whose end is the sink
// (particles past it are removed and counted); one plate z = 0 under all of it; periodic across
// y (width W). Along x the box is not periodic.
//
//  1. The pile: the scene's whole particle count inserted at random without overlap (seeded,
//     one particle after another, largest first) into the supply region, then settled under
//     gravity between the plate, a back wall x = 0 and a gate x = L_s at the pile's surface
//     energy (settle.surface_energy, default 0), until the mean translational kinetic energy per
//     particle is below a threshold (spin about a contact normal meets no resistance in this
//     contact law and is left out). This bed is what a sweep reuses (its key leaves out γ).
//  2. Spreading at the case's γ: the gate is opened, the tool set behind the pile (its front
//     clear of the pile's top), traversing at its speed; the back wall goes once the tool's
//     lowest point has passed it. The tool carries on past the build area until its lowest
//     point is beyond the sink, then it is withdrawn.
//  3. The layer settles until the mean translational kinetic energy per particle is below a
//     threshold.
//  4. The particles whose centre lies over the build area are the deposited layer; the grid
//     over the build area less a margin at each end gives its depth map (dem/projection.h).

#include <cstdint>
#include <filesystem>
#include <functional>
#include <vector>

#include "dem/engine.h"
#include "dem/projection.h"
#include "dem/size_distribution.h"
#include "dem/tool.h"
#include "layer/depth_map.h"
#include "layer/trend.h"

namespace spreadlab::dem {

struct SpreadOptions {
  std::int64_t particles = 21000;
  double width_y_m = 1e-3;
  double supply_length_m = 1.5e-3;
  double build_length_m = 7e-3;
  double runout_m = 0.5e-3;  // plate past the build area; the sink at its end
  double margin_m = 0.5e-3;  // left out of the depth map at each end of the build area
  double pixel_m = 74.8e-6;  // the X-ray pixel at the layer (74.8 µm pitch, magnification 1)
  std::uint64_t seed = 1;
  SizeDistribution sizes;
  ToolOptions tool;
  std::string material = "ti64";
  // The pile.
  double pile_ke_per_particle_j = 1e-18;  // 1e-16 is reached while the pile still compacts
  double pile_max_time_s = 0.5;
  std::int64_t pile_max_steps = 0;  // 0: from pile_max_time_s
  double pile_surface_energy_j_m2 = 0.0;
  // The pile's μ_R; < 0: the run's own. A fixed value lets runs that differ in μ_R share one
  // bed (its key then leaves dem.rolling_friction out), as runs that differ in γ do.
  double pile_rolling_friction = -1.0;
  // After the tool has passed.
  double final_ke_per_particle_j = 1e-16;
  double final_max_time_s = 0.1;
  double force_interval_s = 1e-4;  // the tool force is averaged and recorded at this interval
  // Freezing, checked at every recording interval: a particle at rest (speed and r·|ω| below
  // the rest speed for the rest time) is frozen if it lies more than freeze_behind behind the
  // tool's rear (at the layer's height) — for good — or more than freeze_ahead ahead of the
  // pile's front (the foremost active particle that moves or touches another), until that
  // front comes within freeze_ahead of it: a pile at rest ahead of the tool is pushed as a
  // block and is never frozen, only loose particles beyond it. Once the tool is withdrawn every
  // particle at rest is frozen. Off: every particle moves to the end. Behind the tool 1.5 mm:
  // a cohesive layer stays tied to the heap by its contacts, and at 0.5 mm (γ = 0.32 mJ/m²,
  // quick scene) freezing doubled the mass deposited on some seeds (bench_spread).
  bool freeze = true;
  double freeze_behind_m = 1.5e-3;
  double freeze_ahead_m = 0.5e-3;
  double freeze_rest_speed_m_s = 2e-3;
  double freeze_rest_s = 0.5e-3;

  double build_start_m() const { return supply_length_m; }
  double build_end_m() const { return supply_length_m + build_length_m; }
  double sink_m() const { return build_end_m() + runout_m; }
  void Check() const;  // throws InputError naming the bad field
};

// The pile inserted and its engine (walls: plate, back wall, gate), not yet settled.
Engine BuildPile(const SpreadOptions& scene, const DemOptions& dem);

struct PileReport {
  std::int64_t steps = 0;
  double simulated_s = 0, wall_s = 0;
  bool converged = false;
  double height_m = 0;  // of the highest particle top
  bool reused = false;  // read from a stored bed
};

// Settles the pile until the kinetic energy threshold (or the time limit).
PileReport SettlePile(const SpreadOptions& scene, Engine& engine,
                      const std::function<void(double)>& progress = {});

// The settled pile at the case's options: read from `bed_path` if it exists, otherwise built,
// settled at the pile's surface energy and stored there first (atomically). Either way the
// engine is read back from the file, so a stored and a fresh bed give the same bits.
Engine PrepareBed(const SpreadOptions& scene, const DemOptions& dem,
                  const std::filesystem::path& bed_path, PileReport* report = nullptr,
                  const std::function<void(double)>& progress = {});

struct ForceSample {
  double time_s = 0, tool_x_m = 0;
  double force_x_n = 0, force_z_n = 0;  // on the tool, averaged over the interval
  double max_deflection_m = 0;          // compliant edge: the largest slice deflection so far
};

struct SpreadReport {
  std::int64_t steps = 0;         // spreading and final settling
  std::int64_t settle_steps = 0;  // of which after the tool was withdrawn
  double simulated_s = 0, wall_s = 0, particle_steps_per_s = 0;
  std::int64_t removed = 0;    // past the sink, or ejected
  std::int64_t ejected = 0;    // of them, thrown out of the domain's top
  std::int64_t deposited = 0;  // centre over the build area at the end
  bool settled = false;        // the final kinetic-energy threshold was reached
  std::vector<ForceSample> force;
  double mean_force_x_n = 0, mean_force_z_n = 0;  // over the build area's traverse
  double max_deflection_m = 0;
  std::int64_t frozen_at_end = 0;  // particles frozen when the run ended
  std::int64_t unfrozen = 0;       // times a particle ahead was released again
  Particles layer;                 // the deposited particles
  layer::DepthMap map;
  // Did the supply last? A starving supply leaves a layer that thins out along the spreading
  // direction and no heap past the build area (DESIGN.md, DEM): the trend of the map's depth
  // along x (layer/trend.h, blocks of lines at least kTrendBlockDiameters median particle
  // diameters wide), the particles pushed past the build area (left in the run-out or removed
  // at the sink, not those thrown out of the top), and the verdict: starved if no heap was
  // left — fewer than kHeapFraction of the particles pushed past the build area (a tool whose
  // pile ran out still pushes a few loose ones ahead) — and the depth falls by more than two
  // standard errors of its slope, or nothing was deposited.
  static constexpr double kTrendBlockDiameters = 4.0;
  static constexpr double kHeapFraction = 0.05;
  layer::DepthTrend trend;
  std::int64_t heap_particles = 0;
  bool starved = false;
};

// Where the tool's frame starts along x: its front clear of the pile's highest particle.
double ToolStart(const SpreadOptions& scene, const Particles& pile);

// Spreads the settled pile (as PrepareBed returns it) and returns the layer and its map.
SpreadReport RunSpread(const SpreadOptions& scene, Engine& engine,
                       const std::function<void(double)>& progress = {});

// The grid of the build area less the margins, periodic across: the X-ray pixel, as many
// whole rows as the width holds.
ProjectionGrid LayerGrid(const SpreadOptions& scene);

}  // namespace spreadlab::dem
