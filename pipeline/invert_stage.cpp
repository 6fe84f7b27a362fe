#include "pipeline/invert_stage.h"

#include <H5Cpp.h>

#include "layer/hdf5_util.h"

#include <set>

#include "layer/error.h"
#include "pipeline/beam_config.h"
#include "pipeline/quicklook.h"
#include "pipeline/stats_stage.h"
#include "xray/forward_model.h"

namespace spreadlab::pipeline {

void InvertStageOptions::Check() const {
  if (!(pixel_um > 0)) throw InputError("--pixel-um must be > 0 µm");
  if (!(nominal_um > 0)) throw InputError("--nominal-um must be > 0 µm");
  if (!(max_masked_fraction >= 0 && max_masked_fraction <= 1)) {
    throw InputError("--max-masked-fraction must be in [0, 1]");
  }
  if (!(ingest.dead_fraction >= 0 && ingest.dead_fraction < 1)) {
    throw InputError("--dead-fraction must be in [0, 1)");
  }
  if (!(ingest.adc_max > 0 && ingest.adc_max <= 65535))
    throw InputError("--adc-max must be in 1..65535");
}

void UseFrameFile(const std::filesystem::path& file, const FrameFileRoles& roles,
                  xray::IngestOptions& ingest) {
  ingest.bare = {file, "bare", std::nullopt};
  ingest.layer = {file, "layer", std::nullopt};
  ingest.dark_before = {file, "dark_before", std::nullopt};
  if (roles.dark_after) ingest.dark_after = xray::FrameSpec{file, "dark_after", std::nullopt};
  if (roles.flat) ingest.flat = xray::FrameSpec{file, "flat", std::nullopt};
}

namespace {

nlohmann::json SpecJson(const xray::FrameSpec& s) {
  nlohmann::json j = {{"path", std::filesystem::absolute(s.path).lexically_normal().string()},
                      {"dataset", s.dataset}};
  if (s.time_s) j["time_s"] = *s.time_s;
  return j;
}

}  // namespace

nlohmann::json InvertConfigJson(const InvertStageOptions& o, const xray::BeamOptions& beam) {
  nlohmann::json j;
  j["beam"] = BeamToJson(beam, o.material);
  j["material"] = o.material;
  j["pixel_um"] = o.pixel_um;
  j["nominal_um"] = o.nominal_um;
  j["spreading_axis"] = layer::ToString(o.spreading_axis);
  j["tool"] = o.tool;
  j["speed_mm_s"] = std::isfinite(o.speed_mm_s) ? nlohmann::json(o.speed_mm_s) : nlohmann::json();
  j["max_masked_fraction"] = o.max_masked_fraction;
  j["source"] = layer::ToString(o.source);
  if (!o.transmission.empty()) {
    j["ingest"] = {
        {"transmission",
         {{"path", std::filesystem::absolute(o.transmission).lexically_normal().string()}}}};
    return j;
  }
  nlohmann::json in = {{"bare", SpecJson(o.ingest.bare)},
                       {"layer", SpecJson(o.ingest.layer)},
                       {"dark_before", SpecJson(o.ingest.dark_before)},
                       {"adc_max", o.ingest.adc_max},
                       {"dead_fraction", o.ingest.dead_fraction},
                       {"roi", {o.ingest.roi.x, o.ingest.roi.y, o.ingest.roi.w, o.ingest.roi.h}}};
  if (o.ingest.dark_after) in["dark_after"] = SpecJson(*o.ingest.dark_after);
  if (o.ingest.flat) in["flat"] = SpecJson(*o.ingest.flat);
  in["register"] = o.ingest.register_layer;
  if (o.ingest.gain_adc_per_photon) in["gain_adc_per_photon"] = *o.ingest.gain_adc_per_photon;
  if (o.ingest.read_noise_adc) in["read_noise_adc"] = *o.ingest.read_noise_adc;
  j["ingest"] = in;
  return j;
}

namespace {

// Reads a 2-D dataset of a transmission file as doubles; throws InputError naming the file.
std::vector<double> ReadPlane(H5::H5File& f, const std::filesystem::path& path,
                              const std::string& name, int& nx, int& ny) {
  const std::vector<hsize_t> dims = h5::DatasetShape(f, name);
  if (dims.size() != 2 || dims[0] == 0 || dims[1] == 0)
    throw InputError(path.string() + ": /" + name +
                     " must be a non-empty 2-D dataset [ny][nx] (it has rank " +
                     std::to_string(dims.size()) + ")");
  H5::DataSet d = f.openDataSet(name);
  if (d.getTypeClass() != H5T_FLOAT)
    throw InputError(path.string() + ": /" + name +
                     " must hold floating-point values (T as a fraction)");
  if (nx && (static_cast<int>(dims[1]) != nx || static_cast<int>(dims[0]) != ny))
    throw InputError(path.string() + ": /" + name + " is not the shape of /transmission");
  ny = static_cast<int>(dims[0]);
  nx = static_cast<int>(dims[1]);
  std::vector<double> v(dims[0] * dims[1]);
  d.read(v.data(), H5::PredType::NATIVE_DOUBLE);
  return v;
}

}  // namespace

xray::PixelCounts InvertTransmissionFile(const std::filesystem::path& path,
                                         const xray::InversionTable& table, layer::DepthMap& map) {
  H5::H5File f = h5::OpenForRead(path);
  if (!f.nameExists("transmission"))
    throw InputError(path.string() +
                     ": no dataset /transmission (a transmission map: T [ny][nx], 1 = bare plate)");
  int nx = 0, ny = 0;
  const std::vector<double> t = ReadPlane(f, path, "transmission", nx, ny);
  std::vector<double> st;
  if (f.nameExists("sigma")) st = ReadPlane(f, path, "sigma", nx, ny);
  map.Resize(nx, ny, true);
  xray::PixelCounts c;
  for (std::size_t i = 0; i < t.size(); ++i) {
    const double ti = t[i];
    const double s = st.empty() ? std::numeric_limits<double>::quiet_NaN() : st[i];
    bool ok = true;
    if (std::isnan(ti) || ti == std::numeric_limits<double>::infinity() ||
        (!st.empty() && !(s >= 0 && std::isfinite(s)))) {
      ++c.not_a_number;
      ok = false;
    } else if (ti <= 0) {
      ++c.t_nonpositive;
      ok = false;
    } else if (!st.empty() && ti > 1 + 5 * s) {
      ++c.t_above_one;
      ok = false;
    } else if (-std::log(ti) > table.u_max()) {
      ++c.beyond_table;
      ok = false;
    }
    if (!ok) {
      map.depth_um[i] = std::numeric_limits<float>::quiet_NaN();
      map.mask[i] = 0;
      continue;
    }
    double d = 0, slope = 0;
    table.Lookup(-std::log(ti), d, slope);
    map.depth_um[i] = static_cast<float>(d);
    map.sigma_um[i] = static_cast<float>(st.empty() ? std::numeric_limits<double>::quiet_NaN()
                                                    : slope * s / ti);  // dd/dT = −slope / T
    map.mask[i] = 1;
  }
  return c;
}

InvertStageResult RunInvertStage(const InvertStageOptions& o, const xray::BeamOptions& beam,
                                 RunRecorder& record) {
  o.Check();
  const xray::Material& layer_material = beam.materials.Get(o.material);
  // Record inputs (size and SHA-256) before any work; a missing file fails here.
  std::set<std::string> seen;
  auto add_input = [&](const std::string& role, const xray::FrameSpec& s) {
    const std::string key = std::filesystem::absolute(s.path).lexically_normal().string();
    std::error_code ec;
    if (!std::filesystem::is_regular_file(s.path, ec)) {
      throw InputError(role + " frames: file not found: '" + s.path.string() +
                       "' (check the path)");
    }
    if (seen.insert(key).second) record.AddInput(role, s.path);
  };
  if (!o.transmission.empty()) {
    if (!std::filesystem::is_regular_file(o.transmission))
      throw InputError("transmission map: file not found: '" + o.transmission.string() +
                       "' (check the path)");
    record.AddInput("transmission", o.transmission);
  } else {
    add_input("bare", o.ingest.bare);
    add_input("layer", o.ingest.layer);
    add_input("dark_before", o.ingest.dark_before);
    if (o.ingest.dark_after) add_input("dark_after", *o.ingest.dark_after);
    if (o.ingest.flat) add_input("flat", *o.ingest.flat);
  }

  InvertStageResult r;
  const xray::TransmissionModel model(beam, layer_material);
  const xray::InversionTable table(model, beam.max_depth_um, beam.table_step_um);
  r.table_nodes = table.size();
  r.spectral_bins = model.kept_bins();
  if (!o.transmission.empty()) {
    r.counts = InvertTransmissionFile(o.transmission, table, r.map);
  } else {
    xray::CountImages counts = xray::Ingest(o.ingest, &r.ingest);
    r.read_noise_adc = counts.read_noise_adc;
    r.gain_adc_per_photon = counts.gain_adc_per_photon;
    r.n_bare = counts.n_bare;
    r.n_layer = counts.n_layer;
    r.n_dark = counts.n_dark;
    r.counts = xray::InvertCounts(table, counts, {}, r.map);
  }
  r.map.pixel_um = o.pixel_um;
  r.map.nominal_um = o.nominal_um;
  r.map.spreading_axis = o.spreading_axis;
  r.map.material = o.material;
  r.map.tool = o.tool;
  r.map.speed_mm_s = o.speed_mm_s;
  r.map.source = o.source;
  r.stats = layer::ComputeLayerStats(r.map);
  r.moments = r.stats.moments;
  if (r.moments.masked_fraction > o.max_masked_fraction) {
    char pct[64];
    std::snprintf(pct, sizeof pct, "%.2f %% of the pixels are masked",
                  100.0 * r.moments.masked_fraction);
    char lim[64];
    std::snprintf(lim, sizeof lim, "%.2f %%", 100.0 * o.max_masked_fraction);
    throw InputError(std::string(pct) + " (" + xray::DescribeMasked(r.counts) +
                     "), above the limit of " + lim +
                     " (check the frames, or raise --max-masked-fraction)");
  }
  if (r.moments.n_valid == 0) {
    throw InputError("every pixel is masked (" + xray::DescribeMasked(r.counts) +
                     "): no depth to give (check the frames)");
  }
  r.depth_path = o.output;
  r.png_path = o.output;
  r.png_path.replace_extension(".png");
  layer::WriteDepthMap(r.map, r.depth_path);
  WriteQuickLook(r.map, r.png_path);
  record.AddOutput("depth_map", r.depth_path);
  record.AddOutput("quicklook", r.png_path);
  QueueLayerRecord(record, r.depth_path, r.map, r.stats);
  return r;
}

nlohmann::json InvertResultJson(const InvertStageResult& r) {
  auto num = [](double v) { return std::isfinite(v) ? nlohmann::json(v) : nlohmann::json(); };
  return {{"depth_map", r.depth_path.string()},
          {"quicklook", r.png_path.string()},
          {"nx", r.map.nx},
          {"ny", r.map.ny},
          {"mean_um", num(r.moments.mean_um)},
          {"variance_um2", num(r.moments.variance_um2)},
          {"packing_fraction", num(r.moments.packing_fraction)},
          {"coverage", num(r.moments.coverage)},
          {"n_valid", r.moments.n_valid},
          {"masked_fraction", r.moments.masked_fraction},
          {"median_sigma_um", num(r.moments.median_sigma_um)},
          {"masked",
           {{"dead", r.counts.dead},
            {"saturated", r.counts.saturated},
            {"t_nonpositive", r.counts.t_nonpositive},
            {"t_above_one", r.counts.t_above_one},
            {"nan", r.counts.not_a_number},
            {"beyond_table", r.counts.beyond_table},
            {"registration", r.counts.registration}}},
          {"read_noise_adc", r.read_noise_adc},
          {"gain_adc_per_photon", r.gain_adc_per_photon},
          {"dark_interpolated", r.ingest.dark_interpolated},
          {"registration", r.ingest.registered
                               ? nlohmann::json{{"shift_x_px", r.ingest.shift_x_px},
                                                {"shift_y_px", r.ingest.shift_y_px},
                                                {"response", r.ingest.registration_response}}
                               : nlohmann::json()}};
}

}  // namespace spreadlab::pipeline
