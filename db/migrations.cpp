#include "db/migrations.h"

namespace spreadlab::db {

const std::vector<std::string>& Migrations() {
  static const std::vector<std::string> kMigrations = {
      // 1: the run record — every invocation of a computing command, and its files.
      R"sql(
CREATE TABLE runs (
  id            INTEGER PRIMARY KEY,
  parent_id     INTEGER REFERENCES runs(id),
  command       TEXT NOT NULL,
  status        TEXT NOT NULL CHECK (status IN ('running', 'done', 'failed', 'interrupted')),
  config_json   TEXT NOT NULL,
  config_sha256 TEXT NOT NULL,
  code_version  TEXT NOT NULL,
  seed          INTEGER,
  host          TEXT NOT NULL,
  pid           INTEGER NOT NULL,
  started_at    TEXT NOT NULL,
  ended_at      TEXT,
  wall_s        REAL,
  error         TEXT
);
CREATE INDEX runs_status ON runs(status);
CREATE TABLE run_files (
  run_id    INTEGER NOT NULL REFERENCES runs(id) ON DELETE CASCADE,
  role      TEXT NOT NULL,
  direction TEXT NOT NULL CHECK (direction IN ('in', 'out')),
  path      TEXT NOT NULL,
  bytes     INTEGER NOT NULL,
  sha256    TEXT NOT NULL
);
CREATE INDEX run_files_run ON run_files(run_id);
)sql",
      // 2: layers (depth maps) and their statistics; layer sets. Arrays are rows with units in
      // the column names, so SQL can plot them.
      R"sql(
CREATE TABLE layers (
  id             INTEGER PRIMARY KEY,
  run_id         INTEGER NOT NULL REFERENCES runs(id) ON DELETE CASCADE,
  source         TEXT NOT NULL CHECK (source IN ('measured', 'synthetic', 'simulated')),
  material       TEXT,
  tool           TEXT,
  speed_mm_s     REAL,
  nominal_um     REAL NOT NULL,
  pixel_um       REAL NOT NULL,
  spreading_axis TEXT NOT NULL CHECK (spreading_axis IN ('x', 'y')),
  nx             INTEGER NOT NULL,
  ny             INTEGER NOT NULL,
  path           TEXT NOT NULL,
  sha256         TEXT
);
CREATE INDEX layers_run ON layers(run_id);
CREATE TABLE layer_stats (
  layer_id              INTEGER PRIMARY KEY REFERENCES layers(id) ON DELETE CASCADE,
  mean_um               REAL,
  variance_um2          REAL,
  packing_fraction      REAL,
  coverage              REAL,
  coverage_threshold_um REAL,
  n_valid               INTEGER NOT NULL,
  masked_fraction       REAL NOT NULL,
  filled_fraction       REAL,
  median_sigma_um       REAL
);
CREATE TABLE layer_cdf (
  layer_id INTEGER NOT NULL REFERENCES layers(id) ON DELETE CASCADE,
  depth_um REAL NOT NULL,
  p        REAL,
  PRIMARY KEY (layer_id, depth_um)
);
CREATE TABLE layer_psd (
  layer_id        INTEGER NOT NULL REFERENCES layers(id) ON DELETE CASCADE,
  sector          TEXT NOT NULL CHECK (sector IN ('all', 'spreading', 'transverse')),
  k_lo_per_mm     REAL NOT NULL,
  k_hi_per_mm     REAL NOT NULL,
  variance_um2    REAL NOT NULL,
  density_um2_mm  REAL NOT NULL,
  density2d_um2_mm2 REAL NOT NULL,
  wave_vectors    INTEGER NOT NULL,
  PRIMARY KEY (layer_id, sector, k_lo_per_mm)
);
CREATE TABLE layer_sets (
  id                          INTEGER PRIMARY KEY,
  run_id                      INTEGER NOT NULL REFERENCES runs(id) ON DELETE CASCADE,
  name                        TEXT,
  n_layers                    INTEGER NOT NULL,
  mean_of_means_um            REAL,
  sd_of_means_um              REAL,
  mean_of_variances_um2       REAL,
  sd_of_variances_um2         REAL,
  mean_packing_fraction       REAL,
  sd_packing_fraction         REAL,
  mean_coverage               REAL,
  sd_coverage                 REAL,
  layer_to_layer_variance_um2 REAL,
  systematic_variance_um2     REAL,
  n_common_valid              INTEGER
);
CREATE TABLE layer_set_members (
  set_id   INTEGER NOT NULL REFERENCES layer_sets(id) ON DELETE CASCADE,
  layer_id INTEGER NOT NULL REFERENCES layers(id) ON DELETE CASCADE,
  position INTEGER NOT NULL,
  PRIMARY KEY (set_id, layer_id)
);
CREATE TABLE layer_set_cdf (
  set_id   INTEGER NOT NULL REFERENCES layer_sets(id) ON DELETE CASCADE,
  depth_um REAL NOT NULL,
  p_mean   REAL,
  p_sd     REAL,
  p_lo     REAL,
  p_hi     REAL,
  PRIMARY KEY (set_id, depth_um)
);
CREATE TABLE layer_set_psd (
  set_id            INTEGER NOT NULL REFERENCES layer_sets(id) ON DELETE CASCADE,
  sector            TEXT NOT NULL CHECK (sector IN ('all', 'spreading', 'transverse')),
  k_lo_per_mm       REAL NOT NULL,
  k_hi_per_mm       REAL NOT NULL,
  variance_mean_um2 REAL NOT NULL,
  density_mean_um2_mm REAL NOT NULL,
  PRIMARY KEY (set_id, sector, k_lo_per_mm)
);
)sql",
      // 3: the process's identity beyond its pid (boot id and start time), so that a run whose
      // pid was reused by another process is still recognised as interrupted.
      R"sql(
ALTER TABLE runs ADD COLUMN process_start TEXT;
)sql",
      // 4: DEM runs (one row per simulate run; SI units as in the column names, surface energy
      // in mJ/m² as at every boundary).
      R"sql(
