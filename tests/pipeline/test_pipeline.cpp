// `spreadlab run` end to end on the tiny demo: Ctrl-C marks the run interrupted; a run killed
// (-9) in its sweep stage is picked up from what it committed; a second run with nothing changed
// runs no stage; the report opens in headless Chromium with every picture; `report RUN` gives
// the same page; `rerun` gives identical output hashes and refuses a changed input; a pipeline
// file reruns only what a change reaches (the calibration's range: sweep, calibration,
// validation, report; a frame file: its inversion and everything downstream). Bad pipeline
// files name the file, line and key, and run nothing.
#include <catch2/catch.hpp>

#include <fcntl.h>
#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <regex>
#include <string>
#include <thread>

#include "cli_helpers.h"
#include "pipeline/config.h"
#include "temp_dir.h"

namespace testing = spreadlab::testing;
using testing::Query;
namespace fs = std::filesystem;

namespace {

// spreadlab ARGS started in `dir` (stdout and stderr to files); returns its pid.
pid_t Start(const fs::path& dir, const std::vector<std::string>& args) {
  const pid_t pid = fork();
  if (pid == 0) {
    if (chdir(dir.c_str()) != 0) _exit(127);
    const int out = open("bg_stdout.txt", O_WRONLY | O_CREAT | O_TRUNC, 0644);
    const int err = open("bg_stderr.txt", O_WRONLY | O_CREAT | O_TRUNC, 0644);
    dup2(out, 1);
    dup2(err, 2);
    std::vector<char*> argv;
    std::string exe = SPREADLAB_EXE;
    argv.push_back(exe.data());
    std::vector<std::string> copy = args;
    for (std::string& a : copy) argv.push_back(a.data());
    argv.push_back(nullptr);
    execv(exe.c_str(), argv.data());
    _exit(127);
  }
  return pid;
}

// Waits until `sql` (a count) is ≥ 1, polling; false after `seconds`.
bool WaitFor(const fs::path& db, const std::string& sql, double seconds) {
  const auto t0 = std::chrono::steady_clock::now();
  while (std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count() < seconds) {
    const auto rows = Query(db, sql);
    if (!rows.empty() && !rows[0].empty() && std::stol(rows[0]) >= 1) return true;
    std::this_thread::sleep_for(std::chrono::milliseconds(100));
  }
  return false;
}

// Kills a background run if the test ends before it does (a failed REQUIRE).
struct Reaper {
  pid_t pid;
  ~Reaper() {
    if (pid > 0 && kill(pid, 0) == 0) {
      kill(pid, SIGKILL);
      waitpid(pid, nullptr, 0);
    }
  }
};

int Wait(pid_t pid) {
  int status = 0;
  waitpid(pid, &status, 0);
  return status;
}

nlohmann::json RunJson(const fs::path& dir, const std::string& args) {
  const testing::Result r =
      testing::RunSpreadlab(dir, args + " --db p.sqlite --json - --quiet --threads 1");
  INFO(args << "\n" << r.err);
  REQUIRE(r.code == 0);
  return nlohmann::json::parse(r.out);
}

std::string Outcomes(const nlohmann::json& j, const std::vector<std::string>& stages) {
  std::string s;
  for (const std::string& st : stages) {
    if (!s.empty()) s += ",";
    s += j["stages"].value(st, std::string("-"));
  }
  return s;
}

std::string Sha(const fs::path& p) { return spreadlab::pipeline::Sha256File(p); }

}  // namespace

