#pragma once
// The record of every run: a small typed interface over one SQLite file. It knows tables, not
// physics. Opening applies the numbered migrations (PRAGMA user_version) in one transaction,
// sets WAL with synchronous=NORMAL, foreign keys and a busy timeout, and marks runs left
// `running` by a process that no longer exists on this host as `interrupted`. Prepared
// statements are made once and cached. Every SQLite error becomes a db::Error naming the file
// and what was being done.

#include <sqlite3.h>

#include <cstdint>
#include <filesystem>
#include <map>
#include <memory>
#include <optional>
#include <stdexcept>
#include <string>
#include <vector>

namespace spreadlab::db {

using RunId = std::int64_t;

class Error : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

enum class RunStatus { kRunning, kDone, kFailed, kInterrupted };
std::string ToString(RunStatus status);
RunStatus ParseRunStatus(const std::string& text);

enum class Direction { kIn, kOut };

// What a command knows when it starts.
struct NewRun {
  std::string command;        // e.g. "invert"
  std::string config_json;    // canonical JSON of the effective configuration
  std::string config_sha256;  // hex SHA-256 of config_json
  std::string code_version;   // git describe of the running code
  std::optional<std::int64_t> seed;
  std::optional<RunId> parent_id;
};

struct RunFile {
  std::string role;  // e.g. "bare", "depth_map"
  Direction direction = Direction::kIn;
  std::string path;
  std::int64_t bytes = 0;
  std::string sha256;  // hex
};

struct RunRow {
  RunId id = 0;
  std::optional<RunId> parent_id;
  std::string command;
  RunStatus status = RunStatus::kRunning;
  std::string config_json;
  std::string config_sha256;
  std::string code_version;
  std::optional<std::int64_t> seed;
  std::string host;
  std::int64_t pid = 0;
  std::string started_at;  // ISO 8601 UTC
  std::string ended_at;    // empty while running
  double wall_s = 0.0;
  std::string error;
};

using LayerId = std::int64_t;
using LayerSetId = std::int64_t;

// A depth map recorded by a run (the file is the artifact; its hash is stored).
struct LayerRow {
  RunId run_id = 0;
  std::string source;  // measured | synthetic | simulated
  std::string material, tool;
  std::optional<double> speed_mm_s;
  double nominal_um = 0, pixel_um = 0;
  std::string spreading_axis = "x";
  int nx = 0, ny = 0;
  std::string path, sha256;
};

struct LayerStatsRow {
  std::optional<double> mean_um, variance_um2, packing_fraction, coverage;
  double coverage_threshold_um = 0;
  std::int64_t n_valid = 0;
  double masked_fraction = 0;
  std::optional<double> filled_fraction, median_sigma_um;
};

struct CdfRow {
  double depth_um = 0;
  std::optional<double> p;
};

struct PsdRow {
  std::string sector;  // all | spreading | transverse
  double k_lo_per_mm = 0, k_hi_per_mm = 0;
  double variance_um2 = 0, density_um2_mm = 0, density2d_um2_mm2 = 0;
  std::int64_t wave_vectors = 0;
};

struct LayerSetRow {
  RunId run_id = 0;
  std::string name;
  int n_layers = 0;
  double mean_of_means_um = 0, sd_of_means_um = 0;
  double mean_of_variances_um2 = 0, sd_of_variances_um2 = 0;
  double mean_packing_fraction = 0, sd_packing_fraction = 0;
  double mean_coverage = 0, sd_coverage = 0;
  std::optional<double> layer_to_layer_variance_um2, systematic_variance_um2;
  std::int64_t n_common_valid = 0;
};

struct SetCdfRow {
  double depth_um = 0;
  std::optional<double> p_mean, p_sd, p_lo, p_hi;
};

struct SetPsdRow {
  std::string sector;
  double k_lo_per_mm = 0, k_hi_per_mm = 0, variance_mean_um2 = 0, density_mean_um2_mm = 0;
};

// One DEM run (simulate): what ran, how long, and what it gave.
struct DemRunRow {
  RunId run_id = 0;
  std::string scene;
  std::int64_t particles = 0, steps = 0;
  double dt_s = 0, t0_s = 0, simulated_s = 0, wall_s = 0;
  std::optional<double> particle_steps_per_s;
  std::optional<std::int64_t> seed;
  double surface_energy_mj_m2 = 0, density_kg_m3 = 0;
  std::optional<std::int64_t> converged;
  std::optional<double> packing_fraction, bed_height_um, restitution, pull_off_ratio;
  // Spreading runs.
  std::optional<std::string> tool, bed_sha256;
  std::optional<double> speed_mm_s, mean_force_x_n, mean_force_z_n, max_deflection_um;
  std::optional<std::int64_t> deposited, removed, layer_id;
  // The supply check (dem/spread.h): depth slope along x and its SE (µm/mm), the heap left,
  // starved (1) or not (0).
  std::optional<double> depth_slope_um_per_mm, depth_slope_se_um_per_mm;
  std::optional<std::int64_t> heap_particles, starved;
};

// A calibration and its evaluations (JSON columns hold what has no fixed shape).
struct CalibrationRow {
  RunId run_id = 0;
  std::string config_json, targets_json, status;
  std::optional<double> gamma_hat_mj_m2, lo68_mj_m2, hi68_mj_m2, lo95_mj_m2, hi95_mj_m2, lo99_mj_m2,
      hi99_mj_m2, sigma_ln_gamma;
  std::optional<std::string> covariance_json;
  std::string response_model;
  std::int64_t dem_runs_used = 0;
  double wall_s = 0;
  std::string result_json;
};
using CalibrationId = std::int64_t;
struct CalibrationEvaluationRow {
  std::optional<RunId> run_id;
  std::string condition;
  double gamma_mj_m2 = 0;
  std::int64_t seed = 0;
  std::string stats_json;
  std::optional<std::string> parameters_json;  // further free parameters (joint calibration)
};

// An entry of the stage cache (pipeline/stage_cache.h).
struct StageEntryRow {
  std::string key, stage;
  std::optional<RunId> created_run_id;
  std::string created_at;
  std::string files_json;  // [{"role", "name", "bytes", "sha256"}]
};

// The layer a DEM run made, with what the run gave (a sweep or calibration case done before is
// read back from it).
struct DemRunLayerRow {
  std::string layer_path;                 // the depth map's file
  std::optional<std::int64_t> deposited;  // particles left in the layer
  double wall_s = 0;                      // of the DEM run
};

// A member of a layer set, in the set's order.
struct LayerSetMemberRow {
  LayerId layer_id = 0;
  std::int64_t position = 0;
  std::string path;  // the layer's depth-map file
};

// A stage of a run as the run used it: the run that computed its files and the files, from the
// run's own record or else from the cache entry of its key.
struct RunStageRow {
  std::string stage, key;
  std::optional<RunId> created_run_id;
  std::optional<std::string> files_json;  // [{"role", "name", "bytes", "sha256"}]
};

struct BeamCalibrationRow {
  RunId run_id = 0;
  std::string config_json, result_json, beam_path;
};

// A generic result of a read-only query: column names, rows of text (NULL as nullopt) and each
// cell's SQLite storage class (SQLITE_INTEGER, SQLITE_FLOAT, SQLITE_TEXT, SQLITE_BLOB,
// SQLITE_NULL).
struct QueryResult {
  std::vector<std::string> columns;
  std::vector<std::vector<std::optional<std::string>>> rows;
  std::vector<std::vector<int>> types;
};

// Schema version this code writes (the number of migrations).
int LatestSchemaVersion();

class Database {
 public:
  enum class Mode { kReadWrite, kReadOnly };