CREATE TABLE dem_runs (
  run_id               INTEGER PRIMARY KEY REFERENCES runs(id) ON DELETE CASCADE,
  scene                TEXT NOT NULL,
  particles            INTEGER NOT NULL,
  steps                INTEGER NOT NULL,
  dt_s                 REAL NOT NULL,
  t0_s                 REAL NOT NULL,
  simulated_s          REAL NOT NULL,
  wall_s               REAL NOT NULL,
  particle_steps_per_s REAL,
  seed                 INTEGER,
  surface_energy_mj_m2 REAL NOT NULL,
  density_kg_m3        REAL NOT NULL,
  converged            INTEGER,
  packing_fraction     REAL,
  bed_height_um        REAL,
  restitution          REAL,
  pull_off_ratio       REAL
);
)sql",
      // 5: spreading runs: the tool and its speed, what the layer kept and lost, the mean tool
      // force over the build area, the compliant edge's largest deflection, the bed the run
      // started from, and the run's depth map.
      R"sql(
ALTER TABLE dem_runs ADD COLUMN tool TEXT;
ALTER TABLE dem_runs ADD COLUMN speed_mm_s REAL;
ALTER TABLE dem_runs ADD COLUMN deposited INTEGER;
ALTER TABLE dem_runs ADD COLUMN removed INTEGER;
ALTER TABLE dem_runs ADD COLUMN mean_force_x_n REAL;
ALTER TABLE dem_runs ADD COLUMN mean_force_z_n REAL;
ALTER TABLE dem_runs ADD COLUMN max_deflection_um REAL;
ALTER TABLE dem_runs ADD COLUMN bed_sha256 TEXT;
ALTER TABLE dem_runs ADD COLUMN layer_id INTEGER REFERENCES layers(id);
)sql",
      // 6: calibrations of the surface energy and their evaluations (each a DEM run). status is
      // the nature of the 95 % answer: interval, upper_bound, lower_bound or unconstrained.
      R"sql(
