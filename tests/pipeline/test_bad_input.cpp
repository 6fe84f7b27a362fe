// Bad input over every command, table-driven (DESIGN.md, "Bad input"): each case exits non-zero
// with one message that names the input and the fix, writes no output, and leaves the database
// as it was but for the one run it marks failed (a dump before and after is compared). Pixel
// defects within the limit are masked and counted instead.
#include <sqlite3.h>
#include <catch2/catch.hpp>

#include <H5Cpp.h>

#include <algorithm>
#include <filesystem>
#include <fstream>
#include <limits>
#include <map>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "cli_helpers.h"
#include "temp_dir.h"

namespace fs = std::filesystem;
using spreadlab::testing::Query;
using spreadlab::testing::Result;
namespace testing = spreadlab::testing;

namespace {

fs::path Dir() { return testing::TempDir("bad_input"); }

int Lines(const std::string& s) { return static_cast<int>(std::count(s.begin(), s.end(), '\n')); }

// Every row of every table but sqlite_sequence, as text, table by table; with `skip_runs_after`,
// the rows of runs above that id and the rows of other tables that belong to them are left out.
std::string Dump(const fs::path& db, std::int64_t skip_runs_after = -1) {
  sqlite3* h = nullptr;
  REQUIRE(sqlite3_open_v2(db.c_str(), &h, SQLITE_OPEN_READONLY, nullptr) == SQLITE_OK);
  std::vector<std::string> tables;
  {
    sqlite3_stmt* st = nullptr;
    sqlite3_prepare_v2(h,
                       "SELECT name FROM sqlite_master WHERE type = 'table' AND name <> "
                       "'sqlite_sequence' ORDER BY name",
                       -1, &st, nullptr);
    while (sqlite3_step(st) == SQLITE_ROW)
      tables.emplace_back(reinterpret_cast<const char*>(sqlite3_column_text(st, 0)));
    sqlite3_finalize(st);
  }
  std::string out;
  for (const auto& t : tables) {
    out += "== " + t + "\n";
    sqlite3_stmt* st = nullptr;
    REQUIRE(sqlite3_prepare_v2(h, ("SELECT * FROM " + t + " ORDER BY rowid").c_str(), -1, &st,
                               nullptr) == SQLITE_OK);
    const int n = sqlite3_column_count(st);
    int run_col = -1;
    for (int c = 0; c < n; ++c) {
      const std::string name = sqlite3_column_name(st, c);
      if ((t == "runs" && name == "id") || (t != "runs" && name == "run_id")) run_col = c;
    }
    while (sqlite3_step(st) == SQLITE_ROW) {
      if (skip_runs_after >= 0 && run_col >= 0 &&
          sqlite3_column_int64(st, run_col) > skip_runs_after)
        continue;
      for (int c = 0; c < n; ++c) {
        const unsigned char* v = sqlite3_column_text(st, c);
        if (c) out += '|';
        out += v ? reinterpret_cast<const char*>(v) : "NULL";
      }
      out += "\n";
    }
    sqlite3_finalize(st);
  }
  sqlite3_close(h);
  return out;
}

void WriteText(const fs::path& p, const std::string& text) { std::ofstream(p) << text; }

// The first third of a file, as a failed copy leaves it.
fs::path Truncated(const fs::path& from, const std::string& name) {
  const auto to = Dir() / name;
  std::ifstream in(from, std::ios::binary);
  std::vector<char> buf(fs::file_size(from) / 3);
  in.read(buf.data(), static_cast<std::streamsize>(buf.size()));
  std::ofstream(to, std::ios::binary).write(buf.data(), static_cast<std::streamsize>(buf.size()));
  return to;
}

// An HDF5 file with one 2-D dataset NAME of TYPE and a pixel_um attribute (a depth map's
// layout, or not).
fs::path H5With(const std::string& file, const std::string& name, const H5::PredType& type,
                std::vector<hsize_t> dims, double value) {
  const auto p = Dir() / file;
  H5::H5File f(p.string(), H5F_ACC_TRUNC);
  H5::DataSet d =
      f.createDataSet(name, type, H5::DataSpace(static_cast<int>(dims.size()), dims.data()));
  std::size_t n = 1;
  for (hsize_t k : dims) n *= k;
  std::vector<double> v(n, value);
  if (n) d.write(v.data(), H5::PredType::NATIVE_DOUBLE);
  const double pixel = 74.8;
  f.openGroup("/")
      .createAttribute("pixel_um", H5::PredType::IEEE_F64LE, H5::DataSpace(H5S_SCALAR))
      .write(H5::PredType::NATIVE_DOUBLE, &pixel);
  return p;
}

struct Case {
  std::string args;       // after `spreadlab`, before `--db`
  std::string must_name;  // the input the message names
  std::string must_fix;   // a word of the fix it gives (empty: the name is the fix)
  bool records = true;    // the command records a run (and marks it failed)
  bool takes_db = true;   // the command has --db
};

}  // namespace

