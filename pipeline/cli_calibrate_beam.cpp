// `spreadlab calibrate-beam foils.toml`: the beam path's uncertain parameters fitted to images of
// reference foils (calibration/beam_fit.h); the fitted path written as a beam file that later
// inversions name with --beam, and recorded (beam_calibrations).
//
// Each [[foil]] gives its material, nominal thickness and 1σ tolerance, and either an image —
// a frame file with bare, layer and dark stacks, whose dark-corrected transmission is averaged
// over the valid pixels (σ from their scatter) — or a measured transmission with its σ. A
// [synthetic] table makes the foil images instead, through a hidden path (tests, demos).

#include <cmath>
#include <cstdio>
#include <fstream>
#include <sstream>

#include "calibration/beam_fit.h"
#include "calibration/distributions.h"
#include "layer/depth_map.h"
#include "layer/error.h"
#include "pipeline/beam_config.h"
#include "pipeline/cli.h"
#include "pipeline/config.h"
#include "pipeline/run_record.h"
#include "xray/forward_model.h"
#include "xray/ingest.h"
#include "xray/synth.h"

namespace spreadlab::pipeline {

namespace {

namespace cal = spreadlab::calibration;

struct FoilSpec {
  cal::FoilMeasurement m;
  std::string frames;  // empty: m.transmission and m.sigma given
};

struct SyntheticBeam {
  std::vector<std::pair<xray::BeamParameter, double>> hidden;
  xray::SynthOptions synth;
  int size_px = 48;
};

struct BeamCalibSpec {
  std::string beam_file;  // empty: built-in default
  std::vector<xray::BeamParameter> parameters;
  std::vector<FoilSpec> foils;
  std::optional<SyntheticBeam> synthetic;
  std::string output = "beam_fitted.toml";
  nlohmann::json json;
};

xray::BeamParameter ParseParameter(TomlTable& t, const std::string& key, const std::string& v) {
  for (auto p : {xray::BeamParameter::kPlateThickness, xray::BeamParameter::kTubeVoltage,
                 xray::BeamParameter::kTakeoffAngle, xray::BeamParameter::kEscapeFraction,
                 xray::BeamParameter::kCoverThickness}) {
    if (xray::ToString(p) == v) return p;
  }
  t.Fail(key, "'" + v +
                  "' is not one of plate_thickness_um, kv, takeoff_deg, escape_fraction, "
                  "cover_thickness_um");
}

BeamCalibSpec LoadSpec(const std::string& file, const std::vector<std::string>& sets) {
  toml::table root = ParseTomlFile(file);
  for (const std::string& s : sets) ApplyTomlOverride(root, s);
  auto resolve = [&](const std::string& p) { return RelativeTo(file, p); };
  BeamCalibSpec c;
  TomlTable top(root, file, "");
  if (auto f = top.Table("fit")) {
    const std::string beam = f->GetString("beam", "");
    if (!beam.empty()) c.beam_file = resolve(beam);
    for (const std::string& p :
         f->GetStringArray("parameters", {"plate_thickness_um", "kv", "escape_fraction"}))
      c.parameters.push_back(ParseParameter(*f, "parameters", p));
    c.output = f->GetString("output", c.output);
    f->CheckNoUnknownKeys();
  } else {
    c.parameters = cal::BeamFitOptions{}.parameters;
  }
  if (auto y = top.Table("synthetic")) {
    SyntheticBeam s;
    for (auto p : {xray::BeamParameter::kPlateThickness, xray::BeamParameter::kTubeVoltage,
                   xray::BeamParameter::kTakeoffAngle, xray::BeamParameter::kEscapeFraction,
                   xray::BeamParameter::kCoverThickness}) {
      const std::string k = xray::ToString(p);
      if (y->Has(k)) s.hidden.emplace_back(p, y->GetDouble(k, 0.0));
    }
    s.synth.photons = y->GetDouble("photons", s.synth.photons);
    s.synth.frames = static_cast<int>(y->GetInt("frames", s.synth.frames));
    s.synth.seed = static_cast<std::uint64_t>(y->GetInt("seed", 1));
    s.size_px = static_cast<int>(y->GetInt("size_px", s.size_px));
    if (s.size_px < 8 || s.size_px > 4096) y->Fail("size_px", "must be in 8..4096");
    y->CheckNoUnknownKeys();
    c.synthetic = s;
  }
  nlohmann::json foils = nlohmann::json::array();
  for (TomlTable& t : top.ArrayOfTables("foil")) {
    FoilSpec f;
    f.m.material = t.GetString("material", "ti64");
    f.m.nominal_um = t.GetDouble("thickness_um", 0.0);
    if (!(f.m.nominal_um > 0)) t.Fail("thickness_um", "is required and must be > 0 µm");
    f.m.tolerance_um = t.GetDouble("tolerance_um", 0.0);
    if (!(f.m.tolerance_um > 0))
      t.Fail("tolerance_um", "is required and must be > 0 µm (the 1σ thickness tolerance)");
    f.m.kv_setting = t.GetDouble("kv", std::nan(""));
    if (t.Has("frames")) f.frames = resolve(t.GetString("frames", ""));
    if (t.Has("transmission")) {
      f.m.transmission = t.GetDouble("transmission", 1.0);
      f.m.sigma = t.GetDouble("sigma", 0.0);
      if (!(f.m.sigma > 0)) t.Fail("sigma", "must be > 0 with a measured transmission");
    }
    t.CheckNoUnknownKeys();
    const int sources = !f.frames.empty() + t.Has("transmission") + c.synthetic.has_value();
    if (sources != 1) {
      t.Fail("frames",
             "give exactly one of frames = FILE or transmission = T (with sigma), or "
             "a [synthetic] table for all foils");
    }
    nlohmann::json j = {
        {"material", f.m.material},
        {"thickness_um", f.m.nominal_um},
        {"tolerance_um", f.m.tolerance_um},
        {"kv", std::isfinite(f.m.kv_setting) ? nlohmann::json(f.m.kv_setting) : nlohmann::json()}};
    if (!f.frames.empty()) {
      if (!std::filesystem::exists(f.frames)) t.Fail("frames", "file '" + f.frames + "' not found");
      j["frames_sha256"] = Sha256File(f.frames);
    } else if (!c.synthetic) {
      j["transmission"] = f.m.transmission;
      j["sigma"] = f.m.sigma;
    }
    foils.push_back(j);
    c.foils.push_back(f);
  }
  if (c.foils.empty()) throw InputError(file + ": no [[foil]] table: give the reference foils");
  top.CheckNoUnknownKeys();
  nlohmann::json params = nlohmann::json::array();
  for (auto p : c.parameters) params.push_back(xray::ToString(p));
  c.json = {{"beam_sha256", c.beam_file.empty() ? "default" : Sha256File(c.beam_file)},
            {"parameters", params},
            {"foils", foils}};
  if (c.synthetic) {
    nlohmann::json h;
    for (const auto& [p, v] : c.synthetic->hidden) h[xray::ToString(p)] = v;
    c.json["synthetic"] = {{"hidden", h},
                           {"photons", c.synthetic->synth.photons},
                           {"frames", c.synthetic->synth.frames},
                           {"seed", c.synthetic->synth.seed},
                           {"size_px", c.synthetic->size_px}};
  }
  return c;
}

// The mean transmission over the valid pixels of a foil's frames, with its σ.
std::pair<double, double> FoilTransmission(const std::filesystem::path& frames) {
  xray::IngestOptions in;
  in.bare = {frames, "bare", std::nullopt};
  in.layer = {frames, "layer", std::nullopt};
  in.dark_before = {frames, "dark_before", std::nullopt};
  in.dark_after = xray::FrameSpec{frames, "dark_after", std::nullopt};
  const xray::CountImages c = xray::Ingest(in);
  std::vector<double> t;
  for (std::size_t i = 0; i < c.bare.size(); ++i) {
    const double b = c.bare[i] / c.n_bare, l = c.layer[i] / c.n_layer;
    if (std::isfinite(b) && std::isfinite(l) && b > c.dead_threshold_adc && b > 0)
      t.push_back(l / b);
  }
  if (t.size() < 4) {
    throw InputError(frames.string() + ": fewer than 4 valid pixels in the foil image");
  }
  // Robust: drop values more than 5 MAD-σ from the median (hot pixels), then mean and σ/√N.
  std::vector<double> s = t;
  std::nth_element(s.begin(), s.begin() + static_cast<long>(s.size() / 2), s.end());
  const double med = s[s.size() / 2];
  std::vector<double> dev;
  for (double v : t) dev.push_back(std::abs(v - med));
  std::nth_element(dev.begin(), dev.begin() + static_cast<long>(dev.size() / 2), dev.end());
  const double mad = 1.4826 * dev[dev.size() / 2];
  double sum = 0, sum2 = 0;
  int n = 0;
  for (double v : t) {
    if (mad > 0 && std::abs(v - med) > 5 * mad) continue;
    sum += v;
    sum2 += v * v;
    ++n;
  }
  if (n < 2)
    throw InputError(frames.string() + ": fewer than 2 foil pixels agree with their median");
  const double mean = sum / n;
  const double var = std::max(0.0, (sum2 - n * mean * mean) / (n - 1));
  // A floor for noise-free images: T is never known better than 1e-6.
  return {mean, std::max(std::sqrt(var / n), 1e-6)};
}

struct BeamArgs {
  CommonOptions common;
  std::string config;
  std::vector<std::string> sets;
  std::optional<db::RunId> parent;           // a stage of `run`
  std::filesystem::path* written = nullptr;  // receives the fitted beam file's path
  db::RunId* run = nullptr;                  // and the run's id
};

void CalibrateBeam(const BeamArgs& a) {
  ApplyThreads(a.common);
  RunRecorder record(a.common.db, "calibrate-beam", ArgvJson(), std::nullopt, a.parent);
  RecordOutcome(record, [&] {
    CheckJsonTarget(a.common);
    BeamCalibSpec spec = LoadSpec(a.config, a.sets);
    record.SetConfig(spec.json);
    record.AddInput("config", a.config);
    if (!spec.beam_file.empty()) record.AddInput("beam", spec.beam_file);
    const std::string start_text = spec.beam_file.empty() ? DefaultBeamToml() : [&] {
      std::ifstream f(spec.beam_file);
      std::stringstream ss;
      ss << f.rdbuf();
      return ss.str();
    }();
    const xray::BeamOptions start =
        ParseBeam(start_text, spec.beam_file.empty() ? "default beam" : spec.beam_file);
    const std::filesystem::path dir =
        a.common.output.empty() ? RunDir(record.id()) : std::filesystem::path(a.common.output);
    std::filesystem::create_directories(dir);
    // The foils' transmissions: synthesised images, given images, or given values.
    std::vector<cal::FoilMeasurement> foils;
    for (std::size_t i = 0; i < spec.foils.size(); ++i) {
      FoilSpec& f = spec.foils[i];
      if (spec.synthetic) {
        const SyntheticBeam& s = *spec.synthetic;
        xray::BeamOptions hidden = start;
        for (const auto& [p, v] : s.hidden) xray::ParameterRef(hidden, p) = v;
        if (std::isfinite(f.m.kv_setting)) hidden.spectrum.kv += f.m.kv_setting - start.spectrum.kv;
        // The foil's true thickness within its tolerance.
        const double t_true =
            f.m.nominal_um + f.m.tolerance_um * cal::CounterNormal(s.synth.seed, 11, i);
        layer::DepthMap m;
        m.Resize(s.size_px, s.size_px, false);
        m.material = f.m.material;
        for (float& d : m.depth_um) d = static_cast<float>(t_true);
        xray::SynthOptions so = s.synth;
        so.seed = s.synth.seed * 1000 + i;
        const xray::TransmissionModel model(hidden, hidden.materials.Get(f.m.material));
        f.frames = (dir / ("foil" + std::to_string(i + 1) + ".h5")).string();
        xray::SynthesizeFrames(model, m, so, f.frames, xray::FrameFormat::kHdf5);
        record.AddOutput("foil_frames", f.frames);
      } else if (!f.frames.empty()) {
        record.AddInput("foil_frames", f.frames);
      }
      if (!f.frames.empty()) std::tie(f.m.transmission, f.m.sigma) = FoilTransmission(f.frames);
      foils.push_back(f.m);
    }
    cal::BeamFitOptions fo;
    fo.parameters = spec.parameters;
    const cal::BeamFitResult fit = cal::FitBeam(start, foils, fo);
    // The fitted path as a beam file.
    std::string header = "# Beam path fitted by `spreadlab calibrate-beam` (run " +
                         std::to_string(record.id()) + ") to " + std::to_string(fit.foils) +
                         " foils.\n";
    for (std::size_t j = 0; j < fit.names.size(); ++j) {
      char b[200];
      std::snprintf(b, sizeof b, "#   %s = %.6g ± %.3g (start %.6g)%s\n", fit.names[j].c_str(),
                    fit.value(static_cast<Eigen::Index>(j)),
                    fit.sigma(static_cast<Eigen::Index>(j)),
                    fit.start(static_cast<Eigen::Index>(j)),
                    fit.determined[j] ? "" : " — not determined by the foils");
      header += b;
    }
    for (const std::string& w : fit.warnings) header += "# warning: " + w + "\n";
    const std::filesystem::path out = dir / spec.output;
    {
      std::ofstream f(out);
      f << FittedBeamToml(start_text, "start beam", fit.beam, header);
      if (!f) throw InputError("cannot write " + out.string() + " (check the folder)");
    }
    (void)LoadBeam(out);  // the file reads back
    record.AddOutput("beam", out);
    if (a.written) *a.written = out;
    if (a.run) *a.run = record.id();
    nlohmann::json j = {{"run_id", record.id()},
                        {"beam_file", out.string()},
                        {"chi2", fit.chi2},
                        {"foils", fit.foils},
                        {"singular_values", fit.singular_values},
                        {"warnings", fit.warnings}};
    nlohmann::json corr = nlohmann::json::array();
    for (Eigen::Index r = 0; r < fit.correlation.rows(); ++r) {
      nlohmann::json row = nlohmann::json::array();
      for (Eigen::Index c = 0; c < fit.correlation.cols(); ++c)
        row.push_back(fit.correlation(r, c));
      corr.push_back(row);
    }
    j["correlation"] = corr;
    for (std::size_t k = 0; k < fit.names.size(); ++k) {
      const auto e = static_cast<Eigen::Index>(k);
      j["parameters"].push_back({{"name", fit.names[k]},
                                 {"start", fit.start(e)},
                                 {"value", fit.value(e)},
                                 {"sigma", fit.sigma(e)},
                                 {"determined", static_cast<bool>(fit.determined[k])}});
    }
    for (std::size_t i = 0; i < foils.size(); ++i) {
      j["foil_fits"].push_back({{"material", foils[i].material},
                                {"nominal_um", foils[i].nominal_um},
                                {"fitted_um", fit.fitted_thickness_um[i]},
                                {"transmission", foils[i].transmission},
                                {"sigma", foils[i].sigma}});
    }
    // What the fit means for depths of the first foil's material.
    const std::string mat = foils.front().material;
    for (double d : {10.0, 25.0, 50.0, 100.0}) {
      const xray::TransmissionModel mf(fit.beam, fit.beam.materials.Get(mat));
      const double t = mf.Transmission(d);
      j["depth_sigma_um"].push_back({{"material", mat},
                                     {"depth_um", d},
                                     {"sigma_um", cal::DepthSigma(fit, spec.parameters, mat, t)}});
    }
    if (spec.synthetic) {
      // The truth is known: the depths the fitted and the start path give for it.
      xray::BeamOptions hidden = start;
      for (const auto& [p, v] : spec.synthetic->hidden) xray::ParameterRef(hidden, p) = v;
      const xray::TransmissionModel truth(hidden, hidden.materials.Get(mat));
      for (double d : {10.0, 25.0, 50.0, 100.0}) {
        const double t = truth.Transmission(d);
        j["synthetic_check"].push_back(
            {{"depth_um", d},
             {"fitted_error_um", cal::DepthFromTransmission(fit.beam, mat, t) - d},
             {"start_error_um", cal::DepthFromTransmission(start, mat, t) - d}});
      }
    }
    db::BeamCalibrationRow row;
    row.run_id = record.id();
    row.config_json = Canonical(spec.json);
    row.result_json = Canonical(j);
    row.beam_path = out.string();
    record.AddFinalWrite([row](db::Database& db, db::RunId) { db.InsertBeamCalibration(row); });
    std::string text;
    Appendf(text, "beam calibration run %lld: %d foils, χ² %.2f\n",
            static_cast<long long>(record.id()), fit.foils, fit.chi2);
    Appendf(text, "  %-20s %12s %12s %10s\n", "parameter", "start", "fitted", "sigma");
    for (std::size_t k = 0; k < fit.names.size(); ++k) {
      const auto e = static_cast<Eigen::Index>(k);
      Appendf(text, "  %-20s %12.5g %12.5g %10.3g%s\n", fit.names[k].c_str(), fit.start(e),
              fit.value(e), fit.sigma(e), fit.determined[k] ? "" : "  (not determined)");
    }
    Appendf(text, "  singular values (prior-scaled):");
    for (double s : fit.singular_values) Appendf(text, " %.3g", s);
    Appendf(text, "\n");
    for (const auto& d : j["depth_sigma_um"])
      Appendf(text, "  depth %5.0f µm %s: σ %.3f µm from the fit\n", d["depth_um"].get<double>(),
              mat.c_str(), d["sigma_um"].get<double>());
    for (const auto& d : j["synthetic_check"])
      Appendf(text,
              "  hidden path, %5.0f µm %s: depth error %+.3f µm fitted, %+.3f µm start path\n",
              d["depth_um"].get<double>(), mat.c_str(), d["fitted_error_um"].get<double>(),
              d["start_error_um"].get<double>());
    for (const std::string& w : fit.warnings) Appendf(text, "  warning: %s\n", w.c_str());
    Appendf(text, "  fitted path: %s (use it with --beam)\n", out.c_str());
    ReportAfterCommit(record, a.common, text, j);
  });
}

}  // namespace

const std::string& DefaultFoilsToml() {
  // examples/foils_ti64_synthetic.toml is this text (a test keeps them equal).
  static const std::string kText =
      R"toml(# Beam-path calibration from four Ti-6Al-4V reference foils, their images synthesised through a
# hidden path that differs from the defaults (plate 2.1 mm, 49 kV, escape fraction 0.6).
#   spreadlab calibrate-beam examples/foils_ti64_synthetic.toml
# For real foils drop [synthetic] and give each foil frames = "foilN.h5" (bare, layer and dark
# stacks) or a measured transmission = T with its sigma.

[fit]
beam = ""                      # start path (a beam file); empty: the built-in default
parameters = ["plate_thickness_um", "kv", "escape_fraction"]
output = "beam_fitted.toml"    # the fitted path, in the run's folder

[synthetic]
plate_thickness_um = 2100.0
kv = 49.0
escape_fraction = 0.6
photons = 2000                 # absorbed photons per pixel per frame behind the bare plate
frames = 52
seed = 1
size_px = 48                   # foil image size

[[foil]]
material = "ti64"
thickness_um = 10.0
tolerance_um = 0.1             # 1σ
# frames = "foil10.h5"         # its image: bare, layer and dark stacks; or
# transmission = 0.95          # its measured mean transmission,
# sigma = 1e-4                 #   with σ
# kv = 50.0                    # tube setting of this image (default: the start path's)

[[foil]]
material = "ti64"
thickness_um = 25.0
tolerance_um = 0.1

[[foil]]
material = "ti64"
thickness_um = 50.0
tolerance_um = 0.1

[[foil]]
material = "ti64"
thickness_um = 100.0
tolerance_um = 0.1
)toml";
  return kText;
}

std::pair<std::filesystem::path, db::RunId> RunBeamCalibrationStage(const std::string& foils,
                                                                    const CommonOptions& common,
                                                                    db::RunId parent) {
  BeamArgs a;
  a.common = common;
  a.common.quiet = true;
  a.common.json.clear();
  a.config = foils;
  a.parent = parent;
  std::filesystem::path out;
  db::RunId run = 0;
  a.written = &out;
  a.run = &run;
  CalibrateBeam(a);
  return {out, run};
}

nlohmann::json CalibrateBeamConfigJson(const std::string& file,
                                       const std::vector<std::string>& sets) {
  return LoadSpec(file, sets).json;
}

void RegisterCalibrateBeamCommand(CLI::App& app) {
  auto a = std::make_shared<BeamArgs>();
  CLI::App* s = app.add_subcommand("calibrate-beam",
                                   "fit the beam path's uncertain parameters to reference foils");
  AddCommonOptions(s, a->common, false);
  s->add_option("config", a->config, "foil config (TOML)")->required();
  s->add_option("--set", a->sets, "table.key=value override of the config (repeatable)");
  s->callback([a] { CalibrateBeam(*a); });
}

}  // namespace spreadlab::pipeline
