// End-to-end: the spreadlab binary on good and bad input.
#include <sqlite3.h>
#include <unistd.h>
#include <catch2/catch.hpp>

#include <H5Cpp.h>

#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <sstream>
#include "cli_helpers.h"
#include "layer/depth_map.h"
#include "temp_dir.h"

using Catch::Contains;
using spreadlab::testing::Query;
using spreadlab::testing::Result;
using spreadlab::testing::Slurp;
namespace testing = spreadlab::testing;

namespace {

std::filesystem::path Dir() { return spreadlab::testing::TempDir("cli"); }

testing::Result Run(const std::string& args) { return testing::RunSpreadlab(Dir(), args); }

int Lines(const std::string& s) {
  int n = 0;
  for (char c : s) n += c == '\n';
  return n;
}

// Synthesises a small frame file once.
std::filesystem::path Frames() {
  static auto f = [] {
    auto p = Dir() / "frames.h5";
    const Result r =
        Run("xray synth --random --nx 48 --ny 40 --frames 6 --seed 3 --db setup.sqlite -o " +
            p.string());
    REQUIRE(r.code == 0);
    return p;
  }();
  return f;
}

}  // namespace

TEST_CASE("xray curve prints d_um,T CSV with T(0) = 1") {
  const Result r = Run("xray curve --material ti64 --depths 0:100:50");
  REQUIRE(r.code == 0);
  CHECK(r.out.rfind("d_um,T\n0,1\n50,0.87", 0) == 0);
  CHECK(Lines(r.out) == 4);
}

TEST_CASE("invert records its inputs and outputs with hashes and prints the statistics") {
  const auto db = Dir() / "good.sqlite";
  const auto out = Dir() / "good_depth.h5";
  const Result r = Run("invert --frames " + Frames().string() + " --material ti64 --db " +
                       db.string() + " -o " + out.string());
  INFO(r.err);
  REQUIRE(r.code == 0);
  CHECK(r.out.find("mean depth") != std::string::npos);
  CHECK(r.out.find("median σ") != std::string::npos);
  CHECK(std::filesystem::exists(out));
  CHECK(std::filesystem::exists(Dir() / "good_depth.png"));
  CHECK(Query(db, "SELECT status FROM runs") == std::vector<std::string>{"done"});
  CHECK(Query(db, "SELECT direction || ':' || role FROM run_files ORDER BY rowid") ==
        std::vector<std::string>{"in:bare", "out:depth_map", "out:quicklook"});
  const auto sha = Query(db, "SELECT sha256 FROM run_files WHERE role = 'depth_map'");
  REQUIRE(sha.size() == 1);
  CHECK(sha[0].size() == 64);
  CHECK(Query(db, "SELECT json_extract(config_json, '$.material') FROM runs") ==
        std::vector<std::string>{"ti64"});
  const Result v = Run("--version");
  CHECK(v.code == 0);
  CHECK(Query(db, "SELECT code_version FROM runs")[0] + "\n" == v.out);
}

