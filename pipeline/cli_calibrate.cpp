// `spreadlab calibrate calib.toml`: the surface energy γ at which simulated layers match
// measured ones (calibration/calibrate.h), with intervals.
//
// The config has a [calibration] table (the loop's options, the PSF, the noise correction's
// uncertainty) and one [[condition]] per measured condition of the powder (a tool, a speed):
// its spread scene (a file, relative to the config) with overrides, and its measured layers —
// depth-map files, a layer set of the database, or [condition.synthetic]: layers the DEM makes
// at a given γ with seeds the calibration does not use, passed through synthetic frames and
// the inversion (tests, demos; those runs are not counted in the budget). Simulated layers are
// projected at the measured pixel size.
//
// Each evaluation is a child run `simulate` of the calibration's run, committed as it ends; a
// calibration run again with the same config finds its evaluations done and reruns none of
// them (so an interrupted calibration resumes and reaches the same answer). Under mpirun the
// evaluations of each batch are spread over the ranks (case_runner.h); rank 0 runs the loop.
// The calibration, its targets, result and evaluations are written with the run's final
// commit.
//
// [calibration.second] adds a second free parameter (a scene key such as dem.rolling_friction,
// with its prior range and scale): γ and it are calibrated jointly (calibration/joint.h), with
// their correlation and a warning when the statistics cannot tell them apart.

#include <omp.h>

#include <array>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <fstream>

#include "calibration/calibrate.h"
#include "calibration/compare.h"
#include "calibration/joint.h"
#include "layer/error.h"
#include "pipeline/beam_config.h"
#include "pipeline/calibrate_stage.h"
#include "pipeline/case_runner.h"
#include "pipeline/cli.h"
#include "pipeline/config.h"
#include "pipeline/invert_stage.h"
#include "pipeline/synth_stage.h"

