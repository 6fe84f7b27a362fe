#include "pipeline/stats_stage.h"

#include <cmath>
#include <cstdio>

#include "layer/error.h"
#include "pipeline/cli.h"
#include "pipeline/config.h"
#include "pipeline/format.h"

namespace spreadlab::pipeline {

namespace {

std::optional<double> Finite(double v) {
  return std::isfinite(v) ? std::optional<double>(v) : std::nullopt;
}

nlohmann::json Nums(const std::vector<double>& v) {
  nlohmann::json a = nlohmann::json::array();
  for (double x : v) a.push_back(FiniteOrNull(x));
  return a;
}

// The band edges, band variances and radial densities of the three sectors.
nlohmann::json PsdBandsJson(const layer::Psd& p) {
  return {{"k_lo_per_mm", p.k_lo_per_mm},
          {"k_hi_per_mm", p.k_hi_per_mm},
          {"all", Nums(p.all)},
          {"spreading", Nums(p.spreading)},
          {"transverse", Nums(p.transverse)},
          {"all_density", Nums(p.Density(p.all))},
          {"spreading_density", Nums(p.Density(p.spreading))},
          {"transverse_density", Nums(p.Density(p.transverse))}};
}

}  // namespace

void QueueLayerRecord(RunRecorder& record, const std::filesystem::path& path,
                      const layer::DepthMap& map, const layer::LayerStats& stats,
                      std::shared_ptr<std::vector<db::LayerId>> ids) {
  const struct {
    const std::filesystem::path& path;
    const layer::DepthMap& map;
    const layer::LayerStats& stats;
  } l{path, map, stats};
  db::LayerRow row;
  row.source = layer::ToString(l.map.source);
  row.material = l.map.material;
  row.tool = l.map.tool;
  row.speed_mm_s = Finite(l.map.speed_mm_s);
  row.nominal_um = l.map.nominal_um;
  row.pixel_um = l.map.pixel_um;
  row.spreading_axis = layer::ToString(l.map.spreading_axis);
  row.nx = l.map.nx;
  row.ny = l.map.ny;
  row.path = std::filesystem::absolute(l.path).lexically_normal().string();
  row.sha256 = Sha256File(l.path);
  const layer::Moments& m = l.stats.moments;
  db::LayerStatsRow st;
  st.mean_um = Finite(m.mean_um);
  st.variance_um2 = Finite(m.variance_um2);
  st.packing_fraction = Finite(m.packing_fraction);
  st.coverage = Finite(m.coverage);
  st.coverage_threshold_um = l.stats.coverage_threshold_um;
  st.n_valid = m.n_valid;
  st.masked_fraction = m.masked_fraction;
  st.filled_fraction = l.stats.psd.filled_fraction;
  st.median_sigma_um = Finite(m.median_sigma_um);
  std::vector<db::CdfRow> cdf;
  for (std::size_t j = 0; j < l.stats.cdf.depth_um.size(); ++j) {
    cdf.push_back({l.stats.cdf.depth_um[j], Finite(l.stats.cdf.p[j])});
  }
  std::vector<db::PsdRow> psd;
  const layer::Psd& p = l.stats.psd;
  struct Sector {
    const char* name;
    const std::vector<double>& band;
    const std::vector<std::int64_t>& bins;
  };
  for (const Sector& s :
       {Sector{"all", p.all, p.bins_all}, Sector{"spreading", p.spreading, p.bins_spreading},
        Sector{"transverse", p.transverse, p.bins_transverse}}) {
    const std::vector<double> d1 = p.Density(s.band), d2 = p.Density2d(s.band, s.bins);
    for (std::size_t b = 0; b < s.band.size(); ++b) {
      psd.push_back(
          {s.name, p.k_lo_per_mm[b], p.k_hi_per_mm[b], s.band[b], d1[b], d2[b], s.bins[b]});
    }
  }
  record.AddFinalWrite([row, st, cdf, psd, ids](db::Database& d, db::RunId run) mutable {
    row.run_id = run;
    const db::LayerId id = d.InsertLayer(row);
    d.InsertLayerStats(id, st);
    d.InsertCdf(id, cdf);
    d.InsertPsd(id, psd);
    if (ids) ids->push_back(id);
  });
}

void QueueSetRecord(RunRecorder& record, const layer::SetStats& s,
                    std::shared_ptr<std::vector<db::LayerId>> ids) {
  db::LayerSetRow row;
  row.n_layers = s.n_layers;
  row.mean_of_means_um = s.mean_of_means_um;
  row.sd_of_means_um = s.sd_of_means_um;
  row.mean_of_variances_um2 = s.mean_of_variances_um2;
  row.sd_of_variances_um2 = s.sd_of_variances_um2;
  row.mean_packing_fraction = s.mean_packing_fraction;
  row.sd_packing_fraction = s.sd_packing_fraction;
  row.mean_coverage = s.mean_coverage;
  row.sd_coverage = s.sd_coverage;
  row.layer_to_layer_variance_um2 = Finite(s.layer_to_layer_variance_um2);
  row.systematic_variance_um2 = Finite(s.systematic_variance_um2);
  row.n_common_valid = s.n_common_valid;
  std::vector<db::SetCdfRow> cdf;
  for (std::size_t j = 0; j < s.mean_cdf.depth_um.size(); ++j) {
    cdf.push_back({s.mean_cdf.depth_um[j], Finite(s.mean_cdf.p[j]), Finite(s.cdf_sd[j]),
                   Finite(s.cdf_lo[j]), Finite(s.cdf_hi[j])});
  }
  std::vector<db::SetPsdRow> psd;
  const layer::Psd& p = s.mean_psd;
  for (auto [name, band] : {std::pair<const char*, const std::vector<double>*>{"all", &p.all},
                            {"spreading", &p.spreading},
                            {"transverse", &p.transverse}}) {
    const std::vector<double> d1 = p.Density(*band);
    for (std::size_t b = 0; b < band->size(); ++b) {
      psd.push_back({name, p.k_lo_per_mm[b], p.k_hi_per_mm[b], (*band)[b], d1[b]});
    }
  }
  record.AddFinalWrite([row, cdf, psd, ids](db::Database& d, db::RunId run) mutable {
    row.run_id = run;
    const db::LayerSetId id = d.InsertLayerSet(row, *ids);
    d.InsertSetCdf(id, cdf);
    d.InsertSetPsd(id, psd);
  });
}

nlohmann::json LayerStatsJson(const RecordedLayer& l) {
  const layer::Moments& m = l.stats.moments;
  const layer::Psd& p = l.stats.psd;
  nlohmann::json psd = PsdBandsJson(p);
  psd["all_density_2d"] = Nums(p.Density2d(p.all, p.bins_all));
  psd["spreading_density_2d"] = Nums(p.Density2d(p.spreading, p.bins_spreading));
  psd["transverse_density_2d"] = Nums(p.Density2d(p.transverse, p.bins_transverse));
  psd["dk_per_mm"] = p.dk_per_mm;
  psd["filled_fraction"] = p.filled_fraction;
  psd["window_power"] = p.window_power;
  return {{"file", l.path.string()},
          {"mean_um", FiniteOrNull(m.mean_um)},
          {"variance_um2", FiniteOrNull(m.variance_um2)},
          {"packing_fraction", FiniteOrNull(m.packing_fraction)},
          {"coverage", FiniteOrNull(m.coverage)},
          {"coverage_threshold_um", l.stats.coverage_threshold_um},
          {"n_valid", m.n_valid},
          {"masked_fraction", m.masked_fraction},
          {"median_sigma_um", FiniteOrNull(m.median_sigma_um)},
          {"material", l.map.material},
          {"tool", l.map.tool},
          {"source", layer::ToString(l.map.source)},
          {"nominal_um", l.map.nominal_um},
          {"pixel_um", l.map.pixel_um},
          {"cdf", {{"depth_um", l.stats.cdf.depth_um}, {"p", Nums(l.stats.cdf.p)}}},
          {"psd", psd}};
}

nlohmann::json SetStatsJson(const layer::SetStats& s) {
  const layer::Psd& p = s.mean_psd;
  return {{"n_layers", s.n_layers},
          {"layer_to_layer_variance_um2", FiniteOrNull(s.layer_to_layer_variance_um2)},
          {"systematic_variance_um2", FiniteOrNull(s.systematic_variance_um2)},
          {"n_common_valid", s.n_common_valid},
          {"mean_of_means_um", FiniteOrNull(s.mean_of_means_um)},
          {"sd_of_means_um", FiniteOrNull(s.sd_of_means_um)},
          {"mean_of_variances_um2", FiniteOrNull(s.mean_of_variances_um2)},
          {"sd_of_variances_um2", FiniteOrNull(s.sd_of_variances_um2)},
          {"mean_packing_fraction", FiniteOrNull(s.mean_packing_fraction)},
          {"sd_packing_fraction", FiniteOrNull(s.sd_packing_fraction)},
          {"mean_coverage", FiniteOrNull(s.mean_coverage)},
          {"sd_coverage", FiniteOrNull(s.sd_coverage)},
          {"cdf",
           {{"depth_um", s.mean_cdf.depth_um},
            {"p", Nums(s.mean_cdf.p)},
            {"sd", Nums(s.cdf_sd)},
            {"lo_3sigma", Nums(s.cdf_lo)},
            {"hi_3sigma", Nums(s.cdf_hi)}}},
          {"psd", PsdBandsJson(p)}};
}

nlohmann::json StatsOptionsJson(const layer::StatsOptions& o) {
  return {{"coverage_threshold_fraction", o.coverage_threshold_fraction},
          {"cdf_step_um", o.cdf_step_um},
          {"cdf_min_um", o.cdf_min_um},
          {"cdf_max_factor", o.cdf_max_factor},
          {"sector_half_angle_deg", o.sector_half_angle_deg},
          {"window", o.hann_window ? "hann" : "none"}};
}

namespace {

struct StatsArgs {
  CommonOptions common;
  std::vector<std::string> files;
  std::optional<double> nominal_um;
  std::optional<std::string> spreading_axis, material, tool;
  std::optional<double> speed_mm_s;
  std::string window = "none";
  layer::StatsOptions options;
};

void Stats(const StatsArgs& a) {
  ApplyThreads(a.common);
  RunRecorder record(a.common.db, "stats", ArgvJson());
  RecordOutcome(record, [&] {
    CheckJsonTarget(a.common);
    layer::StatsOptions o = a.options;
    o.hann_window = a.window == "hann";
    o.Check();
    nlohmann::json overrides = nlohmann::json::object();
    if (a.nominal_um) overrides["nominal_um"] = *a.nominal_um;
    if (a.spreading_axis) overrides["spreading_axis"] = *a.spreading_axis;
    if (a.material) overrides["material"] = *a.material;
    if (a.tool) overrides["tool"] = *a.tool;
    if (a.speed_mm_s) overrides["speed_mm_s"] = *a.speed_mm_s;
    nlohmann::json files = nlohmann::json::array();
    for (const std::string& f : a.files)
      files.push_back(std::filesystem::absolute(f).lexically_normal().string());
    record.SetConfig({{"files", files}, {"stats", StatsOptionsJson(o)}, {"overrides", overrides}});
    if (a.nominal_um && !(*a.nominal_um > 0)) throw InputError("--nominal-um must be > 0 µm");

    std::vector<RecordedLayer> layers;
    for (const std::string& f : a.files) {
      RecordedLayer l;
      l.path = f;
      l.map = layer::ReadDepthMap(f);
      record.AddInput("depth_map", f);
      auto same_or_refuse = [&](std::string& field, const std::optional<std::string>& flag,
                                const char* name) {
        if (!flag) return;
        if (!field.empty() && field != *flag) {
          throw InputError("--" + std::string(name) + " " + *flag + " contradicts " + f + "'s " +
                           name + " '" + field + "' (drop the flag, or fix the file's attribute)");
        }
        field = *flag;
      };
      same_or_refuse(l.map.material, a.material, "material");
      same_or_refuse(l.map.tool, a.tool, "tool");
      if (a.speed_mm_s) {
        if (std::isfinite(l.map.speed_mm_s) && std::abs(l.map.speed_mm_s - *a.speed_mm_s) > 1e-9) {
          throw InputError("--speed-mm-s contradicts " + f + "'s speed_mm_s (drop the flag)");
        }
        l.map.speed_mm_s = *a.speed_mm_s;
      }
      if (a.nominal_um) l.map.nominal_um = *a.nominal_um;
      if (a.spreading_axis)
        l.map.spreading_axis = layer::ParseSpreadingAxis(*a.spreading_axis, "--spreading-axis");
      if (!(l.map.nominal_um > 0 && l.map.nominal_um < 1e5)) {
        throw InputError(f + ": nominal_um must be a thickness in (0, 1e5) µm (give --nominal-um)");
      }
      l.stats = layer::ComputeLayerStats(l.map, o);
      if (l.stats.moments.n_valid == 0) {
        throw InputError(f +
                         ": no valid pixel (every pixel is masked, NaN or infinite): nothing "
                         "to compute (check the map's depth and mask)");
      }
      l.map.sigma_um = {};  // σ is summarised in the moments; hundreds of maps must fit
      layers.push_back(std::move(l));
    }
    auto ids = std::make_shared<std::vector<db::LayerId>>();
    for (const RecordedLayer& l : layers) QueueLayerRecord(record, l.path, l.map, l.stats, ids);
    nlohmann::json j = {{"layers", nlohmann::json::array()}};
    for (const RecordedLayer& l : layers) j["layers"].push_back(LayerStatsJson(l));
    std::optional<layer::SetStats> set;
    // A set needs one grid, one nominal thickness and one spreading axis (no layer is empty).
    std::string set_note;
    for (const RecordedLayer& l : layers) {
      const layer::DepthMap& m0 = layers[0].map;
      if (l.map.nx != m0.nx || l.map.ny != m0.ny ||
          std::abs(l.map.pixel_um - m0.pixel_um) > 1e-9 * m0.pixel_um) {
        set_note = "no set statistics: the maps are not on one grid (nx, ny, pixel size)";
      } else if (l.map.nominal_um != m0.nominal_um || l.map.spreading_axis != m0.spreading_axis) {
        set_note = "no set statistics: the maps differ in nominal thickness or spreading axis";
      }
      if (!set_note.empty()) break;
    }
    if (layers.size() < 2) set_note.clear();  // one map: no set to speak of
    const bool one_grid = set_note.empty();
    if (layers.size() >= 2 && one_grid) {
      std::vector<const layer::DepthMap*> maps;
      std::vector<layer::LayerStats> st;
      for (const RecordedLayer& l : layers) {
        maps.push_back(&l.map);
        st.push_back(l.stats);
      }
      set = layer::ComputeSetStats(maps, st);
      QueueSetRecord(record, *set, ids);
      j["set"] = SetStatsJson(*set);
    } else {
      j["set"] = nullptr;
      if (!set_note.empty()) j["set_note"] = set_note;
    }
    j["run_id"] = record.id();
    std::string out;
    {
      Appendf(out, "run %lld: statistics of %zu layer%s\n", static_cast<long long>(record.id()),
              layers.size(), layers.size() == 1 ? "" : "s");
      Appendf(out, "  %-32s %9s %9s %8s %8s %8s %9s\n", "file", "mean_um", "sd_um", "packing",
              "coverage", "masked%", "filled%");
      for (const RecordedLayer& l : layers) {
        const layer::Moments& m = l.stats.moments;
        std::string name = l.path.string();
        if (name.size() > 32) name = "..." + name.substr(name.size() - 29);
        Appendf(out, "  %-32s %9.3f %9.3f %8.4f %8.4f %8.3f %9.3f\n", name.c_str(), m.mean_um,
                std::sqrt(m.variance_um2), m.packing_fraction, m.coverage, 100 * m.masked_fraction,
                100 * l.stats.psd.filled_fraction);
      }
      if (!set_note.empty()) Appendf(out, "  %s\n", set_note.c_str());
      if (set) {
        Appendf(out,
                "  set of %d: mean %.3f ± %.3f µm (sd across layers), spatial variance %.3f µm²,\n"
                "  layer-to-layer variance %.3f µm², spatially systematic %.3f µm²\n",
                set->n_layers, set->mean_of_means_um, set->sd_of_means_um,
                set->mean_of_variances_um2, set->layer_to_layer_variance_um2,
                set->systematic_variance_um2);
      }
    }
    ReportAfterCommit(record, a.common, out, j);
  });
}

}  // namespace

void RegisterStatsCommand(CLI::App& app) {
  auto a = std::make_shared<StatsArgs>();
  CLI::App* s = app.add_subcommand("stats", "statistics of depth maps and of the set they form");
  AddCommonOptions(s, a->common, false);
  s->add_option("files", a->files, "depth maps (HDF5)")->required();
  s->add_option("--nominal-um", a->nominal_um,
                "nominal layer thickness, µm (overrides the files')");
  s->add_option("--spreading-axis", a->spreading_axis, "x or y (overrides the files')")
      ->check(CLI::IsMember({"x", "y"}));
  s->add_option("--material", a->material, "record the layer material");
  s->add_option("--tool", a->tool, "record the spreading tool");
  s->add_option("--speed-mm-s", a->speed_mm_s, "record the spreading speed, mm/s");
  s->add_option("--coverage-threshold", a->options.coverage_threshold_fraction,
                "covered: deeper than this fraction of nominal")
      ->capture_default_str();
  s->add_option("--cdf-step-um", a->options.cdf_step_um, "CDF grid step, µm")
      ->capture_default_str();
  s->add_option("--cdf-max-factor", a->options.cdf_max_factor, "CDF grid end, × nominal")
      ->capture_default_str();
  s->add_option("--sector-deg", a->options.sector_half_angle_deg,
                "half-angle of the spreading/transverse PSD sectors, degrees")
      ->capture_default_str();
  s->add_option("--window", a->window, "none or hann")
      ->check(CLI::IsMember({"none", "hann"}))
      ->capture_default_str();
  s->callback([a] { Stats(*a); });
}

}  // namespace spreadlab::pipeline