TEST_CASE("every command refuses bad input with one message, no output and only a failed run") {
  const fs::path base = Dir() / "base.sqlite";
  auto setup = [&](const std::string& args) {
    const Result r = testing::RunSpreadlab(Dir(), args + " --db " + base.string());
    INFO(args << "\n" << r.err);
    REQUIRE(r.code == 0);
  };
  // A database with runs of several commands, and the good inputs the bad ones derive from.
  const fs::path frames = Dir() / "frames.h5", depth = Dir() / "depth.h5";
  setup("xray synth --random --nx 40 --ny 30 --frames 4 --seed 2 -o " + frames.string());
  setup("invert --frames " + frames.string() + " -o " + depth.string());
  setup("stats " + depth.string());
  const fs::path ex = fs::path(SPREADLAB_SOURCE_DIR) / "examples";
  const std::string collision = (ex / "collision.toml").string();
  const std::string tiny = (ex / "spread_blade45_ti64_tiny.toml").string();
  setup("simulate " + collision + " -o " + (Dir() / "collision.h5").string());

  const fs::path empty = Dir() / "empty.h5";
  std::ofstream(empty).close();
  const fs::path empty_toml = Dir() / "empty.toml";
  std::ofstream(empty_toml).close();
  const fs::path cut_frames = Truncated(frames, "cut_frames.h5");
  const fs::path cut_depth = Truncated(depth, "cut_depth.h5");
  const fs::path not_depth = H5With("not_depth.h5", "depht", H5::PredType::IEEE_F32LE, {4, 5}, 1);
  const fs::path rank3 = H5With("rank3.h5", "depth", H5::PredType::IEEE_F32LE, {2, 4, 5}, 1);
  const fs::path str_depth = Dir() / "str_depth.h5";
  {
    H5::H5File f(str_depth.string(), H5F_ACC_TRUNC);
    hsize_t dims[2] = {4, 5};
    f.createDataSet("depth", H5::StrType(H5::PredType::C_S1, 8), H5::DataSpace(2, dims));
  }
  const fs::path zero_depth = H5With("zero_depth.h5", "depth", H5::PredType::IEEE_F32LE, {0, 5}, 1);
  const fs::path nan_depth = H5With("nan_depth.h5", "depth", H5::PredType::IEEE_F32LE, {4, 5},
                                    std::numeric_limits<double>::quiet_NaN());
  const fs::path inf_depth = H5With("inf_depth.h5", "depth", H5::PredType::IEEE_F32LE, {4, 5},
                                    std::numeric_limits<double>::infinity());
  const fs::path float_frames = Dir() / "float_frames.h5";
  {
    H5::H5File f(float_frames.string(), H5F_ACC_TRUNC);
    hsize_t d[3] = {2, 4, 5};
    for (const char* role : {"bare", "layer", "dark_before"})
      f.createDataSet(role, H5::PredType::IEEE_F32LE, H5::DataSpace(3, d));
  }
  const fs::path zero_frames = Dir() / "zero_frames.h5";
  {
    H5::H5File f(zero_frames.string(), H5F_ACC_TRUNC);
    hsize_t d[3] = {2, 0, 0};
    for (const char* role : {"bare", "layer", "dark_before"})
      f.createDataSet(role, H5::PredType::STD_U16LE, H5::DataSpace(3, d));
  }
  // Every pixel dead: the bare frames of a good file set to 0.
  const fs::path black_frames = Dir() / "black_frames.h5";
  fs::copy_file(frames, black_frames);
  {
    H5::H5File f(black_frames.string(), H5F_ACC_RDWR);
    H5::DataSet bare = f.openDataSet("bare");
    hsize_t dims[3];
    bare.getSpace().getSimpleExtentDims(dims);
    std::vector<std::uint16_t> zeros(dims[0] * dims[1] * dims[2], 0);
    bare.write(zeros.data(), H5::PredType::NATIVE_UINT16);
  }
  const fs::path dead_frames = Dir() / "dead_frames.h5";
  setup("xray synth --random --nx 40 --ny 30 --frames 4 --dead-fraction 0.05 --hot-fraction 0 -o " +
        dead_frames.string());

  const auto d = [](const fs::path& p) { return p.string(); };
  const fs::path beam_type = Dir() / "beam_type.toml", beam_key = Dir() / "beam_key.toml",
                 beam_range = Dir() / "beam_range.toml", beam_element = Dir() / "beam_element.toml";
  WriteText(beam_type, "[spectrum]\nkv = \"fifty\"\n");
  WriteText(beam_key, "[spectrum]\nkvp = 50\n");
  WriteText(beam_range, "[spectrum]\nkv = -5\n");
  WriteText(beam_element, "[materials.foo]\nformula = \"Xq2O\"\ndensity_kg_m3 = 4000.0\n");
  const fs::path beam_fractions = Dir() / "beam_fractions.toml";
  WriteText(beam_fractions,
            "[materials.foo]\nelements = { Ti = 0.5, O = 0.2 }\ndensity_kg_m3 = 4000.0\n");
  auto scene_with = [&](const std::string& name, const std::string& from, const std::string& key,
                        const std::string& line) {
    std::ifstream in(from);
    std::string text, l;
    bool done = false;
    while (std::getline(in, l)) {
      if (!done && l.rfind(key + " ", 0) == 0) {
        l = line;
        done = true;
      }
      text += l + "\n";
    }
    REQUIRE(done);
    WriteText(Dir() / name, text);
    return (Dir() / name).string();
  };
  const std::string scene_key =
      scene_with("scene_key.toml", tiny, "stiffness_n_m", "stifness_n_m = 0.34");
  const std::string scene_type =
      scene_with("scene_type.toml", tiny, "particles", "particles = \"many\"");
  const std::string scene_range =
      scene_with("scene_range.toml", tiny, "restitution", "restitution = 1.5");
  const std::string scene_dt = scene_with("scene_dt.toml", tiny, "dt_factor", "dt_factor = 1.0");
  const fs::path calib_scene = Dir() / "calib_scene.toml";
  WriteText(calib_scene,
            "[calibration]\nbudget = 6\nseeds = [1]\n[[condition]]\nname = \"a\"\n"
            "scene = \"no_such_scene.toml\"\n[condition.synthetic]\n"
            "gamma_mj_m2 = 0.1\n");
  const fs::path foils_element = Dir() / "foils_element.toml";
  {
    std::string text = testing::Slurp(ex / "foils_ti64_synthetic.toml");
    const auto at = text.find("material = \"ti64\"");
    REQUIRE(at != std::string::npos);
    text.replace(at, 17, "material = \"unobtainium\"");
    WriteText(foils_element, text);
  }
  const fs::path pipe_cut = Dir() / "pipe_cut.toml", pipe_type = Dir() / "pipe_type.toml";
  WriteText(pipe_cut, "[[layer]]\nname = \"a\"\ndepth_map = \"" + d(cut_depth) +
                          "\"\n[calibration]\nbudget = 6\nseeds = [1]\n[[condition]]\nname = "
                          "\"a\"\nscene = \"" +
                          tiny + "\"\n");
  WriteText(pipe_type, "[[layer]]\nname = 5\ndepth_map = \"" + d(depth) +
                           "\"\n[calibration]\nbudget = 6\nseeds = [1]\n[[condition]]\nname = "
                           "\"a\"\nscene = \"" +
                           tiny + "\"\n");

  const std::string f = d(frames);
  const std::vector<Case> cases = {
      // xray
      {"xray curve --material unobtainium --depths 0:10:1", "unobtainium", "ti64", false, false},
      {"xray curve --material ti64 --depths 10:0:1", "--depths", "", false, false},
      {"xray curve --material ti64 --beam " + d(Dir() / "nobeam.toml"), "nobeam.toml", "path",
       false, false},
      {"xray curve --material ti64 --beam " + d(beam_type), "beam_type.toml:2", "kv", false, false},
      {"xray curve --material ti64 --beam " + d(beam_key), "beam_key.toml", "kvp", false, false},
      {"xray curve --material ti64 --beam " + d(beam_range), "beam_range.toml", "kv", false, false},
      {"xray curve --material ti64 --beam " + d(beam_element), "beam_element.toml", "Xq", false,
       false},
      {"xray curve --material ti64 --beam " + d(beam_fractions), "beam_fractions.toml", "1", false,
       false},
      {"xray synth --depth-map " + d(empty), "empty.h5", ""},
      {"xray synth --depth-map " + d(not_depth), "not_depth.h5", "depth"},
      {"xray synth --depth-map " + d(rank3), "rank3.h5", "rank"},
      {"xray synth --random --ny 0", "ny", ""},
      {"xray synth --random --photons -1", "photons", ""},
      // invert
      {"invert --frames " + d(cut_frames), "cut_frames.h5", ""},
      {"invert --frames " + d(zero_frames), "zero_frames.h5", ""},
      {"invert --frames " + d(float_frames), "float_frames.h5", "uint16"},
      {"invert --frames " + d(dead_frames) + " --max-masked-fraction 0.001", "above the limit",
       "max-masked-fraction"},
      {"invert --frames " + d(black_frames), "100.00 % of the pixels are masked",
       "max-masked-fraction"},
      {"invert --frames " + d(black_frames) + " --max-masked-fraction 1", "every pixel is masked",
       "check the frames"},
      {"invert --frames " + f + " --material nosuch", "nosuch", "ti64"},
      {"invert --frames " + f + " --pixel-um 0", "--pixel-um", ""},
      // stats
      {"stats " + d(Dir() / "missing.h5"), "missing.h5", "path"},
      {"stats " + d(empty), "empty.h5", ""},
      {"stats " + d(cut_depth), "cut_depth.h5", ""},
      {"stats " + d(not_depth), "not_depth.h5", "depth"},
      {"stats " + d(rank3), "rank3.h5", "rank"},
      {"stats " + d(str_depth), "str_depth.h5", "float32"},
      {"stats " + d(zero_depth), "zero_depth.h5", "empty"},
      {"stats " + d(nan_depth), "nan_depth.h5", "no valid pixel"},  // all pixels masked
      {"stats " + d(inf_depth), "inf_depth.h5", "no valid pixel"},
      {"stats " + d(depth) + " --window triangle", "triangle", "hann", false},
      {"stats " + d(depth) + " --nominal-um -5", "nominal", ""},
      // simulate, sweep
      {"simulate " + d(Dir() / "missing.toml"), "missing.toml", "path"},
      {"simulate " + d(empty_toml), "empty.toml", "copy it again"},
      {"simulate " + scene_key, "scene_key.toml", "stifness_n_m"},
      {"simulate " + scene_type, "scene_type.toml", "particles"},
      {"simulate " + scene_range, "scene_range.toml", "restitution"},
      {"simulate " + scene_dt, "critical step", "dem.dt_factor below"},
      {"simulate " + collision + " --set dem.surface_energy=100", "surface_energy",
       "raise dem.stiffness_n_m"},
      {"simulate " + collision + " --set dem.nosuch=1", "nosuch", ""},
      {"simulate " + collision + " --restart-from " + d(cut_depth), "cut_depth.h5", ""},
      // (sweep reads its scene before it records anything: a refusal leaves no run)
      {"sweep " + tiny + " --set dem.surface_energy=0.1,abc", "dem.surface_energy", "number",
       false},
      {"sweep " + d(Dir() / "missing.toml"), "missing.toml", "path", false},
      {"sweep " + tiny + " --seeds 0", "--seeds", "--help", false},
      // calibrate, calibrate-beam, run
      {"calibrate " + d(Dir() / "missing.toml"), "missing.toml", "path"},
      {"calibrate " + (ex / "calib_blade45_tiny.toml").string() + " --set calibration.budget=-1",
       "budget", ""},
      {"calibrate " + d(calib_scene), "no_such_scene.toml", ""},
      {"calibrate-beam " + d(foils_element), "unobtainium", "ti64"},
      {"calibrate-beam " + d(Dir() / "missing.toml"), "missing.toml", "path"},
      {"run " + d(Dir() / "missing.toml"), "missing.toml", "path", false},
      {"run " + d(pipe_cut), "cut_depth.h5", ""},
      {"run " + d(pipe_type), "pipe_type.toml", "name"},
      // reading the record
      {"rerun 999", "999", "", false},
      {"report 999 -o " + d(Dir() / "report_out"), "999", "", false},
      {"db show 999", "999", "", false},
      {"db export 999 -o " + d(Dir() / "export_out"), "999", "", false},
      {"db sql \"DELETE FROM runs\"", "DELETE FROM runs", "read-only", false},
      {"db sql \"SELEC id FROM runs\"", "SELEC", "", false},
      {"config defaults nosuch", "nosuch", "beam", false},
  };
  const std::string before = Dump(base);
  const std::int64_t last_run = std::stoll(Query(base, "SELECT max(id) FROM runs")[0]);
  for (std::size_t i = 0; i < cases.size(); ++i) {
    const Case& c = cases[i];
    const fs::path dir = Dir() / ("case" + std::to_string(i));
    fs::create_directories(dir);
    const fs::path db = dir / "runs.sqlite";
    fs::copy_file(base, db);
    const Result r = testing::RunSpreadlab(dir, c.args + (c.takes_db ? " --db runs.sqlite" : ""));
    INFO("case " << i << ": spreadlab " << c.args << "\nstderr: " << r.err);
    CHECK(r.code != 0);
    CHECK(Lines(r.err) == 1);
    CHECK(r.err.find(c.must_name) != std::string::npos);
    CHECK(r.err.find(c.must_fix) != std::string::npos);
    CHECK(r.err.find("internal error") == std::string::npos);
    // Nothing written beside the database and the captured output.
    std::vector<std::string> left;
    for (const auto& e : fs::directory_iterator(dir)) {
      const std::string name = e.path().filename().string();
      if (name != "runs.sqlite-wal" && name != "runs.sqlite-shm") left.push_back(name);  // SQLite's
    }
    std::sort(left.begin(), left.end());
    CHECK(left == std::vector<std::string>{"runs.sqlite", "stderr.txt", "stdout.txt"});
    for (const char* out : {"report_out", "export_out"}) CHECK(!fs::exists(Dir() / out));
    // The record: as it was, plus at most the one failed run of this command.
    CHECK(Query(db, "PRAGMA integrity_check") == std::vector<std::string>{"ok"});
    CHECK(Dump(db, last_run) == before);
    const auto added = Query(db, "SELECT status FROM runs WHERE id > " + std::to_string(last_run));
    CHECK(added == (c.records ? std::vector<std::string>{"failed"} : std::vector<std::string>{}));
  }
}

