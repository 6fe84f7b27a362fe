// `spreadlab invert`: frames → effective-depth map.

#include <cmath>
#include <cstdio>
#include <fstream>
#include <iostream>
#include <map>

#include "layer/error.h"
#include "layer/hdf5_util.h"
#include "pipeline/beam_config.h"
#include "pipeline/cli.h"
#include "pipeline/invert_stage.h"

namespace spreadlab::pipeline {

namespace {

struct InvertArgs {
  CommonOptions common;
  std::string frames;        // one HDF5 file with all roles, or a folder of <role>.tif
  std::string transmission;  // a transmission map instead of frames
  std::string bare, layer, dark, dark_after, flat;
  std::optional<double> bare_time, layer_time, dark_time, dark_after_time, flat_time;
  bool register_layer = false;
  std::string beam;
  std::string roi;
  std::string spreading_axis = "x";
  std::optional<std::string> material;  // default: the frame file's, else ti64
  std::optional<double> pixel_um;       // default: the file's, else pitch / magnification
  double magnification = 1.0;
  std::optional<double> gain, read_noise;
  InvertStageOptions stage;
};

constexpr double kDetectorPitchUm = 74.8;  // Dexela 1207-class CMOS panel

// Reads "name value" lines of a TIFF folder's times.txt (written by `xray synth --format tiff`).
std::map<std::string, double> ReadTimes(const std::filesystem::path& dir) {
  std::map<std::string, double> out;
  std::ifstream in(dir / "times.txt");
  std::string name;
  double v = 0;
  while (in >> name >> v) out[name] = v;
  return out;
}

xray::Roi ParseRoi(const std::string& text) {
  xray::Roi r;
  if (text.empty()) return r;
  char tail = 0;
  if (std::sscanf(text.c_str(), "%d,%d,%d,%d%c", &r.x, &r.y, &r.w, &r.h, &tail) != 4 || r.w <= 0 ||
      r.h <= 0 || r.x < 0 || r.y < 0) {
    throw InputError("--roi '" + text + "' must be X,Y,W,H in pixels with W, H > 0");
  }
  return r;
}

xray::FrameSpec Spec(const std::string& text, std::optional<double> time) {
  xray::FrameSpec s = xray::FrameSpec::Parse(text);
  s.time_s = time;
  return s;
}

void Invert(const InvertArgs& a) {
  ApplyThreads(a.common);
  RunRecorder record(a.common.db, "invert", ArgvJson());
  RecordOutcome(record, [&] {
    CheckJsonTarget(a.common);
    InvertStageOptions o = a.stage;
    std::optional<std::string> file_material;
    std::optional<double> file_pixel_um;
    std::error_code ec;
    if (!a.transmission.empty()) {
      if (!a.frames.empty() || !a.bare.empty() || !a.layer.empty() || !a.dark.empty() ||
          !a.dark_after.empty() || !a.flat.empty())
        throw InputError("give either --transmission or frames (--frames, --bare, …), not both");
      o.transmission = a.transmission;
    } else if (!a.frames.empty()) {
      if (!a.bare.empty() || !a.layer.empty() || !a.dark.empty() || !a.dark_after.empty()) {
        throw InputError("give either --frames or --bare/--layer/--dark/--dark-after, not both");
      }
      if (std::filesystem::is_directory(a.frames, ec)) {
        // A folder of one multi-page TIFF per role, with times.txt (as xray synth writes it).
        const std::filesystem::path dir = a.frames;
        const auto times = ReadTimes(dir);
        auto tiff = [&](const std::string& role, std::optional<double> t) {
          xray::FrameSpec s{dir / (role + ".tif"), "", t};
          if (!s.time_s && times.count(role + "_time_s")) s.time_s = times.at(role + "_time_s");
          return s;
        };
        o.ingest.bare = tiff("bare", a.bare_time);
        o.ingest.layer = tiff("layer", a.layer_time);
        o.ingest.dark_before = tiff("dark_before", a.dark_time);
        if (std::filesystem::exists(dir / "dark_after.tif")) {
          o.ingest.dark_after = tiff("dark_after", a.dark_after_time);
        }
        if (std::filesystem::exists(dir / "flat.tif") && a.flat.empty()) {
          o.ingest.flat = tiff("flat", a.flat_time);
        }
        if (times.count("gain_adc_per_photon"))
          o.ingest.gain_adc_per_photon = times.at("gain_adc_per_photon");
      } else {
        const std::string ext = std::filesystem::path(a.frames).extension().string();
        if (ext == ".tif" || ext == ".tiff") {
          throw InputError(
              "--frames '" + a.frames +
              "' is a TIFF: --frames takes one HDF5 file or a "
              "folder of <role>.tif; give single TIFF stacks with --bare/--layer/--dark "
              "and their --*-time-s and --gain-adc-per-photon");
        }
        H5::H5File f = h5::OpenForRead(a.frames);
        // A flat given by --flat replaces the file's (below).
        UseFrameFile(a.frames,
                     {.dark_after = f.nameExists("dark_after"), .flat = f.nameExists("flat")},
                     o.ingest);
        o.ingest.bare.time_s = a.bare_time;
        o.ingest.layer.time_s = a.layer_time;
        o.ingest.dark_before.time_s = a.dark_time;
        if (o.ingest.dark_after) o.ingest.dark_after->time_s = a.dark_after_time;
        if (o.ingest.flat) o.ingest.flat->time_s = a.flat_time;
        H5::Group root = f.openGroup("/");
        file_material = h5::ReadStringAttribute(root, "material");
        file_pixel_um = h5::ReadDoubleAttribute(root, "pixel_um");
      }
    } else {
      if (a.bare.empty() || a.layer.empty() || a.dark.empty()) {
        throw InputError("invert needs --frames FILE, or all of --bare, --layer and --dark");
      }
      o.ingest.bare = Spec(a.bare, a.bare_time);
      o.ingest.layer = Spec(a.layer, a.layer_time);
      o.ingest.dark_before = Spec(a.dark, a.dark_time);
      if (o.ingest.bare.dataset.empty()) o.ingest.bare.dataset = "bare";
      if (o.ingest.layer.dataset.empty()) o.ingest.layer.dataset = "layer";
      if (o.ingest.dark_before.dataset.empty()) o.ingest.dark_before.dataset = "dark_before";
      if (!a.dark_after.empty()) {
        o.ingest.dark_after = Spec(a.dark_after, a.dark_after_time);
        if (o.ingest.dark_after->dataset.empty()) o.ingest.dark_after->dataset = "dark_after";
      }
    }
    if (!a.flat.empty()) {
      o.ingest.flat = Spec(a.flat, a.flat_time);
      if (o.ingest.flat->dataset.empty()) o.ingest.flat->dataset = "flat";
    }
    // Material and pixel size: the flag, else the frame file's attribute, else the default;
    // a flag that contradicts the file is refused.
    if (a.material && file_material && !file_material->empty() && *a.material != *file_material) {
      throw InputError("--material " + *a.material + " contradicts the frame file's material '" +
                       *file_material + "' (drop the flag, or fix the file's attribute)");
    }
    o.material = a.material ? *a.material
                            : (file_material && !file_material->empty() ? *file_material : "ti64");
    if (!(a.magnification > 0)) throw InputError("--magnification must be > 0");
    if (a.pixel_um && file_pixel_um &&
        std::abs(*a.pixel_um - *file_pixel_um) > 1e-9 * *file_pixel_um) {
      throw InputError("--pixel-um " + std::to_string(*a.pixel_um) +
                       " contradicts the frame file's pixel_um " + std::to_string(*file_pixel_um) +
                       " (drop the flag, or fix the file's attribute)");
    }
    o.pixel_um = a.pixel_um ? *a.pixel_um
                            : (file_pixel_um ? *file_pixel_um : kDetectorPitchUm / a.magnification);
    o.ingest.register_layer = a.register_layer;
    o.ingest.roi = ParseRoi(a.roi);
    if (a.gain) o.ingest.gain_adc_per_photon = a.gain;
    o.ingest.read_noise_adc = a.read_noise;
    o.spreading_axis = layer::ParseSpreadingAxis(a.spreading_axis, "--spreading-axis");
    const xray::BeamOptions beam =
        LoadBeam(a.beam.empty() ? std::nullopt : std::optional<std::filesystem::path>(a.beam));
    beam.materials.Get(o.material);
    o.Check();
    o.output = a.common.output.empty() ? RunDir(record.id()) / "depth.h5"
                                       : std::filesystem::path(a.common.output);
    CheckOutputFile(o.output, ".h5", "-o");
    record.SetConfig(InvertConfigJson(o, beam));
    if (!a.beam.empty()) record.AddInput("beam", a.beam);
    const InvertStageResult r = RunInvertStage(o, beam, record);
    std::string out;
    {
      Appendf(out, "run %lld: %s (%d×%d, material %s, pixel %.3g µm)\n",
              static_cast<long long>(record.id()), r.depth_path.c_str(), r.map.nx, r.map.ny,
              o.material.c_str(), o.pixel_um);
      if (o.transmission.empty())
        Appendf(out, "  frames            bare %d, layer %d, dark %d%s\n", r.n_bare, r.n_layer,
                r.n_dark,
                r.ingest.dark_interpolated ? " (interpolated in time)"
                                           : " (one dark stack: drift not corrected)");
      else
        Appendf(out, "  transmission map  %s\n", o.transmission.c_str());
      Appendf(out, "  mean depth        %10.3f µm   (packing fraction %.4f)\n", r.moments.mean_um,
              r.moments.packing_fraction);
      Appendf(out, "  std deviation     %10.3f µm\n", std::sqrt(r.moments.variance_um2));
      Appendf(out, "  median σ          %10.3f µm   (read noise %.2f ADC, gain %.3g ADC/photon)\n",
              r.moments.median_sigma_um, r.read_noise_adc, r.gain_adc_per_photon);
      Appendf(out, "  masked            %10.4f %%  (%s)\n", 100.0 * r.moments.masked_fraction,
              xray::DescribeMasked(r.counts).c_str());
      if (r.ingest.registered) {
        Appendf(out, "  registration      shift %+.3f, %+.3f px (correlation %.3f)\n",
                r.ingest.shift_x_px, r.ingest.shift_y_px, r.ingest.registration_response);
      }
    }
    nlohmann::json j = InvertResultJson(r);
    j["run_id"] = record.id();
    ReportAfterCommit(record, a.common, out, j);
  });
}

}  // namespace

void RegisterInvertCommand(CLI::App& app) {
  auto a = std::make_shared<InvertArgs>();
  CLI::App* s = app.add_subcommand("invert", "frames of bare plate, layer and dark → depth map");
  AddCommonOptions(s, a->common, false);
  s->add_option("--frames", a->frames,
                "one HDF5 file holding every role, or a folder of <role>.tif");
  s->add_option("--transmission", a->transmission,
                "a transmission map instead of frames: HDF5 /transmission [ny][nx] (T), optional "
                "/sigma (σ_T)");
  s->add_option("--bare", a->bare, "bare-plate frames: FILE[:DATASET] (HDF5) or a multi-page TIFF");
  s->add_option("--layer", a->layer, "layer frames: FILE[:DATASET] or TIFF");
  s->add_option("--dark", a->dark, "dark frames (before): FILE[:DATASET] or TIFF");
  s->add_option("--dark-after", a->dark_after, "dark frames after: FILE[:DATASET] or TIFF");
  s->add_option("--bare-time-s", a->bare_time, "acquisition time of the bare image, s");
  s->add_option("--layer-time-s", a->layer_time, "acquisition time of the layer image, s");
  s->add_option("--dark-time-s", a->dark_time, "acquisition time of the first dark, s");
  s->add_option("--dark-after-time-s", a->dark_after_time,
                "acquisition time of the second dark, s");
  s->add_option("--flat", a->flat,
                "open-beam flat frames: FILE[:DATASET] or TIFF (gain correction)");
  s->add_option("--flat-time-s", a->flat_time, "acquisition time of the flat frames, s");
  s->add_flag("--register", a->register_layer,
              "register the layer image to the bare image (sub-pixel correlation; needs flats)");
  s->add_option("--beam", a->beam, "beam file (TOML); default: the built-in path");
  s->add_option("--material", a->material, "layer material (default: the frame file's, else ti64)");
  s->add_option("--pixel-um", a->pixel_um,
                "pixel size at the layer, µm (default: the file's, else 74.8 / magnification)");
  s->add_option("--magnification", a->magnification,
                "geometric magnification of the layer on the detector")
      ->capture_default_str();
  s->add_option("--nominal-um", a->stage.nominal_um, "nominal layer thickness, µm")
      ->capture_default_str();
  s->add_option("--spreading-axis", a->spreading_axis, "x (columns) or y (rows)")
      ->capture_default_str();
  s->add_option("--tool", a->stage.tool, "spreading tool (recorded)");
  s->add_option("--speed-mm-s", a->stage.speed_mm_s, "spreading speed, mm/s (recorded)");
  s->add_option("--roi", a->roi, "region of interest X,Y,W,H in pixels");
  s->add_option("--gain-adc-per-photon", a->gain, "ADC per absorbed photon (overrides the file)");
  s->add_option("--read-noise-adc", a->read_noise,
                "read noise per frame, ADC (default: from the darks)");
  s->add_option("--adc-max", a->stage.ingest.adc_max, "saturation level, ADC")
      ->capture_default_str();
  s->add_option("--dead-fraction", a->stage.ingest.dead_fraction,
                "bare signal below this share of the median is dead")
      ->capture_default_str();
  s->add_option("--max-masked-fraction", a->stage.max_masked_fraction,
                "fail if more pixels than this share are masked")
      ->capture_default_str();
  s->callback([a] { Invert(*a); });
}

}  // namespace spreadlab::pipeline