TEST_CASE("file and config errors: one message naming the input, non-zero exit, nothing written") {
  // A truncated copy, a file with a wrong-rank and a wrong-dtype dataset, a bad beam file.
  const auto truncated = Dir() / "truncated.h5";
  {
    std::ifstream in(Frames(), std::ios::binary);
    std::vector<char> buf(std::filesystem::file_size(Frames()) / 3);
    in.read(buf.data(), static_cast<std::streamsize>(buf.size()));
    std::ofstream(truncated, std::ios::binary)
        .write(buf.data(), static_cast<std::streamsize>(buf.size()));
  }
  const auto shapes = Dir() / "shapes.h5";
  {
    H5::H5File f(shapes.string(), H5F_ACC_TRUNC);
    hsize_t d2[2] = {4, 4}, d3[3] = {2, 4, 4};
    f.createDataSet("bare", H5::PredType::STD_U16LE, H5::DataSpace(2, d2));
    f.createDataSet("layer", H5::PredType::IEEE_F32LE, H5::DataSpace(3, d3));
    f.createDataSet("dark_before", H5::PredType::STD_U16LE, H5::DataSpace(3, d3));
  }
  const auto bad_beam = Dir() / "bad_beam.toml";
  std::ofstream(bad_beam) << "[spectrum]\nkv = 50\ntube = 1\n";
  const auto empty = Dir() / "empty.tif";
  std::ofstream(empty).close();
  // A TIFF stack cut short, as a failed copy leaves it.
  REQUIRE(Run("xray synth --random --nx 40 --ny 30 --frames 4 --format tiff --db setup.sqlite -o " +
              (Dir() / "tiffs").string())
              .code == 0);
  const auto cut = Dir() / "cut.tif";
  {
    const auto full = Dir() / "tiffs" / "bare.tif";
    std::ifstream in(full, std::ios::binary);
    std::vector<char> buf(std::filesystem::file_size(full) * 2 / 3);
    in.read(buf.data(), static_cast<std::streamsize>(buf.size()));
    std::ofstream(cut, std::ios::binary)
        .write(buf.data(), static_cast<std::streamsize>(buf.size()));
  }
  const std::string tiffs = (Dir() / "tiffs").string();
  std::filesystem::create_directories(Dir() / "a_folder");
  const std::string f = Frames().string();
  struct Case {
    std::string args;
    std::string must_name;
  };
  const std::vector<Case> cases = {
      {"--frames " + (Dir() / "missing.h5").string(), "missing.h5"},
      {"--frames " + truncated.string(), "truncated.h5"},
      {"--bare " + shapes.string() + " --layer " + f + " --dark " + f, "rank 2"},
      {"--bare " + f + " --layer " + shapes.string() + " --dark " + f, "uint16"},
      {"--bare " + f + ":nosuch --layer " + f + " --dark " + f, "nosuch"},
      {"--bare " + empty.string() + " --layer " + f + " --dark " + f, "empty.tif"},
      {"--frames " + f + " --material unobtainium", "unobtainium"},
      {"--frames " + f + " --beam " + bad_beam.string(), "bad_beam.toml:3"},
      {"--frames " + f + " --beam " + (Dir() / "nobeam.toml").string(), "nobeam.toml"},
      {"--frames " + f + " --pixel-um -3", "--pixel-um"},
      {"--frames " + f + " --roi 0,0,500,500", "region of interest"},
      {"--bare " + cut.string() + " --layer " + tiffs + "/layer.tif --dark " + tiffs +
           "/dark_before.tif --gain-adc-per-photon 4",
       "truncated"},
      {"--frames " + tiffs + "/bare.tif", "--frames takes one HDF5 file"},
      {"--frames " + f + " --dark-after " + f, "not both"},
      {"--frames " + f + " --material alsi10mg", "contradicts the frame file's material"},
      {"--frames " + f + " --read-noise-adc 1 --json " +
           (Dir() / "no_such_dir" / "x.json").string(),
       "no_such_dir"},
  };
  for (std::size_t i = 0; i < cases.size(); ++i) {
    const auto db = Dir() / ("bad" + std::to_string(i) + ".sqlite");
    const auto out = Dir() / ("bad" + std::to_string(i) + ".h5");
    const Result r =
        Run("invert " + cases[i].args + " --db " + db.string() + " -o " + out.string());
    INFO("case " << i << ": " << cases[i].args << "\nstderr: " << r.err);
    CHECK(r.code != 0);
    CHECK(Lines(r.err) == 1);
    CHECK(r.err.find(cases[i].must_name) != std::string::npos);
    CHECK(!std::filesystem::exists(out));
    CHECK(!std::filesystem::exists(Dir() / ("bad" + std::to_string(i) + ".png")));
    CHECK(!std::filesystem::exists(Dir() / "spreadlab-out"));
    CHECK(Query(db, "SELECT status FROM runs") == std::vector<std::string>{"failed"});
    CHECK(Query(db, "SELECT count(*) FROM run_files WHERE direction = 'out'") ==
          std::vector<std::string>{"0"});
    CHECK(Query(db, "SELECT error FROM runs")[0] + "\n" ==
          r.err.substr(r.err.find(": error: ") + 9));
  }
}

TEST_CASE("masked pixels within the limit are counted and past the limit the run fails") {
  const auto frames = Dir() / "dead.h5";
  REQUIRE(
      Run("xray synth --random --nx 50 --ny 40 --frames 4 --dead-fraction 0.03 --hot-fraction 0 "
          "--db setup.sqlite -o " +
          frames.string())
          .code == 0);
  const auto db = Dir() / "dead.sqlite";
  const Result ok = Run("invert --frames " + frames.string() + " --db " + db.string() + " -o " +
                        (Dir() / "dead_ok.h5").string() + " --json -");
  INFO(ok.err);
  REQUIRE(ok.code == 0);
  const auto j = nlohmann::json::parse(ok.out);
  CHECK(j["masked"]["dead"].get<int>() > 20);
  CHECK(j["masked_fraction"].get<double>() < 0.05);
  const Result bad =
      Run("invert --frames " + frames.string() + " --max-masked-fraction 0.005 --db " +
          db.string() + " -o " + (Dir() / "dead_bad.h5").string());
  CHECK(bad.code != 0);
  CHECK(bad.err.find("above the limit") != std::string::npos);
  CHECK(!std::filesystem::exists(Dir() / "dead_bad.h5"));
  CHECK(Query(db, "SELECT status FROM runs ORDER BY id") ==
        std::vector<std::string>{"done", "failed"});
}