namespace spreadlab::pipeline {

namespace {

namespace cal = spreadlab::calibration;

struct SyntheticSpec {
  double gamma_mj_m2 = 0.11;
  double second_value = std::numeric_limits<double>::quiet_NaN();  // NaN: the scene's own
  std::vector<std::uint64_t> seeds = {101, 102, 103};
  xray::SynthOptions synth;
};

struct ConditionSpec {
  std::string name, scene;
  std::vector<std::string> sets;
  std::vector<std::string> measured;
  std::optional<std::int64_t> layer_set;
  std::optional<SyntheticSpec> synthetic;
  // With μ_R as the second parameter: the scene's own μ_R, at which every bed of the condition
  // is settled (settle.rolling_friction), so that points differing in μ_R share beds; < 0: the
  // scene sets the pile's μ_R itself.
  double bed_rolling_friction = -1.0;
  std::vector<std::string> layer_names;  // in a pipeline: its [[layer]] tables
};

struct CalibSpec {
  cal::CalibrationOptions options;
  double psf_sigma_um = 0.0;
  double noise_rel_uncertainty = 0.1;
  int threads = 0;  // OpenMP threads per DEM run; 0: --threads, else cores / ranks
  std::optional<cal::SecondParameter> second;  // a second free parameter, calibrated jointly
  // The options of the joint loop (with `second` set).
  cal::JointOptions Joint() const {
    cal::JointOptions jo;
    jo.base = options;
    jo.second = *second;
    return jo;
  }
  std::vector<ConditionSpec> conditions;
  nlohmann::json json;  // canonical config (scene files by content hash)
};

struct CalibArgs {
  CommonOptions common;
  std::string config;
  std::vector<std::string> sets;
  const CalibrateStageCall* stage = nullptr;  // a stage of `run`, not the command
  nlohmann::json* result_out = nullptr;       // receives the result (rank 0)
};

// `stage` (a pipeline's file): the other tables are the pipeline's, and each condition names
// its measured layers by the pipeline's [[layer]] names.
CalibSpec LoadCalib(const std::string& file, const std::vector<std::string>& sets,
                    const std::vector<std::string>* pipeline_tables = nullptr) {
  toml::table root = ParseTomlFile(file);
  for (const std::string& s : sets) ApplyTomlOverride(root, s);
  auto resolve = [&](const std::string& p) { return RelativeTo(file, p); };
  CalibSpec c;
  TomlTable top(root, file, "");
  if (pipeline_tables)
    for (const std::string& k : *pipeline_tables) top.Allow(k);
  cal::CalibrationOptions& o = c.options;
  if (auto t = top.Table("calibration")) {
    o.gamma_min_mj_m2 = t->GetDouble("gamma_min_mj_m2", o.gamma_min_mj_m2);
    o.gamma_max_mj_m2 = t->GetDouble("gamma_max_mj_m2", o.gamma_max_mj_m2);
    o.grid_points = static_cast<int>(t->GetInt("grid_points", o.grid_points));
    o.candidates_per_doubling =
        static_cast<int>(t->GetInt("candidates_per_doubling", o.candidates_per_doubling));
    o.budget = static_cast<int>(t->GetInt("budget", o.budget));
    o.initial_points = static_cast<int>(t->GetInt("initial_points", o.initial_points));
    std::vector<std::int64_t> seeds(o.seeds.begin(), o.seeds.end());
    seeds = t->GetIntArray("seeds", seeds);
    o.seeds.clear();
    for (std::int64_t s : seeds) {
      if (s < 0) t->Fail("seeds", "must be ≥ 0");
      o.seeds.push_back(static_cast<std::uint64_t>(s));
    }
    o.batch_points = static_cast<int>(t->GetInt("batch_points", o.batch_points));
    o.stop_shrink_fraction = t->GetDouble("stop_shrink_fraction", o.stop_shrink_fraction);
    o.noise = t->GetString("noise", o.noise);
    o.assumed_seed_correlation =
        t->GetDouble("assumed_seed_correlation", o.assumed_seed_correlation);
    o.model = t->GetString("model", o.model);
    c.psf_sigma_um = t->GetDouble("psf_sigma_um", c.psf_sigma_um);
    if (!(c.psf_sigma_um >= 0 && c.psf_sigma_um < 1e4))
      t->Fail("psf_sigma_um", "must be in [0, 1e4) µm");
    c.noise_rel_uncertainty = t->GetDouble("noise_rel_uncertainty", c.noise_rel_uncertainty);
    c.threads = static_cast<int>(t->GetInt("threads", c.threads));
    if (c.threads < 0 || c.threads > 1024) t->Fail("threads", "must be in 0..1024 (0: automatic)");
    if (!(c.noise_rel_uncertainty >= 0 && c.noise_rel_uncertainty <= 1))
      t->Fail("noise_rel_uncertainty", "must be in [0, 1]");
    if (auto s2 = t->Table("second")) {
      cal::SecondParameter sp;
      sp.name = s2->GetString("key", "");
      if (sp.name.empty() || sp.name.find('.') == std::string::npos)
        s2->Fail("key",
                 "is required: the scene key of the second parameter, e.g. "
                 "\"dem.rolling_friction\"");
      if (sp.name == "dem.surface_energy" || sp.name == "scene.seed" || sp.name == "scene.pixel_um")
        s2->Fail("key", "'" + sp.name + "' is set by the calibration itself; choose another key");
      if (!s2->Has("min") || !s2->Has("max"))
        s2->Fail(s2->Has("min") ? "max" : "min", "is required: the prior range of " + sp.name);
      sp.lo = s2->GetDouble("min", sp.lo);
      sp.hi = s2->GetDouble("max", sp.hi);
      const std::string scale = s2->GetString("scale", "log");
      if (scale != "log" && scale != "linear") s2->Fail("scale", "must be \"log\" or \"linear\"");
      sp.log_scale = scale == "log";
      if (!(sp.hi > sp.lo) || (sp.log_scale && !(sp.lo > 0)))
        s2->Fail("min", "must be below max (and above 0 on a log scale)");
      s2->CheckNoUnknownKeys();
      // Options of the one-parameter loop that the joint one does not use: refused, not ignored.
      for (const char* k : {"grid_points", "candidates_per_doubling", "initial_points",
                            "batch_points", "stop_shrink_fraction"}) {
        if (t->Has(k)) t->Fail(k, "has no effect with [calibration.second]; remove it");
      }
      c.second = sp;
    }
    t->CheckNoUnknownKeys();
    try {
      if (c.second) {
        c.Joint().Check();
      } else {
        o.Check();
      }
    } catch (const InputError& e) {
      throw InputError(file + ": [calibration]: " + e.what());
    }
  }
  nlohmann::json conds = nlohmann::json::array();
  for (TomlTable& t : top.ArrayOfTables("condition")) {
    ConditionSpec s;
    s.name = t.GetString("name", "condition" + std::to_string(c.conditions.size() + 1));
    const std::string scene = t.GetString("scene", "");
    if (scene.empty()) t.Fail("scene", "is required: the spread scene file of this condition");
    s.scene = resolve(scene);
    if (!std::filesystem::exists(s.scene)) t.Fail("scene", "file '" + s.scene + "' not found");
    s.sets = t.GetStringArray("set", {});
    if (pipeline_tables) {
      for (const char* k : {"measured", "layer_set", "synthetic"})
        if (t.Has(k))
          t.Fail(k,
                 "is not read in a pipeline: its measured layers are its [[layer]] tables; name "
                 "them with layers = [\"name\", …] (default: all)");
      s.layer_names = t.GetStringArray("layers", {});
    }
    for (const std::string& m : t.GetStringArray("measured", {})) s.measured.push_back(resolve(m));
    if (t.Has("layer_set")) s.layer_set = t.GetInt("layer_set", 0);
    if (auto y = t.Table("synthetic")) {
      SyntheticSpec sy;
      sy.gamma_mj_m2 = y->GetDouble("gamma_mj_m2", sy.gamma_mj_m2);
      if (!(sy.gamma_mj_m2 >= 0 && sy.gamma_mj_m2 < 1000))
        y->Fail("gamma_mj_m2", "must be in [0, 1000) mJ/m²");
      if (y->Has("second_value")) {
        if (!c.second)
          y->Fail("second_value", "needs a [calibration.second] table (the parameter it sets)");
        sy.second_value = y->GetDouble("second_value", 0.0);
        if (!std::isfinite(sy.second_value)) y->Fail("second_value", "must be finite");
      }
      std::vector<std::int64_t> seeds(sy.seeds.begin(), sy.seeds.end());
      seeds = y->GetIntArray("seeds", seeds);
      sy.seeds.clear();
      for (std::int64_t v : seeds) sy.seeds.push_back(static_cast<std::uint64_t>(v));
      sy.synth.photons = y->GetDouble("photons", sy.synth.photons);
      sy.synth.frames = static_cast<int>(y->GetInt("frames", sy.synth.frames));
      if (!(sy.synth.photons > 0)) y->Fail("photons", "must be > 0");
      if (sy.synth.frames < 1) y->Fail("frames", "must be ≥ 1");
      y->CheckNoUnknownKeys();
      for (std::uint64_t v : sy.seeds)
        for (std::uint64_t w : o.seeds)
          if (v == w)
            y->Fail("seeds",
                    "must differ from calibration.seeds (the measured layers must come "
                    "from beds the calibration never uses)");
      s.synthetic = sy;
    }
    t.CheckNoUnknownKeys();
    const int sources = !s.measured.empty() + s.layer_set.has_value() + s.synthetic.has_value();
    if (sources != 1 && !pipeline_tables) {
      t.Fail("measured",
             "give exactly one of measured = [files], layer_set = ID or a "
             "[condition.synthetic] table");
    }
    nlohmann::json j = {{"name", s.name}, {"scene_sha256", Sha256File(s.scene)}, {"set", s.sets}};
    if (!s.measured.empty()) {
      nlohmann::json files = nlohmann::json::array();
      for (const std::string& m : s.measured) {
        if (!std::filesystem::exists(m))
          t.Fail("measured", "file '" + m + "' not found (paths are relative to the config)");
        files.push_back(Sha256File(m));
      }
      j["measured_sha256"] = files;
    }
    if (s.layer_set) j["layer_set"] = *s.layer_set;
    if (pipeline_tables) j["layers"] = s.layer_names;
    if (s.synthetic) {
      j["synthetic"] = {{"gamma_mj_m2", s.synthetic->gamma_mj_m2},
                        {"seeds", s.synthetic->seeds},
                        {"photons", s.synthetic->synth.photons},
                        {"frames", s.synthetic->synth.frames}};
      if (std::isfinite(s.synthetic->second_value))
        j["synthetic"]["second_value"] = s.synthetic->second_value;
    }
    if (c.second && c.second->name == "dem.rolling_friction") {
      const SceneConfig scene = LoadScene(s.scene, s.sets);
      if (scene.spread.pile_rolling_friction < 0)
        s.bed_rolling_friction = scene.dem.rolling_friction;
    }
    if (c.second) {
      // The key must be one the scene knows, with values it accepts at both ends of the range.
      for (double v : {c.second->lo, c.second->hi}) {
        std::vector<std::string> o2 = s.sets;
        char value[32];
        std::snprintf(value, sizeof value, "%.10g", v);
        o2.push_back(c.second->name + "=" + value);
        try {
          LoadScene(s.scene, o2);
        } catch (const InputError& e) {
          throw InputError(file + ": [calibration.second] key '" + c.second->name + "' on " +
                           s.scene + ": " + e.what());
        }
      }
    }
    conds.push_back(j);
    c.conditions.push_back(std::move(s));
  }
  if (c.conditions.empty()) {
    throw InputError(file + ": no [[condition]] table: give at least one measured condition");
  }
  top.CheckNoUnknownKeys();
  try {
    if (c.second) {
      c.Joint().InitialPoints(static_cast<int>(c.conditions.size()));
    } else {
      o.InitialPoints(static_cast<int>(c.conditions.size()));
    }
  } catch (const InputError& e) {
    throw InputError(file + ": [calibration]: " + e.what());
  }
  c.json = {{"calibration",
             {{"gamma_min_mj_m2", o.gamma_min_mj_m2},
              {"gamma_max_mj_m2", o.gamma_max_mj_m2},
              {"grid_points", o.grid_points},
              {"candidates_per_doubling", o.candidates_per_doubling},
              {"budget", o.budget},
              {"initial_points", o.initial_points},
              {"seeds", o.seeds},
              {"batch_points", o.batch_points},
              {"stop_shrink_fraction", o.stop_shrink_fraction},
              {"noise", o.noise},
              {"assumed_seed_correlation", o.assumed_seed_correlation},
              {"model", o.model},
              {"psf_sigma_um", c.psf_sigma_um},
              {"noise_rel_uncertainty", c.noise_rel_uncertainty}}},
            {"conditions", conds}};
  if (c.second) {
    c.json["calibration"]["second"] = {{"key", c.second->name},
                                       {"min", c.second->lo},
                                       {"max", c.second->hi},
                                       {"scale", c.second->log_scale ? "log" : "linear"}};
  }
  return c;
}

std::string Num(double v) {
  char b[64];
  std::snprintf(b, sizeof b, "%.10g", v);
  return b;
}

// The case of (condition, γ, seed), and of the second parameter `key` = θ when θ is finite.
CaseSpec EvaluationCase(const ConditionSpec& c, double pixel_um, double gamma_mj_m2,
                        std::uint64_t seed, const std::string& key = "",
                        double theta = std::numeric_limits<double>::quiet_NaN()) {
  std::vector<std::string> o = c.sets;
  o.push_back("scene.pixel_um=" + Num(pixel_um));
  o.push_back("dem.surface_energy=" + Num(gamma_mj_m2));
  std::string label = c.name + " γ=" + Num(gamma_mj_m2);
  if (!key.empty() && std::isfinite(theta)) {
    if (c.bed_rolling_friction >= 0)  // one bed for every μ_R
      o.push_back("settle.rolling_friction=" + Num(c.bed_rolling_friction));
    o.push_back(key + "=" + Num(theta));
    label += " " + key + "=" + Num(theta);
  }
  o.push_back("scene.seed=" + std::to_string(seed));
  return MakeCaseSpec(c.scene, o, label + " seed=" + std::to_string(seed), seed);
}

// Runs the cases of `requests` over the ranks; every rank calls it (rank 0 with the batch).
std::vector<CaseResult> RunBatch(CaseRunner& runner, const CalibSpec& spec,
                                 const std::vector<double>& pixel, const nlohmann::json& batch,
                                 const std::function<void(const std::string&)>& log) {
  std::vector<CaseSpec> cases;
  for (const nlohmann::json& r : batch) {
    const auto c = r[0].get<std::size_t>();
    const double theta = r.size() > 3 && r[3].is_number()
                             ? r[3].get<double>()
                             : std::numeric_limits<double>::quiet_NaN();
    cases.push_back(EvaluationCase(spec.conditions.at(c), pixel.at(c), r[1].get<double>(),
                                   r[2].get<std::uint64_t>(),
                                   spec.second ? spec.second->name : std::string(), theta));
  }
  return runner.Run(cases, log);
}

constexpr const char* kStop = "stop";

double MeanNoise(const std::vector<cal::MeasuredLayer>& layers) {
  double s = 0.0;
  for (const cal::MeasuredLayer& l : layers) s += l.noise_variance_um2;
  return layers.empty() ? 0.0 : s / static_cast<double>(layers.size());
}

class DemSimulator final : public cal::Simulator {
 public:
  DemSimulator(const Mpi& mpi, CaseRunner& runner, const CalibSpec& spec,
               const std::vector<double>& pixel, std::function<void(const std::string&)> log)
      : mpi_(mpi), runner_(runner), spec_(spec), pixel_(pixel), log_(std::move(log)) {}

