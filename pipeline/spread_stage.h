#pragma once
// One spreading case as a stage: the bed (stored beside the database, keyed by BedKeyJson),
// the spread, and its files in the case's folder — layer.h5 (the depth map, source simulated),
// spread.h5 (the tool force over time, the deposited particles) and, if asked, the final
// snapshot — then, separately, its record: the files, the layer with its statistics and the
// dem_runs row, queued on the run's final transaction. The two halves are apart so that an MPI
// rank can compute a case and rank 0 alone record it (the outcome travels as JSON).

#include <filesystem>
#include <functional>
#include <limits>
#include <string>

#include <nlohmann/json.hpp>

#include "pipeline/run_record.h"
#include "pipeline/scene_config.h"
#include "pipeline/stats_stage.h"

namespace spreadlab::pipeline {

struct SpreadCaseOutcome {
  std::filesystem::path dir, layer_path, spread_path, snapshot_path, bed_path;
  std::string bed_sha256;
  bool bed_reused = false;
  double bed_wall_s = 0;
  std::int64_t particles = 0, steps = 0, deposited = 0, removed = 0, frozen_at_end = 0,
               unfrozen = 0;
  std::int64_t ejected = 0;  // of the removed, thrown out of the domain's top
  double dt_s = 0, t0_s = 0, simulated_s = 0, wall_s = 0, particle_steps_per_s = 0;
  double mean_force_x_n = 0, mean_force_z_n = 0, max_deflection_m = 0;
  bool settled = false;
  // The supply check (dem/spread.h): the depth's slope along x and its SE (µm/mm; NaN: too
  // few blocks), the mean depth of the first and last third (µm), the heap left, the verdict.
  double depth_slope_um_per_mm = std::numeric_limits<double>::quiet_NaN();
  double depth_slope_se_um_per_mm = std::numeric_limits<double>::quiet_NaN();
  double first_third_um = std::numeric_limits<double>::quiet_NaN();
  double last_third_um = std::numeric_limits<double>::quiet_NaN();
  std::int64_t heap_particles = 0;
  bool starved = false;

  nlohmann::json ToJson() const;
  static SpreadCaseOutcome FromJson(const nlohmann::json& j);
};

// What any DEM run gave, for its dem_runs row.
struct DemRunNumbers {
  std::int64_t particles = 0, steps = 0;
  double dt_s = 0, t0_s = 0;           // time step and t₀ = √(m_min / k_N), s
  double simulated_s = 0, wall_s = 0;  // simulated and wall time, s
  double particle_steps_per_s = 0;
};

// The dem_runs row of a run of scene `config` with the fields every kind of scene has: the
// scene's kind, seed (the spread's own for a spread), γ in mJ/m² and density, and `numbers`.
// The caller adds its kind's fields and the run id.
db::DemRunRow MakeDemRunRow(const SceneConfig& config, const DemRunNumbers& numbers);

// Runs the case of `config` (kind spread) into `dir`; the bed comes from (or goes to)
// `bed_dir`. `progress(stage, fraction)` is called now and then.
SpreadCaseOutcome ComputeSpreadCase(const SceneConfig& config, const std::filesystem::path& dir,
                                    const std::filesystem::path& bed_dir, bool snapshot,
                                    const std::function<void(const char*, double)>& progress = {});

// Queues the case's inputs and outputs, its layer and statistics and its dem_runs row on
// `record` (the run's final transaction). Reads the depth map back from layer.h5 (the file an
// MPI rank wrote) and returns it with its statistics.
RecordedLayer QueueSpreadCaseRecord(RunRecorder& record, const SceneConfig& config,
                                    const SpreadCaseOutcome& outcome);

// The human-readable summary of a case and its recorded layer.
std::string SpreadCaseSummary(const SceneConfig& config, const SpreadCaseOutcome& outcome,
                              const RecordedLayer& recorded);

}  // namespace spreadlab::pipeline