  // Opens (creating if needed, in read-write mode) and migrates. Throws db::Error.
  static Database Open(const std::filesystem::path& path, Mode mode = Mode::kReadWrite);
  // Opens and migrates only up to `version` (for tests of migration; the typed reads and writes
  // assume the latest schema).
  static Database OpenAtVersion(const std::filesystem::path& path, int version);

  Database(Database&&) noexcept;
  Database& operator=(Database&&) noexcept;
  ~Database();

  int SchemaVersion();
  const std::filesystem::path& path() const { return path_; }

  // Inserts a run with status `running` and commits at once, so that a killed process leaves
  // a trace that the next open marks `interrupted`.
  RunId BeginRun(const NewRun& run);
  void AddRunFile(RunId run, const RunFile& file);
  // Replaces the provisional configuration of a running run.
  void UpdateRunConfig(RunId run, const std::string& config_json, const std::string& sha256);
  // Sets the final status, end time, wall time and error message.
  void FinishRun(RunId run, RunStatus status, const std::string& error = {});

  std::optional<RunRow> GetRun(RunId run);
  // The latest run of `command` that is done with this config hash and code version, if any
  // (a sweep rerun skips such cases).
  std::optional<RunId> FindDoneRun(const std::string& command, const std::string& config_sha256,
                                   const std::string& code_version);
  std::vector<RunRow> ListRuns();
  std::vector<RunFile> ListRunFiles(RunId run);