  std::vector<std::vector<double>> Evaluate(const std::vector<cal::Request>& batch) override {
    nlohmann::json j = nlohmann::json::array();
    for (const cal::Request& r : batch) {
      j.push_back({r.condition, r.gamma_mj_m2, r.seed,
                   std::isfinite(r.theta) ? nlohmann::json(r.theta) : nlohmann::json()});
    }
    mpi_.Broadcast(j.dump());
    const std::vector<CaseResult> res = RunBatch(runner_, spec_, pixel_, j, log_);
    std::vector<std::vector<double>> out;
    for (std::size_t i = 0; i < res.size(); ++i) {
      if (!res[i].ok) {
        throw std::runtime_error(
            "evaluation run " + std::to_string(res[i].run_id) + " (" +
            spec_.conditions[static_cast<std::size_t>(batch[i].condition)].name +
            ", γ = " + Num(batch[i].gamma_mj_m2) + " mJ/m²) failed: " + res[i].error);
      }
      out.push_back(cal::SimulatedStatistics(res[i].layer->map, spec_.psf_sigma_um));
      run_ids.push_back(res[i].run_id);
      reused += res[i].skipped;
    }
    return out;
  }
  std::vector<db::RunId> run_ids;  // of every evaluation, in order
  int reused = 0;

