#include "db/database.h"

#include <signal.h>
#include <unistd.h>

#include <cerrno>
#include <charconv>
#include <chrono>
#include <ctime>
#include <fstream>
#include <sstream>
#include <thread>

#include "db/migrations.h"

namespace spreadlab::db {

std::string ToString(RunStatus status) {
  switch (status) {
    case RunStatus::kRunning:
      return "running";
    case RunStatus::kDone:
      return "done";
    case RunStatus::kFailed:
      return "failed";
    case RunStatus::kInterrupted:
      return "interrupted";
  }
  return "running";
}

RunStatus ParseRunStatus(const std::string& text) {
  if (text == "running") return RunStatus::kRunning;
  if (text == "done") return RunStatus::kDone;
  if (text == "failed") return RunStatus::kFailed;
  if (text == "interrupted") return RunStatus::kInterrupted;
  throw Error("unknown run status '" + text + "'");
}

int LatestSchemaVersion() { return static_cast<int>(Migrations().size()); }

namespace {

std::string HostName() {
  char buf[256] = {};
  if (::gethostname(buf, sizeof buf - 1) != 0) return "unknown";
  return buf;
}

std::string NowIso() {
  using namespace std::chrono;
  const auto now = system_clock::now();
  const std::time_t t = system_clock::to_time_t(now);
  const auto ms = duration_cast<milliseconds>(now.time_since_epoch()).count() % 1000;
  std::tm tm{};
  gmtime_r(&t, &tm);
  char buf[40];
  std::strftime(buf, sizeof buf, "%Y-%m-%dT%H:%M:%S", &tm);
  char out[48];
  std::snprintf(out, sizeof out, "%s.%03dZ", buf, static_cast<int>(ms));
  return out;
}

// "boot id:start time in clock ticks" of a process, or empty if it does not exist.
// The boot id and start time of a live process, "" if there is none (or it is a zombie: dead,
// only not yet reaped by its parent — a killed MPI rank is one for a while).
std::string ProcessStart(std::int64_t pid) {
  std::ifstream stat("/proc/" + std::to_string(pid) + "/stat");
  std::string text;
  if (!std::getline(stat, text)) return "";
  // Field 22 (starttime) counts from the field after the command, which is in parentheses;
  // field 3 is the state.
  const auto close = text.rfind(')');
  if (close == std::string::npos) return "";
  std::istringstream rest(text.substr(close + 2));
  std::string field;
  for (int i = 3; i <= 22 && rest >> field; ++i) {
    if (i == 3 && (field == "Z" || field == "X")) return "";
  }
  std::ifstream boot("/proc/sys/kernel/random/boot_id");
  std::string boot_id;
  std::getline(boot, boot_id);
  return boot_id + ":" + field;
}

}  // namespace

// A prepared statement, reset after each use.
class Database::Statement {
 public:
  Statement(Database& db, const std::string& sql) : db_(db), sql_(sql) {
    if (sqlite3_prepare_v2(db.db_, sql.c_str(), -1, &stmt_, nullptr) != SQLITE_OK) {
      db.Fail("preparing '" + sql + "'");
    }
  }
  ~Statement() { sqlite3_finalize(stmt_); }
  Statement& Bind(int i, const std::string& v) {
    Check(sqlite3_bind_text(stmt_, i, v.c_str(), static_cast<int>(v.size()), SQLITE_TRANSIENT));
    return *this;
  }
  Statement& Bind(int i, std::int64_t v) {
    Check(sqlite3_bind_int64(stmt_, i, v));
    return *this;
  }
  Statement& Bind(int i, double v) {
    Check(sqlite3_bind_double(stmt_, i, v));
    return *this;
  }
  Statement& BindNull(int i) {
    Check(sqlite3_bind_null(stmt_, i));
    return *this;
  }
  Statement& Bind(int i, const std::optional<std::int64_t>& v) {
    return v ? Bind(i, *v) : BindNull(i);
  }
  Statement& Bind(int i, const std::optional<double>& v) { return v ? Bind(i, *v) : BindNull(i); }
  Statement& Bind(int i, const std::optional<std::string>& v) {
    return v ? Bind(i, *v) : BindNull(i);
  }
  Statement& Bind(int i, int v) { return Bind(i, static_cast<std::int64_t>(v)); }
  // Returns true while a row is available.
  bool Step() {
    int rc = sqlite3_step(stmt_);
    if (rc == SQLITE_ROW) return true;
    if (rc == SQLITE_DONE) return false;
    db_.Fail("running '" + sql_ + "'");
  }
  void Run() {
    while (Step()) {
    }
    Reset();
  }
  void Reset() {
    sqlite3_reset(stmt_);
    sqlite3_clear_bindings(stmt_);
  }
  std::string Text(int c) const {
    const unsigned char* t = sqlite3_column_text(stmt_, c);
    return t ? reinterpret_cast<const char*>(t) : "";
  }
  std::int64_t Int(int c) const { return sqlite3_column_int64(stmt_, c); }
  double Real(int c) const { return sqlite3_column_double(stmt_, c); }
  bool IsNull(int c) const { return sqlite3_column_type(stmt_, c) == SQLITE_NULL; }