CREATE TABLE calibrations (
  id              INTEGER PRIMARY KEY,
  run_id          INTEGER NOT NULL REFERENCES runs(id) ON DELETE CASCADE,
  config_json     TEXT NOT NULL,
  targets_json    TEXT NOT NULL,
  status          TEXT NOT NULL,
  gamma_hat_mj_m2 REAL,
  lo68_mj_m2 REAL, hi68_mj_m2 REAL,
  lo95_mj_m2 REAL, hi95_mj_m2 REAL,
  lo99_mj_m2 REAL, hi99_mj_m2 REAL,
  sigma_ln_gamma  REAL,
  covariance_json TEXT,
  response_model  TEXT NOT NULL,
  dem_runs_used   INTEGER NOT NULL,
  wall_s          REAL NOT NULL,
  result_json     TEXT NOT NULL
);
CREATE INDEX calibrations_run ON calibrations(run_id);
CREATE TABLE calibration_evaluations (
  id             INTEGER PRIMARY KEY,
  calibration_id INTEGER NOT NULL REFERENCES calibrations(id) ON DELETE CASCADE,
  run_id         INTEGER REFERENCES runs(id),
  condition      TEXT NOT NULL,
  gamma_mj_m2    REAL NOT NULL,
  seed           INTEGER NOT NULL,
  stats_json     TEXT NOT NULL
);
CREATE INDEX calibration_evaluations_calibration ON calibration_evaluations(calibration_id);
)sql",
      // 7: beam-path calibrations from reference foils; the fitted path is the beam file at
      // beam_path (hashed in run_files), the fit (values, σ, correlation, singular values) in
      // result_json.
      R"sql(
CREATE TABLE beam_calibrations (
  id          INTEGER PRIMARY KEY,
  run_id      INTEGER NOT NULL REFERENCES runs(id) ON DELETE CASCADE,
  config_json TEXT NOT NULL,
  result_json TEXT NOT NULL,
  beam_path   TEXT NOT NULL
);
)sql",
      // 8: the further free parameters of a joint calibration, per evaluation (JSON object
      // key → value, e.g. {"dem.rolling_friction": 0.07}); NULL when γ alone is calibrated.
      R"sql(
ALTER TABLE calibration_evaluations ADD COLUMN parameters_json TEXT;
)sql",
      // 9: the content-addressed cache of pipeline stages: each entry's files (role, name,
      // bytes, sha256) under its key, and which stage of which run used which entry (computed
      // there, or found).
      R"sql(
CREATE TABLE stage_cache (
  key            TEXT PRIMARY KEY,
  stage          TEXT NOT NULL,
  created_run_id INTEGER,
  created_at     TEXT NOT NULL,
  files_json     TEXT NOT NULL
);
CREATE TABLE run_stages (
  run_id  INTEGER NOT NULL REFERENCES runs(id) ON DELETE CASCADE,
  stage   TEXT NOT NULL,
  key     TEXT NOT NULL,
  outcome TEXT NOT NULL CHECK (outcome IN ('ran', 'cached')),
  PRIMARY KEY (run_id, stage)
);
CREATE INDEX run_stages_key ON run_stages(key);
)sql",
      // 10: what a run's stage had, whether computed or found: the run that computed the files
      // and the files (role, name, sha256), so that the run's report can be drawn again after
      // the cache entry is gone or recomputed (a rerun stores no entry).
      R"sql(
ALTER TABLE run_stages ADD COLUMN created_run_id INTEGER;
ALTER TABLE run_stages ADD COLUMN files_json TEXT;
)sql",
      // 11: a spreading run's supply check: the slope of the layer's depth along the spreading
      // direction and its standard error (µm per mm), the particles pushed past the build
      // area (the heap left), and whether the supply ran out (1) or not (0).
      R"sql(
ALTER TABLE dem_runs ADD COLUMN depth_slope_um_per_mm REAL;
ALTER TABLE dem_runs ADD COLUMN depth_slope_se_um_per_mm REAL;
ALTER TABLE dem_runs ADD COLUMN heap_particles INTEGER;
ALTER TABLE dem_runs ADD COLUMN starved INTEGER;
)sql",
  };
  return kMigrations;
}

}  // namespace spreadlab::db