 private:
  const Mpi& mpi_;
  CaseRunner& runner_;
  const CalibSpec& spec_;
  const std::vector<double>& pixel_;
  std::function<void(const std::string&)> log_;
};

std::vector<std::string> LayerSetPaths(db::Database& db, std::int64_t set) {
  const db::QueryResult q = db.QueryReadOnly(
      "SELECT l.path FROM layer_set_members m JOIN layers l ON l.id = m.layer_id WHERE m.set_id "
      "= " +
      std::to_string(set) + " ORDER BY m.position");
  std::vector<std::string> paths;
  for (const auto& row : q.rows)
    if (row[0]) paths.push_back(*row[0]);
  if (paths.empty()) {
    throw InputError("layer_set " + std::to_string(set) +
                     " has no layers in the database (list sets with `spreadlab db sql "
                     "\"SELECT id, name, n_layers FROM layer_sets\"`)");
  }
  return paths;
}

nlohmann::json IntervalJson(const cal::Interval& i) {
  return {{"level", i.level},
          {"lo_mj_m2", i.lo_mj_m2},
          {"hi_mj_m2", i.hi_mj_m2},
          {"kind", i.kind},
          {"text", i.Describe()}};
}

nlohmann::json ResultJson(const cal::CalibrationResult& r) {
  nlohmann::json j = {
      {"gamma_hat_mj_m2", r.gamma_hat_mj_m2},
      {"sigma_ln_gamma",
       std::isfinite(r.sigma_ln_gamma) ? nlohmann::json(r.sigma_ln_gamma) : nlohmann::json()},
      {"chi2_min", r.chi2_min},
      {"dof", std::isfinite(r.dof) ? nlohmann::json(r.dof) : nlohmann::json("inf")},
      {"intervals_from", "profile"},
      {"stop_reason", r.stop_reason},
      {"warnings", r.warnings},
      {"width95_ln_history", r.width95_history},
      {"dem_runs", r.evaluations.size()}};
  for (const cal::Interval& i : r.intervals) j["intervals"].push_back(IntervalJson(i));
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
            {"dof",
             std::isfinite(s.noise.dof) ? nlohmann::json(s.noise.dof) : nlohmann::json("inf")}}}};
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

// The γ intervals of a calibrations row: lo and hi at 68, 95 and 99 %.
void SetIntervals(db::CalibrationRow& row, const std::array<std::pair<double, double>, 3>& i) {
  row.lo68_mj_m2 = i[0].first;
  row.hi68_mj_m2 = i[0].second;
  row.lo95_mj_m2 = i[1].first;
  row.hi95_mj_m2 = i[1].second;
  row.lo99_mj_m2 = i[2].first;
  row.hi99_mj_m2 = i[2].second;
}

// The record both loops end with: calibration.json in the run's folder (an output of the run),
// and, with the run's final commit, the calibrations row — `row` brings the answer (status, γ̂,
// intervals, σ, covariance, models); the rest is filled here — and a row per evaluation (with
// the second parameter's value, if any). Returns the path of calibration.json.
std::filesystem::path RecordCalibration(RunRecorder& parent, const CommonOptions& common,
                                        db::CalibrationRow row, const CalibSpec& spec,
                                        const nlohmann::json& targets, const nlohmann::json& result,
                                        double wall,
                                        const std::vector<cal::Evaluation>& evaluations,
                                        const std::vector<db::RunId>& run_ids) {
  const std::filesystem::path dir =
      common.output.empty() ? RunDir(parent.id()) : std::filesystem::path(common.output);
  std::filesystem::create_directories(dir);
  const std::filesystem::path out = dir / "calibration.json";
  {
    std::ofstream f(out);
    f << result.dump(2) << "\n";
    if (!f) throw InputError("cannot write " + out.string() + " (check the folder)");
  }
  parent.AddOutput("calibration", out);
  row.run_id = parent.id();
  row.config_json = Canonical(spec.json);
  row.targets_json = Canonical(targets);
  row.dem_runs_used = static_cast<std::int64_t>(evaluations.size());
  row.wall_s = wall;
  row.result_json = Canonical(result);
  std::vector<db::CalibrationEvaluationRow> evals;
  for (std::size_t i = 0; i < evaluations.size(); ++i) {
    const cal::Evaluation& e = evaluations[i];
    db::CalibrationEvaluationRow er;
    er.run_id = run_ids[i];
    er.condition = spec.conditions[static_cast<std::size_t>(e.request.condition)].name;
    er.gamma_mj_m2 = e.request.gamma_mj_m2;
    er.seed = static_cast<std::int64_t>(e.request.seed);
    er.stats_json =
        Canonical(nlohmann::json{{"mean_um", e.stats[0]}, {"variance_um2", e.stats[1]}});
    if (spec.second && std::isfinite(e.request.theta))
      er.parameters_json = Canonical(nlohmann::json{{spec.second->name, e.request.theta}});
    evals.push_back(er);
  }
  parent.AddFinalWrite([row, evals](db::Database& db, db::RunId) {
    const db::CalibrationId id = db.InsertCalibration(row);
    for (const auto& e : evals) db.InsertCalibrationEvaluation(id, e);
  });
  return out;
}

nlohmann::json ParameterIntervalJson(const cal::ParameterInterval& i) {
  return {{"level", i.level}, {"lo", i.lo}, {"hi", i.hi}, {"kind", i.kind}};
}

std::string DescribeInterval(const cal::ParameterInterval& i, const std::string& name,
                             const std::string& unit) {
  char b[160];
  if (i.kind == "interval")
    std::snprintf(b, sizeof b, "%.4g–%.4g%s", i.lo, i.hi, unit.c_str());
  else if (i.kind == "upper_bound")
    std::snprintf(b, sizeof b, "%s < %.4g%s (bound)", name.c_str(), i.hi, unit.c_str());
  else if (i.kind == "lower_bound")
    std::snprintf(b, sizeof b, "%s > %.4g%s (bound)", name.c_str(), i.lo, unit.c_str());
  else
    std::snprintf(b, sizeof b, "unconstrained over %.4g–%.4g%s", i.lo, i.hi, unit.c_str());
  return b;
}

