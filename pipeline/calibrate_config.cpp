#include "pipeline/calibrate_config.h"

#include <cmath>
#include <filesystem>

#include "layer/error.h"
#include "pipeline/calibrate_stage.h"
#include "pipeline/cli.h"
#include "pipeline/config.h"
#include "pipeline/format.h"
#include "pipeline/scene_config.h"

namespace spreadlab::pipeline {

namespace cal = spreadlab::calibration;

calibration::JointOptions CalibrationConfig::Joint() const {
  cal::JointOptions jo;
  jo.base = options;
  jo.second = *second;
  return jo;
}

namespace {

// [calibration.second] (`s2`, inside [calibration] `t`): the scene key of the second free
// parameter with its prior range and scale. The options of the one-parameter loop that the
// joint one does not use are refused, not ignored, so that nobody tunes a knob that does nothing.
cal::SecondParameter ReadSecondTable(const TomlTable& t, TomlTable& s2) {
  cal::SecondParameter sp;
  sp.name = s2.GetString("key", "");
  if (sp.name.empty() || sp.name.find('.') == std::string::npos)
    s2.Fail("key",
            "is required: the scene key of the second parameter, e.g. "
            "\"dem.rolling_friction\"");
  if (sp.name == "dem.surface_energy" || sp.name == "scene.seed" || sp.name == "scene.pixel_um")
    s2.Fail("key", "'" + sp.name + "' is set by the calibration itself; choose another key");
  if (!s2.Has("min") || !s2.Has("max"))
    s2.Fail(s2.Has("min") ? "max" : "min", "is required: the prior range of " + sp.name);
  sp.lo = s2.GetDouble("min", sp.lo);
  sp.hi = s2.GetDouble("max", sp.hi);
  const std::string scale = s2.GetString("scale", "log");
  if (scale != "log" && scale != "linear") s2.Fail("scale", "must be \"log\" or \"linear\"");
  sp.log_scale = scale == "log";
  if (!(sp.hi > sp.lo) || (sp.log_scale && !(sp.lo > 0)))
    s2.Fail("min", "must be below max (and above 0 on a log scale)");
  s2.CheckNoUnknownKeys();
  for (const char* k : {"grid_points", "candidates_per_doubling", "initial_points", "batch_points",
                        "stop_shrink_fraction"}) {
    if (t.Has(k)) t.Fail(k, "has no effect with [calibration.second]; remove it");
  }
  return sp;
}

// [calibration] into `c`: the loop's options (defaults: calibration::CalibrationOptions), the
// PSF, the noise correction's uncertainty, the threads and the second parameter; then the
// loop's own Check(), its message prefixed with the file and table.
void ReadCalibrationTable(TomlTable& t, const std::string& file, CalibrationConfig& c) {
  cal::CalibrationOptions& o = c.options;
  o.gamma_min_mj_m2 = t.GetDouble("gamma_min_mj_m2", o.gamma_min_mj_m2);
  o.gamma_max_mj_m2 = t.GetDouble("gamma_max_mj_m2", o.gamma_max_mj_m2);
  o.grid_points = static_cast<int>(t.GetInt("grid_points", o.grid_points));
  o.candidates_per_doubling =
      static_cast<int>(t.GetInt("candidates_per_doubling", o.candidates_per_doubling));
  o.budget = static_cast<int>(t.GetInt("budget", o.budget));
  o.initial_points = static_cast<int>(t.GetInt("initial_points", o.initial_points));
  std::vector<std::int64_t> seeds(o.seeds.begin(), o.seeds.end());
  seeds = t.GetIntArray("seeds", seeds);
  o.seeds.clear();
  for (std::int64_t s : seeds) {
    if (s < 0) t.Fail("seeds", "must be ≥ 0");
    o.seeds.push_back(static_cast<std::uint64_t>(s));
  }
  o.batch_points = static_cast<int>(t.GetInt("batch_points", o.batch_points));
  o.stop_shrink_fraction = t.GetDouble("stop_shrink_fraction", o.stop_shrink_fraction);
  const std::string noise = t.GetString("noise", cal::ToString(o.noise));
  o.assumed_seed_correlation = t.GetDouble("assumed_seed_correlation", o.assumed_seed_correlation);
  const std::string model = t.GetString("model", cal::ToString(o.model));
  c.psf_sigma_um = t.GetDouble("psf_sigma_um", c.psf_sigma_um);
  if (!(c.psf_sigma_um >= 0 && c.psf_sigma_um < 1e4))
    t.Fail("psf_sigma_um", "must be in [0, 1e4) µm");
  c.noise_rel_uncertainty = t.GetDouble("noise_rel_uncertainty", c.noise_rel_uncertainty);
  c.threads = static_cast<int>(t.GetInt("threads", c.threads));
  if (c.threads < 0 || c.threads > 1024) t.Fail("threads", "must be in 0..1024 (0: automatic)");
  if (!(c.noise_rel_uncertainty >= 0 && c.noise_rel_uncertainty <= 1))
    t.Fail("noise_rel_uncertainty", "must be in [0, 1]");
  if (auto s2 = t.Table("second")) c.second = ReadSecondTable(t, *s2);
  t.CheckNoUnknownKeys();
  try {
    // The words of the config into the loop's types, here and nowhere else.
    o.noise = cal::ParseNoiseEstimate(noise);
    o.model = c.second ? cal::ParseJointModelFamily(model) : cal::ParseModelFamily(model);
    if (c.second) {
      c.Joint().Check();
    } else {
      o.Check();
    }
  } catch (const InputError& e) {
    throw InputError(file + ": [calibration]: " + e.what());
  }
}

// [condition.synthetic]: the hidden γ (and second value), the beds — which must be none of the
// calibration's, or the "measurement" would share its random numbers — and the frames' photons.
SyntheticLayersConfig ReadSyntheticTable(TomlTable& y, const CalibrationConfig& c) {
  SyntheticLayersConfig sy;
  sy.gamma_mj_m2 = y.GetDouble("gamma_mj_m2", sy.gamma_mj_m2);
  if (!(sy.gamma_mj_m2 >= 0 && sy.gamma_mj_m2 < 1000))
    y.Fail("gamma_mj_m2", "must be in [0, 1000) mJ/m²");
  if (y.Has("second_value")) {
    if (!c.second)
      y.Fail("second_value", "needs a [calibration.second] table (the parameter it sets)");
    sy.second_value = y.GetDouble("second_value", 0.0);
    if (!std::isfinite(sy.second_value)) y.Fail("second_value", "must be finite");
  }
  std::vector<std::int64_t> seeds(sy.seeds.begin(), sy.seeds.end());
  seeds = y.GetIntArray("seeds", seeds);
  sy.seeds.clear();
  for (std::int64_t v : seeds) sy.seeds.push_back(static_cast<std::uint64_t>(v));
  sy.synth.photons = y.GetDouble("photons", sy.synth.photons);
  sy.synth.frames = static_cast<int>(y.GetInt("frames", sy.synth.frames));
  if (!(sy.synth.photons > 0)) y.Fail("photons", "must be > 0");
  if (sy.synth.frames < 1) y.Fail("frames", "must be ≥ 1");
  y.CheckNoUnknownKeys();
  for (std::uint64_t v : sy.seeds)
    for (std::uint64_t w : c.options.seeds)
      if (v == w)
        y.Fail("seeds",
               "must differ from calibration.seeds (the measured layers must come "
               "from beds the calibration never uses)");
  return sy;
}

// One [[condition]] (the `index`-th, from 0): its scene, overrides and exactly one source of
// measured layers (files, a layer set or [condition.synthetic]); in a pipeline, the names of
// its [[layer]] tables instead.
ConditionConfig ReadConditionTable(TomlTable& t, std::size_t index, const CalibrationConfig& c,
                                   const std::string& file, bool in_pipeline) {
  ConditionConfig s;
  s.name = t.GetString("name", "condition" + std::to_string(index + 1));
  const std::string scene = t.GetString("scene", "");
  if (scene.empty()) t.Fail("scene", "is required: the spread scene file of this condition");
  s.scene = RelativeTo(file, scene);
  if (!std::filesystem::exists(s.scene)) t.Fail("scene", "file '" + s.scene + "' not found");
  s.sets = t.GetStringArray("set", {});
  if (in_pipeline) {
    for (const char* k : {"measured", "layer_set", "synthetic"})
      if (t.Has(k))
        t.Fail(k,
               "is not read in a pipeline: its measured layers are its [[layer]] tables; name "
               "them with layers = [\"name\", …] (default: all)");
    s.layer_names = t.GetStringArray("layers", {});
  }
  for (const std::string& m : t.GetStringArray("measured", {}))
    s.measured.push_back(RelativeTo(file, m));
  if (t.Has("layer_set")) s.layer_set = t.GetInt("layer_set", 0);
  if (auto y = t.Table("synthetic")) s.synthetic = ReadSyntheticTable(*y, c);
  t.CheckNoUnknownKeys();
  const int sources = !s.measured.empty() + s.layer_set.has_value() + s.synthetic.has_value();
  if (sources != 1 && !in_pipeline) {
    t.Fail("measured",
           "give exactly one of measured = [files], layer_set = ID or a "
           "[condition.synthetic] table");
  }
  return s;
}

// The canonical JSON of a condition: its files by content hash (a measured file that is
// missing is refused here, as the hash needs it), so that the config's hash changes when they do.
nlohmann::json ConditionJson(const TomlTable& t, const ConditionConfig& s, bool in_pipeline) {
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
  if (in_pipeline) j["layers"] = s.layer_names;
  if (s.synthetic) {
    j["synthetic"] = {{"gamma_mj_m2", s.synthetic->gamma_mj_m2},
                      {"seeds", s.synthetic->seeds},
                      {"photons", s.synthetic->synth.photons},
                      {"frames", s.synthetic->synth.frames}};
    if (std::isfinite(s.synthetic->second_value))
      j["synthetic"]["second_value"] = s.synthetic->second_value;
  }
  return j;
}

// With a second parameter: the condition's bed μ_R (when μ_R is the parameter and the scene
// does not set the pile's own), and the scene loaded at both ends of the prior range, so that a
// key the scene does not know or a value it refuses fails now rather than mid-calibration.
void CheckSecondOnScene(const std::string& file, const cal::SecondParameter& second,
                        ConditionConfig& s) {
  if (second.name == "dem.rolling_friction") {
    const SceneConfig scene = LoadScene(s.scene, s.sets);
    if (scene.spread.pile_rolling_friction < 0) s.bed_rolling_friction = scene.dem.rolling_friction;
  }
  for (double v : {second.lo, second.hi}) {
    std::vector<std::string> o2 = s.sets;
    o2.push_back(second.name + "=" + Num(v));
    try {
      LoadScene(s.scene, o2);
    } catch (const InputError& e) {
      throw InputError(file + ": [calibration.second] key '" + second.name + "' on " + s.scene +
                       ": " + e.what());
    }
  }
}

// The canonical JSON of the whole config: every option as read (defaults included), and the
// conditions' JSON.
nlohmann::json CalibrationJson(const CalibrationConfig& c, nlohmann::json conditions) {
  const cal::CalibrationOptions& o = c.options;
  nlohmann::json j = {{"calibration",
                       {{"gamma_min_mj_m2", o.gamma_min_mj_m2},
                        {"gamma_max_mj_m2", o.gamma_max_mj_m2},
                        {"grid_points", o.grid_points},
                        {"candidates_per_doubling", o.candidates_per_doubling},
                        {"budget", o.budget},
                        {"initial_points", o.initial_points},
                        {"seeds", o.seeds},
                        {"batch_points", o.batch_points},
                        {"stop_shrink_fraction", o.stop_shrink_fraction},
                        {"noise", cal::ToString(o.noise)},
                        {"assumed_seed_correlation", o.assumed_seed_correlation},
                        {"model", cal::ToString(o.model)},
                        {"psf_sigma_um", c.psf_sigma_um},
                        {"noise_rel_uncertainty", c.noise_rel_uncertainty}}},
                      {"conditions", std::move(conditions)}};
  if (c.second) {
    j["calibration"]["second"] = {{"key", c.second->name},
                                  {"min", c.second->lo},
                                  {"max", c.second->hi},
                                  {"scale", c.second->log_scale ? "log" : "linear"}};
  }
  return j;
}

}  // namespace

CalibrationConfig LoadCalibrationConfig(const std::string& file,
                                        const std::vector<std::string>& sets,
                                        const std::vector<std::string>* pipeline_tables) {
  toml::table root = ParseTomlFile(file);
  for (const std::string& s : sets) ApplyTomlOverride(root, s);
  const bool in_pipeline = pipeline_tables != nullptr;
  CalibrationConfig c;
  TomlTable top(root, file, "");
  if (in_pipeline)
    for (const std::string& k : *pipeline_tables) top.Allow(k);
  if (auto t = top.Table("calibration")) ReadCalibrationTable(*t, file, c);
  nlohmann::json conditions = nlohmann::json::array();
  for (TomlTable& t : top.ArrayOfTables("condition")) {
    ConditionConfig s = ReadConditionTable(t, c.conditions.size(), c, file, in_pipeline);
    conditions.push_back(ConditionJson(t, s, in_pipeline));
    if (c.second) CheckSecondOnScene(file, *c.second, s);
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
      c.options.InitialPoints(static_cast<int>(c.conditions.size()));
    }
  } catch (const InputError& e) {
    throw InputError(file + ": [calibration]: " + e.what());
  }
  c.json = CalibrationJson(c, std::move(conditions));
  return c;
}