TEST_CASE("bad output paths and bad synth or run input are refused before any work") {
  const std::string f = Frames().string();
  std::filesystem::create_directories(Dir() / "out_folder");
  const auto map = Dir() / "map_ti64.h5";
  REQUIRE(Run("invert --frames " + f + " --db setup.sqlite -o " + map.string()).code == 0);
  struct Case {
    std::string args;
    std::string must_name;
  };
  const std::vector<Case> cases = {
      {"invert --frames " + f + " -o " + (Dir() / "depth.png").string(), "must end in .h5"},
      {"invert --frames " + f + " -o " + (Dir() / "out_folder").string(), "existing folder"},
      {"xray synth", "--depth-map FILE or --random"},
      {"xray synth --depth-map " + (Dir() / "nomap.h5").string(), "nomap.h5"},
      {"xray synth --depth-map " + map.string() + " --material alsi10mg",
       "contradicts the depth map"},
      {"xray synth --random --shift-px 1x2", "--shift-px"},
      {"xray synth --random --nx 0", "nx"},
      {"xray synth --random -o " + (Dir() / "out_folder").string(), "existing folder"},
      {"run --demo huge", "--demo 'huge'"},
  };
  for (std::size_t i = 0; i < cases.size(); ++i) {
    const auto db = Dir() / ("refuse" + std::to_string(i) + ".sqlite");
    const Result r = Run(cases[i].args + " --db " + db.string());
    INFO("case " << i << ": " << cases[i].args << "\nstderr: " << r.err);
    CHECK(r.code != 0);
    CHECK(Lines(r.err) == 1);
    CHECK(r.err.find(cases[i].must_name) != std::string::npos);
    CHECK(Query(db, "SELECT status FROM runs") == std::vector<std::string>{"failed"});
    CHECK(Query(db, "SELECT count(*) FROM run_files WHERE direction = 'out'") ==
          std::vector<std::string>{"0"});
    CHECK(!std::filesystem::exists(Dir() / "spreadlab-out"));
    CHECK(std::filesystem::is_empty(Dir() / "out_folder"));
  }
}

TEST_CASE(
    "with json to stdout only JSON is printed there, and db queries take the db flag after the "
    "subcommand") {
  const auto db = Dir() / "json.sqlite";
  const Result r = Run("invert --frames " + Frames().string() + " --db " + db.string() + " -o " +
                       (Dir() / "json_depth.h5").string() + " --json -");
  REQUIRE(r.code == 0);
  const auto j = nlohmann::json::parse(r.out);  // the whole of stdout
  CHECK(j["n_valid"].get<int>() > 0);
  CHECK(r.err.find("mean depth") != std::string::npos);  // the summary went to stderr
  const Result runs = Run("db runs --db " + db.string());
  CHECK(runs.code == 0);
  CHECK(runs.out.find("invert") != std::string::npos);
  const Result show = Run("db show 1 --format json --db " + db.string());
  CHECK(show.code == 0);
  CHECK(nlohmann::json::parse(show.out)["status"] == "done");
}

TEST_CASE("a TIFF folder written by xray synth inverts with --frames DIR like its HDF5 twin") {
  const auto dir = Dir() / "twin_tiff";
  const auto h5 = Dir() / "twin.h5";
  REQUIRE(Run("xray synth --random --nx 40 --ny 32 --frames 3 --seed 9 --format tiff --db "
              "setup.sqlite -o " +
              dir.string())
              .code == 0);
  REQUIRE(Run("xray synth --random --nx 40 --ny 32 --frames 3 --seed 9 --db setup.sqlite -o " +
              h5.string())
              .code == 0);
  const Result a = Run("invert --frames " + dir.string() + " --db setup.sqlite -o " +
                       (Dir() / "twin_a.h5").string() + " --json -");
  const Result b = Run("invert --frames " + h5.string() + " --db setup.sqlite -o " +
                       (Dir() / "twin_b.h5").string() + " --json -");
  INFO(a.err << b.err);
  REQUIRE(a.code == 0);
  REQUIRE(b.code == 0);
  const auto ja = nlohmann::json::parse(a.out), jb = nlohmann::json::parse(b.out);
  CHECK(ja["mean_um"] == jb["mean_um"]);
  CHECK(ja["median_sigma_um"] == jb["median_sigma_um"]);
  CHECK(ja["dark_interpolated"] == true);
}

TEST_CASE(
    "xray synth of a depth map file inverts back to that map's mean, material taken from it") {
  spreadlab::layer::DepthMap m;
  m.Resize(48, 40, false);
  for (std::size_t i = 0; i < m.size(); ++i) m.depth_um[i] = 20.0f + static_cast<float>(i % 7);
  m.material = "alsi10mg";
  m.pixel_um = 50;
  const auto map = Dir() / "known.h5";
  spreadlab::layer::WriteDepthMap(m, map);
  const auto frames = Dir() / "known_frames.h5";
  REQUIRE(Run("xray synth --depth-map " + map.string() + " --frames 8 --db setup.sqlite -o " +
              frames.string())
              .code == 0);
  const Result r = Run("invert --frames " + frames.string() + " --db setup.sqlite -o " +
                       (Dir() / "known_depth.h5").string() + " --json -");
  INFO(r.err);
  REQUIRE(r.code == 0);
  const auto j = nlohmann::json::parse(r.out);
  const double sigma_mean =
      j["median_sigma_um"].get<double>() / std::sqrt(j["n_valid"].get<double>());
  CHECK(j["mean_um"].get<double>() == Approx(23.0).margin(5 * sigma_mean + 0.05));
  const spreadlab::layer::DepthMap back = spreadlab::layer::ReadDepthMap(Dir() / "known_depth.h5");
  CHECK(back.material == "alsi10mg");  // from the frame file
  CHECK(back.pixel_um == 50);
}