// γ and the second parameter together: the loop, the record and the summary.
void JointCalibration(const CalibArgs& a, const CalibSpec& spec,
                      const std::vector<cal::Condition>& conditions, const nlohmann::json& targets,
                      DemSimulator& sim, const Mpi& mpi, RunRecorder& parent,
                      std::chrono::steady_clock::time_point t0,
                      const std::function<void(const std::string&)>& say) {
  const cal::JointOptions jo = spec.Joint();
  cal::JointResult r;
  try {
    r = cal::CalibrateJoint(conditions, jo, sim, say);
  } catch (...) {
    mpi.Broadcast(std::string(kStop));
    throw;
  }
  mpi.Broadcast(std::string(kStop));
  const double wall = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  const std::string& key = jo.second.name;
  const std::string v_name = jo.second.log_scale ? "ln " + key : key;
  auto finite = [](double x) { return std::isfinite(x) ? nlohmann::json(x) : nlohmann::json(); };
  nlohmann::json cov = {{"parameters", {"ln_gamma", v_name}},
                        {"matrix",
                         {{finite(r.covariance(0, 0)), finite(r.covariance(0, 1))},
                          {finite(r.covariance(1, 0)), finite(r.covariance(1, 1))}}},
                        {"correlation", finite(r.correlation)}};
  nlohmann::json result = {
      {"gamma_hat_mj_m2", r.gamma_hat_mj_m2},
      {"second", {{"key", key}, {"hat", r.theta_hat}}},
      {"covariance", cov},
      {"singular_values", {r.singular_values(0), r.singular_values(1)}},
      {"weak_direction", {r.weak_direction(0), r.weak_direction(1)}},
      {"identifiable", r.identifiable},
      {"chi2_min", r.chi2_min},
      {"dof", std::isfinite(r.dof) ? nlohmann::json(r.dof) : nlohmann::json("inf")},
      {"intervals_from", "profile"},
      {"models", r.models},
      {"warnings", r.warnings},
      {"targets", targets},
      {"wall_s", wall},
      {"reused_evaluations", sim.reused},
      {"dem_runs", r.evaluations.size()}};
  for (const cal::ParameterInterval& i : r.gamma_intervals)
    result["intervals"].push_back(ParameterIntervalJson(i));
  for (const cal::ParameterInterval& i : r.theta_intervals)
    result["second"]["intervals"].push_back(ParameterIntervalJson(i));
  for (std::size_t i = 0; i < r.evaluations.size(); ++i) {
    const cal::Evaluation& e = r.evaluations[i];
    result["evaluations"].push_back(
        {{"condition", spec.conditions[static_cast<std::size_t>(e.request.condition)].name},
         {"gamma_mj_m2", e.request.gamma_mj_m2},
         {key, e.request.theta},
         {"seed", e.request.seed},
         {"run_id", sim.run_ids[i]},
         {"mean_um", e.stats[0]},
         {"variance_um2", e.stats[1]}});
  }
  db::CalibrationRow row;
  row.status = r.Gamma(0.95).kind;
  row.gamma_hat_mj_m2 = r.gamma_hat_mj_m2;
  SetIntervals(row, {{{r.Gamma(0.6827).lo, r.Gamma(0.6827).hi},
                      {r.Gamma(0.95).lo, r.Gamma(0.95).hi},
                      {r.Gamma(0.99).lo, r.Gamma(0.99).hi}}});
  if (std::isfinite(r.covariance(0, 0))) row.sigma_ln_gamma = std::sqrt(r.covariance(0, 0));
  row.covariance_json = Canonical(cov);
  std::string models;
  for (const std::string& m : r.models) models += (models.empty() ? "" : ",") + m;
  row.response_model = models;
  const std::filesystem::path out = RecordCalibration(parent, a.common, row, spec, targets, result,
                                                      wall, r.evaluations, sim.run_ids);
  std::string text;
  Appendf(text, "joint calibration run %lld: γ and %s, %zu DEM runs (%d done before), %.0f s\n",
          static_cast<long long>(parent.id()), key.c_str(), r.evaluations.size(), sim.reused, wall);
  Appendf(text, "  models: %s\n", models.c_str());
  Appendf(text,
          "  γ̂ = %.4g mJ/m², %s = %.4g; correlation of (ln γ, %s) %.3f; whitened "
          "sensitivities %.3g, %.3g\n",
          r.gamma_hat_mj_m2, key.c_str(), r.theta_hat, v_name.c_str(), r.correlation,
          r.singular_values(0), r.singular_values(1));
  for (std::size_t k = 0; k < r.gamma_intervals.size(); ++k) {
    Appendf(text, "  %4.0f %%: γ %s; %s %s\n", r.gamma_intervals[k].level * 100,
            DescribeInterval(r.gamma_intervals[k], "γ", " mJ/m²").c_str(), key.c_str(),
            DescribeInterval(r.theta_intervals[k], key, "").c_str());
  }
  for (const std::string& w : r.warnings) Appendf(text, "  warning: %s\n", w.c_str());
  Appendf(text, "  result: %s\n", out.c_str());
  result["run_id"] = parent.id();
  ReportAfterCommit(parent, a.common, text, result);
  parent.Done();
  parent.RunAfterCommit();
}

void CalibrateOnRanks(const CalibArgs& a, const Mpi& mpi);

void Calibrate(const CalibArgs& a) {
  Mpi mpi;
  try {
    CalibrateOnRanks(a, mpi);
  } catch (const std::exception& e) {
    mpi.AbortOnError(e);
    throw;
  }
}

