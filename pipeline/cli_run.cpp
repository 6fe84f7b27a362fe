// `spreadlab run [pipeline.toml]`: the main job (pipeline.h); with no file, the built-in demo.
// `spreadlab rerun RUN`: repeats a recorded run from its stored config, taking nothing from
// the caches, after checking its inputs, and compares its outputs with the recorded ones.
// `spreadlab bench`: the quick benchmarks of every module, one table.

#include <sys/wait.h>
#include <unistd.h>

#include <chrono>

#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <iterator>
#include <map>

#include "layer/depth_map.h"
#include "layer/error.h"
#include "pipeline/cli.h"
#include "pipeline/config.h"
#include "pipeline/pipeline.h"
#include "pipeline/report.h"

namespace spreadlab::pipeline {

namespace fs = std::filesystem;

namespace {

struct RunArgs {
  CommonOptions common;
  std::string file;
  std::string demo = "default";
  std::vector<std::string> sets;
};

void RefuseMpi(const char* command) {
  if (std::getenv("OMPI_COMM_WORLD_SIZE") || std::getenv("PMIX_RANK"))
    throw InputError(std::string(command) +
                     " runs as one process; fan its DEM runs out with `mpirun -n N spreadlab "
                     "calibrate …` or `sweep` instead");
}

std::string Describe(double v) {
  char b[32];
  std::snprintf(b, sizeof b, "%.4g", v);
  return b;
}

}  // namespace

db::RunId ExecuteRun(const nlohmann::json& config, const PipelineRunOptions& options,
                     const std::string& command, std::optional<db::RunId> rerun_of) {
  RefuseMpi(command.c_str());
  InstallInterruptHandler();
  ApplyThreads(options.common);
  RunRecorder record(options.common.db, command, ArgvJson());
  db::RunId id = record.id();
  RecordOutcome(record, [&] {
    CheckJsonTarget(options.common);
    if (config.contains("demo")) DemoSceneToml(config["demo"].get<std::string>());  // a known demo
    const fs::path dir =
        options.common.output.empty() ? RunDir(record.id()) : fs::path(options.common.output);
    fs::create_directories(dir);
    nlohmann::json stored = config;
    if (rerun_of) stored["rerun_of"] = *rerun_of;
    PipelineOutcome out;
    std::string title;
    if (config.contains("demo")) {
      const std::string demo = config["demo"].get<std::string>();
      record.SetConfig(stored);
      nlohmann::json c;
      out = RunDemoPipeline(demo, options, record, dir, c);
      title = "spreadlab demo (" + demo + "): Ti-6Al-4V, 45° blade, synthetic measured layers";
    } else {
      const nlohmann::json& p = config.at("pipeline");
      const std::string file = p.at("file").get<std::string>();
      const std::vector<std::string> sets = p.at("sets").get<std::vector<std::string>>();
      const PipelineSpec spec = LoadPipeline(file, sets);
      stored["spec"] = spec.json;
      record.SetConfig(stored);
      out = RunPipeline(spec, options, record, dir);
      title = "spreadlab run " + file;
    }
    std::string text;
    Appendf(text, "%s\n", title.c_str());
    Appendf(text, "  γ̂ = %s mJ/m², 95 %%: %s\n", Describe(out.gamma_hat_mj_m2).c_str(),
            out.interval95.c_str());
    if (config.contains("demo")) {
      const double t = DemoTruthMjM2();
      const bool inside = t >= out.lo95_mj_m2 && t <= out.hi95_mj_m2;
      Appendf(text, "  truth (hidden from the calibration): γ = %s mJ/m², %s the 95 %% interval\n",
              Describe(t).c_str(), inside ? "inside" : "OUTSIDE");
    }
    for (const nlohmann::json& c : out.validation["conditions"]) {
      Appendf(text,
              "  validation %s at γ̂: mean %.2f vs measured %.2f µm (z %.2f), variance %.1f vs "
              "%.1f µm² (z %.2f), CDF max |Δp| %.3f\n",
              c["name"].get<std::string>().c_str(), c["mean_um"]["simulated"].get<double>(),
              c["mean_um"]["measured"].get<double>(),
              c["mean_um"]["z"].is_number() ? c["mean_um"]["z"].get<double>() : NAN,
              c["variance_um2"]["simulated"].get<double>(),
              c["variance_um2"]["measured"].get<double>(),
              c["variance_um2"]["z"].is_number() ? c["variance_um2"]["z"].get<double>() : NAN,
              c["cdf"]["max_abs_difference"].get<double>());
    }
    std::string ran, found;
    for (const auto& [name, cached] : out.stages) {
      std::string& list = cached ? found : ran;
      list += (list.empty() ? "" : ", ") + name;
    }
    if (ran.empty())
      Appendf(text, "  nothing changed: every stage (%s) from the cache\n", found.c_str());
    else
      Appendf(text, "  stages run: %s%s%s\n", ran.c_str(),
              found.empty() ? "" : "; from the cache: ", found.c_str());
    Appendf(text, "  report: %s\n", out.report.c_str());
    Appendf(text, "  run %lld, outputs in %s\n", static_cast<long long>(record.id()), dir.c_str());
    nlohmann::json j = {{"run_id", record.id()},         {"gamma_hat_mj_m2", out.gamma_hat_mj_m2},
                        {"lo95_mj_m2", out.lo95_mj_m2},  {"hi95_mj_m2", out.hi95_mj_m2},
                        {"report", out.report.string()}, {"validation", out.validation}};
    if (config.contains("demo")) j["truth_mj_m2"] = DemoTruthMjM2();
    for (const auto& [name, cached] : out.stages) j["stages"][name] = cached ? "cached" : "ran";
    ReportAfterCommit(record, options.common, text, j);
  });
  return id;
}

namespace {

void Run(const RunArgs& a) {
  nlohmann::json config;
  if (a.file.empty()) {
    if (!a.sets.empty()) throw InputError("--set needs a pipeline file (the demo has none)");
    config = {{"demo", a.demo}};
  } else {
    if (!fs::is_regular_file(a.file))
      throw InputError("pipeline file '" + a.file + "' not found (check the path)");
    config = {{"pipeline",
               {{"file", fs::absolute(a.file).lexically_normal().string()}, {"sets", a.sets}}}};
  }
  PipelineRunOptions o;
  o.common = a.common;
  ExecuteRun(config, o, "run", std::nullopt);
}

// The largest numeric difference of two files of the same role: depth maps by their depths,
// JSON by every number in it; "" if neither applies.
std::string LargestDifference(const fs::path& a, const fs::path& b) {
  try {
    if (a.extension() == ".h5") {
      const layer::DepthMap x = layer::ReadDepthMap(a.string()),
                            y = layer::ReadDepthMap(b.string());
      if (x.depth_um.size() != y.depth_um.size()) return "maps of different sizes";
      double d = 0;
      for (std::size_t i = 0; i < x.depth_um.size(); ++i)
        if (x.mask[i] && y.mask[i])
          d = std::max(d, std::abs(double(x.depth_um[i]) - y.depth_um[i]));
      return "largest depth difference " + Describe(d) + " µm";
    }
    if (a.extension() == ".json") {
      auto read = [](const fs::path& p) { return nlohmann::json::parse(ReadTextFile(p)); };
      double d = 0;
      std::function<void(const nlohmann::json&, const nlohmann::json&)> walk =
          [&](const nlohmann::json& x, const nlohmann::json& y) {
            if (x.is_number() && y.is_number()) {
              d = std::max(d, std::abs(x.get<double>() - y.get<double>()));
            } else if (x.is_object() && y.is_object()) {
              for (const auto& [k, v] : x.items())
                if (y.contains(k)) walk(v, y[k]);
            } else if (x.is_array() && y.is_array()) {
              for (std::size_t i = 0; i < std::min(x.size(), y.size()); ++i) walk(x[i], y[i]);
            }
          };
      walk(read(a), read(b));
      return "largest numeric difference " + Describe(d);
    }
  } catch (const std::exception& e) {
    return std::string("not comparable: ") + e.what();
  }
  return "bytes differ";
}

struct RerunArgs {
  CommonOptions common;
  std::int64_t run = 0;
};

void Rerun(const RerunArgs& a) {
  nlohmann::json config;
  std::vector<db::RunFile> before;
  {
    db::Database db = db::Database::Open(a.common.db);
    const std::optional<db::RunRow> r = db.GetRun(a.run);
    if (!r)
      throw InputError("rerun: no run " + std::to_string(a.run) + " in " + a.common.db +
                       " (list them: spreadlab db runs)");
    if (r->command != "run" && r->command != "rerun")
      throw InputError("rerun: run " + std::to_string(a.run) + " is a '" + r->command +
                       "' run; rerun repeats `spreadlab run` runs");
    if (r->status != db::RunStatus::kDone)
      throw InputError(
          "rerun: run " + std::to_string(a.run) + " is " + db::ToString(r->status) +
          ", not done: it has no outputs to compare (run it again with spreadlab run)");
    config = nlohmann::json::parse(r->config_json);
    config.erase("rerun_of");
    config.erase("spec");
    before = db.ListRunFiles(a.run);
  }
  // Every input must still be what the run read.
  for (const db::RunFile& f : before) {
    if (f.direction != db::Direction::kIn) continue;
    if (!fs::is_regular_file(f.path))
      throw InputError("rerun: input '" + f.path + "' (" + f.role + ") of run " +
                       std::to_string(a.run) + " is gone; restore it to rerun");
    const std::string sha = Sha256File(f.path);
    if (sha != f.sha256)
      throw InputError("rerun: input '" + f.path + "' (" + f.role + ") has changed since run " +
                       std::to_string(a.run) + " (SHA-256 " + f.sha256.substr(0, 16) + "… then, " +
                       sha.substr(0, 16) + "… now); restore it, or start anew with spreadlab run");
  }
  PipelineRunOptions o;
  o.common = a.common;
  o.fresh = true;
  const db::RunId id = ExecuteRun(config, o, "rerun", a.run);
  db::Database db = db::Database::Open(a.common.db);
  std::map<std::string, db::RunFile> after;
  for (const db::RunFile& f : db.ListRunFiles(id))
    if (f.direction == db::Direction::kOut) after[f.role] = f;
  int same = 0, expected = 0;
  std::vector<std::string> differ;
  for (const db::RunFile& f : before) {
    if (f.direction != db::Direction::kOut) continue;
    auto it = after.find(f.role);
    if (it == after.end()) {
      differ.push_back(f.role + ": not written by the rerun");
      continue;
    }
    if (it->second.sha256 == f.sha256) {
      ++same;
    } else if (f.role == "report") {
      ++expected;  // it names the runs that computed each stage
    } else {
      differ.push_back(f.role + " (" + fs::path(f.path).filename().string() +
                       "): " + LargestDifference(f.path, it->second.path));
    }
  }
  std::string text;
  Appendf(text, "rerun %lld of run %lld: %d outputs identical", static_cast<long long>(id),
          static_cast<long long>(a.run), same);
  if (expected) Appendf(text, " (report.html differs only by the run ids it names)");
  Appendf(text, "\n");
  for (const std::string& d : differ) Appendf(text, "  DIFFERS %s\n", d.c_str());
  std::fputs(text.c_str(), stdout);  // the comparison is the answer, even with --quiet
  if (!differ.empty()) ExitCode() = 3;
}

// The benchmarks of every module in their quick mode, found beside this executable; each ends
// with a SUMMARY line (bench/summary.h), and the table is made of those.
struct BenchArgs {
  bool list = false, verbose = false;
};

void Bench(const BenchArgs& b) {
  const fs::path exe = fs::read_symlink("/proc/self/exe");
  const fs::path dir = exe.parent_path() / "bench";
  const std::vector<std::pair<std::string, std::string>> benches = {
      {"xray", "bench_xray_accuracy --quick"},
      {"xray", "bench_xray_throughput --quick"},
      {"layer", "bench_layer_stats --quick"},
      {"dem", "bench_dem --quick"},
      {"dem", "bench_dem_accuracy --quick"},
      {"dem", "bench_spread --quick"},
      {"calibration", "bench_calibration --quick --section coverage"}};
  struct Row {
    std::string module, name, speed, error, status;
    double wall_s = 0;
  };
  std::vector<Row> rows;
  int failed = 0;
  for (const auto& [module, cmd] : benches) {
    const std::string name = cmd.substr(0, cmd.find(' '));
    const fs::path bin = dir / name;
    if (b.list) {
      std::printf("%-12s %s\n", module.c_str(), (bin.string() + cmd.substr(name.size())).c_str());
      continue;
    }
    Row row{module, name, "—", "—", "ok"};
    if (!fs::exists(bin)) {
      row.status = "not built";
      ++failed;
      rows.push_back(row);
      continue;
    }
    std::fprintf(stderr, "spreadlab bench: %s …\n", cmd.c_str());
    const auto t0 = std::chrono::steady_clock::now();
    const std::string line = "'" + bin.string() + "'" + cmd.substr(name.size()) + " 2>&1";
    std::FILE* p = popen(line.c_str(), "r");
    if (!p) throw std::runtime_error("cannot start " + bin.string());
    char buf[4096];
    while (std::fgets(buf, sizeof buf, p)) {
      const std::string l = buf;
      if (l.rfind("SUMMARY\t", 0) == 0) {
        std::vector<std::string> f;
        std::size_t a = 8;
        for (std::size_t t; (t = l.find('\t', a)) != std::string::npos; a = t + 1)
          f.push_back(l.substr(a, t - a));
        f.push_back(l.substr(a, l.find('\n', a) - a));
        if (f.size() == 3) {
          row.name = f[0];
          row.speed = f[1];
          row.error = f[2];
        }
      } else if (b.verbose) {
        std::fputs(buf, stdout);
      }
    }
    const int rc = pclose(p);
    row.wall_s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    if (rc != 0) {
      row.status = "exit " + std::to_string(WEXITSTATUS(rc));
      ++failed;
    }
    rows.push_back(row);
  }
  if (b.list) return;
  std::printf("spreadlab bench (quick): commit %s, %ld cores\n\n", CodeVersion(),
              sysconf(_SC_NPROCESSORS_ONLN));
  std::printf("%-12s %-28s %-52s %-40s %7s %s\n", "module", "benchmark", "speed", "error", "wall_s",
              "status");
  for (const Row& r : rows)
    std::printf("%-12s %-28s %-52s %-40s %7.1f %s\n", r.module.c_str(), r.name.c_str(),
                r.speed.c_str(), r.error.c_str(), r.wall_s, r.status.c_str());
  if (failed) ExitCode() = 1;
}

}  // namespace

void RegisterRunCommand(CLI::App& app) {
  auto a = std::make_shared<RunArgs>();
  CLI::App* s = app.add_subcommand("run", "the main job: a pipeline file, or the built-in demo");
  AddCommonOptions(s, a->common, false);
  s->add_option("pipeline", a->file, "pipeline file (TOML); none: the demo");
  s->add_option("--demo", a->demo, "default or tiny (without a pipeline file)")
      ->capture_default_str();
  s->add_option("--set", a->sets, "table.key=value override of the pipeline file (repeatable)");
  s->callback([a] { Run(*a); });

  auto r = std::make_shared<RerunArgs>();
  CLI::App* rs = app.add_subcommand(
      "rerun", "repeat a recorded run (no caches) and compare its outputs with the recorded ones");
  AddCommonOptions(rs, r->common, false);
  rs->add_option("run", r->run, "run id (spreadlab db runs)")->required();
  rs->callback([r] { Rerun(*r); });

  auto b = std::make_shared<BenchArgs>();
  CLI::App* bs =
      app.add_subcommand("bench", "the quick benchmarks of every module, one table each");
  bs->add_flag("--list", b->list, "list them without running");
  bs->add_flag("--verbose", b->verbose, "also print each benchmark's own tables");
  bs->callback([b] { Bench(*b); });
  RegisterReportCommand(app);
}

}  // namespace spreadlab::pipeline