nlohmann::json CalibrateConfigJson(const std::string& file, const std::vector<std::string>& sets) {
  return LoadCalibrationConfig(file, sets).json;
}

PipelineCalibration LoadPipelineCalibration(const std::string& file,
                                            const std::vector<std::string>& sets,
                                            const std::vector<std::string>& allowed) {
  const CalibrationConfig config = LoadCalibrationConfig(file, sets, &allowed);
  if (config.second)
    throw InputError(file +
                     ": [calibration.second]: a joint calibration is not a pipeline stage yet; "
                     "run it with `spreadlab calibrate` (remove the table here)");
  PipelineCalibration p;
  for (const ConditionConfig& c : config.conditions)
    p.conditions.push_back({c.name, c.scene, c.sets, c.layer_names});
  p.seeds = config.options.seeds;
  p.design = nlohmann::json::array();
  for (const cal::Request& r :
       cal::InitialDesign(config.options, static_cast<int>(config.conditions.size()))) {
    p.design.push_back(
        {config.conditions[static_cast<std::size_t>(r.condition)].name, r.gamma_mj_m2, r.seed});
  }
  p.design_runs = static_cast<int>(p.design.size());
  p.budget_runs = config.options.budget;
  p.json = config.json;
  return p;
}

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

}  // namespace spreadlab::pipeline