void CalibrateOnRanks(const CalibArgs& a, const Mpi& mpi) {
  const auto t0 = std::chrono::steady_clock::now();
  std::unique_ptr<RunRecorder> parent;
  const CalibrateStageCall* stage = a.stage;
  if (mpi.rank() == 0) {
    parent = std::make_unique<RunRecorder>(
        a.common.db, stage && stage->design_only ? "sweep" : "calibrate", ArgvJson(), std::nullopt,
        stage ? stage->parent : std::nullopt);
  }
  CalibSpec spec;
  try {
    // Every rank (an error is every rank's).
    spec = LoadCalib(a.config, a.sets, stage ? &stage->allowed : nullptr);
  } catch (const std::exception& e) {
    if (parent) parent->Fail(e.what());
    throw;
  }
  // Threads per run: the config's, else --threads, else cores / ranks. (DEM results are the
  // same bits for any thread count, so this sets only the speed.)
  omp_set_num_threads(mpi.ThreadsPerRank(spec.threads > 0 ? spec.threads : a.common.threads));
  std::FILE* log = SummaryStream(a.common);
  auto say = [&](const std::string& line) {
    if (mpi.rank() != 0) return;
    if (stage && stage->log)
      stage->log(line);
    else if (!a.common.quiet)
      std::fprintf(log, "%s\n", line.c_str());
  };
  if (mpi.rank() == 0) {
    parent->SetConfig(spec.json);
    parent->AddInput("config", a.config);
    for (const ConditionSpec& c : spec.conditions) {
      parent->AddInput("scene", c.scene);
      for (const std::string& m : c.measured) parent->AddInput("measured", m);
    }
  }
  // A stage's cases keep their own folders (the stage's folder is rebuilt if it is run again).
  CommonOptions case_common = a.common;
  if (stage) case_common.output.clear();
  CaseRunner runner(mpi, case_common, parent.get());
  try {
    if (mpi.rank() == 0) CheckJsonTarget(a.common);
    // 1. The measured layers of each condition, and the pixel size they set.
    std::vector<std::vector<cal::MeasuredLayer>> measured(spec.conditions.size());
    std::vector<double> pixel(spec.conditions.size(), 0.0);
    std::vector<std::vector<std::string>> measured_paths(spec.conditions.size());
    for (std::size_t c = 0; c < spec.conditions.size(); ++c) {
      const ConditionSpec& cs = spec.conditions[c];
      if (stage && stage->design_only) {
        pixel[c] = stage->pixel_um.at(cs.name);
        continue;
      }
      if (cs.synthetic) {
        // Layers the DEM makes at the hidden γ, through synthetic frames and the inversion.
        // At the scene's own pixel size.
        pixel[c] = LoadScene(cs.scene, cs.sets).spread.pixel_m * 1e6;
        std::vector<CaseSpec> cases;
        for (std::uint64_t seed : cs.synthetic->seeds) {
          cases.push_back(EvaluationCase(cs, pixel[c], cs.synthetic->gamma_mj_m2, seed,
                                         spec.second ? spec.second->name : std::string(),
                                         cs.synthetic->second_value));
        }
        say("measured layers of " + cs.name + ": DEM at γ = " + Num(cs.synthetic->gamma_mj_m2) +
            " mJ/m² (" + std::to_string(cases.size()) + " seeds), frames, inversion");
        const std::vector<CaseResult> res = runner.Run(cases, say);
        if (mpi.rank() != 0) continue;
        const xray::BeamOptions beam = xray::BeamOptions::Default();
        for (std::size_t k = 0; k < res.size(); ++k) {
          if (!res[k].ok) throw std::runtime_error("measured-layer run failed: " + res[k].error);
          const std::filesystem::path dir =
              (a.common.output.empty() ? RunDir(parent->id())
                                       : std::filesystem::path(a.common.output)) /
              ("measured-" + cs.name + "-" + std::to_string(k + 1));
          xray::SynthOptions so = cs.synthetic->synth;
          so.seed = cs.synthetic->seeds[k];
          const std::filesystem::path frames = dir / "frames.h5";
          {
            RunRecorder child(a.common.db, "xray synth", ArgvJson(),
                              static_cast<std::int64_t>(so.seed), parent->id());
            child.SetConfig({{"depth_map", res[k].layer->path.string()},
                             {"photons", so.photons},
                             {"frames", so.frames},
                             {"seed", so.seed}});
            child.AddInput("depth_map", res[k].layer->path);
            RecordOutcome(child, [&] {
              RunSynthStage(res[k].layer->map, beam, so, frames, xray::FrameFormat::kHdf5, child);
            });
          }
          InvertStageOptions inv;
          inv.ingest.bare = {frames, "bare", std::nullopt};
          inv.ingest.layer = {frames, "layer", std::nullopt};
          inv.ingest.dark_before = {frames, "dark_before", std::nullopt};
          inv.ingest.dark_after = xray::FrameSpec{frames, "dark_after", std::nullopt};
          inv.material = res[k].layer->map.material.empty() ? "ti64" : res[k].layer->map.material;
          inv.pixel_um = res[k].layer->map.pixel_um;
          inv.nominal_um = res[k].layer->map.nominal_um;
          inv.tool = res[k].layer->map.tool;
          inv.speed_mm_s = res[k].layer->map.speed_mm_s;
          inv.source = layer::LayerSource::kSynthetic;
          inv.output = dir / "depth.h5";
          InvertStageResult ir;
          {
            RunRecorder child(a.common.db, "invert", ArgvJson(), std::nullopt, parent->id());
            child.SetConfig(InvertConfigJson(inv, beam));
            RecordOutcome(child, [&] { ir = RunInvertStage(inv, beam, child); });
          }
          measured[c].push_back(cal::MeasureLayer(ir.map));
          measured_paths[c].push_back(ir.depth_path.string());
        }
        continue;
      }
      if (mpi.rank() != 0) continue;
      std::vector<std::string> paths = stage ? stage->measured.at(cs.name)
                                       : cs.layer_set
                                           ? LayerSetPaths(parent->database(), *cs.layer_set)
                                           : cs.measured;
      if (stage)
        for (const std::string& p : paths) parent->AddInput("measured", p);
      for (const std::string& p : paths) {
        const layer::DepthMap m = layer::ReadDepthMap(p);
        if (pixel[c] == 0.0) pixel[c] = m.pixel_um;
        if (std::abs(m.pixel_um - pixel[c]) > 1e-6 * pixel[c]) {
          throw InputError(p + ": pixel " + Num(m.pixel_um) + " µm differs from " + Num(pixel[c]) +
                           " µm of the condition's first layer; give layers of one pixel size");
        }
        measured[c].push_back(cal::MeasureLayer(m));
        measured_paths[c].push_back(p);
      }
    }
    // Every rank needs the pixel sizes to build the same cases.
    {
      nlohmann::json pj = pixel;
      pj = nlohmann::json::parse(mpi.Broadcast(pj.dump()));
      pixel = pj.get<std::vector<double>>();
    }
    if (stage && stage->design_only) {
      // The sweep: the initial design, on every rank alike.
      nlohmann::json batch = nlohmann::json::array();
      for (const cal::Request& r :
           cal::InitialDesign(spec.options, static_cast<int>(spec.conditions.size())))
        batch.push_back({r.condition, r.gamma_mj_m2, r.seed, nullptr});
      say("sweep: " + std::to_string(batch.size()) +
          " DEM runs (the calibration's initial design)");
      const std::vector<CaseResult> res = RunBatch(runner, spec, pixel, batch, say);
      if (mpi.rank() != 0) return;
      nlohmann::json out = {{"cases", nlohmann::json::array()}};
      for (std::size_t i = 0; i < res.size(); ++i) {
        const auto c = batch[i][0].get<std::size_t>();
        if (!res[i].ok)
          throw std::runtime_error("sweep run " + std::to_string(res[i].run_id) + " (" +
                                   spec.conditions[c].name + ", γ = " + Num(batch[i][1]) +
                                   " mJ/m²) failed: " + res[i].error);
        const std::vector<double> st =
            cal::SimulatedStatistics(res[i].layer->map, spec.psf_sigma_um);
        out["cases"].push_back({{"condition", spec.conditions[c].name},
                                {"gamma_mj_m2", batch[i][1]},
                                {"seed", batch[i][2]},
                                {"mean_um", st[0]},
                                {"variance_um2", st[1]},
                                {"layer_sha256", Sha256File(res[i].layer->path)}});
      }
      const std::filesystem::path file = std::filesystem::path(a.common.output) / "sweep.json";
      WriteTextFile(file, out.dump(2) + "\n");
      parent->AddOutput("sweep", file);
      parent->Done();
      if (a.result_out) *a.result_out = out;
      if (a.result_out) (*a.result_out)["run_id"] = parent->id();
      return;
    }
    if (mpi.rank() != 0) {
      // Workers: evaluate the batches rank 0 sends until it says stop.
      for (;;) {
        const std::string s = mpi.Broadcast(std::string());
        if (s == kStop) break;
        RunBatch(runner, spec, pixel, nlohmann::json::parse(s), {});
      }
      return;
    }
    std::vector<cal::Condition> conditions;
    nlohmann::json targets = nlohmann::json::array();
    for (std::size_t c = 0; c < spec.conditions.size(); ++c) {
      conditions.push_back(
          cal::TargetsFromLayers(spec.conditions[c].name, measured[c], spec.noise_rel_uncertainty));
      const cal::Condition& k = conditions.back();
      nlohmann::json layers = nlohmann::json::array();
      for (std::size_t i = 0; i < measured[c].size(); ++i) {
        layers.push_back({{"path", measured_paths[c][i]},
                          {"mean_um", measured[c][i].mean_um},
                          {"variance_um2", measured[c][i].variance_um2},
                          {"noise_variance_um2", measured[c][i].noise_variance_um2}});
      }
      targets.push_back(
          {{"name", k.name},
           {"pixel_um", pixel[c]},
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
                    std::sqrt(k.target_cov(1, 1)), measured[c].size(), MeanNoise(measured[c]));
      say(b);
    }
    // 2. The loop.
    DemSimulator sim(mpi, runner, spec, pixel, say);
    if (spec.second) {
      JointCalibration(a, spec, conditions, targets, sim, mpi, *parent, t0, say);
      return;
    }
    cal::CalibrationResult r;
    try {
      r = cal::Calibrate(conditions, spec.options, sim, say);
    } catch (...) {
      mpi.Broadcast(std::string(kStop));
      throw;
    }
    mpi.Broadcast(std::string(kStop));
    const double wall =
        std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    // 3. The record.
    nlohmann::json result = ResultJson(r);
    result["targets"] = targets;
    if (!stage) {  // a stage's result is the same bytes when run again
      result["wall_s"] = wall;
      result["reused_evaluations"] = sim.reused;
    }
    for (std::size_t i = 0; i < r.evaluations.size(); ++i) {
      const cal::Evaluation& e = r.evaluations[i];
      result["evaluations"].push_back(
          {{"condition", spec.conditions[static_cast<std::size_t>(e.request.condition)].name},
           {"gamma_mj_m2", e.request.gamma_mj_m2},
           {"seed", e.request.seed},
           {"mean_um", e.stats[0]},
           {"variance_um2", e.stats[1]}});
      if (!stage) result["evaluations"].back()["run_id"] = sim.run_ids[i];
    }
    if (stage)
      for (nlohmann::json& t : result["targets"])
        for (nlohmann::json& l : t["layers"]) l.erase("path");
    db::CalibrationRow row;
    row.status = r.At(0.95).kind;
    row.gamma_hat_mj_m2 = r.gamma_hat_mj_m2;
    SetIntervals(row, {{{r.At(0.6827).lo_mj_m2, r.At(0.6827).hi_mj_m2},
                        {r.At(0.95).lo_mj_m2, r.At(0.95).hi_mj_m2},
                        {r.At(0.99).lo_mj_m2, r.At(0.99).hi_mj_m2}}});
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
    const std::filesystem::path out = RecordCalibration(*parent, a.common, row, spec, targets,
                                                        result, wall, r.evaluations, sim.run_ids);
    // The summary.
    std::string text;
    Appendf(text, "calibration run %lld: %zu DEM runs (%d done before), %.0f s; %s\n",
            static_cast<long long>(parent->id()), r.evaluations.size(), sim.reused, wall,
            r.stop_reason.c_str());
    for (const cal::ConditionFit& c : r.conditions) {
      for (const cal::StatisticFit& s : c.statistics) {
        Appendf(text, "  %s %s: model %s, noise σ %.3g (%s, ρ %.2f%s)\n", c.name.c_str(),
                s.name.c_str(), s.model.c_str(),
                std::sqrt(s.noise.Variance(std::log(r.gamma_hat_mj_m2))), s.noise.source.c_str(),
                s.noise.seed_correlation, s.noise.correlation_assumed ? ", assumed" : "");
        Appendf(text, "    %12s %5s %12s %12s %10s\n", "gamma_mJ_m2", "runs", "mean", "model",
                "model_sd");
        for (std::size_t i = 0; i < s.u.size(); ++i) {
          Appendf(text, "    %12.5g %5d %12.4f %12.4f %10.4f\n", std::exp(s.u[i]), s.runs[i],
                  s.mean[i], s.prediction[i].mean, std::sqrt(s.prediction[i].variance));
        }
      }
    }
    Appendf(text, "  γ̂ = %.4g mJ/m²", r.gamma_hat_mj_m2);
    if (std::isfinite(r.sigma_ln_gamma)) Appendf(text, " (Ceres σ(ln γ) = %.3f)", r.sigma_ln_gamma);
    Appendf(text, "\n");
    for (const cal::Interval& i : r.intervals)
      Appendf(text, "  %4.0f %%: %s\n", i.level * 100, i.Describe().c_str());
    for (const std::string& w : r.warnings) Appendf(text, "  warning: %s\n", w.c_str());
    Appendf(text, "  result: %s\n", out.c_str());
    result["run_id"] = parent->id();
    if (a.result_out) *a.result_out = result;
    ReportAfterCommit(*parent, a.common, text, result);
    parent->Done();
    parent->RunAfterCommit();
  } catch (const std::exception& e) {
    if (parent) parent->Fail(e.what());
    throw;
  }
}

}  // namespace

