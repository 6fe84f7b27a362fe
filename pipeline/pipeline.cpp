#include "pipeline/pipeline.h"

#include <unistd.h>

#include <H5Cpp.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <iterator>
#include <map>
#include <random>
#include <set>

#include "calibration/compare.h"
#include "layer/depth_map.h"
#include "layer/error.h"
#include "layer/hdf5_util.h"
#include "layer/stats.h"
#include "pipeline/beam_config.h"
#include "pipeline/case_runner.h"
#include "pipeline/config.h"
#include "pipeline/dem_simulator.h"
#include "pipeline/format.h"
#include "pipeline/invert_stage.h"
#include "pipeline/report.h"
#include "pipeline/stage_cache.h"
#include "pipeline/stats_stage.h"
#include "pipeline/synth_stage.h"

namespace spreadlab::pipeline {

namespace fs = std::filesystem;

namespace {

std::string Seconds(double s) {
  char b[64];
  if (s < 90)
    std::snprintf(b, sizeof b, "%.0f s", s);
  else
    std::snprintf(b, sizeof b, "%d min %02d s", static_cast<int>(s) / 60, static_cast<int>(s) % 60);
  return b;
}

// One live line per running stage on a terminal (stage, fraction, ETA), plain lines otherwise.
// A stage's steps are its DEM cases: the lines the case runner logs ("case i/n …").
class Progress {
 public:
  explicit Progress(bool quiet) : quiet_(quiet), tty_(::isatty(STDERR_FILENO) != 0) {}
  void Begin(const std::string& stage, int steps) {
    stage_ = stage;
    steps_ = steps;
    done_ = 0;
    t0_ = std::chrono::steady_clock::now();
    if (quiet_) return;
    if (tty_)
      Live("started");
    else
      std::fprintf(stderr, "[%s] started%s\n", stage.c_str(),
                   steps > 0 ? (" (" + std::to_string(steps) + " DEM runs)").c_str() : "");
  }
  void Line(const std::string& line) {
    ThrowIfInterrupted();
    if (line.rfind("case ", 0) == 0 && line.find("done") != std::string::npos) ++done_;
    if (quiet_) return;
    if (tty_)
      Live(line);
    else
      std::fprintf(stderr, "[%s] %s%s\n", stage_.c_str(), Fraction().c_str(), line.c_str());
  }
  void End(bool cached) {
    if (quiet_) return;
    const std::string what = cached ? "from the cache" : "ran in " + Seconds(Elapsed());
    if (tty_)
      std::fprintf(stderr, "\r\033[K[%s] %s\n", stage_.c_str(), what.c_str());
    else
      std::fprintf(stderr, "[%s] %s\n", stage_.c_str(), what.c_str());
  }

 private:
  double Elapsed() const {
    return std::chrono::duration<double>(std::chrono::steady_clock::now() - t0_).count();
  }
  std::string Fraction() const {
    if (steps_ <= 0 || done_ <= 0) return "";
    const int d = std::min(done_, steps_);
    const double f = static_cast<double>(d) / steps_;
    const double eta = Elapsed() / d * (steps_ - d);
    char b[96];
    std::snprintf(b, sizeof b, "%d/%d (%.0f %%, ETA %s) ", d, steps_, 100 * f,
                  Seconds(eta).c_str());
    return b;
  }
  void Live(const std::string& line) {
    std::string l = line.size() > 70 ? line.substr(0, 67) + "..." : line;
    std::fprintf(stderr, "\r\033[K[%s] %s%s", stage_.c_str(), Fraction().c_str(), l.c_str());
    std::fflush(stderr);
  }
  bool quiet_, tty_;
  std::string stage_;
  int steps_ = 0, done_ = 0;
  std::chrono::steady_clock::time_point t0_;
};

// Stages through the cache: a stage whose key is found is not run; otherwise `compute` writes
// its files into the entry's folder (a folder of the run's own with `fresh`, bypassing the
// cache) and returns the child run that computed them and (role, file name) pairs.
class Stages {
 public:
  using Written =
      std::pair<std::optional<db::RunId>, std::vector<std::pair<std::string, std::string>>>;
  Stages(RunRecorder& record, const PipelineRunOptions& o, const fs::path& dir, Progress& progress)
      : record_(record), options_(o), dir_(dir), cache_(o.common.db), progress_(progress) {}

  std::vector<StageFile> Run(const std::string& name, const nlohmann::json& config, int steps,
                             const std::function<Written(const fs::path&)>& compute) {
    ThrowIfInterrupted();
    const std::string key = StageCache::Key(name, config);
    progress_.Begin(name, steps);
    if (!options_.fresh) {
      if (std::optional<std::vector<StageFile>> files = cache_.Find(record_.database(), key)) {
        const std::optional<db::StageEntryRow> e = record_.database().GetStageEntry(key);
        list_.push_back({name, key, true, e ? e->created_run_id : std::nullopt, *files});
        progress_.End(true);
        return *files;
      }
    }
    std::optional<db::RunId> run;
    std::vector<StageFile> files;
    if (options_.fresh) {
      std::string folder = name;
      std::replace(folder.begin(), folder.end(), ':', '-');
      const fs::path edir = dir_ / "stages" / folder;
      fs::remove_all(edir);
      fs::create_directories(edir);
      const Written w = compute(edir);
      run = w.first;
      for (const auto& [role, file] : w.second)
        files.push_back(DescribeStageFile(role, edir / file));
    } else {
      const Written w = compute(cache_.Prepare(key));
      run = w.first;
      files = cache_.Store(record_.database(), key, name, w.first, w.second);
    }
    list_.push_back({name, key, false, run, files});
    progress_.End(false);
    return files;
  }
  struct Entry {
    std::string name, key;
    bool cached;
    std::optional<db::RunId> run;  // the run that computed the files
    std::vector<StageFile> files;
  };
  const std::vector<Entry>& list() const { return list_; }
  std::function<void(const std::string&)> Log() {
    return [this](const std::string& l) { progress_.Line(l); };
  }