TEST_CASE("run: the tiny demo pipeline, interrupted, killed, cached, reported and rerun",
          "[slow]") {
  const fs::path dir = testing::TempDir("pipeline") / "demo";
  fs::create_directories(dir);
  const fs::path db = dir / "p.sqlite";
  // 1. Ctrl-C while the demo's layers are simulated: the run and its stage are interrupted.
  {
    const pid_t pid = Start(dir, {"run", "--demo", "tiny", "--db", "p.sqlite", "--threads", "1"});
    Reaper reaper{pid};
    REQUIRE(WaitFor(
        db, "SELECT count(*) FROM runs WHERE command = 'simulate' AND status = 'running'", 60));
    kill(pid, SIGINT);
    const int status = Wait(pid);
    reaper.pid = 0;
    CHECK(WIFEXITED(status));
    CHECK(WEXITSTATUS(status) == 130);
    CHECK(Query(db, "SELECT status FROM runs WHERE id = 1") ==
          std::vector<std::string>{"interrupted"});
    CHECK(Query(db, "SELECT count(*) FROM runs WHERE status IN ('running', 'failed')") ==
          std::vector<std::string>{"0"});
  }
  // 2. kill -9 once the sweep has committed a case.
  std::string killed;
  {
    const pid_t pid = Start(dir, {"run", "--demo", "tiny", "--db", "p.sqlite", "--threads", "1"});
    Reaper reaper{pid};
    REQUIRE(WaitFor(db,
                    "SELECT count(*) FROM runs c JOIN runs s ON c.parent_id = s.id WHERE "
                    "s.command = 'sweep' AND s.status = 'running' AND c.status = 'done'",
                    180));
    kill(pid, SIGKILL);
    Wait(pid);
    reaper.pid = 0;
    killed = Query(db, "SELECT max(id) FROM runs WHERE command = 'run'").at(0);
  }
  // 3. Run again: it finishes, picking up the sweep's committed cases.
  const nlohmann::json first = RunJson(dir, "run --demo tiny");
  const std::string id = first["run_id"].dump();
  CHECK(Query(db, "SELECT status FROM runs WHERE id = " + killed) ==
        std::vector<std::string>{"interrupted"});
  CHECK(Query(db, "PRAGMA integrity_check") == std::vector<std::string>{"ok"});
  CHECK(first["stages"]["sweep"] == "ran");
  const std::string sweep_run =
      Query(db, "SELECT id FROM runs WHERE command = 'sweep' AND parent_id = " + id).at(0);
  CHECK(std::stoi(Query(db, "SELECT count(*) FROM runs WHERE parent_id = " + sweep_run).at(0)) < 3);
  // The truth inside the 95 % interval, and the validation's figures.
  CHECK(first["truth_mj_m2"].get<double>() >= first["lo95_mj_m2"].get<double>());
  CHECK(first["truth_mj_m2"].get<double>() <= first["hi95_mj_m2"].get<double>());
  const nlohmann::json& v = first["validation"]["conditions"][0];
  CHECK(std::abs(v["mean_um"]["z"].get<double>()) < 4);
  CHECK(v["cdf"]["max_abs_difference"].get<double>() < 0.5);
  // 4. Nothing changed: no stage runs, no child run, the same outputs.
  {
    const testing::Result r =
        testing::RunSpreadlab(dir, "run --demo tiny --db p.sqlite --threads 1");
    REQUIRE(r.code == 0);
    CHECK_THAT(r.out, Catch::Contains("nothing changed"));
    const std::string id2 = Query(db, "SELECT max(id) FROM runs WHERE command = 'run'").at(0);
    CHECK(Query(db, "SELECT count(*) FROM runs WHERE parent_id = " + id2) ==
          std::vector<std::string>{"0"});
    CHECK(Query(db,
                "SELECT count(*) FROM run_files a JOIN run_files b ON a.role = b.role AND "
                "a.sha256 = b.sha256 AND a.direction = b.direction WHERE a.run_id = " +
                    id + " AND b.run_id = " + id2 + " AND a.direction = 'out'") ==
          Query(db, "SELECT count(*) FROM run_files WHERE direction = 'out' AND run_id = " + id));
  }
  // 5. The report opens in headless Chromium with every picture loaded, and is tall.
  const fs::path report = dir / "spreadlab-out" / id / "report" / "report.html";
  REQUIRE(fs::exists(report));
  {
    const std::string cmd =
        "chromium --headless --no-sandbox --disable-gpu --virtual-time-budget=5000 "
        "--dump-dom 'file://" +
        report.string() + "' > '" + (dir / "dom.html").string() + "' 2>/dev/null";
    REQUIRE(std::system(cmd.c_str()) == 0);
    const std::string dom = testing::Slurp(dir / "dom.html");
    std::smatch m;
    REQUIRE(std::regex_search(
        dom, m,
        std::regex("data-images=\"(\\d+)\" data-images-loaded=\"(\\d+)\" data-height=\"(\\d+)\"")));
    CHECK(m[1] == "5");
    CHECK(m[2] == m[1]);
    CHECK(std::stoi(m[3]) > 2000);
    // `report RUN` draws the same page from the record.
    const testing::Result r = testing::RunSpreadlab(dir, "report " + id + " -o rep --db p.sqlite");
    INFO(r.err);
    REQUIRE(r.code == 0);
    CHECK(Sha(dir / "rep" / "report.html") == Sha(report));
    CHECK(Sha(dir / "rep" / "maps.png") == Sha(report.parent_path() / "maps.png"));
  }
  // 6. rerun: every output identical (the report names its runs, so it alone may differ).
  {
    const testing::Result r =
        testing::RunSpreadlab(dir, "rerun " + id + " --db p.sqlite --quiet --threads 1");
    INFO(r.out << r.err);
    REQUIRE(r.code == 0);
    // Every recorded output but report.html has the same SHA-256.
    const std::string outputs =
        Query(db, "SELECT count(*) FROM run_files WHERE direction = 'out' AND run_id = " + id)
            .at(0);
    CHECK_THAT(r.out, Catch::Contains(std::to_string(std::stoi(outputs) - 1) +
                                      " outputs identical (report.html differs only"));
    CHECK_THAT(r.out, !Catch::Contains("DIFFERS"));
    // The rerun's report, drawn again from its record, is the page it wrote (its stages were
    // stored in no cache: their runs and files come from the run's own record).
    const std::string rerun = Query(db, "SELECT max(id) FROM runs WHERE command = 'rerun'").at(0);
    const testing::Result rr =
        testing::RunSpreadlab(dir, "report " + rerun + " -o rep3 --db p.sqlite");
    INFO(rr.err);
    REQUIRE(rr.code == 0);
    CHECK(Sha(dir / "rep3" / "report.html") ==
          Sha(dir / "spreadlab-out" / rerun / "report" / "report.html"));
  }
  // 7. One byte of an input changed: rerun names it and stops, recording nothing.
  {
    const fs::path scene = dir / "spreadlab-out" / id / "inputs" / "scene.toml";
    const std::string text = testing::Slurp(scene);
    {
      std::string changed = text;
      changed[3] = changed[3] == 'x' ? 'y' : 'x';  // inside the first comment
      std::ofstream f(scene, std::ios::binary);
      f << changed;
    }
    const std::string runs = Query(db, "SELECT count(*) FROM runs").at(0);
    const testing::Result r = testing::RunSpreadlab(dir, "rerun " + id + " --db p.sqlite");
    CHECK(r.code != 0);
    CHECK_THAT(r.err, Catch::Contains("scene.toml") && Catch::Contains("changed"));
    CHECK(Query(db, "SELECT count(*) FROM runs").at(0) == runs);
    std::ofstream f(scene, std::ios::binary);
    f << text;
  }
  // 8. The demo's pipeline as a user's file: moved frames are the same content (cached); a
  // changed range reruns the sweep onwards; a changed frame file its inversion onwards.
  {
    const fs::path user = dir / "user";
    fs::create_directories(user);
    std::string toml = testing::Slurp(dir / "spreadlab-out" / id / "inputs" / "pipeline.toml");
    fs::copy_file(dir / "spreadlab-out" / id / "inputs" / "scene.toml", user / "scene.toml");
    const std::regex frames("frames = \"([^\"]+)\"");
    int k = 0;
    std::string out;
    auto it = std::sregex_iterator(toml.begin(), toml.end(), frames);
    std::size_t last = 0;
    for (; it != std::sregex_iterator(); ++it) {
      ++k;
      const std::string name = std::string("f") + char('0' + k) + ".h5";
      fs::copy_file((*it)[1].str(), user / name);
      out += toml.substr(last, it->position() - last);
      out += "frames = \"" + name + "\"";
      last = it->position() + it->length();
    }
    out += toml.substr(last);
    REQUIRE(k == 2);
    std::ofstream(user / "pipeline.toml") << out;
    const std::vector<std::string> all = {"invert:layer1", "invert:layer2", "stats", "sweep",
                                          "calibrate",     "validate",      "report"};
    nlohmann::json j = RunJson(dir, "run user/pipeline.toml");
    CHECK(Outcomes(j, all) == "cached,cached,cached,cached,cached,cached,ran");
    j = RunJson(dir, "run user/pipeline.toml --set calibration.gamma_max_mj_m2=0.64");
    CHECK(Outcomes(j, all) == "cached,cached,cached,ran,ran,ran,ran");
    // Other frames for layer 2 (the same layer, another noise seed).
    const std::string layer =
        Query(db,
              "SELECT path FROM run_files WHERE role = 'depth_map' AND direction = 'in' AND "
              "path LIKE '%layer-102.h5' LIMIT 1")
            .at(0);
    const testing::Result s = testing::RunSpreadlab(
        dir, "xray synth --depth-map '" + layer +
                 "' --frames 16 --seed 7 -o user/f2.h5 --db p.sqlite --quiet");
    INFO(s.err);
    REQUIRE(s.code == 0);
    j = RunJson(dir, "run user/pipeline.toml");
    CHECK(Outcomes(j, all) == "cached,ran,ran,cached,ran,ran,ran");
    CHECK_FALSE(j["stages"].contains("beam"));  // no foils: no beam-path calibration
    // A cached file changed on disk is noticed: only its stage runs again (to the same bytes).
    {
      const std::string key =
          Query(db, "SELECT key FROM run_stages WHERE stage = 'stats' AND run_id = " +
                        j["run_id"].dump())
              .at(0);
      std::ofstream(dir / "spreadlab-cache" / "stages" / key / "stats.json", std::ios::app) << " ";
      j = RunJson(dir, "run user/pipeline.toml");
      CHECK(Outcomes(j, all) == "cached,cached,ran,cached,cached,cached,cached");
    }
    // Foils given: the beam path is calibrated first, and every inversion uses it.
    j = RunJson(dir, "run user/pipeline.toml --set 'beam.foils=\"" +
                         std::string(SPREADLAB_SOURCE_DIR) +
                         "/examples/foils_ti64_synthetic.toml\"'");
    CHECK(j["stages"].value("beam", "-") == "ran");
    CHECK(Outcomes(j, all) == "ran,ran,ran,cached,ran,ran,ran");
    CHECK(Query(db, "SELECT count(*) FROM runs WHERE command = 'calibrate-beam' AND parent_id = " +
                        j["run_id"].dump()) == std::vector<std::string>{"1"});
  }
  CHECK(Query(db, "PRAGMA integrity_check") == std::vector<std::string>{"ok"});
  // 9. Every cache entry is referred to by some run: gc keeps them all. Then forget the last
  // run's use of its entries and leave a stray folder (a stage killed while writing): gc
  // removes the entries only that run used, and the folder, and keeps the rest.
  testing::Result gc = testing::RunSpreadlab(dir, "cache gc --db p.sqlite");
  REQUIRE(gc.code == 0);
  CHECK_THAT(gc.out, Catch::Contains("removed 0 cache entries"));
  const std::string last = Query(db, "SELECT max(run_id) FROM run_stages").at(0);
  const std::vector<std::string> only =
      Query(db, "SELECT key FROM run_stages WHERE run_id = " + last +
                    " AND key NOT IN (SELECT key FROM run_stages WHERE run_id <> " + last + ")");
  REQUIRE(only.size() >= 4);
  const std::string kept = Query(db, "SELECT count(*) FROM stage_cache").at(0);
  const fs::path stages = dir / "spreadlab-cache" / "stages";
  {
    sqlite3* h = nullptr;
    REQUIRE(sqlite3_open(db.c_str(), &h) == SQLITE_OK);
    REQUIRE(sqlite3_exec(h, ("DELETE FROM run_stages WHERE run_id = " + last).c_str(), nullptr,
                         nullptr, nullptr) == SQLITE_OK);
    sqlite3_close(h);
  }
  fs::create_directories(stages / "stray");
  gc = testing::RunSpreadlab(dir, "cache gc --db p.sqlite");
  REQUIRE(gc.code == 0);
  CHECK_THAT(gc.out,
             Catch::Contains("removed " + std::to_string(only.size() + 1) + " cache entries"));
  for (const std::string& k : only) CHECK_FALSE(fs::exists(stages / k));
  CHECK_FALSE(fs::exists(stages / "stray"));
  CHECK(std::stoul(Query(db, "SELECT count(*) FROM stage_cache").at(0)) ==
        std::stoul(kept) - only.size());
  CHECK(Query(db, "PRAGMA integrity_check") == std::vector<std::string>{"ok"});
}