const std::string& DefaultCalibrateToml() {
  // examples/calib_blade45_quick.toml is this text (a test keeps them equal).
  static const std::string kText =
      R"toml(# Calibrating γ on the quick 45° Ti-6Al-4V scene against "measured" layers made by the DEM at
# γ = 0.11 mJ/m² (off the design grid) with seeds the calibration never uses, passed through
# synthetic frames and the inversion. Replace [condition.synthetic] by
# measured = ["layer1.h5", "layer2.h5", …] (depth maps) or layer_set = ID to calibrate against
# real measurements.
#   spreadlab calibrate examples/calib_blade45_quick.toml

[calibration]
budget = 15                  # DEM runs in all, the initial design (≤ half) included
seeds = [1, 2]               # each point is run with each of these beds (replicates)
gamma_min_mj_m2 = 0.02       # the prior range
gamma_max_mj_m2 = 1.28
grid_points = 7              # the initial design is chosen from this log grid
initial_points = 0           # 0: as many as half the budget holds (3 ≤ n ≤ grid_points)
candidates_per_doubling = 4  # later points: γ_min · 2^(k/4)
batch_points = 1             # new points per round
stop_shrink_fraction = 0.0   # > 0: stop when the 95 % interval shrinks less than this, twice
noise = "auto"               # replicates (≥ 2 seeds) or residuals
assumed_seed_correlation = 0.8
model = "auto"               # auto | polynomial | gp (cross validation chooses)
psf_sigma_um = 0.0           # detector PSF, Gaussian σ (0 = off)
noise_rel_uncertainty = 0.1  # uncertainty of the subtracted inversion noise, as a fraction
threads = 0                  # OpenMP threads per DEM run (0: --threads, else cores / ranks);
                             #   results are the same bits for any count
# A second free parameter, calibrated with γ (then model = auto | plane | quadratic | gp):
# [calibration.second]
# key = "dem.rolling_friction"  # a scene key
# min = 0.02                    # its prior range
# max = 0.2
# scale = "log"                 # log | linear

# One [[condition]] per measured condition of the powder (tool, speed); they share one γ.
[[condition]]
name = "blade45"
scene = "spread_blade45_ti64_quick.toml"   # spread scene, relative to this file
set = []                                   # overrides of the scene, e.g. ["tool.speed_mm_s=5"]
# measured = ["layer1.h5", "layer2.h5"]    # measured depth maps (≥ 2), or
# layer_set = 1                            # a layer set of the database, or:

[condition.synthetic]
gamma_mj_m2 = 0.11           # the truth, not told to the calibration
# second_value = 0.07        # with [calibration.second]: its value here (default: the scene's)
seeds = [101, 102, 103]
photons = 2000
frames = 52
)toml";
  return kText;
}