 private:
  RunRecorder& record_;
  const PipelineRunOptions& options_;
  fs::path dir_;
  StageCache cache_;
  Progress& progress_;
  std::vector<Entry> list_;
};

// The options a stage's own runs get: a rerun (fresh) reuses no DEM run but its own and keeps
// its beds in its folder.
CommonOptions StageOptions(const PipelineRunOptions& o, const RunRecorder& record,
                           const fs::path& dir) {
  CommonOptions c = o.common;
  c.fresh = o.fresh;
  if (o.fresh) {
    c.bed_dir = (dir / "beds").string();
    c.fresh_after = record.id();
  }
  return c;
}

// Spread cases as children of a stage's run `child`, each in its own folder.
std::vector<CaseResult> RunCases(const CommonOptions& stage_common, RunRecorder& child,
                                 const std::vector<CaseSpec>& cases,
                                 const std::function<void(const std::string&)>& log) {
  const Mpi mpi;
  CommonOptions c = stage_common;
  c.output.clear();
  CaseRunner runner(mpi, c, &child);
  return runner.Run(cases, log);
}

// Mean and standard error of the mean of `v` (se NaN for fewer than two values).
std::pair<double, double> MeanSe(const std::vector<double>& v) {
  double m = 0;
  for (double x : v) m += x;
  m /= static_cast<double>(v.size());
  if (v.size() < 2) return {m, std::numeric_limits<double>::quiet_NaN()};
  double s = 0;
  for (double x : v) s += (x - m) * (x - m);
  return {m, std::sqrt(s / static_cast<double>(v.size() - 1) / static_cast<double>(v.size()))};
}

nlohmann::json Finite(double x) { return std::isfinite(x) ? nlohmann::json(x) : nlohmann::json(); }

// The comparison of one statistic: measured and simulated means with their standard errors,
// the difference (simulated − measured), its σ and z.
nlohmann::json Compare(const std::vector<double>& measured, const std::vector<double>& simulated) {
  const auto [mm, ms] = MeanSe(measured);
  const auto [sm, ss] = MeanSe(simulated);
  const double sigma = std::sqrt(ms * ms + ss * ss);
  return {{"measured", mm},
          {"measured_se", Finite(ms)},
          {"simulated", sm},
          {"simulated_se", Finite(ss)},
          {"difference", sm - mm},
          {"sigma", Finite(sigma)},
          {"z", Finite((sm - mm) / sigma)}};
}

// The simulated map as the detector would see it: Gaussian noise of the measured maps' mean
// pixel variance added to every valid pixel (seeded by the case's seed).
layer::DepthMap WithNoise(layer::DepthMap map, double noise_variance_um2, std::uint64_t seed) {
  if (!(noise_variance_um2 > 0)) return map;
  std::mt19937_64 rng(seed * 0x9E3779B97F4A7C15ull + 17);
  std::normal_distribution<double> n(0.0, std::sqrt(noise_variance_um2));
  for (std::size_t i = 0; i < map.depth_um.size(); ++i) {
    if (!map.mask[i]) continue;
    map.depth_um[i] = static_cast<float>(map.depth_um[i] + n(rng));
    if (!map.sigma_um.empty()) map.sigma_um[i] = static_cast<float>(std::sqrt(noise_variance_um2));
  }
  return map;
}

// The validation of one condition: simulated layers at γ̂ against the measured ones — mean and
// variance (the measured variance less its inversion noise, as in the calibration), the CDF
// on the statistics' grid (the measured ±3σ band, the simulated curve with the measured noise
// added) and the PSD band variances in the spreading and transverse sectors.
nlohmann::json ValidateCondition(const std::vector<layer::DepthMap>& measured,
                                 const std::vector<layer::DepthMap>& simulated,
                                 const std::vector<std::uint64_t>& seeds, bool noise,
                                 double psf_sigma_um) {
  std::vector<double> mm, mv, sm, sv;
  double noise_var = 0;
  std::vector<layer::LayerStats> ms, ss;
  for (const layer::DepthMap& m : measured) {
    const calibration::MeasuredLayer l = calibration::MeasureLayer(m);
    mm.push_back(l.mean_um);
    mv.push_back(l.variance_um2 - l.noise_variance_um2);
    noise_var += l.noise_variance_um2 / static_cast<double>(measured.size());
    ms.push_back(layer::ComputeLayerStats(m));
  }
  std::vector<layer::DepthMap> noisy;
  for (std::size_t k = 0; k < simulated.size(); ++k) {
    const SimulatedLayerStatistics st =
        NamedStatistics(calibration::SimulatedStatistics(simulated[k], psf_sigma_um));
    sm.push_back(st.mean_um);
    sv.push_back(st.variance_um2);
    // As the detector sees it (the PSF, the noise), on the measured maps' CDF grid.
    layer::DepthMap seen =
        psf_sigma_um > 0 ? calibration::BlurDepthMap(simulated[k], psf_sigma_um) : simulated[k];
    seen.nominal_um = measured.front().nominal_um;
    noisy.push_back(noise ? WithNoise(std::move(seen), noise_var, seeds[k]) : seen);
    ss.push_back(layer::ComputeLayerStats(noisy.back()));
  }
  nlohmann::json j = {{"mean_um", Compare(mm, sm)},
                      {"variance_um2", Compare(mv, sv)},
                      {"noise_variance_um2", noise_var},
                      {"noise_added", noise}};
  // CDF: per grid point.
  std::vector<const layer::DepthMap*> mp;
  for (const auto& m : measured) mp.push_back(&m);
  const layer::SetStats mset = layer::ComputeSetStats(mp, ms);
  const std::size_t ng = ms[0].cdf.depth_um.size();
  nlohmann::json cdf = {{"depth_um", ms[0].cdf.depth_um},
                        {"measured_p", mset.mean_cdf.p},
                        {"measured_lo", mset.cdf_lo},
                        {"measured_hi", mset.cdf_hi}};
  std::vector<double> sp(ng, 0.0), diff(ng, 0.0);
  double max_abs = 0, max_z = 0;
  for (std::size_t g = 0; g < ng; ++g) {
    std::vector<double> a, b;
    for (const auto& s : ms) a.push_back(s.cdf.p[g]);
    for (const auto& s : ss) b.push_back(s.cdf.p[g]);
    const auto [am, ase] = MeanSe(a);
    const auto [bm, bse] = MeanSe(b);
    sp[g] = bm;
    diff[g] = bm - am;
    max_abs = std::max(max_abs, std::abs(diff[g]));
    const double sg = std::sqrt(ase * ase + bse * bse);
    if (sg > 0) max_z = std::max(max_z, std::abs(diff[g]) / sg);
  }
  cdf["simulated_p"] = sp;
  cdf["difference"] = diff;
  cdf["max_abs_difference"] = max_abs;
  cdf["max_abs_z"] = max_z;
  j["cdf"] = cdf;
  // PSD: band variances, where the grids agree.
  const layer::Psd& p0 = ms[0].psd;
  bool same = true;
  for (const auto& s : ss)
    same = same && s.psd.k_lo_per_mm.size() == p0.k_lo_per_mm.size() &&
           std::abs(s.psd.dk_per_mm - p0.dk_per_mm) <= 1e-9 * p0.dk_per_mm;
  nlohmann::json psd = {
      {"k_lo_per_mm", p0.k_lo_per_mm}, {"k_hi_per_mm", p0.k_hi_per_mm}, {"comparable", same}};
  if (same) {
    for (const char* sector : {"spreading", "transverse"}) {
      const bool spreading = std::string(sector) == "spreading";
      nlohmann::json sj = {{"measured", nlohmann::json::array()},
                           {"measured_se", nlohmann::json::array()},
                           {"simulated", nlohmann::json::array()},
                           {"simulated_se", nlohmann::json::array()}};
      double chi2 = 0;
      int nb = 0;
      for (std::size_t b = 0; b < p0.k_lo_per_mm.size(); ++b) {
        std::vector<double> a, c;
        for (const auto& s : ms) a.push_back(spreading ? s.psd.spreading[b] : s.psd.transverse[b]);
        for (const auto& s : ss) c.push_back(spreading ? s.psd.spreading[b] : s.psd.transverse[b]);
        const auto [am, ase] = MeanSe(a);
        const auto [cm, cse] = MeanSe(c);
        sj["measured"].push_back(am);
        sj["measured_se"].push_back(Finite(ase));
        sj["simulated"].push_back(cm);
        sj["simulated_se"].push_back(Finite(cse));
        const double v = ase * ase + cse * cse;
        if (v > 0) {
          chi2 += (cm - am) * (cm - am) / v;
          ++nb;
        }
      }
      sj["chi2"] = chi2;
      sj["bands"] = nb;
      psd[sector] = sj;
    }
  }
  j["psd"] = psd;
  return j;
}

nlohmann::json ReadJson(const fs::path& p) { return nlohmann::json::parse(ReadTextFile(p)); }

}  // namespace

PipelineSpec LoadPipeline(const std::string& file, const std::vector<std::string>& sets) {
  toml::table root = ParseTomlFile(file);
  for (const std::string& s : sets) ApplyTomlOverride(root, s);
  TomlTable top(root, file, "");
  top.Allow("calibration");
  top.Allow("condition");
  PipelineSpec spec;
  spec.file = file;
  spec.sets = sets;
  std::set<std::string> names;
  nlohmann::json layers = nlohmann::json::array();
  for (TomlTable& t : top.ArrayOfTables("layer")) {
    LayerInput l;
    l.name = t.GetString("name", "layer" + std::to_string(spec.layers.size() + 1));
    if (l.name.empty() || l.name.find_first_of(":/ ") != std::string::npos)
      t.Fail("name", "must be a non-empty name without ':', '/' or spaces");
    if (!names.insert(l.name).second) t.Fail("name", "'" + l.name + "' names two layers");
    std::string key;
    for (const char* k : {"frames", "transmission", "depth_map"}) {
      if (!t.Has(k)) continue;
      if (!key.empty())
        t.Fail(k, "give one of frames, transmission or depth_map, not both " + key + " and " + k);
      key = k;
    }
    if (key.empty())
      t.Fail("frames",
             "give one of frames = \"F.h5\" (a frame file with every role), transmission = "
             "\"T.h5\" (a transmission map) or depth_map = \"D.h5\"");
    const std::string path = RelativeTo(file, t.GetString(key, ""));
    if (!fs::is_regular_file(path))
      t.Fail(key, "file '" + path + "' not found (paths are relative to the pipeline file)");
    (key == "frames"         ? l.frames
     : key == "transmission" ? l.transmission
                             : l.depth_map) = fs::absolute(path).lexically_normal().string();
    // What the file says of itself: a key that contradicts it is refused, a key left out
    // takes the file's value (as `invert --frames` and `stats` do).
    std::optional<std::string> file_material;
    std::optional<double> file_pixel, file_nominal;
    try {
      if (!l.depth_map.empty()) {
        const layer::DepthMap m = layer::ReadDepthMap(l.depth_map);
        if (!m.material.empty()) file_material = m.material;
        file_pixel = m.pixel_um;
        file_nominal = m.nominal_um;
        if (l.tool.empty()) l.tool = m.tool;
        l.speed_mm_s = m.speed_mm_s;
      } else if (!l.frames.empty()) {
        H5::H5File f = h5::OpenForRead(l.frames);
        for (const char* d : {"bare", "layer", "dark_before"})
          if (!f.nameExists(d))
            t.Fail(key, "'" + l.frames + "' has no dataset '" + d +
                            "' (a frame file holds bare, layer, dark_before and optionally "
                            "dark_after and flat)");
        l.has_dark_after = f.nameExists("dark_after");
        l.has_flat = f.nameExists("flat");
        H5::Group root = f.openGroup("/");
        file_material = h5::ReadStringAttribute(root, "material");
        if (file_material && file_material->empty()) file_material.reset();
        file_pixel = h5::ReadDoubleAttribute(root, "pixel_um");
      }
    } catch (const InputError& e) {
      t.Fail(key, e.what());
    } catch (const H5::Exception& e) {
      t.Fail(key, "'" + path + "' is not a readable HDF5 file (" + e.getDetailMsg() + ")");
    }
    auto reconcile = [&](const char* k, double& v, std::optional<double> from_file) {
      if (t.Has(k)) {
        v = t.GetDouble(k, v);
        if (from_file && std::abs(v - *from_file) > 1e-9 * std::abs(*from_file))
          t.Fail(k, "contradicts the file's " + std::string(k) + " " + Num(*from_file) +
                        " (drop the key, or fix the file)");
      } else if (from_file) {
        v = *from_file;
      }
    };
    if (t.Has("material")) {
      l.material = t.GetString("material", l.material);
      if (file_material && *file_material != l.material)
        t.Fail("material", "contradicts the file's material '" + *file_material +
                               "' (drop the key, or fix the file)");
    } else if (file_material) {
      l.material = *file_material;
    }
    try {
      xray::BeamOptions::Default().materials.Get(l.material);
    } catch (const InputError& e) {
      t.Fail(t.Has("material") ? "material" : key, e.what());
    }
    reconcile("pixel_um", l.pixel_um, file_pixel);
    if (!(l.pixel_um > 0 && l.pixel_um < 1e5)) t.Fail("pixel_um", "must be in (0, 1e5) µm");
    reconcile("nominal_um", l.nominal_um, file_nominal);
    if (!(l.nominal_um > 0 && l.nominal_um < 1e5)) t.Fail("nominal_um", "must be in (0, 1e5) µm");
    l.tool = t.GetString("tool", l.tool);
    l.speed_mm_s = t.GetDouble("speed_mm_s", l.speed_mm_s);
    (void)t.Has("tool");
    l.max_masked_fraction = t.GetDouble("max_masked_fraction", l.max_masked_fraction);
    if (!(l.max_masked_fraction >= 0 && l.max_masked_fraction <= 1))
      t.Fail("max_masked_fraction", "must be in [0, 1]");
    t.CheckNoUnknownKeys();
    nlohmann::json lj = {{"name", l.name},
                         {"material", l.material},
                         {"pixel_um", l.pixel_um},
                         {"nominal_um", l.nominal_um},
                         {"tool", l.tool},
                         {"speed_mm_s", Finite(l.speed_mm_s)},
                         {"max_masked_fraction", l.max_masked_fraction}};
    lj[key] = {{"path", fs::absolute(path).lexically_normal().string()}};
    layers.push_back(lj);
    spec.layers.push_back(std::move(l));
  }
  if (spec.layers.size() < 2)
    throw InputError(file + ": " + std::to_string(spec.layers.size()) +
                     " [[layer]] table(s): give at least 2 measured layers (the calibration's "
                     "target needs their spread)");
  nlohmann::json beam_json = nullptr;
  if (auto b = top.Table("beam")) {
    const std::string f = b->GetString("file", "");
    const std::string foils = b->GetString("foils", "");
    if (f.empty() == foils.empty())
      b->Fail("file",
              "give one of file = \"beam.toml\" (a beam file; spreadlab config defaults beam) or "
              "foils = \"foils.toml\" (a foil config: the beam is calibrated first)");
    const std::string key = f.empty() ? "foils" : "file";
    std::string path = RelativeTo(file, f.empty() ? foils : f);
    if (!fs::is_regular_file(path)) b->Fail(key, "file '" + path + "' not found");
    path = fs::absolute(path).lexically_normal().string();
    b->CheckNoUnknownKeys();
    if (f.empty()) {
      spec.foils_file = path;
      // Its own errors, with its file and line, before anything runs.
      beam_json = {{"foils", {{"path", path}}}, {"config", CalibrateBeamConfigJson(path, {})}};
    } else {
      spec.beam_file = path;
      LoadBeam(fs::path(spec.beam_file));
      beam_json = {{"path", spec.beam_file}};
    }
  }
  std::optional<TomlTable> validation = top.Table("validation");
  if (validation) {
    std::vector<std::int64_t> seeds(spec.validation_seeds.begin(), spec.validation_seeds.end());
    seeds = validation->GetIntArray("seeds", seeds);
    if (seeds.empty()) validation->Fail("seeds", "must hold at least one seed");
    spec.validation_seeds.clear();
    for (std::int64_t s : seeds) {
      if (s < 0) validation->Fail("seeds", "must be ≥ 0");
      if (std::count(seeds.begin(), seeds.end(), s) > 1)
        validation->Fail("seeds", "must not repeat a seed (" + std::to_string(s) + ")");
      spec.validation_seeds.push_back(static_cast<std::uint64_t>(s));
    }
    spec.validation_noise = validation->GetBool("noise", spec.validation_noise);
    validation->CheckNoUnknownKeys();
  }
  top.CheckNoUnknownKeys();
  spec.calibration = LoadPipelineCalibration(file, sets, {"layer", "beam", "validation"});
  for (std::uint64_t s : spec.validation_seeds)
    for (std::uint64_t c : spec.calibration.seeds)
      if (s == c) {
        const std::string why =
            "must differ from calibration.seeds (the validation simulates fresh beds)";
        if (validation) validation->Fail("seeds", why);
        throw InputError(file + ": the default validation seeds [201, 202] " + why +
                         "; give [validation] seeds = [...]");
      }
  for (PipelineCondition& c : spec.calibration.conditions) {
    if (c.layers.empty())
      for (const LayerInput& l : spec.layers) c.layers.push_back(l.name);
    double px = 0;
    for (const std::string& n : c.layers) {
      auto it = std::find_if(spec.layers.begin(), spec.layers.end(),
                             [&](const LayerInput& l) { return l.name == n; });
      if (it == spec.layers.end())
        throw InputError(file + ": [[condition]] '" + c.name + "': layers names '" + n +
                         "', which is no [[layer]] name");
      if (px == 0) px = it->pixel_um;
      if (std::abs(it->pixel_um - px) > 1e-9 * px)
        throw InputError(file + ": [[condition]] '" + c.name +
                         "': its layers differ in pixel_um; give layers of one pixel size");
    }
    if (c.layers.size() < 2)
      throw InputError(file + ": [[condition]] '" + c.name +
                       "': give it at least 2 layers (layers = [...])");
  }
  spec.json = {
      {"layers", layers},
      {"beam", beam_json},
      {"calibration", spec.calibration.json},
      {"validation", {{"seeds", spec.validation_seeds}, {"noise", spec.validation_noise}}}};
  return spec;
}

namespace {

PipelineOutcome RunPipelineWith(const PipelineSpec& spec, const PipelineRunOptions& options,
                                RunRecorder& record, const fs::path& dir, Stages& stages) {
  record.AddInput("pipeline", spec.file);
  // 0. With foils: the beam path calibrated first; its fitted file is what the inversions use.
  std::string beam_file = spec.beam_file;
  const bool inverts = std::any_of(spec.layers.begin(), spec.layers.end(),
                                   [](const LayerInput& l) { return l.depth_map.empty(); });
  if (!spec.foils_file.empty() && inverts) {  // depth maps alone need no beam
    record.AddInput("foils", spec.foils_file);
    const std::vector<StageFile> beam_files =
        stages.Run("beam", spec.json["beam"], 0, [&](const fs::path& edir) {
          CommonOptions c = options.common;
          c.output = edir.string();
          const auto [out, run] = RunBeamCalibrationStage(spec.foils_file, c, record.id());
          return Stages::Written{run, {{"beam", out.filename().string()}}};
        });
    beam_file = FileOf(beam_files, "beam").string();
  }
  const xray::BeamOptions beam =
      beam_file.empty() ? xray::BeamOptions::Default() : LoadBeam(fs::path(beam_file));
  const CommonOptions stage_common = StageOptions(options, record, dir);
  if (!spec.beam_file.empty()) record.AddInput("beam", spec.beam_file);
  for (const PipelineCondition& c : spec.calibration.conditions) record.AddInput("scene", c.scene);
  std::map<std::string, fs::path> depth;  // the measured depth map of each layer
  std::map<std::string, const LayerInput*> by_name;
  // 1. Each layer given as frames: the inversion.
  for (const LayerInput& l : spec.layers) {
    by_name[l.name] = &l;
    if (!l.depth_map.empty()) {
      record.AddInput("depth_map:" + l.name, l.depth_map);
      depth[l.name] = l.depth_map;
      continue;
    }
    InvertStageOptions inv;
    if (!l.transmission.empty()) {
      record.AddInput("transmission:" + l.name, l.transmission);
      inv.transmission = l.transmission;
    } else {
      record.AddInput("frames:" + l.name, l.frames);
    }
    UseFrameFile(l.frames, {.dark_after = l.has_dark_after, .flat = l.has_flat}, inv.ingest);
    inv.material = l.material;
    inv.pixel_um = l.pixel_um;
    inv.nominal_um = l.nominal_um;
    inv.tool = l.tool;
    inv.speed_mm_s = l.speed_mm_s;
    inv.max_masked_fraction = l.max_masked_fraction;
    const nlohmann::json config = {
        {"invert", InvertConfigJson(inv, beam)},
        {"input", {{"path", l.transmission.empty() ? l.frames : l.transmission}}}};
    const std::vector<StageFile> files =
        stages.Run("invert:" + l.name, config, 0, [&](const fs::path& edir) {
          inv.output = edir / "depth.h5";
          RunRecorder child(options.common.db, "invert", ArgvJson(), std::nullopt, record.id());
          child.SetConfig(config);
          RecordOutcome(child, [&] {
            try {
              RunInvertStage(inv, beam, child);
            } catch (const InputError& e) {
              std::string m = e.what();
              const std::string flag = "raise --max-masked-fraction";
              if (const auto at = m.find(flag); at != std::string::npos)
                m.replace(at, flag.size(), "raise max_masked_fraction of this [[layer]]");
              throw InputError(spec.file + ": [[layer]] '" + l.name + "': " + m);
            }
          });
          return Stages::Written{child.id(), {{"depth_map", "depth.h5"}}};
        });
    depth[l.name] = FileOf(files, "depth_map");
  }
  // 2. The statistics of the measured layers and of their set.
  nlohmann::json stats_config = {{"layers", nlohmann::json::array()},
                                 {"options", StatsOptionsJson({})}};
  for (const LayerInput& l : spec.layers)
    stats_config["layers"].push_back({{"name", l.name}, {"path", depth[l.name].string()}});
  const std::vector<StageFile> stats_files =
      stages.Run("stats", stats_config, 0, [&](const fs::path& edir) {
        RunRecorder child(options.common.db, "stats", ArgvJson(), std::nullopt, record.id());
        child.SetConfig(stats_config);
        RecordOutcome(child, [&] {
          auto ids = std::make_shared<std::vector<db::LayerId>>();
          std::vector<layer::DepthMap> maps;
          std::vector<layer::LayerStats> st;
          nlohmann::json out = {{"layers", nlohmann::json::array()}};
          for (const LayerInput& l : spec.layers) {
            RecordedLayer r;
            r.path = depth[l.name];
            r.map = layer::ReadDepthMap(r.path.string());
            r.stats = layer::ComputeLayerStats(r.map);
            child.AddInput("depth_map", r.path);
            QueueLayerRecord(child, r.path, r.map, r.stats, ids);
            nlohmann::json lj = LayerStatsJson(r);
            lj["file"] = l.name;  // not the path: the same bytes wherever the map is
            out["layers"].push_back(lj);
            maps.push_back(std::move(r.map));
            st.push_back(r.stats);
          }
          std::vector<const layer::DepthMap*> mp;
          for (const auto& m : maps) mp.push_back(&m);
          try {  // a set needs one grid and one nominal thickness (as in `stats`)
            const layer::SetStats set = layer::ComputeSetStats(mp, st);
            QueueSetRecord(child, set, ids);
            out["set"] = SetStatsJson(set);
          } catch (const InputError& e) {
            out["set"] = nullptr;
            out["set_note"] = std::string("no set statistics: ") + e.what();
          }
          WriteTextFile(edir / "stats.json", out.dump(2) + "\n");
          child.AddOutput("stats", edir / "stats.json");
        });
        return Stages::Written{child.id(), {{"stats", "stats.json"}}};
      });
  // 3. The sweep: the calibration's initial design (scene, range, seeds, pixel size).
  std::map<std::string, double> pixel;
  std::map<std::string, std::vector<std::string>> measured;
  for (const PipelineCondition& c : spec.calibration.conditions) {
    pixel[c.name] = by_name.at(c.layers.front())->pixel_um;
    for (const std::string& n : c.layers) measured[c.name].push_back(depth[n].string());
  }
  // Keyed on what the sweep's runs and its file depend on: the design's points, each
  // condition's scene and overrides, the pixel size and the PSF — not on the measured layers
  // nor on the loop's later options.
  nlohmann::json conditions = nlohmann::json::array();
  for (const nlohmann::json& c : spec.calibration.json["conditions"])
    conditions.push_back(
        {{"name", c["name"]}, {"scene_sha256", c["scene_sha256"]}, {"set", c["set"]}});
  const double psf = spec.calibration.json["calibration"]["psf_sigma_um"].get<double>();
  CalibrateStageCall call;
  call.config = spec.file;
  call.sets = spec.sets;
  call.allowed = {"layer", "beam", "validation"};
  call.common = stage_common;
  call.parent = record.id();
  call.fresh = options.fresh;
  call.log = stages.Log();
  const nlohmann::json sweep_config = {{"design", spec.calibration.design},
                                       {"conditions", conditions},
                                       {"pixel_um", pixel},
                                       {"psf_sigma_um", psf}};
  const std::vector<StageFile> sweep_files =
      stages.Run("sweep", sweep_config, spec.calibration.design_runs, [&](const fs::path& edir) {
        CalibrateStageCall c = call;
        c.common.output = edir.string();
        c.design_only = true;
        c.pixel_um = pixel;
        const nlohmann::json r = RunCalibrateStage(c);
        return Stages::Written{r["run_id"].get<db::RunId>(), {{"sweep", "sweep.json"}}};
      });
  // 4. The calibration: the sweep's runs are found done; the loop adds what the layers need.
  nlohmann::json calib_config = {{"calibration", spec.calibration.json},
                                 {"sweep", {{"path", FileOf(sweep_files, "sweep").string()}}},
                                 {"measured", nlohmann::json::object()}};
  for (const auto& [c, paths] : measured)
    for (const std::string& p : paths) calib_config["measured"][c].push_back({{"path", p}});
  const std::vector<StageFile> calib_files = stages.Run(
      "calibrate", calib_config,
      std::max(0, spec.calibration.budget_runs - spec.calibration.design_runs),
      [&](const fs::path& edir) {
        CalibrateStageCall c = call;
        c.common.output = edir.string();
        c.measured = measured;
        const nlohmann::json r = RunCalibrateStage(c);
        return Stages::Written{r["run_id"].get<db::RunId>(), {{"calibration", "calibration.json"}}};
      });
  const nlohmann::json calib = ReadJson(FileOf(calib_files, "calibration"));
  PipelineOutcome out;
  out.dir = dir;
  out.gamma_hat_mj_m2 = calib["gamma_hat_mj_m2"].get<double>();
  for (const nlohmann::json& i : calib["intervals"]) {
    if (std::abs(i["level"].get<double>() - 0.95) < 1e-6) {
      out.lo95_mj_m2 = i["lo_mj_m2"].get<double>();
      out.hi95_mj_m2 = i["hi_mj_m2"].get<double>();
      out.interval95 = i["text"].get<std::string>();
    }
  }
  // 5. The validation: the scene at γ̂ on fresh beds, against the measured layers.
  nlohmann::json val_config = {
      {"calibration", {{"path", FileOf(calib_files, "calibration").string()}}},
      {"conditions", spec.calibration.json["conditions"]},
      {"pixel_um", pixel},
      {"measured", calib_config["measured"]},
      {"seeds", spec.validation_seeds},
      {"noise", spec.validation_noise},
      {"psf_sigma_um", psf}};
  const int val_runs =
      static_cast<int>(spec.validation_seeds.size() * spec.calibration.conditions.size());
  std::vector<std::pair<std::string, std::string>> sim_roles;  // role, file
  for (const PipelineCondition& c : spec.calibration.conditions)
    for (std::uint64_t s : spec.validation_seeds) {
      const std::string tag = c.name + "-" + std::to_string(s);
      sim_roles.push_back({"simulated:" + tag, "simulated-" + tag + ".h5"});
      sim_roles.push_back({"spread:" + tag, "spread-" + tag + ".h5"});
    }
  const std::vector<StageFile> val_files =
      stages.Run("validate", val_config, val_runs, [&](const fs::path& edir) {
        RunRecorder child(options.common.db, "validate", ArgvJson(), std::nullopt, record.id());
        child.SetConfig(val_config);
        RecordOutcome(child, [&] {
          std::vector<CaseSpec> cases;
          for (const PipelineCondition& c : spec.calibration.conditions)
            for (std::uint64_t s : spec.validation_seeds)
              cases.push_back(EvaluationCaseSpec(c, pixel.at(c.name), out.gamma_hat_mj_m2, s));
          const std::vector<CaseResult> res = RunCases(stage_common, child, cases, stages.Log());
          nlohmann::json vj = {{"gamma_mj_m2", out.gamma_hat_mj_m2},
                               {"seeds", spec.validation_seeds},
                               {"conditions", nlohmann::json::array()}};
          std::size_t k = 0;
          for (const PipelineCondition& c : spec.calibration.conditions) {
            std::vector<layer::DepthMap> meas, sim;
            for (const std::string& p : measured.at(c.name)) meas.push_back(layer::ReadDepthMap(p));
            for (std::uint64_t s : spec.validation_seeds) {
              const CaseResult& r = res[k++];
              if (!r.ok)
                throw std::runtime_error("validation run " + std::to_string(r.run_id) + " (" +
                                         c.name + ", seed " + std::to_string(s) +
                                         ") failed: " + r.error);
              sim.push_back(r.layer->map);
              const std::string tag = c.name + "-" + std::to_string(s);
              fs::copy_file(r.layer->path, edir / ("simulated-" + tag + ".h5"),
                            fs::copy_options::overwrite_existing);
              fs::copy_file(r.layer->path.parent_path() / "spread.h5",
                            edir / ("spread-" + tag + ".h5"), fs::copy_options::overwrite_existing);
            }
            nlohmann::json cj =
                ValidateCondition(meas, sim, spec.validation_seeds, spec.validation_noise, psf);
            cj["name"] = c.name;
            vj["conditions"].push_back(cj);
          }
          WriteTextFile(edir / "validation.json", vj.dump(2) + "\n");
          child.AddOutput("validation", edir / "validation.json");
        });
        std::vector<std::pair<std::string, std::string>> roles = sim_roles;
        roles.push_back({"validation", "validation.json"});
        return Stages::Written{child.id(), roles};
      });
  out.validation = ReadJson(FileOf(val_files, "validation"));
  // 6. The report, from the stages' files.
  ReportInputs ri;
  ri.stats = FileOf(stats_files, "stats");
  ri.sweep = FileOf(sweep_files, "sweep");
  ri.calibration = FileOf(calib_files, "calibration");
  ri.validation = FileOf(val_files, "validation");
  for (const LayerInput& l : spec.layers) ri.measured.push_back({l.name, depth[l.name]});
  for (const StageFile& f : val_files) {
    if (f.role.rfind("simulated:", 0) == 0) ri.simulated.push_back({f.role.substr(10), f.path});
    if (f.role.rfind("spread:", 0) == 0) ri.spread.push_back({f.role.substr(7), f.path});
  }
  nlohmann::json report_config = {{"inputs", ri.ToJson()}, {"stages", nlohmann::json::array()}};
  for (const auto& e : stages.list()) {
    ReportStage rs;
    rs.name = e.name;
    rs.key = e.key;
    rs.run_id = e.run;
    for (const StageFile& f : e.files)
      rs.files.push_back({f.role, f.path.filename().string(), f.sha256});
    ri.stages.push_back(rs);
  }
  SortStages(ri.stages);
  for (const ReportStage& rs : ri.stages)
    report_config["stages"].push_back({{"name", rs.name}, {"key", rs.key}});
  const std::vector<StageFile> report_files =
      stages.Run("report", report_config, 0, [&](const fs::path& edir) {
        RunRecorder child(options.common.db, "report", ArgvJson(), std::nullopt, record.id());
        child.SetConfig(report_config);
        std::vector<std::pair<std::string, std::string>> files;
        RecordOutcome(child, [&] {
          files = WriteReport(ri, edir);
          for (const auto& [role, f] : files) child.AddOutput(role, edir / f);
        });
        return Stages::Written{child.id(), files};
      });
  // The run's outputs, in its folder (hard links to the stages' files where possible).
  fs::create_directories(dir / "report");
  auto place = [&](const StageFile& from, const fs::path& to, const std::string& role) {
    std::error_code ec;
    fs::remove(to, ec);
    fs::create_hard_link(from.path, to, ec);
    if (ec) fs::copy_file(from.path, to, fs::copy_options::overwrite_existing);
    record.AddOutput(role, to);
  };
  for (const LayerInput& l : spec.layers) {
    if (!l.depth_map.empty()) continue;
    StageFile f;
    f.path = depth[l.name];
    place(f, dir / ("measured-" + l.name + ".h5"), "depth_map:" + l.name);
  }
  place(stats_files.front(), dir / "stats.json", "stats");
  place(sweep_files.front(), dir / "sweep.json", "sweep");
  place(calib_files.front(), dir / "calibration.json", "calibration");
  for (const StageFile& f : val_files) place(f, dir / f.path.filename(), f.role);
  for (const StageFile& f : report_files) place(f, dir / "report" / f.path.filename(), f.role);
  out.report = dir / "report" / "report.html";
  for (const auto& e : stages.list()) out.stages.push_back({e.name, e.cached});
  const std::vector<Stages::Entry> list = stages.list();
  record.AddFinalWrite([list](db::Database& db, db::RunId run) {
    for (const auto& e : list) {
      nlohmann::json files = nlohmann::json::array();
      for (const StageFile& f : e.files)
        files.push_back(
            {{"role", f.role}, {"name", f.path.filename().string()}, {"sha256", f.sha256}});
      db.AddRunStage(run, e.name, e.key, e.cached ? "cached" : "ran", e.run, Canonical(files));
    }
  });
  return out;
}

}  // namespace

PipelineOutcome RunPipeline(const PipelineSpec& spec, const PipelineRunOptions& options,
                            RunRecorder& record, const fs::path& dir) {
  Progress progress(options.common.quiet);
  Stages stages(record, options, dir, progress);
  return RunPipelineWith(spec, options, record, dir, stages);
}

const std::string& DemoSceneQuickText();
const std::string& DemoSceneTinyText();

double DemoTruthMjM2() { return 0.11; }

const std::string& DemoSceneToml(const std::string& demo) {
  if (demo == "tiny") return DemoSceneTinyText();
  if (demo == "default") return DemoSceneQuickText();
  throw InputError("--demo '" + demo + "' is not default or tiny");
}

PipelineOutcome RunDemoPipeline(const std::string& demo, const PipelineRunOptions& options,
                                RunRecorder& record, const fs::path& dir, nlohmann::json& config) {
  const bool tiny = demo == "tiny";
  const std::string& scene_text = DemoSceneToml(demo);
  // The demo's choices, all fixed: a second run is a cache hit.
  const double truth = DemoTruthMjM2();
  const std::vector<std::uint64_t> measured_seeds = {101, 102};
  const double pixel_um = 74.8;
  xray::SynthOptions synth;
  synth.frames = tiny ? 16 : 52;
  synth.photons = 2000;
  const int budget = tiny ? 6 : 10;
  config["demo"] = demo;
  const fs::path in = dir / "inputs";
  fs::create_directories(in);
  const fs::path scene = in / "scene.toml";
  WriteTextFile(scene, scene_text);
  Progress progress(options.common.quiet);
  Stages stages(record, options, dir, progress);
  const CommonOptions stage_common = StageOptions(options, record, dir);
  const PipelineCondition cond{"blade45", scene.string(), {"output.snapshot=false"}, {}};
  // 1. The "measured" layers: the DEM at the hidden γ, on beds the calibration never uses.
  const nlohmann::json layers_config = {{"scene", {{"path", scene.string()}}},
                                        {"set", cond.sets},
                                        {"gamma_mj_m2", truth},
                                        {"seeds", measured_seeds},
                                        {"pixel_um", pixel_um}};
  const std::vector<StageFile> layer_files = stages.Run(
      "demo-layers", layers_config, static_cast<int>(measured_seeds.size()),
      [&](const fs::path& edir) {
        RunRecorder child(options.common.db, "simulate demo layers", ArgvJson(), std::nullopt,
                          record.id());
        child.SetConfig(layers_config);
        std::vector<std::pair<std::string, std::string>> files;
        RecordOutcome(child, [&] {
          std::vector<CaseSpec> cases;
          for (std::uint64_t s : measured_seeds)
            cases.push_back(EvaluationCaseSpec(cond, pixel_um, truth, s));
          const std::vector<CaseResult> res = RunCases(stage_common, child, cases, stages.Log());
          for (std::size_t k = 0; k < res.size(); ++k) {
            if (!res[k].ok) throw std::runtime_error("demo layer run failed: " + res[k].error);
            const std::string name = "layer-" + std::to_string(measured_seeds[k]) + ".h5";
            fs::copy_file(res[k].layer->path, edir / name, fs::copy_options::overwrite_existing);
            child.AddOutput("depth_map", edir / name);
            files.push_back({"layer:" + std::to_string(measured_seeds[k]), name});
          }
        });
        return Stages::Written{child.id(), files};
      });
  // 2. Their detector frames.
  const xray::BeamOptions beam = xray::BeamOptions::Default();
  std::string toml =
      "# The demo's pipeline (spreadlab run): its measured layers are the frames below.\n";
  for (std::size_t k = 0; k < measured_seeds.size(); ++k) {
    const fs::path layer_path = FileOf(layer_files, "layer:" + std::to_string(measured_seeds[k]));
    xray::SynthOptions so = synth;
    so.seed = measured_seeds[k];
    const nlohmann::json fc = {{"layer", {{"path", layer_path.string()}}},
                               {"beam", BeamToJson(beam, "ti64")},
                               {"frames", so.frames},
                               {"photons", so.photons},
                               {"seed", so.seed}};
    const std::string name = "layer" + std::to_string(k + 1);
    const std::vector<StageFile> ff =
        stages.Run("frames:" + name, fc, 0, [&](const fs::path& edir) {
          RunRecorder child(options.common.db, "xray synth", ArgvJson(),
                            static_cast<std::int64_t>(so.seed), record.id());
          child.SetConfig(fc);
          child.AddInput("depth_map", layer_path);
          RecordOutcome(child, [&] {
            RunSynthStage(layer::ReadDepthMap(layer_path.string()), beam, so, edir / "frames.h5",
                          xray::FrameFormat::kHdf5, child);
          });
          return Stages::Written{child.id(), {{"frames", "frames.h5"}}};
        });
    toml += "\n[[layer]]\nname = \"" + name + "\"\nframes = \"" +
            fs::absolute(FileOf(ff, "frames")).string() +
            "\"\nmaterial = \"ti64\"\npixel_um = " + Num(pixel_um) +
            "\nnominal_um = 100.0\ntool = \"blade45\"\nspeed_mm_s = 50.0\n";
  }
  // 3. The pipeline on them, which is not told the truth.
  toml += "\n[calibration]\nbudget = " + std::to_string(budget) +
          "\nseeds = [1]\ngamma_min_mj_m2 = 0.02\ngamma_max_mj_m2 = 1.28\n"
          "\n[[condition]]\nname = \"blade45\"\nscene = \"scene.toml\"\n"
          "set = [\"output.snapshot=false\"]\n\n[validation]\nseeds = [201, 202]\n";
  const fs::path file = in / "pipeline.toml";
  WriteTextFile(file, toml);
  const PipelineSpec spec = LoadPipeline(file.string(), {});
  PipelineOutcome out = RunPipelineWith(spec, options, record, dir, stages);
  return out;
}

}  // namespace spreadlab::pipeline
