#include "pipeline/calibrate_run.h"

#include <omp.h>

#include <chrono>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <memory>

#include "calibration/calibrate.h"
#include "calibration/compare.h"
#include "calibration/joint.h"
#include "layer/error.h"
#include "pipeline/calibrate_config.h"
#include "pipeline/case_runner.h"
#include "pipeline/config.h"
#include "pipeline/dem_simulator.h"
#include "pipeline/format.h"
#include "pipeline/invert_stage.h"
#include "pipeline/scene_config.h"
#include "pipeline/synth_stage.h"

namespace spreadlab::pipeline {

namespace {

namespace cal = spreadlab::calibration;
using Clock = std::chrono::steady_clock;

// What the steps of one calibration run share: its arguments, the job's ranks, the config, the
// run's record (rank 0 only; null on the other ranks), the runner of its DEM cases, the
// progress log (silent off rank 0) and the start time.
struct CalibrationRun {
  const CalibrateArgs& args;
  const Mpi& mpi;
  const CalibrationConfig& config;
  RunRecorder* record;
  CaseRunner& runner;
  ProgressLog say;
  Clock::time_point t0;

  bool stage() const { return args.stage != nullptr; }
  double WallSeconds() const { return std::chrono::duration<double>(Clock::now() - t0).count(); }
  // Where the run's files go (rank 0): -o, else the run's default folder.
  std::filesystem::path OutputDir() const {
    return args.common.output.empty() ? RunDir(record->id())
                                      : std::filesystem::path(args.common.output);
  }
  const std::string& ConditionName(int condition) const {
    return config.conditions[static_cast<std::size_t>(condition)].name;
  }
};

// The measured layers of each condition (rank 0), and the pixel size they set (every rank).
struct MeasuredConditions {
  std::vector<std::vector<cal::MeasuredLayer>> layers;  // per condition, in order
  std::vector<std::vector<std::string>> paths;          // their depth-map files
  std::vector<double> pixel_um;                         // per condition, µm
};

// The calibration targets of every condition, as calibration takes them and as they are
// recorded (targets_json of the calibrations row, "targets" of calibration.json).
struct Targets {
  std::vector<cal::Condition> conditions;
  nlohmann::json json = nlohmann::json::array();
};

// Progress lines: rank 0 alone speaks, to a stage's log or to the summary stream unless --quiet.
ProgressLog MakeProgressLog(const CalibrateArgs& a, const Mpi& mpi) {
  std::FILE* log = SummaryStream(a.common);
  const int rank = mpi.rank();
  const CalibrateStageCall* stage = a.stage;
  const bool quiet = a.common.quiet;
  return [=](const std::string& line) {
    if (rank != 0) return;
    if (stage && stage->log)
      stage->log(line);
    else if (!quiet)
      std::fprintf(log, "%s\n", line.c_str());
  };
}

// The layer of synthetic measured layer `k` of condition `cs` (the DEM's result `res`) as an
// X-ray measurement would give it: synthetic frames (a child run `xray synth`, seeded by the
// layer's own seed) and their inversion (a child run `invert`), in the run's folder under
// measured-NAME-K. Returns the measured layer and its depth-map file.
std::pair<cal::MeasuredLayer, std::string> MeasureThroughFrames(const CalibrationRun& run,
                                                                const ConditionConfig& cs,
                                                                std::size_t k,
                                                                const CaseResult& res) {
  const CommonOptions& common = run.args.common;
  const xray::BeamOptions beam = xray::BeamOptions::Default();
  const std::filesystem::path dir =
      run.OutputDir() / ("measured-" + cs.name + "-" + std::to_string(k + 1));
  xray::SynthOptions so = cs.synthetic->synth;
  so.seed = cs.synthetic->seeds[k];
  const std::filesystem::path frames = dir / "frames.h5";
  {
    RunRecorder child(common.db, "xray synth", ArgvJson(), static_cast<std::int64_t>(so.seed),
                      run.record->id());
    child.SetConfig({{"depth_map", res.layer->path.string()},
                     {"photons", so.photons},
                     {"frames", so.frames},
                     {"seed", so.seed}});
    child.AddInput("depth_map", res.layer->path);
    RecordOutcome(child, [&] {
      RunSynthStage(res.layer->map, beam, so, frames, xray::FrameFormat::kHdf5, child);
    });
  }
  InvertStageOptions inv;
  UseFrameFile(frames, {.dark_after = true, .flat = false}, inv.ingest);
  inv.material = res.layer->map.material.empty() ? "ti64" : res.layer->map.material;
  inv.pixel_um = res.layer->map.pixel_um;
  inv.nominal_um = res.layer->map.nominal_um;
  inv.tool = res.layer->map.tool;
  inv.speed_mm_s = res.layer->map.speed_mm_s;
  inv.source = layer::LayerSource::kSynthetic;
  inv.output = dir / "depth.h5";
  InvertStageResult ir;
  {
    RunRecorder child(common.db, "invert", ArgvJson(), std::nullopt, run.record->id());
    child.SetConfig(InvertConfigJson(inv, beam));
    RecordOutcome(child, [&] { ir = RunInvertStage(inv, beam, child); });
  }
  return {cal::MeasureLayer(ir.map), ir.depth_path.string()};
}

// Condition `c`'s synthetic measured layers: DEM runs at the hidden γ (and second value) with
// the synthetic seeds, over the ranks (every rank calls this), at the scene's own pixel size,
// each then measured through frames on rank 0. These runs are children of the calibration's run
// but no evaluations of it: they are not counted in the budget.
void SyntheticMeasuredLayers(const CalibrationRun& run, std::size_t c, MeasuredConditions& m) {
  const ConditionConfig& cs = run.config.conditions[c];
  m.pixel_um[c] = LoadScene(cs.scene, cs.sets).spread.pixel_m * 1e6;
  std::vector<CaseSpec> cases;
  const std::string key = run.config.second ? run.config.second->name : std::string();
  for (std::uint64_t seed : cs.synthetic->seeds) {
    cases.push_back(EvaluationCase(cs, m.pixel_um[c], cs.synthetic->gamma_mj_m2, seed, key,
                                   cs.synthetic->second_value));
  }
  run.say("measured layers of " + cs.name + ": DEM at γ = " + Num(cs.synthetic->gamma_mj_m2) +
          " mJ/m² (" + std::to_string(cases.size()) + " seeds), frames, inversion");
  const std::vector<CaseResult> res = run.runner.Run(cases, run.say);
  if (run.mpi.rank() != 0) return;
  for (std::size_t k = 0; k < res.size(); ++k) {
    if (!res[k].ok) throw std::runtime_error("measured-layer run failed: " + res[k].error);
    auto [layer, path] = MeasureThroughFrames(run, cs, k, res[k]);
    m.layers[c].push_back(layer);
    m.paths[c].push_back(std::move(path));
  }
}

// The paths of the layers of layer set `set`, in the set's order.
std::vector<std::string> LayerSetPaths(db::Database& db, std::int64_t set) {
  std::vector<std::string> paths;
  for (const db::LayerSetMemberRow& m : db.ListLayerSetMembers(set)) paths.push_back(m.path);
  if (paths.empty()) {
    throw InputError("layer_set " + std::to_string(set) +
                     " has no layers in the database (list sets with `spreadlab db sql "
                     "\"SELECT id, name, n_layers FROM layer_sets\"`)");
  }
  return paths;
}

// Condition `c`'s measured depth maps (rank 0): a stage's [[layer]] files (inputs of the run),
// a layer set's or the config's files. They set the condition's pixel size and must share it.
void FileMeasuredLayers(const CalibrationRun& run, std::size_t c, MeasuredConditions& m) {
  const ConditionConfig& cs = run.config.conditions[c];
  const CalibrateStageCall* stage = run.args.stage;
  std::vector<std::string> paths = stage ? stage->measured.at(cs.name)
                                   : cs.layer_set
                                       ? LayerSetPaths(run.record->database(), *cs.layer_set)
                                       : cs.measured;
  if (stage)
    for (const std::string& p : paths) run.record->AddInput("measured", p);
  double& pixel = m.pixel_um[c];
  for (const std::string& p : paths) {
    const layer::DepthMap map = layer::ReadDepthMap(p);
    if (pixel == 0.0) pixel = map.pixel_um;
    if (std::abs(map.pixel_um - pixel) > 1e-6 * pixel) {
      throw InputError(p + ": pixel " + Num(map.pixel_um) + " µm differs from " + Num(pixel) +
                       " µm of the condition's first layer; give layers of one pixel size");
    }
    m.layers[c].push_back(cal::MeasureLayer(map));
    m.paths[c].push_back(p);
  }
}

// The measured layers of every condition (every rank calls this; rank 0 gets the layers), and
// on every rank the pixel sizes, which every rank needs to build the same cases. For a stage's
// sweep only the pixel sizes, which the stage gives.
MeasuredConditions ReadMeasuredLayers(const CalibrationRun& run) {
  const std::size_t n = run.config.conditions.size();
  MeasuredConditions m{std::vector<std::vector<cal::MeasuredLayer>>(n),
                       std::vector<std::vector<std::string>>(n), std::vector<double>(n, 0.0)};
  const CalibrateStageCall* stage = run.args.stage;
  for (std::size_t c = 0; c < n; ++c) {
    const ConditionConfig& cs = run.config.conditions[c];
    if (stage && stage->design_only) {
      m.pixel_um[c] = stage->pixel_um.at(cs.name);
    } else if (cs.synthetic) {
      SyntheticMeasuredLayers(run, c, m);
    } else if (run.mpi.rank() == 0) {
      FileMeasuredLayers(run, c, m);
    }
  }
  nlohmann::json pj = m.pixel_um;
  pj = nlohmann::json::parse(run.mpi.Broadcast(pj.dump()));
  m.pixel_um = pj.get<std::vector<double>>();
  return m;
}

// A stage's sweep: the calibration's initial design, run on every rank alike (it depends on
// the options alone), so that the calibration stage finds those runs done. Rank 0 writes
// sweep.json (each case's statistics and layer hash) into the stage's folder and ends the run.
void RunSweep(const CalibrationRun& run, const std::vector<double>& pixel_um) {
  const CalibrationConfig& config = run.config;
  const std::vector<cal::Request> design =
      cal::InitialDesign(config.options, static_cast<int>(config.conditions.size()));
  run.say("sweep: " + std::to_string(design.size()) +
          " DEM runs (the calibration's initial design)");
  const std::vector<CaseResult> res =
      RunEvaluationBatch(run.runner, config, pixel_um, design, run.say);
  if (run.mpi.rank() != 0) return;
  nlohmann::json out = {{"cases", nlohmann::json::array()}};
  for (std::size_t i = 0; i < res.size(); ++i) {
    const cal::Request& r = design[i];
    if (!res[i].ok)
      throw std::runtime_error("sweep run " + std::to_string(res[i].run_id) + " (" +
                               run.ConditionName(r.condition) + ", γ = " + Num(r.gamma_mj_m2) +
                               " mJ/m²) failed: " + res[i].error);
    const SimulatedLayerStatistics st =
        NamedStatistics(cal::SimulatedStatistics(res[i].layer->map, config.psf_sigma_um));
    out["cases"].push_back({{"condition", run.ConditionName(r.condition)},
                            {"gamma_mj_m2", r.gamma_mj_m2},
                            {"seed", r.seed},
                            {"mean_um", st.mean_um},
                            {"variance_um2", st.variance_um2},
                            {"layer_sha256", Sha256File(res[i].layer->path)}});
  }
  const std::filesystem::path file = std::filesystem::path(run.args.common.output) / "sweep.json";
  WriteTextFile(file, out.dump(2) + "\n");
  run.record->AddOutput("sweep", file);
  run.record->Done();
  if (run.args.result_out) {
    *run.args.result_out = out;
    (*run.args.result_out)["run_id"] = run.record->id();
  }
}

double MeanNoise(const std::vector<cal::MeasuredLayer>& layers) {
  double s = 0.0;
  for (const cal::MeasuredLayer& l : layers) s += l.noise_variance_um2;
  return layers.empty() ? 0.0 : s / static_cast<double>(layers.size());
}

// The targets of every condition from its measured layers (calibration/compare.h), with the
// record of each (target, covariance, degrees of freedom, every layer's statistics) and a
// progress line each.
Targets MakeTargets(const CalibrationRun& run, const MeasuredConditions& m) {
  Targets t;
  for (std::size_t c = 0; c < run.config.conditions.size(); ++c) {
    t.conditions.push_back(cal::TargetsFromLayers(run.config.conditions[c].name, m.layers[c],
                                                  run.config.noise_rel_uncertainty));
    const cal::Condition& k = t.conditions.back();
    nlohmann::json layers = nlohmann::json::array();
    for (std::size_t i = 0; i < m.layers[c].size(); ++i) {
      layers.push_back({{"path", m.paths[c][i]},
                        {"mean_um", m.layers[c][i].mean_um},
                        {"variance_um2", m.layers[c][i].variance_um2},
                        {"noise_variance_um2", m.layers[c][i].noise_variance_um2}});
    }
    t.json.push_back(
        {{"name", k.name},
         {"pixel_um", m.pixel_um[c]},
         {"statistics", k.statistics},
         {"target", {k.target(0), k.target(1)}},
         {"covariance",
          {{k.target_cov(0, 0), k.target_cov(0, 1)}, {k.target_cov(1, 0), k.target_cov(1, 1)}}},
         {"dof", k.target_dof},
         {"layers", layers}});
    char b[256];
    std::snprintf(b, sizeof b,
                  "target %s: mean %.3f ± %.3f µm, variance %.2f ± %.2f µm² (%zu layers, noise "
                  "variance %.2f µm² subtracted)",
                  k.name.c_str(), k.target(0), std::sqrt(k.target_cov(0, 0)), k.target(1),
                  std::sqrt(k.target_cov(1, 1)), m.layers[c].size(), MeanNoise(m.layers[c]));
    run.say(b);
  }
  return t;
}

// Runs a calibration loop on rank 0 and then stops the other ranks' ServeBatches — also when
// the loop throws, so that they do not wait for a batch that never comes.
template <typename Loop>
auto RunLoop(DemSimulator& sim, Loop&& loop) {
  try {
    auto r = loop();
    sim.Stop();
    return r;
  } catch (...) {
    sim.Stop();
    throw;
  }
}

// The γ intervals of a calibrations row: lo and hi at 68, 95 and 99 % of either loop's result.
template <typename Result>
void SetIntervals(db::CalibrationRow& row, const Result& r) {
  row.lo68_mj_m2 = r.Gamma(0.6827).lo;
  row.hi68_mj_m2 = r.Gamma(0.6827).hi;
  row.lo95_mj_m2 = r.Gamma(0.95).lo;
  row.hi95_mj_m2 = r.Gamma(0.95).hi;
  row.lo99_mj_m2 = r.Gamma(0.99).lo;
  row.hi99_mj_m2 = r.Gamma(0.99).hi;
}

// The record both loops end with: calibration.json in the run's folder (an output of the run),
// and, with the run's final commit, the calibrations row — `row` brings the answer (status, γ̂,
// intervals, σ, covariance, models); the rest is filled here — and a row per evaluation (with
// the second parameter's value, if any). Returns the path of calibration.json.
std::filesystem::path RecordCalibration(const CalibrationRun& run, db::CalibrationRow row,
                                        const Targets& targets, const nlohmann::json& result,
                                        double wall,
                                        const std::vector<cal::Evaluation>& evaluations,
                                        const std::vector<db::RunId>& run_ids) {
  const CalibrationConfig& config = run.config;
  const std::filesystem::path dir = run.OutputDir();
  std::filesystem::create_directories(dir);
  const std::filesystem::path out = dir / "calibration.json";
  {
    std::ofstream f(out);
    f << result.dump(2) << "\n";
    if (!f) throw InputError("cannot write " + out.string() + " (check the folder)");
  }
  run.record->AddOutput("calibration", out);
  row.run_id = run.record->id();
  row.config_json = Canonical(config.json);
  row.targets_json = Canonical(targets.json);
  row.dem_runs_used = static_cast<std::int64_t>(evaluations.size());
  row.wall_s = wall;
  row.result_json = Canonical(result);
  std::vector<db::CalibrationEvaluationRow> evals;
  for (std::size_t i = 0; i < evaluations.size(); ++i) {
    const cal::Evaluation& e = evaluations[i];
    const SimulatedLayerStatistics st = NamedStatistics(e.stats);
    db::CalibrationEvaluationRow er;
    er.run_id = run_ids[i];
    er.condition = run.ConditionName(e.request.condition);
    er.gamma_mj_m2 = e.request.gamma_mj_m2;
    er.seed = static_cast<std::int64_t>(e.request.seed);
    er.stats_json =
        Canonical(nlohmann::json{{"mean_um", st.mean_um}, {"variance_um2", st.variance_um2}});
    if (config.second && std::isfinite(e.request.theta))
      er.parameters_json = Canonical(nlohmann::json{{config.second->name, e.request.theta}});
    evals.push_back(er);
  }
  run.record->AddFinalWrite([row, evals](db::Database& db, db::RunId) {
    const db::CalibrationId id = db.InsertCalibration(row);
    for (const auto& e : evals) db.InsertCalibrationEvaluation(id, e);
  });
  return out;
}

// The end both loops share: the result (with the run id) handed to a stage, the summary and the
// --json file once the run is committed, and the commit.
void FinishRun(const CalibrationRun& run, std::string summary, nlohmann::json result) {
  result["run_id"] = run.record->id();
  if (run.args.result_out) *run.args.result_out = result;
  ReportAfterCommit(*run.record, run.args.common, std::move(summary), std::move(result));
  run.record->Done();
  run.record->RunAfterCommit();
}

// Degrees of freedom as recorded: a number, or "inf" where not finite (a known noise or target,
// which JSON cannot hold as a number).
nlohmann::json DofJson(double dof) {
  return std::isfinite(dof) ? nlohmann::json(dof) : nlohmann::json("inf");
}

// ---- The one-parameter loop (calibration/calibrate.h) ----

nlohmann::json IntervalJson(const cal::Interval& i) {
  return {{"level", i.level},
          {"lo_mj_m2", i.lo},
          {"hi_mj_m2", i.hi},
          {"kind", cal::ToString(i.kind)},
          {"text", i.Describe()}};
}

// The answer of the one-parameter loop as JSON: γ̂, σ, χ², intervals, and per condition and
// statistic its model, noise and fitted points, and the profile of χ².
nlohmann::json ResultJson(const cal::CalibrationResult& r) {
  nlohmann::json j = {{"gamma_hat_mj_m2", r.gamma_hat_mj_m2},
                      {"sigma_ln_gamma", FiniteOrNull(r.sigma_ln_gamma)},
                      {"chi2_min", r.chi2_min},
                      {"dof", DofJson(r.dof)},
                      {"intervals_from", "profile"},
                      {"stop_reason", r.StopMessage()},
                      {"warnings", r.warnings},
                      {"width95_ln_history", r.width95_history},
                      {"dem_runs", r.evaluations.size()}};
  for (const cal::Interval& i : r.gamma_intervals) j["intervals"].push_back(IntervalJson(i));
  for (const cal::ConditionFit& c : r.conditions) {
    nlohmann::json cj = {{"name", c.name}, {"stat_correlation", c.stat_correlation}};
    for (const cal::StatisticFit& s : c.statistics) {
      nlohmann::json sj = {
          {"name", s.name},
          {"model", s.model},
          {"noise",
           {{"source", s.noise.source},
            {"sd_at_gamma_hat", std::sqrt(s.noise.Variance(std::log(r.gamma_hat_mj_m2)))},
            {"seed_correlation", s.noise.seed_correlation},
            {"correlation_assumed", s.noise.correlation_assumed},
            {"dof", DofJson(s.noise.dof)}}}};
      for (const auto& [name, score] : s.cv_scores) sj["cv_scores"][name] = score;
      for (std::size_t i = 0; i < s.u.size(); ++i) {
        sj["points"].push_back({{"gamma_mj_m2", std::exp(s.u[i])},
                                {"runs", s.runs[i]},
                                {"mean", s.mean[i]},
                                {"model", s.prediction[i].mean},
                                {"model_sd", std::sqrt(s.prediction[i].variance)}});
      }
      cj["statistics"].push_back(sj);
    }
    j["conditions"].push_back(cj);
  }
  j["profile"] = {{"ln_gamma", r.profile_u}, {"delta_chi2", r.profile_dchi2}};
  return j;
}

// calibration.json of the one-parameter loop: the answer, the targets and every evaluation. A
// stage's result is the same bytes when run again: no wall time, reuse count, run ids or paths.
nlohmann::json OneParameterResultJson(const CalibrationRun& run, const cal::CalibrationResult& r,
                                      const Targets& targets, const DemSimulator& sim,
                                      double wall) {
  nlohmann::json result = ResultJson(r);
  result["targets"] = targets.json;
  if (!run.stage()) {
    result["wall_s"] = wall;
    result["reused_evaluations"] = sim.reused();
  }
  for (std::size_t i = 0; i < r.evaluations.size(); ++i) {
    const cal::Evaluation& e = r.evaluations[i];
    const SimulatedLayerStatistics st = NamedStatistics(e.stats);
    result["evaluations"].push_back({{"condition", run.ConditionName(e.request.condition)},
                                     {"gamma_mj_m2", e.request.gamma_mj_m2},
                                     {"seed", e.request.seed},
                                     {"mean_um", st.mean_um},
                                     {"variance_um2", st.variance_um2}});
    if (!run.stage()) result["evaluations"].back()["run_id"] = sim.run_ids()[i];
  }
  if (run.stage())
    for (nlohmann::json& t : result["targets"])
      for (nlohmann::json& l : t["layers"]) l.erase("path");
  return result;
}

// The calibrations row of the one-parameter loop: status (the 95 % interval's kind), γ̂, the
// intervals, σ(ln γ) and its 1×1 covariance when finite, and the models of every statistic.
db::CalibrationRow OneParameterRow(const cal::CalibrationResult& r) {
  db::CalibrationRow row;
  row.status = cal::ToString(r.status);
  row.gamma_hat_mj_m2 = r.gamma_hat_mj_m2;
  SetIntervals(row, r);
  if (std::isfinite(r.sigma_ln_gamma)) {
    row.sigma_ln_gamma = r.sigma_ln_gamma;
    row.covariance_json =
        Canonical(nlohmann::json{{"ln_gamma", {{r.sigma_ln_gamma * r.sigma_ln_gamma}}}});
  }
  std::string models;
  for (const cal::ConditionFit& c : r.conditions)
    for (const cal::StatisticFit& s : c.statistics)
      models += (models.empty() ? "" : ",") + c.name + ":" + s.name + "=" + s.model;
  row.response_model = models;
  return row;
}

// What the summary says of the run: its id, the evaluations found done, the wall time and
// where the result is.
cal::ReportedRun Reported(const CalibrationRun& run, const DemSimulator& sim, double wall,
                          const std::filesystem::path& out) {
  return {run.record->id(), sim.reused(), wall, out.string()};
}

// γ alone: the loop over the DEM, then the record and the summary.
void OneParameterCalibration(const CalibrationRun& run, const Targets& targets, DemSimulator& sim) {
  const cal::CalibrationResult r = RunLoop(
      sim, [&] { return cal::Calibrate(targets.conditions, run.config.options, sim, run.say); });
  const double wall = run.WallSeconds();
  nlohmann::json result = OneParameterResultJson(run, r, targets, sim, wall);
  const std::filesystem::path out = RecordCalibration(run, OneParameterRow(r), targets, result,
                                                      wall, r.evaluations, sim.run_ids());
  FinishRun(run, r.FullReport(Reported(run, sim, wall, out)), std::move(result));
}

// ---- The joint loop (calibration/joint.h) ----

nlohmann::json ParameterIntervalJson(const cal::Interval& i) {
  return {{"level", i.level}, {"lo", i.lo}, {"hi", i.hi}, {"kind", cal::ToString(i.kind)}};
}

// The covariance of (ln γ, v) as recorded: parameters, matrix (null where singular) and the
// correlation.
nlohmann::json JointCovarianceJson(const cal::JointResult& r, const cal::SecondParameter& second) {
  return {{"parameters", {"ln_gamma", second.AxisName()}},
          {"matrix",
           {{FiniteOrNull(r.covariance(0, 0)), FiniteOrNull(r.covariance(0, 1))},
            {FiniteOrNull(r.covariance(1, 0)), FiniteOrNull(r.covariance(1, 1))}}},
          {"correlation", FiniteOrNull(r.correlation)}};
}

// calibration.json of the joint loop: both answers with their intervals, the covariance and
// identifiability, the targets and every evaluation (with the second parameter's value).
nlohmann::json JointResultJson(const CalibrationRun& run, const cal::JointResult& r,
                               const Targets& targets, const DemSimulator& sim, double wall) {
  const std::string& key = run.config.second->name;
  nlohmann::json result = {{"gamma_hat_mj_m2", r.gamma_hat_mj_m2},
                           {"second", {{"key", key}, {"hat", r.theta_hat}}},
                           {"covariance", JointCovarianceJson(r, *run.config.second)},
                           {"singular_values", {r.singular_values(0), r.singular_values(1)}},
                           {"weak_direction", {r.weak_direction(0), r.weak_direction(1)}},
                           {"identifiable", r.identifiable},
                           {"chi2_min", r.chi2_min},
                           {"dof", DofJson(r.dof)},
                           {"intervals_from", "profile"},
                           {"models", r.models},
                           {"warnings", r.warnings},
                           {"targets", targets.json},
                           {"wall_s", wall},
                           {"reused_evaluations", sim.reused()},
                           {"dem_runs", r.evaluations.size()}};
  for (const cal::Interval& i : r.gamma_intervals)
    result["intervals"].push_back(ParameterIntervalJson(i));
  for (const cal::Interval& i : r.theta_intervals)
    result["second"]["intervals"].push_back(ParameterIntervalJson(i));
  for (std::size_t i = 0; i < r.evaluations.size(); ++i) {
    const cal::Evaluation& e = r.evaluations[i];
    const SimulatedLayerStatistics st = NamedStatistics(e.stats);
    result["evaluations"].push_back({{"condition", run.ConditionName(e.request.condition)},
                                     {"gamma_mj_m2", e.request.gamma_mj_m2},
                                     {key, e.request.theta},
                                     {"seed", e.request.seed},
                                     {"run_id", sim.run_ids()[i]},
                                     {"mean_um", st.mean_um},
                                     {"variance_um2", st.variance_um2}});
  }
  return result;
}

// The calibrations row of the joint loop: status (γ's 95 % interval's kind), γ̂, γ's intervals,
// σ(ln γ) when finite, the 2×2 covariance and the models.
db::CalibrationRow JointRow(const cal::JointResult& r, const cal::SecondParameter& second) {
  db::CalibrationRow row;
  row.status = cal::ToString(r.status);
  row.gamma_hat_mj_m2 = r.gamma_hat_mj_m2;
  SetIntervals(row, r);
  if (std::isfinite(r.covariance(0, 0))) row.sigma_ln_gamma = std::sqrt(r.covariance(0, 0));
  row.covariance_json = Canonical(JointCovarianceJson(r, second));
  row.response_model = r.ModelList();
  return row;
}

// γ and the second parameter together: the loop over the DEM, then the record and the summary.
void JointCalibration(const CalibrationRun& run, const Targets& targets, DemSimulator& sim) {
  const cal::JointOptions jo = run.config.Joint();
  const cal::JointResult r =
      RunLoop(sim, [&] { return cal::CalibrateJoint(targets.conditions, jo, sim, run.say); });
  const double wall = run.WallSeconds();
  nlohmann::json result = JointResultJson(run, r, targets, sim, wall);
  const std::filesystem::path out = RecordCalibration(run, JointRow(r, jo.second), targets, result,
                                                      wall, r.evaluations, sim.run_ids());
  FinishRun(run, r.FullReport(Reported(run, sim, wall, out)), std::move(result));
}

// ---- The run ----

// Rank 0: the run's record with its config and inputs (the config file, each condition's
// scene and measured files).
void RecordInputs(RunRecorder& record, const CalibrateArgs& a, const CalibrationConfig& config) {
  record.SetConfig(config.json);
  record.AddInput("config", a.config);
  for (const ConditionConfig& c : config.conditions) {
    record.AddInput("scene", c.scene);
    for (const std::string& m : c.measured) record.AddInput("measured", m);
  }
}

// The run on every rank: the record (rank 0), the config (read on every rank, so that an
// error is every rank's), the threads per DEM run, then the measured layers and either a
// stage's sweep, the workers' batches or the loop on rank 0. Any error marks the run failed.
void CalibrateOnRanks(const CalibrateArgs& a, const Mpi& mpi) {
  const auto t0 = Clock::now();
  std::unique_ptr<RunRecorder> record;
  const CalibrateStageCall* stage = a.stage;
  if (mpi.rank() == 0) {
    record = std::make_unique<RunRecorder>(
        a.common.db, stage && stage->design_only ? "sweep" : "calibrate", ArgvJson(), std::nullopt,
        stage ? stage->parent : std::nullopt);
  }
  CalibrationConfig config;
  try {
    config = LoadCalibrationConfig(a.config, a.sets, stage ? &stage->allowed : nullptr);
  } catch (const std::exception& e) {
    if (record) record->Fail(e.what());
    throw;
  }
  // Threads per run: the config's, else --threads, else cores / ranks. (DEM results are the
  // same bits for any thread count, so this sets only the speed.)
  omp_set_num_threads(mpi.ThreadsPerRank(config.threads > 0 ? config.threads : a.common.threads));
  const ProgressLog say = MakeProgressLog(a, mpi);
  if (record) RecordInputs(*record, a, config);
  // A stage's cases keep their own folders (the stage's folder is rebuilt if it is run again).
  CommonOptions case_common = a.common;
  if (stage) case_common.output.clear();
  CaseRunner runner(mpi, case_common, record.get());
  const CalibrationRun run{a, mpi, config, record.get(), runner, say, t0};
  try {
    if (mpi.rank() == 0) CheckJsonTarget(a.common);
    const MeasuredConditions measured = ReadMeasuredLayers(run);
    if (stage && stage->design_only) {
      RunSweep(run, measured.pixel_um);
      return;
    }
    DemSimulator sim(mpi, runner, config, measured.pixel_um, say);
    if (mpi.rank() != 0) {
      sim.ServeBatches();
      return;
    }
    const Targets targets = MakeTargets(run, measured);
    if (config.second)
      JointCalibration(run, targets, sim);
    else
      OneParameterCalibration(run, targets, sim);
  } catch (const std::exception& e) {
    if (record) record->Fail(e.what());
    throw;
  }
}

}  // namespace

void RunCalibration(const CalibrateArgs& args) {
  Mpi::RunOnRanks([&](const Mpi& mpi) { CalibrateOnRanks(args, mpi); });
}

nlohmann::json RunCalibrateStage(const CalibrateStageCall& call) {
  CalibrateArgs a;
  a.common = call.common;
  a.common.quiet = true;
  a.common.json.clear();
  a.common.fresh = call.fresh;
  a.config = call.config;
  a.sets = call.sets;
  a.stage = &call;
  nlohmann::json out;
  a.result_out = &out;
  RunCalibration(a);
  return out;
}

}  // namespace spreadlab::pipeline