  // Layers and their statistics; call inside the run's final transaction.
  LayerId InsertLayer(const LayerRow& layer);
  void InsertLayerStats(LayerId layer, const LayerStatsRow& stats);
  void InsertCdf(LayerId layer, const std::vector<CdfRow>& points);
  void InsertPsd(LayerId layer, const std::vector<PsdRow>& bands);
  LayerSetId InsertLayerSet(const LayerSetRow& set, const std::vector<LayerId>& members);
  void InsertSetCdf(LayerSetId set, const std::vector<SetCdfRow>& points);
  void InsertSetPsd(LayerSetId set, const std::vector<SetPsdRow>& bands);

  void InsertDemRun(const DemRunRow& row);
  // The layer of DEM run `run` (its dem_runs row joined to its layer); nullopt if the run has
  // no dem_runs row or no layer.
  std::optional<DemRunLayerRow> GetDemRunLayer(RunId run);
  // The members of layer set `set` with their files, by position; empty for an unknown set.
  std::vector<LayerSetMemberRow> ListLayerSetMembers(LayerSetId set);
  CalibrationId InsertCalibration(const CalibrationRow& row);
  void InsertCalibrationEvaluation(CalibrationId calibration, const CalibrationEvaluationRow& row);
  void InsertBeamCalibration(const BeamCalibrationRow& row);

  // The stage cache's index: an entry (replaced if its key is there), its lookup and removal,
  // every entry, and the record that a run's stage used one ("ran" or "cached"). Each commits
  // at once (a stage's entry outlives a run that dies after it).
  void PutStageEntry(const StageEntryRow& entry);
  std::optional<StageEntryRow> GetStageEntry(const std::string& key);
  void DeleteStageEntry(const std::string& key);
  std::vector<StageEntryRow> ListStageEntries();
  void AddRunStage(RunId run, const std::string& stage, const std::string& key,
                   const std::string& outcome, std::optional<RunId> created_run_id = std::nullopt,
                   const std::string& files_json = {});
  // The stages run `run` used, by name (the cache entry fills in what the run's row lacks).
  std::vector<RunStageRow> ListRunStages(RunId run);
  // Keys some run's stage refers to.
  std::vector<std::string> StageKeysInUse();

  // A read-only query; refuses any statement that would write (db::Error naming it).
  // Runs one read-only statement. A result past `max_rows` rows or `max_bytes` bytes of text,
  // or a statement still running after `max_seconds` (0: no limit), is refused with an Error
  // that says so: a runaway query (a recursive CTE without an end) neither hangs nor exhausts
  // memory.
  QueryResult QueryReadOnly(const std::string& sql, std::int64_t max_rows = 1'000'000,
                            std::int64_t max_bytes = std::int64_t{1} << 30, double max_seconds = 0);

  // Marks runs of this host whose process is gone as interrupted; returns how many.
  int MarkInterruptedRuns();

  // RAII transaction: BEGIN IMMEDIATE on construction, ROLLBACK on destruction unless
  // Commit() was called.
  class Transaction {
   public:
    explicit Transaction(Database& db);
    Transaction(const Transaction&) = delete;
    Transaction& operator=(const Transaction&) = delete;
    ~Transaction();
    void Commit();

   private:
    Database* db_;
    bool done_ = false;
  };

  // Escape hatch for module-specific writers and tests: run SQL with no result.
  void Execute(const std::string& sql);

 private:
  class Statement;
  Database(sqlite3* handle, std::filesystem::path path, Mode mode);
  Statement& Prepare(const std::string& sql);
  static StageEntryRow ReadStageEntry(Statement& s);  // a row of kStageColumns
  void Migrate(int target_version);
  [[noreturn]] void Fail(const std::string& what) const;

  sqlite3* db_ = nullptr;
  std::filesystem::path path_;
  Mode mode_ = Mode::kReadWrite;
  std::map<std::string, std::unique_ptr<Statement>> statements_;
};

}  // namespace spreadlab::db