 private:
  void Check(int rc) {
    if (rc != SQLITE_OK) db_.Fail("binding a parameter of '" + sql_ + "'");
  }
  Database& db_;
  std::string sql_;
  sqlite3_stmt* stmt_ = nullptr;
};

Database::Database(sqlite3* handle, std::filesystem::path path, Mode mode)
    : db_(handle), path_(std::move(path)), mode_(mode) {}

Database::Database(Database&& o) noexcept
    : db_(o.db_), path_(std::move(o.path_)), mode_(o.mode_), statements_(std::move(o.statements_)) {
  o.db_ = nullptr;
}

Database& Database::operator=(Database&& o) noexcept {
  if (this != &o) {
    statements_.clear();
    if (db_) sqlite3_close(db_);
    db_ = o.db_;
    path_ = std::move(o.path_);
    mode_ = o.mode_;
    statements_ = std::move(o.statements_);
    o.db_ = nullptr;
  }
  return *this;
}

Database::~Database() {
  statements_.clear();
  if (db_) sqlite3_close(db_);
}

namespace {

// What to do about an error of the file, not of the query.
std::string Hint(int code) {
  switch (code & 0xff) {
    case SQLITE_FULL:
    case SQLITE_IOERR:
    case SQLITE_READONLY:
    case SQLITE_CANTOPEN:
    case SQLITE_PERM:
      return " (check free space and that the database and its folder are writable)";
    case SQLITE_CORRUPT:
    case SQLITE_NOTADB:
      return " (not a spreadlab database, or damaged: restore it from a copy)";
    default:
      return "";
  }
}

}  // namespace

void Database::Fail(const std::string& what) const {
  const char* msg = db_ ? sqlite3_errmsg(db_) : "cannot open";
  const int code = db_ ? sqlite3_extended_errcode(db_) : SQLITE_CANTOPEN;
  throw Error("database '" + path_.string() + "': " + msg + " while " + what + Hint(code));
}

Database::Statement& Database::Prepare(const std::string& sql) {
  auto it = statements_.find(sql);
  if (it == statements_.end()) {
    it = statements_.emplace(sql, std::make_unique<Statement>(*this, sql)).first;
  }
  it->second->Reset();
  return *it->second;
}

void Database::Execute(const std::string& sql) {
  char* err = nullptr;
  if (const int rc = sqlite3_exec(db_, sql.c_str(), nullptr, nullptr, &err); rc != SQLITE_OK) {
    std::string msg = err ? err : "unknown error";
    sqlite3_free(err);
    throw Error("database '" + path_.string() + "': " + msg + " while running '" +
                sql.substr(0, 80) + "'" + Hint(sqlite3_extended_errcode(db_)));
  }
}

Database Database::Open(const std::filesystem::path& path, Mode mode) {
  Database db = OpenAtVersion(path, mode == Mode::kReadOnly ? -1 : LatestSchemaVersion());
  db.mode_ = mode;
  return db;
}

Database Database::OpenAtVersion(const std::filesystem::path& path, int version) {
  const bool read_only = version < 0;
  if (read_only && !std::filesystem::exists(path)) {
    throw Error("database '" + path.string() +
                "' does not exist (run a command that records "
                "runs first, or pass --db)");
  }
  sqlite3* handle = nullptr;
  const int flags = read_only ? SQLITE_OPEN_READONLY : (SQLITE_OPEN_READWRITE | SQLITE_OPEN_CREATE);
  const int rc = sqlite3_open_v2(path.c_str(), &handle, flags, nullptr);
  Database db(handle, path, read_only ? Mode::kReadOnly : Mode::kReadWrite);
  if (rc != SQLITE_OK) db.Fail("opening (check the path and that its folder is writable)");
  sqlite3_busy_timeout(handle, 30000);
  db.Execute("PRAGMA foreign_keys = ON");
  if (read_only) return db;
  // Switching a new file to WAL takes a lock that the busy handler does not wait for: retry.
  for (int attempt = 0;; ++attempt) {
    try {
      db.Execute("PRAGMA journal_mode = WAL");
      break;
    } catch (const Error&) {
      const int code = sqlite3_errcode(handle);
      if ((code != SQLITE_BUSY && code != SQLITE_LOCKED) || attempt >= 600) throw;
      std::this_thread::sleep_for(std::chrono::milliseconds(50));
    }
  }
  db.Execute("PRAGMA synchronous = NORMAL");
  db.Migrate(version);
  if (db.SchemaVersion() == LatestSchemaVersion()) db.MarkInterruptedRuns();
  return db;
}

int Database::SchemaVersion() {
  Statement& s = Prepare("PRAGMA user_version");
  s.Step();
  const int v = static_cast<int>(s.Int(0));
  s.Reset();
  return v;
}

void Database::Migrate(int target_version) {
  auto refuse_newer = [&](int current) {
    if (current > LatestSchemaVersion()) {
      throw Error("database '" + path_.string() + "' has schema version " +
                  std::to_string(current) + ", newer than this code's " +
                  std::to_string(LatestSchemaVersion()) + " (use a newer spreadlab)");
    }
  };
  refuse_newer(SchemaVersion());
  if (SchemaVersion() >= target_version) return;
  Transaction tx(*this);
  const int current = SchemaVersion();  // re-read under the write lock
  refuse_newer(current);
  for (int v = current + 1; v <= target_version; ++v) {
    Execute(Migrations()[static_cast<std::size_t>(v - 1)]);
    Execute("PRAGMA user_version = " + std::to_string(v));
  }
  tx.Commit();
}

int Database::MarkInterruptedRuns() {
  const std::string host = HostName();
  struct Candidate {
    RunId id;
    std::int64_t pid;
    std::string start;
  };
  std::vector<Candidate> candidates;
  {
    Statement& s =
        Prepare("SELECT id, pid, process_start FROM runs WHERE status = 'running' AND host = ?1");
    s.Bind(1, host);
    while (s.Step()) candidates.push_back({s.Int(0), s.Int(1), s.Text(2)});
    s.Reset();
  }
  int marked = 0;
  for (const auto& [id, pid, start] : candidates) {
    bool alive = pid > 0 && (::kill(static_cast<pid_t>(pid), 0) == 0 || errno == EPERM);
    // A live pid that belongs to another process (reused, or after a reboot), or a zombie,
    // does not count.
    if (alive && !start.empty() && ProcessStart(pid) != start) alive = false;
    if (alive) continue;
    Prepare(
        "UPDATE runs SET status = 'interrupted', error = 'process ended before the run finished',"
        " ended_at = ?2 WHERE id = ?1 AND status = 'running'")
        .Bind(1, id)
        .Bind(2, NowIso())
        .Run();
    ++marked;
  }
  return marked;
}

RunId Database::BeginRun(const NewRun& run) {
  Statement& s = Prepare(
      "INSERT INTO runs (parent_id, command, status, config_json, config_sha256, code_version,"
      " seed, host, pid, started_at, process_start)"
      " VALUES (?1, ?2, 'running', ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10)");
  s.Bind(1, run.parent_id)
      .Bind(2, run.command)
      .Bind(3, run.config_json)
      .Bind(4, run.config_sha256)
      .Bind(5, run.code_version)
      .Bind(6, run.seed)
      .Bind(7, HostName())
      .Bind(8, static_cast<std::int64_t>(::getpid()))
      .Bind(9, NowIso())
      .Bind(10, ProcessStart(::getpid()));
  s.Run();
  return sqlite3_last_insert_rowid(db_);
}

void Database::AddRunFile(RunId run, const RunFile& f) {
  Prepare(
      "INSERT INTO run_files (run_id, role, direction, path, bytes, sha256)"
      " VALUES (?1, ?2, ?3, ?4, ?5, ?6)")
      .Bind(1, run)
      .Bind(2, f.role)
      .Bind(3, std::string(f.direction == Direction::kIn ? "in" : "out"))
      .Bind(4, f.path)
      .Bind(5, f.bytes)
      .Bind(6, f.sha256)
      .Run();
}

void Database::UpdateRunConfig(RunId run, const std::string& config_json,
                               const std::string& sha256) {
  Prepare("UPDATE runs SET config_json = ?2, config_sha256 = ?3 WHERE id = ?1")
      .Bind(1, run)
      .Bind(2, config_json)
      .Bind(3, sha256)
      .Run();
}

void Database::FinishRun(RunId run, RunStatus status, const std::string& error) {
  Statement& s = Prepare(
      "UPDATE runs SET status = ?2, ended_at = ?3, error = ?4,"
      " wall_s = (julianday(?3) - julianday(started_at)) * 86400.0 WHERE id = ?1");
  s.Bind(1, run).Bind(2, ToString(status)).Bind(3, NowIso());
  if (error.empty()) {
    s.BindNull(4);
  } else {
    s.Bind(4, error);
  }
  s.Run();
}

namespace {
const char* kRunColumns =
    "SELECT id, parent_id, command, status, config_json, config_sha256, code_version, seed,"
    " host, pid, started_at, ended_at, wall_s, error FROM runs";
}

std::optional<RunId> Database::FindDoneRun(const std::string& command,
                                           const std::string& config_sha256,
                                           const std::string& code_version) {
  Statement& s = Prepare(
      "SELECT id FROM runs WHERE command = ?1 AND config_sha256 = ?2 AND code_version = ?3 AND "
      "status = 'done' ORDER BY id DESC LIMIT 1");
  s.Bind(1, command).Bind(2, config_sha256).Bind(3, code_version);
  std::optional<RunId> out;
  if (s.Step()) out = s.Int(0);
  s.Reset();
  return out;
}

std::optional<RunRow> Database::GetRun(RunId run) {
  Statement& s = Prepare(std::string(kRunColumns) + " WHERE id = ?1");
  s.Bind(1, run);
  std::optional<RunRow> out;
  if (s.Step()) {
    RunRow r;
    r.id = s.Int(0);
    if (!s.IsNull(1)) r.parent_id = s.Int(1);
    r.command = s.Text(2);
    r.status = ParseRunStatus(s.Text(3));
    r.config_json = s.Text(4);
    r.config_sha256 = s.Text(5);
    r.code_version = s.Text(6);
    if (!s.IsNull(7)) r.seed = s.Int(7);
    r.host = s.Text(8);
    r.pid = s.Int(9);
    r.started_at = s.Text(10);
    r.ended_at = s.Text(11);
    r.wall_s = s.Real(12);
    r.error = s.Text(13);
    out = r;
  }
  s.Reset();
  return out;
}

std::vector<RunRow> Database::ListRuns() {
  std::vector<RunId> ids;
  Statement& s = Prepare("SELECT id FROM runs ORDER BY id");
  while (s.Step()) ids.push_back(s.Int(0));
  s.Reset();
  std::vector<RunRow> rows;
  for (RunId id : ids) rows.push_back(*GetRun(id));
  return rows;
}

std::vector<RunFile> Database::ListRunFiles(RunId run) {
  std::vector<RunFile> out;
  Statement& s = Prepare(
      "SELECT role, direction, path, bytes, sha256 FROM run_files WHERE run_id = ?1"
      " ORDER BY rowid");
  s.Bind(1, run);
  while (s.Step()) {
    RunFile f;
    f.role = s.Text(0);
    f.direction = s.Text(1) == "in" ? Direction::kIn : Direction::kOut;
    f.path = s.Text(2);
    f.bytes = s.Int(3);
    f.sha256 = s.Text(4);
    out.push_back(f);
  }
  s.Reset();
  return out;
}

Database::Transaction::Transaction(Database& db) : db_(&db) { db.Execute("BEGIN IMMEDIATE"); }

Database::Transaction::~Transaction() {
  if (!done_) {
    try {
      db_->Execute("ROLLBACK");
    } catch (...) {
    }
  }
}

void Database::Transaction::Commit() {
  db_->Execute("COMMIT");
  done_ = true;
}

LayerId Database::InsertLayer(const LayerRow& l) {
  Prepare(
      "INSERT INTO layers (run_id, source, material, tool, speed_mm_s, nominal_um, pixel_um,"
      " spreading_axis, nx, ny, path, sha256) VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10,"
      " ?11, ?12)")
      .Bind(1, l.run_id)
      .Bind(2, l.source)
      .Bind(3, l.material.empty() ? std::optional<std::string>() : l.material)
      .Bind(4, l.tool.empty() ? std::optional<std::string>() : l.tool)
      .Bind(5, l.speed_mm_s)
      .Bind(6, l.nominal_um)
      .Bind(7, l.pixel_um)
      .Bind(8, l.spreading_axis)
      .Bind(9, l.nx)
      .Bind(10, l.ny)
      .Bind(11, l.path)
      .Bind(12, l.sha256)
      .Run();
  return sqlite3_last_insert_rowid(db_);
}

void Database::InsertLayerStats(LayerId layer, const LayerStatsRow& s) {
  Prepare(
      "INSERT INTO layer_stats (layer_id, mean_um, variance_um2, packing_fraction, coverage,"
      " coverage_threshold_um, n_valid, masked_fraction, filled_fraction, median_sigma_um)"
      " VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10)")
      .Bind(1, layer)
      .Bind(2, s.mean_um)
      .Bind(3, s.variance_um2)
      .Bind(4, s.packing_fraction)
      .Bind(5, s.coverage)
      .Bind(6, s.coverage_threshold_um)
      .Bind(7, s.n_valid)
      .Bind(8, s.masked_fraction)
      .Bind(9, s.filled_fraction)
      .Bind(10, s.median_sigma_um)
      .Run();
}

void Database::InsertCdf(LayerId layer, const std::vector<CdfRow>& points) {
  Statement& st = Prepare("INSERT INTO layer_cdf (layer_id, depth_um, p) VALUES (?1, ?2, ?3)");
  for (const CdfRow& c : points) st.Bind(1, layer).Bind(2, c.depth_um).Bind(3, c.p).Run();
}

void Database::InsertPsd(LayerId layer, const std::vector<PsdRow>& bands) {
  Statement& st = Prepare(
      "INSERT INTO layer_psd (layer_id, sector, k_lo_per_mm, k_hi_per_mm, variance_um2,"
      " density_um2_mm, density2d_um2_mm2, wave_vectors) VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8)");
  for (const PsdRow& b : bands) {
    st.Bind(1, layer)
        .Bind(2, b.sector)
        .Bind(3, b.k_lo_per_mm)
        .Bind(4, b.k_hi_per_mm)
        .Bind(5, b.variance_um2)
        .Bind(6, b.density_um2_mm)
        .Bind(7, b.density2d_um2_mm2)
        .Bind(8, b.wave_vectors)
        .Run();
  }
}

LayerSetId Database::InsertLayerSet(const LayerSetRow& s, const std::vector<LayerId>& members) {
  Prepare(
      "INSERT INTO layer_sets (run_id, name, n_layers, mean_of_means_um, sd_of_means_um,"
      " mean_of_variances_um2, sd_of_variances_um2, mean_packing_fraction, sd_packing_fraction,"
      " mean_coverage, sd_coverage, layer_to_layer_variance_um2, systematic_variance_um2,"
      " n_common_valid) VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11, ?12, ?13, ?14)")
      .Bind(1, s.run_id)
      .Bind(2, s.name)
      .Bind(3, s.n_layers)
      .Bind(4, s.mean_of_means_um)
      .Bind(5, s.sd_of_means_um)
      .Bind(6, s.mean_of_variances_um2)
      .Bind(7, s.sd_of_variances_um2)
      .Bind(8, s.mean_packing_fraction)
      .Bind(9, s.sd_packing_fraction)
      .Bind(10, s.mean_coverage)
      .Bind(11, s.sd_coverage)
      .Bind(12, s.layer_to_layer_variance_um2)
      .Bind(13, s.systematic_variance_um2)
      .Bind(14, s.n_common_valid)
      .Run();
  const LayerSetId id = sqlite3_last_insert_rowid(db_);
  Statement& m =
      Prepare("INSERT INTO layer_set_members (set_id, layer_id, position) VALUES (?1, ?2, ?3)");
  for (std::size_t i = 0; i < members.size(); ++i) {
    m.Bind(1, id).Bind(2, members[i]).Bind(3, static_cast<std::int64_t>(i)).Run();
  }
  return id;
}

void Database::InsertSetCdf(LayerSetId set, const std::vector<SetCdfRow>& points) {
  Statement& st = Prepare(
      "INSERT INTO layer_set_cdf (set_id, depth_um, p_mean, p_sd, p_lo, p_hi)"
      " VALUES (?1, ?2, ?3, ?4, ?5, ?6)");
  for (const SetCdfRow& c : points) {
    st.Bind(1, set)
        .Bind(2, c.depth_um)
        .Bind(3, c.p_mean)
        .Bind(4, c.p_sd)
        .Bind(5, c.p_lo)
        .Bind(6, c.p_hi)
        .Run();
  }
}

void Database::InsertSetPsd(LayerSetId set, const std::vector<SetPsdRow>& bands) {
  Statement& st = Prepare(
      "INSERT INTO layer_set_psd (set_id, sector, k_lo_per_mm, k_hi_per_mm, variance_mean_um2,"
      " density_mean_um2_mm) VALUES (?1, ?2, ?3, ?4, ?5, ?6)");
  for (const SetPsdRow& b : bands) {
    st.Bind(1, set)
        .Bind(2, b.sector)
        .Bind(3, b.k_lo_per_mm)
        .Bind(4, b.k_hi_per_mm)
        .Bind(5, b.variance_mean_um2)
        .Bind(6, b.density_mean_um2_mm)
        .Run();
  }
}

void Database::InsertDemRun(const DemRunRow& d) {
  Prepare(
      "INSERT INTO dem_runs (run_id, scene, particles, steps, dt_s, t0_s, simulated_s, wall_s,"
      " particle_steps_per_s, seed, surface_energy_mj_m2, density_kg_m3, converged,"
      " packing_fraction, bed_height_um, restitution, pull_off_ratio, tool, speed_mm_s, deposited,"
      " removed, mean_force_x_n, mean_force_z_n, max_deflection_um, bed_sha256, layer_id,"
      " depth_slope_um_per_mm, depth_slope_se_um_per_mm, heap_particles, starved) VALUES"
      " (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11, ?12, ?13, ?14, ?15, ?16, ?17, ?18, ?19,"
      " ?20, ?21, ?22, ?23, ?24, ?25, ?26, ?27, ?28, ?29, ?30)")
      .Bind(1, d.run_id)
      .Bind(2, d.scene)
      .Bind(3, d.particles)
      .Bind(4, d.steps)
      .Bind(5, d.dt_s)
      .Bind(6, d.t0_s)
      .Bind(7, d.simulated_s)
      .Bind(8, d.wall_s)
      .Bind(9, d.particle_steps_per_s)
      .Bind(10, d.seed)
      .Bind(11, d.surface_energy_mj_m2)
      .Bind(12, d.density_kg_m3)
      .Bind(13, d.converged)
      .Bind(14, d.packing_fraction)
      .Bind(15, d.bed_height_um)
      .Bind(16, d.restitution)
      .Bind(17, d.pull_off_ratio)
      .Bind(18, d.tool)
      .Bind(19, d.speed_mm_s)
      .Bind(20, d.deposited)
      .Bind(21, d.removed)
      .Bind(22, d.mean_force_x_n)
      .Bind(23, d.mean_force_z_n)
      .Bind(24, d.max_deflection_um)
      .Bind(25, d.bed_sha256)
      .Bind(26, d.layer_id)
      .Bind(27, d.depth_slope_um_per_mm)
      .Bind(28, d.depth_slope_se_um_per_mm)
      .Bind(29, d.heap_particles)
      .Bind(30, d.starved)
      .Run();
}

std::optional<DemRunLayerRow> Database::GetDemRunLayer(RunId run) {
  Statement& s = Prepare(
      "SELECT l.path, d.deposited, d.wall_s FROM dem_runs d JOIN layers l ON l.id = d.layer_id "
      "WHERE d.run_id = ?1");
  s.Bind(1, run);
  std::optional<DemRunLayerRow> out;
  if (s.Step()) {
    DemRunLayerRow r;
    r.layer_path = s.Text(0);
    if (!s.IsNull(1)) r.deposited = s.Int(1);
    r.wall_s = s.Real(2);
    out = r;
  }
  s.Reset();
  return out;
}

std::vector<LayerSetMemberRow> Database::ListLayerSetMembers(LayerSetId set) {
  Statement& s = Prepare(
      "SELECT m.layer_id, m.position, l.path FROM layer_set_members m JOIN layers l ON l.id = "
      "m.layer_id WHERE m.set_id = ?1 ORDER BY m.position");
  s.Bind(1, set);
  std::vector<LayerSetMemberRow> out;
  while (s.Step()) out.push_back({s.Int(0), s.Int(1), s.Text(2)});
  s.Reset();
  return out;
}

CalibrationId Database::InsertCalibration(const CalibrationRow& c) {
  Prepare(
      "INSERT INTO calibrations (run_id, config_json, targets_json, status, gamma_hat_mj_m2,"
      " lo68_mj_m2, hi68_mj_m2, lo95_mj_m2, hi95_mj_m2, lo99_mj_m2, hi99_mj_m2, sigma_ln_gamma,"
      " covariance_json, response_model, dem_runs_used, wall_s, result_json) VALUES (?1, ?2, ?3,"
      " ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11, ?12, ?13, ?14, ?15, ?16, ?17)")
      .Bind(1, c.run_id)
      .Bind(2, c.config_json)
      .Bind(3, c.targets_json)
      .Bind(4, c.status)
      .Bind(5, c.gamma_hat_mj_m2)
      .Bind(6, c.lo68_mj_m2)
      .Bind(7, c.hi68_mj_m2)
      .Bind(8, c.lo95_mj_m2)
      .Bind(9, c.hi95_mj_m2)
      .Bind(10, c.lo99_mj_m2)
      .Bind(11, c.hi99_mj_m2)
      .Bind(12, c.sigma_ln_gamma)
      .Bind(13, c.covariance_json)
      .Bind(14, c.response_model)
      .Bind(15, c.dem_runs_used)
      .Bind(16, c.wall_s)
      .Bind(17, c.result_json)
      .Run();
  return sqlite3_last_insert_rowid(db_);
}

void Database::InsertCalibrationEvaluation(CalibrationId calibration,
                                           const CalibrationEvaluationRow& e) {
  Prepare(
      "INSERT INTO calibration_evaluations (calibration_id, run_id, condition, gamma_mj_m2, seed,"
      " stats_json, parameters_json) VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7)")
      .Bind(1, calibration)
      .Bind(2, e.run_id)
      .Bind(3, e.condition)
      .Bind(4, e.gamma_mj_m2)
      .Bind(5, e.seed)
      .Bind(6, e.stats_json)
      .Bind(7, e.parameters_json)
      .Run();
}

void Database::InsertBeamCalibration(const BeamCalibrationRow& b) {
  Prepare(
      "INSERT INTO beam_calibrations (run_id, config_json, result_json, beam_path) VALUES (?1, ?2,"
      " ?3, ?4)")
      .Bind(1, b.run_id)
      .Bind(2, b.config_json)
      .Bind(3, b.result_json)
      .Bind(4, b.beam_path)
      .Run();
}

void Database::PutStageEntry(const StageEntryRow& e) {
  Prepare(
      "INSERT OR REPLACE INTO stage_cache (key, stage, created_run_id, created_at, files_json)"
      " VALUES (?1, ?2, ?3, ?4, ?5)")
      .Bind(1, e.key)
      .Bind(2, e.stage)
      .Bind(3, e.created_run_id)
      .Bind(4, e.created_at.empty() ? NowIso() : e.created_at)
      .Bind(5, e.files_json)
      .Run();
}

namespace {
constexpr const char* kStageColumns =
    "SELECT key, stage, created_run_id, created_at, files_json FROM stage_cache";
}  // namespace

StageEntryRow Database::ReadStageEntry(Statement& s) {
  StageEntryRow e;
  e.key = s.Text(0);
  e.stage = s.Text(1);
  if (!s.IsNull(2)) e.created_run_id = s.Int(2);
  e.created_at = s.Text(3);
  e.files_json = s.Text(4);
  return e;
}

std::optional<StageEntryRow> Database::GetStageEntry(const std::string& key) {
  Statement& s = Prepare(std::string(kStageColumns) + " WHERE key = ?1");
  s.Bind(1, key);
  std::optional<StageEntryRow> out;
  if (s.Step()) out = ReadStageEntry(s);
  s.Reset();
  return out;
}

void Database::DeleteStageEntry(const std::string& key) {
  Prepare("DELETE FROM stage_cache WHERE key = ?1").Bind(1, key).Run();
}

std::vector<StageEntryRow> Database::ListStageEntries() {
  Statement& s = Prepare(std::string(kStageColumns) + " ORDER BY created_at, key");
  std::vector<StageEntryRow> out;
  while (s.Step()) out.push_back(ReadStageEntry(s));
  s.Reset();
  return out;
}

void Database::AddRunStage(RunId run, const std::string& stage, const std::string& key,
                           const std::string& outcome, std::optional<RunId> created_run_id,
                           const std::string& files_json) {
  Statement& s = Prepare(
      "INSERT OR REPLACE INTO run_stages (run_id, stage, key, outcome, created_run_id, "
      "files_json) VALUES (?1, ?2, ?3, ?4, ?5, ?6)");
  s.Bind(1, run).Bind(2, stage).Bind(3, key).Bind(4, outcome);
  if (created_run_id)
    s.Bind(5, *created_run_id);
  else
    s.BindNull(5);
  if (files_json.empty())
    s.BindNull(6);
  else
    s.Bind(6, files_json);
  s.Run();
}

std::vector<RunStageRow> Database::ListRunStages(RunId run) {
  Statement& s = Prepare(
      "SELECT s.stage, s.key, coalesce(s.created_run_id, c.created_run_id), "
      "coalesce(s.files_json, c.files_json) FROM run_stages s LEFT JOIN stage_cache c ON "
      "c.key = s.key WHERE s.run_id = ?1 ORDER BY s.stage");
  s.Bind(1, run);
  std::vector<RunStageRow> out;
  while (s.Step()) {
    RunStageRow r;
    r.stage = s.Text(0);
    r.key = s.Text(1);
    if (!s.IsNull(2)) r.created_run_id = s.Int(2);
    if (!s.IsNull(3)) r.files_json = s.Text(3);
    out.push_back(std::move(r));
  }
  s.Reset();
  return out;
}

std::vector<std::string> Database::StageKeysInUse() {
  Statement& s = Prepare("SELECT DISTINCT key FROM run_stages ORDER BY key");
  std::vector<std::string> out;
  while (s.Step()) out.push_back(s.Text(0));
  s.Reset();
  return out;
}

QueryResult Database::QueryReadOnly(const std::string& sql, std::int64_t max_rows,
                                    std::int64_t max_bytes, double max_seconds) {
  // A deadline checked every few thousand virtual-machine steps, cleared on the way out.
  struct Deadline {
    std::chrono::steady_clock::time_point at;
    bool passed = false;
  } deadline;
  if (max_seconds > 0) {
    deadline.at = std::chrono::steady_clock::now() +
                  std::chrono::duration_cast<std::chrono::steady_clock::duration>(
                      std::chrono::duration<double>(max_seconds));
    sqlite3_progress_handler(
        db_, 10000,
        [](void* p) {
          auto* d = static_cast<Deadline*>(p);
          d->passed = std::chrono::steady_clock::now() > d->at;
          return d->passed ? 1 : 0;
        },
        &deadline);
  }
  std::unique_ptr<sqlite3, void (*)(sqlite3*)> clear_handler(
      db_, [](sqlite3* h) { sqlite3_progress_handler(h, 0, nullptr, nullptr); });
  sqlite3_stmt* st = nullptr;
  const char* tail = nullptr;
  if (sqlite3_prepare_v2(db_, sql.c_str(), -1, &st, &tail) != SQLITE_OK) {
    Fail("preparing the query");
  }
  std::unique_ptr<sqlite3_stmt, int (*)(sqlite3_stmt*)> guard(st, sqlite3_finalize);
  if (!st) throw Error("empty query (give one SELECT statement)");
  // Whatever follows the first statement must be empty (comments and semicolons are).
  if (tail && *tail) {
    sqlite3_stmt* next = nullptr;
    if (sqlite3_prepare_v2(db_, tail, -1, &next, nullptr) != SQLITE_OK || next) {
      sqlite3_finalize(next);
      throw Error("give one statement only (found more after the first)");
    }
  }
  if (!sqlite3_stmt_readonly(st)) {
    throw Error("refused: '" + sql.substr(0, 60) + "' would write; db sql is read-only");
  }
  QueryResult r;
  const int cols = sqlite3_column_count(st);
  for (int c = 0; c < cols; ++c) r.columns.emplace_back(sqlite3_column_name(st, c));
  std::int64_t bytes = 0;
  for (;;) {
    const int rc = sqlite3_step(st);
    if (rc == SQLITE_DONE) break;
    if (deadline.passed) {
      throw Error("the query ran past its limit of " + std::to_string(max_seconds) +
                  " s (narrow it, or add a LIMIT)");
    }
    if (rc != SQLITE_ROW) Fail("running the query");
    if (static_cast<std::int64_t>(r.rows.size()) >= max_rows || bytes > max_bytes) {
      throw Error("the result has more than " + std::to_string(r.rows.size()) + " rows or " +
                  std::to_string(max_bytes >> 20) +
                  " MiB (add a LIMIT, or aggregate in the query)");
    }
    std::vector<std::optional<std::string>> row;
    std::vector<int> types;
    for (int c = 0; c < cols; ++c) {
      const int type = sqlite3_column_type(st, c);
      types.push_back(type);
      if (type == SQLITE_NULL) {
        row.emplace_back(std::nullopt);
      } else if (type == SQLITE_FLOAT) {
        // The shortest text that reads back as the same double (SQLite's own text keeps 15
        // significant digits, which does not always).
        char buf[32];
        const double v = sqlite3_column_double(st, c);
        const auto res = std::to_chars(buf, buf + sizeof buf, v);
        row.emplace_back(std::string(buf, res.ptr));
      } else {
        row.emplace_back(reinterpret_cast<const char*>(sqlite3_column_text(st, c)));
      }
      if (row.back()) bytes += static_cast<std::int64_t>(row.back()->size());
    }
    r.rows.push_back(std::move(row));
    r.types.push_back(std::move(types));
  }
  return r;
}

}  // namespace spreadlab::db
