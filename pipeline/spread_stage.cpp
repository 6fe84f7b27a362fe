#include "pipeline/spread_stage.h"

#include <cmath>

#include "dem/snapshot.h"
#include "dem/spread.h"
#include "layer/error.h"
#include "layer/hdf5_util.h"
#include "layer/stats.h"
#include "pipeline/cli.h"
#include "pipeline/config.h"
#include "pipeline/format.h"
#include "pipeline/stats_stage.h"

namespace spreadlab::pipeline {

namespace {

void PutColumn(H5::Group& g, const std::string& name, const std::vector<double>& v) {
  const hsize_t n = v.size();
  g.createDataSet(name, H5::PredType::IEEE_F64LE, H5::DataSpace(1, &n), h5::Untimed())
      .write(v.data(), H5::PredType::NATIVE_DOUBLE);
}

// spread.h5: /tool/{time_s, x_m, force_x_n, force_z_n, max_deflection_m} at the recording
// interval (force on the tool, averaged over the interval), /deposited/{position_m (N×3),
// radius_m, id}, and the summary as root attributes.
void WriteSpreadFile(const std::filesystem::path& path, const dem::SpreadReport& r) {
  h5::WriteAtomically(path, [&](H5::H5File& f) {
    H5::Group tool = h5::CreateGroup(f, "tool");
    std::vector<double> t, x, fx, fz, u;
    for (const dem::ForceSample& s : r.force) {
      t.push_back(s.time_s);
      x.push_back(s.tool_x_m);
      fx.push_back(s.force_x_n);
      fz.push_back(s.force_z_n);
      u.push_back(s.max_deflection_m);
    }
    PutColumn(tool, "time_s", t);
    PutColumn(tool, "x_m", x);
    PutColumn(tool, "force_x_n", fx);
    PutColumn(tool, "force_z_n", fz);
    PutColumn(tool, "max_deflection_m", u);
    H5::Group dep = h5::CreateGroup(f, "deposited");
    const hsize_t n = r.layer.size();
    std::vector<double> pos(3 * n);
    for (std::size_t i = 0; i < n; ++i) {
      for (int a = 0; a < 3; ++a) pos[3 * i + static_cast<std::size_t>(a)] = r.layer.x[i][a];
    }
    const hsize_t dims[2] = {n, 3};
    dep.createDataSet("position_m", H5::PredType::IEEE_F64LE, H5::DataSpace(2, dims), h5::Untimed())
        .write(pos.data(), H5::PredType::NATIVE_DOUBLE);
    PutColumn(dep, "radius_m", r.layer.r);
    dep.createDataSet("id", H5::PredType::STD_I64LE, H5::DataSpace(1, &n), h5::Untimed())
        .write(r.layer.id.data(), H5::PredType::NATIVE_INT64);
    H5::Group root = f.openGroup("/");
    h5::WriteDoubleAttribute(root, "deposited", static_cast<double>(r.deposited));
    h5::WriteDoubleAttribute(root, "removed", static_cast<double>(r.removed));
    h5::WriteDoubleAttribute(root, "mean_force_x_n", r.mean_force_x_n);
    h5::WriteDoubleAttribute(root, "mean_force_z_n", r.mean_force_z_n);
  });
}

}  // namespace

nlohmann::json SpreadCaseOutcome::ToJson() const {
  return {{"dir", dir.string()},
          {"layer_path", layer_path.string()},
          {"spread_path", spread_path.string()},
          {"snapshot_path", snapshot_path.string()},
          {"bed_path", bed_path.string()},
          {"bed_sha256", bed_sha256},
          {"bed_reused", bed_reused},
          {"bed_wall_s", bed_wall_s},
          {"particles", particles},
          {"steps", steps},
          {"deposited", deposited},
          {"removed", removed},
          {"ejected", ejected},
          {"frozen_at_end", frozen_at_end},
          {"unfrozen", unfrozen},
          {"dt_s", dt_s},
          {"t0_s", t0_s},
          {"simulated_s", simulated_s},
          {"wall_s", wall_s},
          {"particle_steps_per_s", particle_steps_per_s},
          {"mean_force_x_n", mean_force_x_n},
          {"mean_force_z_n", mean_force_z_n},
          {"max_deflection_m", max_deflection_m},
          {"settled", settled},
          {"depth_slope_um_per_mm", FiniteOrNull(depth_slope_um_per_mm)},
          {"depth_slope_se_um_per_mm", FiniteOrNull(depth_slope_se_um_per_mm)},
          {"first_third_um", FiniteOrNull(first_third_um)},
          {"last_third_um", FiniteOrNull(last_third_um)},
          {"heap_particles", heap_particles},
          {"starved", starved}};
}

SpreadCaseOutcome SpreadCaseOutcome::FromJson(const nlohmann::json& j) {
  SpreadCaseOutcome o;
  o.dir = j.at("dir").get<std::string>();
  o.layer_path = j.at("layer_path").get<std::string>();
  o.spread_path = j.at("spread_path").get<std::string>();
  o.snapshot_path = j.at("snapshot_path").get<std::string>();
  o.bed_path = j.at("bed_path").get<std::string>();
  o.bed_sha256 = j.at("bed_sha256").get<std::string>();
  o.bed_reused = j.at("bed_reused").get<bool>();
  o.bed_wall_s = j.at("bed_wall_s").get<double>();
  o.particles = j.at("particles").get<std::int64_t>();
  o.steps = j.at("steps").get<std::int64_t>();
  o.deposited = j.at("deposited").get<std::int64_t>();
  o.removed = j.at("removed").get<std::int64_t>();
  o.ejected = j.value("ejected", std::int64_t{0});
  o.frozen_at_end = j.value("frozen_at_end", std::int64_t{0});
  o.unfrozen = j.value("unfrozen", std::int64_t{0});
  o.dt_s = j.at("dt_s").get<double>();
  o.t0_s = j.at("t0_s").get<double>();
  o.simulated_s = j.at("simulated_s").get<double>();
  o.wall_s = j.at("wall_s").get<double>();
  o.particle_steps_per_s = j.at("particle_steps_per_s").get<double>();
  o.mean_force_x_n = j.at("mean_force_x_n").get<double>();
  o.mean_force_z_n = j.at("mean_force_z_n").get<double>();
  o.max_deflection_m = j.at("max_deflection_m").get<double>();
  o.settled = j.at("settled").get<bool>();
  auto number = [&](const char* key) {
    return j.contains(key) && j[key].is_number() ? j[key].get<double>()
                                                 : std::numeric_limits<double>::quiet_NaN();
  };
  o.depth_slope_um_per_mm = number("depth_slope_um_per_mm");
  o.depth_slope_se_um_per_mm = number("depth_slope_se_um_per_mm");
  o.first_third_um = number("first_third_um");
  o.last_third_um = number("last_third_um");
  o.heap_particles = j.value("heap_particles", std::int64_t{0});
  o.starved = j.value("starved", false);
  return o;
}

db::DemRunRow MakeDemRunRow(const SceneConfig& c, const DemRunNumbers& n) {
  db::DemRunRow row;
  row.scene = dem::ToString(c.scene.kind);
  row.particles = n.particles;
  row.steps = n.steps;
  row.dt_s = n.dt_s;
  row.t0_s = n.t0_s;
  row.simulated_s = n.simulated_s;
  row.wall_s = n.wall_s;
  row.particle_steps_per_s = n.particle_steps_per_s;
  row.seed = static_cast<std::int64_t>(c.scene.kind == dem::SceneKind::kSpread ? c.spread.seed
                                                                               : c.scene.seed);
  row.surface_energy_mj_m2 = 1e3 * c.dem.surface_energy_j_m2;
  row.density_kg_m3 = c.dem.density_kg_m3;
  return row;
}

SpreadCaseOutcome ComputeSpreadCase(const SceneConfig& c, const std::filesystem::path& dir,
                                    const std::filesystem::path& bed_dir, bool snapshot,
                                    const std::function<void(const char*, double)>& progress) {
  if (c.scene.kind != dem::SceneKind::kSpread) throw InputError("not a spread scene");
  SpreadCaseOutcome o;
  std::filesystem::create_directories(dir);
  o.dir = std::filesystem::absolute(dir).lexically_normal();
  const std::string key = Sha256Hex(Canonical(BedKeyJson(c)) + CodeVersion());
  o.bed_path = std::filesystem::absolute(bed_dir / ("bed-" + key.substr(0, 24) + ".h5"));
  dem::PileReport pile;
  dem::Engine e = dem::PrepareBed(c.spread, c.dem, o.bed_path, &pile, [&](double f) {
    if (progress) progress("pile", f);
  });
  o.bed_reused = pile.reused;
  o.bed_wall_s = pile.wall_s;
  o.bed_sha256 = Sha256File(o.bed_path);
  o.particles = static_cast<std::int64_t>(e.particles().size());
  o.dt_s = e.time_step().dt_s;
  o.t0_s = e.time_step().t0_s;
  const dem::SpreadReport r = dem::RunSpread(c.spread, e, [&](double f) {
    if (progress) progress("spread", f);
  });
  o.steps = r.steps;
  o.deposited = r.deposited;
  o.removed = r.removed;
  o.ejected = r.ejected;
  o.frozen_at_end = r.frozen_at_end;
  o.unfrozen = r.unfrozen;
  o.simulated_s = r.simulated_s;
  o.wall_s = r.wall_s;
  o.particle_steps_per_s = r.particle_steps_per_s;
  o.mean_force_x_n = r.mean_force_x_n;
  o.mean_force_z_n = r.mean_force_z_n;
  o.max_deflection_m = r.max_deflection_m;
  o.settled = r.settled;
  o.depth_slope_um_per_mm = r.trend.slope_um_per_mm;
  o.depth_slope_se_um_per_mm = r.trend.slope_se_um_per_mm;
  o.first_third_um = r.trend.first_third_um;
  o.last_third_um = r.trend.last_third_um;
  o.heap_particles = r.heap_particles;
  o.starved = r.starved;
  o.layer_path = o.dir / "layer.h5";
  layer::WriteDepthMap(r.map, o.layer_path);
  o.spread_path = o.dir / "spread.h5";
  WriteSpreadFile(o.spread_path, r);
  if (snapshot) {
    o.snapshot_path = o.dir / "snapshot.h5";
    dem::WriteSnapshot(e, o.snapshot_path);
  }
  return o;
}

RecordedLayer QueueSpreadCaseRecord(RunRecorder& record, const SceneConfig& c,
                                    const SpreadCaseOutcome& o) {
  record.AddInput("bed", o.bed_path);
  record.AddOutput("layer", o.layer_path);
  record.AddOutput("spread", o.spread_path);
  if (!o.snapshot_path.empty()) {
    record.AddOutput("snapshot", o.snapshot_path);
    std::filesystem::path xdmf = o.snapshot_path;
    xdmf.replace_extension(".xdmf");
    record.AddOutput("snapshot_xdmf", xdmf);
  }
  RecordedLayer recorded;
  recorded.path = o.layer_path;
  recorded.map = layer::ReadDepthMap(o.layer_path);
  recorded.stats = layer::ComputeLayerStats(recorded.map);
  const layer::DepthMap& map = recorded.map;
  const layer::LayerStats& stats = recorded.stats;
  auto ids = std::make_shared<std::vector<db::LayerId>>();
  QueueLayerRecord(record, o.layer_path, map, stats, ids);
  db::DemRunRow row = MakeDemRunRow(
      c, {o.particles, o.steps, o.dt_s, o.t0_s, o.simulated_s, o.wall_s, o.particle_steps_per_s});
  row.converged = o.settled ? 1 : 0;
  row.packing_fraction = stats.moments.packing_fraction;
  row.tool = dem::ToString(c.spread.tool.shape);
  row.speed_mm_s = 1e3 * c.spread.tool.speed_m_s;
  row.deposited = o.deposited;
  row.removed = o.removed;
  row.mean_force_x_n = o.mean_force_x_n;
  row.mean_force_z_n = o.mean_force_z_n;
  if (c.spread.tool.compliant()) row.max_deflection_um = 1e6 * o.max_deflection_m;
  row.bed_sha256 = o.bed_sha256;
  if (std::isfinite(o.depth_slope_um_per_mm)) row.depth_slope_um_per_mm = o.depth_slope_um_per_mm;
  if (std::isfinite(o.depth_slope_se_um_per_mm))
    row.depth_slope_se_um_per_mm = o.depth_slope_se_um_per_mm;
  row.heap_particles = o.heap_particles;
  row.starved = o.starved ? 1 : 0;
  record.AddFinalWrite([row, ids](db::Database& d, db::RunId run) mutable {
    row.run_id = run;
    if (!ids->empty()) row.layer_id = ids->back();
    d.InsertDemRun(row);
  });
  return recorded;
}

std::string SpreadCaseSummary(const SceneConfig& c, const SpreadCaseOutcome& o,
                              const RecordedLayer& recorded) {
  const layer::DepthMap& map = recorded.map;
  const layer::Moments& m = recorded.stats.moments;
  std::string s;
  Appendf(s, "  bed %s (%s)\n", o.bed_path.c_str(),
          o.bed_reused ? "reused" : ("settled in " + std::to_string(o.bed_wall_s) + " s").c_str());
  Appendf(s,
          "  %s at %.4g mm/s, gap %.1f µm, γ = %.4g mJ/m²: %lld particles, %lld steps of %.4g s, "
          "%.3g s simulated%s\n",
          dem::ToString(c.spread.tool.shape).c_str(), 1e3 * c.spread.tool.speed_m_s,
          1e6 * c.spread.tool.gap_m, 1e3 * c.dem.surface_energy_j_m2,
          static_cast<long long>(o.particles), static_cast<long long>(o.steps), o.dt_s,
          o.simulated_s, o.settled ? "" : " (layer NOT settled within scene.final_max_time_s)");
  Appendf(s, "  wall %.2f s, %.3g particle-steps/s\n", o.wall_s, o.particle_steps_per_s);
  Appendf(s, "  deposited %lld particles, %lld removed at the far end, %lld frozen at the end\n",
          static_cast<long long>(o.deposited), static_cast<long long>(o.removed - o.ejected),
          static_cast<long long>(o.frozen_at_end));
  if (o.ejected > 0) {
    Appendf(s, "  warning: %lld particles thrown out of the domain's top were removed\n",
            static_cast<long long>(o.ejected));
  }
  Appendf(s,
          "  supply: depth %.2f µm in the first third, %.2f µm in the last, slope %.3g ± %.2g "
          "µm/mm; %lld particles pushed past the build area\n",
          o.first_third_um, o.last_third_um, o.depth_slope_um_per_mm, o.depth_slope_se_um_per_mm,
          static_cast<long long>(o.heap_particles));
  if (o.starved) {
    Appendf(s,
            "  warning: the supply ran out: the layer thins out along the build area and no heap "
            "was left past it (give the pile more particles: scene.particles)\n");
  }
  Appendf(s, "  tool force over the build area: %.4g N along x, %.4g N along z\n", o.mean_force_x_n,
          o.mean_force_z_n);
  if (c.spread.tool.compliant())
    Appendf(s, "  compliant edge: largest deflection %.4g µm\n", 1e6 * o.max_deflection_m);
  Appendf(s,
          "  layer %s: %d × %d pixels of %.2f µm, mean %.3f µm, variance %.3f µm², packing %.4f\n",
          o.layer_path.c_str(), map.nx, map.ny, map.pixel_um, m.mean_um, m.variance_um2,
          m.packing_fraction);
  return s;
}

}  // namespace spreadlab::pipeline
