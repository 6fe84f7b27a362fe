// `spreadlab config defaults KIND` and the `spreadlab db` queries (no run is recorded).

#include <sqlite3.h>
#include <unistd.h>

#include <array>

#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <iostream>

#include "db/database.h"
#include "layer/error.h"
#include "pipeline/beam_config.h"
#include "pipeline/cli.h"
#include "pipeline/scene_config.h"
#include "pipeline/stage_cache.h"

namespace spreadlab::pipeline {

namespace {

struct DbArgs {
  std::string db = "spreadlab.sqlite";
  std::string format = "table";
};

// One CSV field (RFC 4180): quoted when it holds a comma, a quote or a line break; NULL empty.
std::string CsvField(const std::optional<std::string>& v) {
  if (!v) return "";
  if (v->find_first_of(",\"\r\n") == std::string::npos) return *v;
  std::string out = "\"";
  for (char c : *v) out += c == '"' ? std::string("\"\"") : std::string(1, c);
  return out + "\"";
}

// A query result as a JSON array of objects, each cell typed by its SQLite storage class
// (non-finite reals as null).
nlohmann::json RowsJson(const db::QueryResult& r) {
  nlohmann::json a = nlohmann::json::array();
  for (std::size_t i = 0; i < r.rows.size(); ++i) {
    nlohmann::json o = nlohmann::json::object();
    for (std::size_t c = 0; c < r.columns.size(); ++c) {
      const auto& v = r.rows[i][c];
      const int type = r.types[i][c];
      if (!v || type == SQLITE_NULL) {
        o[r.columns[c]] = nullptr;
      } else if (type == SQLITE_INTEGER) {
        o[r.columns[c]] = std::stoll(*v);
      } else if (type == SQLITE_FLOAT) {
        const double x = std::strtod(v->c_str(), nullptr);
        o[r.columns[c]] = std::isfinite(x) ? nlohmann::json(x) : nlohmann::json();
      } else {
        o[r.columns[c]] = *v;
      }
    }
    a.push_back(o);
  }
  return a;
}

// Prints a query result as an aligned table, CSV (header row) or JSON (RowsJson).
void Print(const db::QueryResult& r, const std::string& format) {
  if (format == "csv") {
    for (std::size_t c = 0; c < r.columns.size(); ++c)
      std::cout << (c ? "," : "") << CsvField(r.columns[c]);
    std::cout << "\n";
    for (const auto& row : r.rows) {
      for (std::size_t c = 0; c < row.size(); ++c) std::cout << (c ? "," : "") << CsvField(row[c]);
      std::cout << "\n";
    }
    return;
  }
  if (format == "json") {
    std::cout << RowsJson(r).dump(2) << "\n";
    return;
  }
  std::vector<std::size_t> width(r.columns.size());
  for (std::size_t c = 0; c < r.columns.size(); ++c) width[c] = r.columns[c].size();
  for (const auto& row : r.rows) {
    for (std::size_t c = 0; c < row.size(); ++c)
      width[c] = std::max(width[c], row[c] ? row[c]->size() : 1);
  }
  auto line = [&](auto get) {
    for (std::size_t c = 0; c < width.size(); ++c) {
      const std::string v = get(c);
      std::cout << (c ? "  " : "") << v
                << std::string(width[c] - std::min(width[c], v.size()), ' ');
    }
    std::cout << "\n";
  };
  line([&](std::size_t c) { return r.columns[c]; });
  line([&](std::size_t c) { return std::string(width[c], '-'); });
  for (const auto& row : r.rows)
    line([&](std::size_t c) { return row[c] ? *row[c] : std::string("-"); });
}

std::string Quote(const std::string& s) {
  std::string out = "'";
  for (char c : s) out += c == '\'' ? std::string("''") : std::string(1, c);
  return out + "'";
}

// Every statistic of run `id` and of its descendants, one CSV file per table, each written
// whole (to a temporary name, then renamed). Returns (file, rows) in the order written.
std::vector<std::pair<std::string, std::size_t>> ExportRunCsv(db::Database& d, std::int64_t id,
                                                              const std::string& dir) {
  std::error_code ec;
  std::filesystem::create_directories(dir, ec);
  if (ec || !std::filesystem::is_directory(dir)) {
    throw InputError("db export: cannot create the folder '" + dir + "' (" + ec.message() +
                     "); give a writable -o folder");
  }
  const std::string tree = "WITH RECURSIVE tree(id) AS (SELECT " + std::to_string(id) +
                           " UNION ALL SELECT r.id FROM runs r JOIN tree t ON r.parent_id = t.id) ";
  const std::string runs = "(SELECT id FROM tree)";
  const std::string layers = "(SELECT id FROM layers WHERE run_id IN " + runs + ")";
  const std::string sets = "(SELECT id FROM layer_sets WHERE run_id IN " + runs + ")";
  const std::string cals = "(SELECT id FROM calibrations WHERE run_id IN " + runs + ")";
  const std::vector<std::pair<std::string, std::string>> tables = {
      {"runs.csv",
       "SELECT id, parent_id, command, status, seed, started_at, ended_at, wall_s, code_version,"
       " config_sha256, error, config_json FROM runs WHERE id IN " +
           runs + " ORDER BY id"},
      {"run_files.csv",
       "SELECT run_id, direction, role, path, bytes, sha256 FROM run_files"
       " WHERE run_id IN " +
           runs + " ORDER BY run_id, rowid"},
      {"layers.csv",
       "SELECT l.id AS layer_id, l.run_id, l.source, l.material, l.tool, l.speed_mm_s,"
       " l.nominal_um, l.pixel_um, l.spreading_axis, l.nx, l.ny, s.mean_um, s.variance_um2,"
       " s.packing_fraction, s.coverage, s.coverage_threshold_um, s.n_valid, s.masked_fraction,"
       " s.filled_fraction, s.median_sigma_um, l.path, l.sha256 FROM layers l LEFT JOIN"
       " layer_stats s ON s.layer_id = l.id WHERE l.id IN " +
           layers + " ORDER BY l.id"},
      {"layer_cdf.csv", "SELECT layer_id, depth_um, p FROM layer_cdf WHERE layer_id IN " + layers +
                            " ORDER BY layer_id, depth_um"},
      {"layer_psd.csv",
       "SELECT layer_id, sector, k_lo_per_mm, k_hi_per_mm, variance_um2, density_um2_mm,"
       " density2d_um2_mm2, wave_vectors FROM layer_psd WHERE layer_id IN " +
           layers + " ORDER BY layer_id, sector, k_lo_per_mm"},
      {"layer_sets.csv", "SELECT * FROM layer_sets WHERE id IN " + sets + " ORDER BY id"},
      {"layer_set_members.csv",
       "SELECT * FROM layer_set_members WHERE set_id IN " + sets + " ORDER BY set_id, position"},
      {"layer_set_cdf.csv",
       "SELECT * FROM layer_set_cdf WHERE set_id IN " + sets + " ORDER BY set_id, depth_um"},
      {"layer_set_psd.csv", "SELECT * FROM layer_set_psd WHERE set_id IN " + sets +
                                " ORDER BY set_id, sector, k_lo_per_mm"},
      {"dem_runs.csv", "SELECT * FROM dem_runs WHERE run_id IN " + runs + " ORDER BY run_id"},
      {"calibrations.csv", "SELECT * FROM calibrations WHERE id IN " + cals + " ORDER BY id"},
      {"calibration_evaluations.csv",
       "SELECT * FROM calibration_evaluations WHERE"
       " calibration_id IN " +
           cals + " ORDER BY id"},
      {"beam_calibrations.csv",
       "SELECT * FROM beam_calibrations WHERE run_id IN " + runs + " ORDER BY id"}};
  std::vector<std::pair<std::string, std::size_t>> written;
  for (const auto& [name, sql] : tables) {
    const db::QueryResult r = d.QueryReadOnly(tree + sql);
    const std::filesystem::path out = std::filesystem::path(dir) / name;
    const std::filesystem::path tmp = std::filesystem::path(dir) / ("." + name + ".partial");
    {
      std::ofstream f(tmp, std::ios::binary);
      for (std::size_t c = 0; c < r.columns.size(); ++c)
        f << (c ? "," : "") << CsvField(r.columns[c]);
      f << "\r\n";
      for (const auto& row : r.rows) {
        for (std::size_t c = 0; c < row.size(); ++c) f << (c ? "," : "") << CsvField(row[c]);
        f << "\r\n";
      }
      f.flush();
      if (!f) {
        std::filesystem::remove(tmp, ec);
        throw InputError("db export: cannot write '" + out.string() +
                         "' (disk full or read-only?); give another -o folder");
      }
    }
    std::filesystem::rename(tmp, out);
    written.push_back({name, r.rows.size()});
  }
  return written;
}

CLI::App* DbSubcommand(CLI::App* parent, const char* name, const char* help, DbArgs& a) {
  CLI::App* s = parent->add_subcommand(name, help);
  s->add_option("--db", a.db, "SQLite database")->capture_default_str();
  s->add_option("--format", a.format, "table, csv or json")
      ->check(CLI::IsMember({"table", "csv", "json"}))
      ->capture_default_str();
  return s;
}

}  // namespace

void RegisterConfigCommands(CLI::App& app) {
  CLI::App* config = app.add_subcommand("config", "configuration helpers");
  config->require_subcommand(1);
  auto kind = std::make_shared<std::string>();
  CLI::App* d =
      config->add_subcommand("defaults", "print a complete default config, every key commented");
  d->add_option("kind", *kind, "beam, spread, calibrate or calibrate-beam")
      ->required()
      ->check(CLI::IsMember({"beam", "spread", "calibrate", "calibrate-beam"}));
  d->callback([kind] {
    std::cout << (*kind == "spread"      ? DefaultSpreadToml()
                  : *kind == "calibrate" ? DefaultCalibrateToml()
                  : *kind == "beam"      ? DefaultBeamToml()
                                         : DefaultFoilsToml());
  });
}

void RegisterCacheCommands(CLI::App& app) {
  CLI::App* cache = app.add_subcommand("cache", "the stage cache beside the database");
  cache->require_subcommand(1);
  auto db_path = std::make_shared<std::string>("spreadlab.sqlite");
  CLI::App* gc = cache->add_subcommand("gc", "remove the cached stage outputs no run refers to");
  gc->add_option("--db", *db_path, "SQLite database")->capture_default_str();
  gc->callback([db_path] {
    if (!std::filesystem::exists(*db_path))
      throw InputError("no database '" + *db_path + "' (give --db)");
    db::Database d = db::Database::Open(*db_path);
    const StageCache cache(*db_path);
    const auto [entries, bytes] = cache.CollectGarbage(d);
    std::printf("removed %d cache entr%s (%.1f MB) from %s\n", entries, entries == 1 ? "y" : "ies",
                static_cast<double>(bytes) / 1e6, cache.dir().c_str());
  });
}

void RegisterDbCommands(CLI::App& app) {
  CLI::App* dbc = app.add_subcommand("db", "query the database of runs (read-only)");
  dbc->require_subcommand(1);
  auto a = std::make_shared<DbArgs>();
  auto open = [a] {
    // Opened for writing once first, where it may be, so that runs whose process is gone show
    // as interrupted (and an older schema is brought up to date); then read-only.
    std::error_code ec;
    if (std::filesystem::is_regular_file(a->db, ec) && ::access(a->db.c_str(), W_OK) == 0) {
      try {
        (void)db::Database::Open(a->db);
      } catch (const db::Error&) {  // a read-only folder or a full disk: read as it is
      }
    }
    return db::Database::Open(a->db, db::Database::Mode::kReadOnly);
  };

  DbSubcommand(dbc, "runs", "list the runs", *a)->callback([a, open] {
    db::Database d = open();
    Print(d.QueryReadOnly(
              "SELECT id, parent_id, command, status, started_at, round(wall_s, 3) AS wall_s,"
              " seed, substr(config_sha256, 1, 16) AS config_sha256, code_version, error"
              " FROM runs ORDER BY id"),
          a->format);
  });

  auto filter = std::make_shared<std::array<std::string, 3>>();
  CLI::App* layers = DbSubcommand(dbc, "layers", "list the layers with their statistics", *a);
  layers->add_option("--material", (*filter)[0], "only this material");
  layers->add_option("--tool", (*filter)[1], "only this tool");
  layers->add_option("--source", (*filter)[2], "measured, synthetic or simulated");
  layers->callback([a, open, filter] {
    db::Database d = open();
    std::string where;
    const char* columns[] = {"l.material", "l.tool", "l.source"};
    for (int i = 0; i < 3; ++i) {
      if ((*filter)[i].empty()) continue;
      where += (where.empty() ? " WHERE " : " AND ") + std::string(columns[i]) + " = " +
               Quote((*filter)[i]);
    }
    Print(
        d.QueryReadOnly(
            "SELECT l.id, l.run_id, l.source, l.material, l.tool, l.speed_mm_s, l.nominal_um, "
            "l.pixel_um,"
            " l.nx, l.ny, round(s.mean_um, 4) AS mean_um, round(s.variance_um2, 4) AS variance_um2,"
            " round(s.packing_fraction, 5) AS packing_fraction, round(s.coverage, 5) AS coverage,"
            " s.n_valid, round(s.masked_fraction, 6) AS masked_fraction, l.path"
            " FROM layers l LEFT JOIN layer_stats s ON s.layer_id = l.id" +
            where + " ORDER BY l.id"),
        a->format);
  });

  auto id = std::make_shared<std::int64_t>(0);
  DbSubcommand(dbc, "calibrations", "list the calibrations of γ and of the beam path", *a)
      ->callback([a, open] {
        db::Database d = open();
        Print(d.QueryReadOnly(
                  "SELECT c.id, c.run_id, r.status AS run_status, c.status AS answer,"
                  " round(c.gamma_hat_mj_m2, 5) AS gamma_hat_mj_m2,"
                  " round(c.lo95_mj_m2, 5) AS lo95_mj_m2, round(c.hi95_mj_m2, 5) AS hi95_mj_m2,"
                  " c.dem_runs_used, round(c.wall_s, 1) AS wall_s, c.response_model"
                  " FROM calibrations c JOIN runs r ON r.id = c.run_id ORDER BY c.id"),
              a->format);
        Print(d.QueryReadOnly("SELECT b.id, b.run_id, b.beam_path,"
                              " json_extract(b.result_json, '$.foils') AS foils,"
                              " json_array_length(json_extract(b.result_json, '$.warnings'))"
                              " AS warnings FROM beam_calibrations b ORDER BY b.id"),
              a->format);
      });

  CLI::App* show = DbSubcommand(dbc, "show", "one run: its record, files, layers and sets", *a);
  show->add_option("run", *id, "run id")->required();
  show->callback([a, open, id] {
    db::Database d = open();
    auto r = d.GetRun(*id);
    if (!r) throw InputError("no run " + std::to_string(*id) + " in '" + a->db + "' (see db runs)");
    const std::string run = std::to_string(*id);
    if (a->format != "json") {
      std::cout << "run " << r->id << ": " << r->command << ", " << db::ToString(r->status)
                << (r->error.empty() ? "" : " (" + r->error + ")") << "\n"
                << "  started " << r->started_at << ", ended "
                << (r->ended_at.empty() ? "-" : r->ended_at) << ", " << r->wall_s << " s, code "
                << r->code_version << ", host " << r->host << ", pid " << r->pid
                << "\n  config sha256 " << r->config_sha256 << "\n  config " << r->config_json
                << "\n\nfiles:\n";
      Print(d.QueryReadOnly(
                "SELECT direction, role, bytes, sha256, path FROM run_files WHERE run_id = " + run +
                " ORDER BY rowid"),
            a->format);
      std::cout << "\nlayers:\n";
      Print(d.QueryReadOnly(
                "SELECT l.id, l.source, l.material, s.mean_um, s.variance_um2, s.packing_fraction,"
                " s.coverage, s.masked_fraction, l.path FROM layers l LEFT JOIN layer_stats s"
                " ON s.layer_id = l.id WHERE l.run_id = " +
                run + " ORDER BY l.id"),
            a->format);
      std::cout << "\nchild runs:\n";
      Print(d.QueryReadOnly("SELECT id, command, status FROM runs WHERE parent_id = " + run +
                            " ORDER BY id"),
            a->format);
      return;
    }
    nlohmann::json j = {{"id", r->id},
                        {"command", r->command},
                        {"status", db::ToString(r->status)},
                        {"config", nlohmann::json::parse(r->config_json)},
                        {"config_sha256", r->config_sha256},
                        {"code_version", r->code_version},
                        {"host", r->host},
                        {"pid", r->pid},
                        {"started_at", r->started_at},
                        {"ended_at", r->ended_at},
                        {"wall_s", r->wall_s},
                        {"error", r->error},
                        {"files", nlohmann::json::array()}};
    if (r->parent_id) j["parent_id"] = *r->parent_id;
    if (r->seed) j["seed"] = *r->seed;
    for (const db::RunFile& f : d.ListRunFiles(*id)) {
      j["files"].push_back({{"role", f.role},
                            {"direction", f.direction == db::Direction::kIn ? "in" : "out"},
                            {"path", f.path},
                            {"bytes", f.bytes},
                            {"sha256", f.sha256}});
    }
    // The layers and child runs, as the table shows them.
    auto rows = [&](const std::string& sql) { return RowsJson(d.QueryReadOnly(sql)); };
    j["layers"] = rows(
        "SELECT l.id, l.source, l.material, l.tool, s.mean_um, s.variance_um2, s.packing_fraction,"
        " s.coverage, s.masked_fraction, l.path FROM layers l LEFT JOIN layer_stats s"
        " ON s.layer_id = l.id WHERE l.run_id = " +
        run + " ORDER BY l.id");
    j["child_runs"] =
        rows("SELECT id, command, status FROM runs WHERE parent_id = " + run + " ORDER BY id");
    std::cout << j.dump(2) << "\n";
  });

  auto export_id = std::make_shared<std::int64_t>(0);
  auto export_dir = std::make_shared<std::string>();
  CLI::App* ex = dbc->add_subcommand(
      "export", "write every statistic of a run and of its child runs as CSV files");
  ex->add_option("run", *export_id, "run id")->required();
  ex->add_option("-o,--output", *export_dir, "folder for the CSV files")->required();
  ex->add_option("--db", a->db, "SQLite database")->capture_default_str();
  ex->callback([a, open, export_id, export_dir] {
    db::Database d = open();
    if (!d.GetRun(*export_id)) {
      throw InputError("no run " + std::to_string(*export_id) + " in '" + a->db +
                       "' (see db runs)");
    }
    const auto files = ExportRunCsv(d, *export_id, *export_dir);
    for (const auto& [name, rows] : files)
      std::cout << (std::filesystem::path(*export_dir) / name).string() << "  " << rows
                << " rows\n";
  });

  auto sql = std::make_shared<std::string>();
  CLI::App* q = DbSubcommand(dbc, "sql", "run one read-only SQL statement", *a);
  q->add_option("query", *sql, "a SELECT (or other read-only) statement")->required();
  q->callback([a, open, sql] {
    db::Database d = open();
    Print(d.QueryReadOnly(*sql), a->format);
  });
}

}  // namespace spreadlab::pipeline