TEST_CASE("run: a bad pipeline file names the file, line and key, and runs nothing") {
  const fs::path dir = testing::TempDir("pipeline") / "bad";
  fs::create_directories(dir);
  REQUIRE(
      testing::RunSpreadlab(
          dir, "xray synth --random --nx 16 --ny 16 --frames 2 -o f.h5 --db setup.sqlite --quiet")
          .code == 0);
  const std::string scene =
      std::string(SPREADLAB_SOURCE_DIR) + "/examples/spread_blade45_ti64_tiny.toml";
  auto file = [&](const std::string& layer2, const std::string& calibration,
                  const std::string& extra) {
    return "[[layer]]\nname = \"a\"\nframes = \"f.h5\"\n\n[[layer]]\nname = \"b\"\n" + layer2 +
           "\n\n[calibration]\n" + calibration + "\nseeds = [1]\n\n[[condition]]\nscene = \"" +
           scene + "\"\n" + extra + "\n";
  };
  struct Case {
    std::string text, line, key;
  };
  const std::vector<Case> cases = {
      {file("frames = \"f.h5\"", "budget = 6", "[validation]\nseeds = [201]\nnoise_level = 2"),
       ":17:", "validation.noise_level"},
      {file("frames = \"f.h5\"", "budget = \"six\"", ""), ":10:", "calibration.budget"},
      {file("frames = \"nope.h5\"", "budget = 6", ""), ":7:", "layer[2].frames"},
      {file("frames = \"f.h5\"\npixel_um = -1.0", "budget = 6", ""), ":8:", "layer[2].pixel_um"},
      {file("frames = \"f.h5\"\ntransmission = \"f.h5\"", "budget = 6", ""),
       ":8:", "layer[2].transmission"},
  };
  for (std::size_t i = 0; i < cases.size(); ++i) {
    const std::string db = "bad" + std::to_string(i) + ".sqlite";
    std::ofstream(dir / "pipeline.toml") << cases[i].text;
    const testing::Result r = testing::RunSpreadlab(dir, "run pipeline.toml --db " + db);
    INFO("case " << i << "\n" << cases[i].text << "\nstderr: " << r.err);
    CHECK(r.code != 0);
    CHECK(std::count(r.err.begin(), r.err.end(), '\n') == 1);
    CHECK_THAT(r.err, Catch::Contains("pipeline.toml" + cases[i].line) &&
                          Catch::Contains("'" + cases[i].key + "'"));
    CHECK(Query(dir / db, "SELECT command || ':' || status FROM runs") ==
          std::vector<std::string>{"run:failed"});
  }
}