TEST_CASE("pixel defects within the limit are masked and counted, not errors") {
  // A depth map with NaN and infinite pixels: they are left out of the statistics and counted.
  const fs::path p = Dir() / "holes.h5";
  {
    H5::H5File f(p.string(), H5F_ACC_TRUNC);
    hsize_t dims[2] = {20, 30};
    std::vector<float> v(600, 50.0f);
    for (std::size_t i = 0; i < v.size(); ++i) v[i] += static_cast<float>(i % 11);
    v[7] = std::numeric_limits<float>::quiet_NaN();
    v[100] = std::numeric_limits<float>::infinity();
    v[333] = -std::numeric_limits<float>::infinity();
    f.createDataSet("depth", H5::PredType::IEEE_F32LE, H5::DataSpace(2, dims))
        .write(v.data(), H5::PredType::NATIVE_FLOAT);
    const double pixel = 74.8;
    f.openGroup("/")
        .createAttribute("pixel_um", H5::PredType::IEEE_F64LE, H5::DataSpace(H5S_SCALAR))
        .write(H5::PredType::NATIVE_DOUBLE, &pixel);
  }
  const Result r =
      testing::RunSpreadlab(Dir(), "stats " + p.string() + " --db holes.sqlite --json -");
  INFO(r.err);
  REQUIRE(r.code == 0);
  const auto j = nlohmann::json::parse(r.out)["layers"][0];
  CHECK(j["n_valid"].get<int>() == 597);
  CHECK(j["masked_fraction"].get<double>() == Approx(3.0 / 600));
}
