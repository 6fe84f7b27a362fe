// `spreadlab db export RUN -o dir/`: every statistic of a run and its child runs as CSV, values
// exact (they read back as the stored doubles), fields quoted where they must be, and a run that
// does not exist refused with a message.
#include <catch2/catch.hpp>

#include <sqlite3.h>

#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <sstream>
#include <string>
#include <vector>

#include "cli_helpers.h"
#include "temp_dir.h"

namespace testing = spreadlab::testing;
using testing::Query;

namespace {

// The fields of one CSV line (RFC 4180 quoting; no line breaks inside fields here).
std::vector<std::string> Fields(const std::string& line) {
  std::vector<std::string> out(1);
  bool quoted = false;
  for (std::size_t i = 0; i < line.size(); ++i) {
    const char c = line[i];
    if (quoted) {
      if (c == '"' && i + 1 < line.size() && line[i + 1] == '"') {
        out.back() += '"';
        ++i;
      } else if (c == '"') {
        quoted = false;
      } else {
        out.back() += c;
      }
    } else if (c == '"') {
      quoted = true;
    } else if (c == ',') {
      out.emplace_back();
    } else if (c != '\r') {
      out.back() += c;
    }
  }
  return out;
}

std::vector<std::vector<std::string>> ReadCsv(const std::filesystem::path& p) {
  std::istringstream in(testing::Slurp(p));
  std::vector<std::vector<std::string>> rows;
  for (std::string line; std::getline(in, line);) rows.push_back(Fields(line));
  return rows;
}

// One REAL of the database, read as a double through the C API.
double StoredDouble(const std::filesystem::path& db, const std::string& sql) {
  sqlite3* h = nullptr;
  sqlite3_open_v2(db.c_str(), &h, SQLITE_OPEN_READONLY, nullptr);
  sqlite3_stmt* st = nullptr;
  double v = std::nan("");
  if (sqlite3_prepare_v2(h, sql.c_str(), -1, &st, nullptr) == SQLITE_OK &&
      sqlite3_step(st) == SQLITE_ROW)
    v = sqlite3_column_double(st, 0);
  sqlite3_finalize(st);
  sqlite3_close(h);
  return v;
}

std::size_t Column(const std::vector<std::string>& header, const std::string& name) {
  for (std::size_t i = 0; i < header.size(); ++i)
    if (header[i] == name) return i;
  FAIL("no column " << name);
  return 0;
}

}  // namespace

TEST_CASE("db export writes a run's statistics and its children's as exact CSV", "[slow]") {
  const auto dir = testing::TempDir("export") / "good";
  std::filesystem::create_directories(dir);
  // A sweep of two cases on the tiny scene: a parent run and two children, each with a layer.
  const testing::Result run = testing::RunSpreadlab(
      dir, "sweep " + std::string(SPREADLAB_SOURCE_DIR) +
               "/examples/spread_blade45_ti64_tiny.toml --set dem.surface_energy=0.04,0.08 "
               "--set output.snapshot=false --db e.sqlite --quiet");
  INFO(run.err);
  REQUIRE(run.code == 0);
  const auto db = dir / "e.sqlite";
  const testing::Result ex = testing::RunSpreadlab(dir, "db export 1 -o csv --db e.sqlite");
  INFO(ex.err);
  REQUIRE(ex.code == 0);
  CHECK_THAT(ex.out, Catch::Contains("layers.csv  2 rows"));
  // The run and both children.
  const auto runs = ReadCsv(dir / "csv" / "runs.csv");
  REQUIRE(runs.size() == 4);
  CHECK(runs[1][Column(runs[0], "command")] == "sweep");
  // The config JSON (commas, quotes) survives the quoting.
  const std::string config = runs[1][Column(runs[0], "config_json")];
  CHECK(config == Query(db, "SELECT config_json FROM runs WHERE id = 1").at(0));
  // The layer's statistics read back as the very doubles stored.
  const auto layers = ReadCsv(dir / "csv" / "layers.csv");
  REQUIRE(layers.size() == 3);
  const std::string first = layers[1][Column(layers[0], "layer_id")];
  for (const char* c : {"mean_um", "variance_um2", "packing_fraction", "masked_fraction"}) {
    INFO(c);
    const double exported = std::strtod(layers[1][Column(layers[0], c)].c_str(), nullptr);
    const double stored = StoredDouble(
        db, std::string("SELECT ") + c + " FROM layer_stats WHERE layer_id = " + first);
    CHECK(exported == stored);
  }
  // Every CDF point and PSD band of the layer, with the header.
  CHECK(ReadCsv(dir / "csv" / "layer_cdf.csv").size() - 1 ==
        std::stoul(Query(db, "SELECT count(*) FROM layer_cdf").at(0)));
  const auto psd = ReadCsv(dir / "csv" / "layer_psd.csv");
  CHECK(psd.size() - 1 == std::stoul(Query(db, "SELECT count(*) FROM layer_psd").at(0)));
  double band_sum = 0.0;
  for (std::size_t i = 1; i < psd.size(); ++i) {
    if (psd[i][Column(psd[0], "sector")] == "all" && psd[i][Column(psd[0], "layer_id")] == first)
      band_sum += std::strtod(psd[i][Column(psd[0], "variance_um2")].c_str(), nullptr);
  }
  // The 'all' bands sum to the variance (Parseval), as in the database.
  CHECK(band_sum ==
        Approx(std::strtod(layers[1][Column(layers[0], "variance_um2")].c_str(), nullptr))
            .epsilon(1e-9));
  // Tables with nothing for this run still come with their header.
  const auto cal = ReadCsv(dir / "csv" / "calibrations.csv");
  REQUIRE(cal.size() == 1);
  CHECK(cal[0][0] == "id");
  // A child run exports only its own part.
  REQUIRE(testing::RunSpreadlab(dir, "db export 2 -o child --db e.sqlite").code == 0);
  CHECK(ReadCsv(dir / "child" / "runs.csv").size() == 2);
  CHECK(ReadCsv(dir / "child" / "layers.csv").size() == 2);  // the header and its layer
}

TEST_CASE("db export refuses a run that is not in the database") {
  const auto dir = testing::TempDir("export") / "bad";
  std::filesystem::create_directories(dir);
  REQUIRE(testing::RunSpreadlab(
              dir, "xray synth --random --nx 16 --ny 16 --frames 2 -o f.h5 --db e.sqlite --quiet")
              .code == 0);
  const testing::Result r = testing::RunSpreadlab(dir, "db export 99 -o csv --db e.sqlite");
  CHECK(r.code != 0);
  CHECK_THAT(r.err, Catch::Contains("no run 99"));
  CHECK_FALSE(std::filesystem::exists(dir / "csv"));
}