nlohmann::json CalibrateConfigJson(const std::string& file, const std::vector<std::string>& sets) {
  return LoadCalib(file, sets).json;
}

PipelineCalibration LoadPipelineCalibration(const std::string& file,
                                            const std::vector<std::string>& sets,
                                            const std::vector<std::string>& allowed) {
  const CalibSpec spec = LoadCalib(file, sets, &allowed);
  if (spec.second)
    throw InputError(file +
                     ": [calibration.second]: a joint calibration is not a pipeline stage yet; "
                     "run it with `spreadlab calibrate` (remove the table here)");
  PipelineCalibration p;
  for (const ConditionSpec& c : spec.conditions)
    p.conditions.push_back({c.name, c.scene, c.sets, c.layer_names});
  p.seeds = spec.options.seeds;
  p.design = nlohmann::json::array();
  for (const cal::Request& r :
       cal::InitialDesign(spec.options, static_cast<int>(spec.conditions.size()))) {
    p.design.push_back(
        {spec.conditions[static_cast<std::size_t>(r.condition)].name, r.gamma_mj_m2, r.seed});
  }
  p.design_runs = static_cast<int>(p.design.size());
  p.budget_runs = spec.options.budget;
  p.json = spec.json;
  return p;
}

CaseSpec EvaluationCaseSpec(const PipelineCondition& condition, double pixel_um, double gamma_mj_m2,
                            std::uint64_t seed) {
  ConditionSpec c;
  c.name = condition.name;
  c.scene = condition.scene;
  c.sets = condition.sets;
  return EvaluationCase(c, pixel_um, gamma_mj_m2, seed);
}

nlohmann::json RunCalibrateStage(const CalibrateStageCall& call) {
  CalibArgs a;
  a.common = call.common;
  a.common.quiet = true;
  a.common.json.clear();
  a.common.fresh = call.fresh;
  a.config = call.config;
  a.sets = call.sets;
  a.stage = &call;
  nlohmann::json out;
  a.result_out = &out;
  Calibrate(a);
  return out;
}

void RegisterCalibrateCommand(CLI::App& app) {
  auto a = std::make_shared<CalibArgs>();
  CLI::App* s = app.add_subcommand(
      "calibrate", "the surface energy at which simulated layers match measured ones");
  AddCommonOptions(s, a->common, false);
  s->add_option("config", a->config, "calibration config (TOML)")->required();
  s->add_option("--set", a->sets, "table.key=value override of the config (repeatable)");
  s->callback([a] { Calibrate(*a); });
}

}  // namespace spreadlab::pipeline
