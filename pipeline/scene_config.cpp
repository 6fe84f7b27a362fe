#include "pipeline/scene_config.h"

#include <limits>

#include "layer/error.h"
#include "pipeline/config.h"
#include "pipeline/option_table.h"

namespace spreadlab::pipeline {

namespace {

constexpr EnumNames<dem::DampingModel, 2> kDampingNames = {
    {{dem::DampingModel::kSource, "source"}, {dem::DampingModel::kRealised, "realised"}}};

// The [dem] table: every key of dem::DemOptions, in the order of the defaults text.
const OptionTable<dem::DemOptions>& DemTable() {
  using O = dem::DemOptions;
  static const OptionTable<O> table = {
      Number<O>("stiffness_n_m", Field(&O::stiffness_n_m), kSi, "normal penalty stiffness k_N"),
      Number<O>("restitution", Field(&O::restitution), kSi, "e that sets the dashpots"),
      Choice<O>("damping", Field(&O::damping), kDampingNames, "source | realised"),
      Flag<O>("tangential_damping", Field(&O::tangential_damping), "the tangential dashpot"),
      Number<O>("friction", Field(&O::friction), kSi, "μ"),
      Number<O>("rolling_friction", Field(&O::rolling_friction), kSi, "μ_R (0: no rolling term)"),
      Number<O>("poisson", Field(&O::poisson), kSi, "sets k_T = κ k_N"),
      Number<O>("rolling_stiffness_ratio", Field(&O::rolling_stiffness_ratio), kSi, "k_R / k_T"),
      Number<O>("surface_energy", Field(&O::surface_energy_j_m2), kMjPerM2,
                "γ, mJ/m² (0: no adhesion)"),
      Number<O>("hamaker_j", Field(&O::hamaker_j), kSi, "A of the van der Waals tail"),
      Number<O>("adhesion_cutoff_um", Field(&O::adhesion_cutoff_m), kUm, "range of the tail"),
      Number<O>("density", Field(&O::density_kg_m3), kSi, "kg/m³"),
      Number<O>(
          "gravity_z_m_s2", [](auto& o) -> auto& { return o.gravity.z(); }, kSi, ""),
      Number<O>("dt_factor", Field(&O::dt_factor), kSi, "dt = f·t0"),
      Number<O>("dt_s", Field(&O::dt_s), kSi, "explicit step (0: from dt_factor)"),
      Number<O>("skin_um", Field(&O::skin_m), kUm, "neighbour-list skin (speed only)"),
      Integer<O>("sort_interval", Field(&O::sort_interval), 0, 1'000'000,
                 "must be in 0..1000000 (rebuilds between reorderings; 0 = never)",
                 "rebuilds between reorderings (0: never)"),
  };
  return table;
}

// The [scene] table of a spread scene (but its kind): every key of dem::SpreadOptions there.
const OptionTable<dem::SpreadOptions>& SpreadSceneTable() {
  using O = dem::SpreadOptions;
  constexpr std::int64_t kMin = std::numeric_limits<std::int64_t>::min();
  constexpr std::int64_t kMax = std::numeric_limits<std::int64_t>::max();
  static const OptionTable<O> table = {
      Integer<O>("particles", Field(&O::particles), kMin, kMax, "",
                 "the pile holds the scene's whole particle count"),
      Number<O>("width_y_um", Field(&O::width_y_m), kUm,
                "across the spreading direction, periodic"),
      Number<O>("supply_length_um", Field(&O::supply_length_m), kUm,
                "the pile's region ahead of the tool, x ∈ [0, this]"),
      Number<O>("build_length_um", Field(&O::build_length_m), kUm,
                "the build area, after the supply"),
      Number<O>("runout_um", Field(&O::runout_m), kUm,
                "plate past the build area; particles beyond it are removed"),
      Number<O>("margin_um", Field(&O::margin_m), kUm,
                "left out of the depth map at each end of the build area"),
      Number<O>("pixel_um", Field(&O::pixel_m), kUm,
                "the depth map's pixel (the X-ray pixel at the layer)"),
      Integer<O>("seed", Field(&O::seed), 0, kMax, "must be >= 0",
                 "radii and the pile's insertion"),
      Text<O>("material", Field(&O::material), "recorded with the depth map"),
      Number<O>(
          "median_radius_um", [](auto& o) -> auto& { return o.sizes.median_m; }, kUm,
          "log-normal radii: median of the untruncated distribution"),
      Number<O>(
          "sigma_ln", [](auto& o) -> auto& { return o.sizes.sigma_ln; }, kSi, "  σ of ln r"),
      Number<O>(
          "min_radius_um", [](auto& o) -> auto& { return o.sizes.min_m; }, kUm, "  lower cut"),
      Number<O>(
          "max_radius_um", [](auto& o) -> auto& { return o.sizes.max_m; }, kUm, "  upper cut"),
      Number<O>("final_ke_per_particle_j", Field(&O::final_ke_per_particle_j), kSi,
                "the layer has settled below this mean translational energy"),
      Number<O>("final_max_time_s", Field(&O::final_max_time_s), kSi,
                "and gives up settling after this much simulated time"),
      Number<O>("force_interval_s", Field(&O::force_interval_s), kSi,
                "the tool force is averaged and recorded at this interval"),
      Flag<O>("freeze", Field(&O::freeze),
              "freeze particles at rest away from the tool (dem/spread.h)"),
      Number<O>("freeze_behind_um", Field(&O::freeze_behind_m), kUm,
                "  behind the tool's rear, for good"),
      Number<O>("freeze_ahead_um", Field(&O::freeze_ahead_m), kUm,
                "  ahead of the moving front, until it comes near"),
      Number<O>("freeze_rest_speed_mm_s", Field(&O::freeze_rest_speed_m_s), kMmPerS,
                "  at rest: speed and r·|ω| below this"),
      Number<O>("freeze_rest_s", Field(&O::freeze_rest_s), kSi, "  for this long"),
  };
  return table;
}

// The [tool] table of a spread scene: every key of dem::ToolOptions.
const OptionTable<dem::ToolOptions>& ToolTable() {
  using O = dem::ToolOptions;
  static const OptionTable<O> table = {
      {"shape", "blade45 | blade90 | vblade | vblade_rigid | cylinder",
       [](TomlTable& t, O& o) {
         o.shape =
             dem::ParseToolShape(t.GetString("shape", dem::ToString(o.shape)), t.Where("shape"));
       },
       [](const O& o) { return nlohmann::json(dem::ToString(o.shape)); },
       [](const O& o) { return TomlString(dem::ToString(o.shape)); }},
      Number<O>("gap_um", Field(&O::gap_m), kUm, "the tool's lowest point above the plate"),
      Number<O>("speed_mm_s", Field(&O::speed_m_s), kMmPerS, "traverse velocity"),
      Number<O>("thickness_um", Field(&O::thickness_m), kUm, "blade45, blade90: plate thickness"),
      Number<O>("corner_radius_um", Field(&O::corner_radius_m), kUm,
                "vblade: radius of the lower corner"),
      Number<O>("cord_side_um", Field(&O::cord_side_m), kUm, "vblade: side of the square cord"),
      Number<O>("cylinder_radius_um", Field(&O::cylinder_radius_m), kUm, "cylinder"),
      Number<O>("modulus_mpa", Field(&O::modulus_pa), kMpa,
                "vblade's compliant edge (dem/tool.h): the cord's modulus"),
      Number<O>("modulus_scale", Field(&O::modulus_scale), kSi,
                "  scales it (1: unscaled, see dem/tool.h)"),
      Number<O>("free_length_um", Field(&O::free_length_m), kUm,
                "  cantilever free length (an assumption)"),
      Number<O>("strip_thickness_um", Field(&O::strip_thickness_m), kUm,
                "  cantilever thickness (an assumption)"),
      Number<O>("rubber_density", Field(&O::rubber_density_kg_m3), kSi, "  kg/m³"),
      Number<O>("slice_width_um", Field(&O::slice_width_m), kUm, "  slices across the width"),
      Number<O>("edge_damping_ratio", Field(&O::edge_damping_ratio), kSi,
                "  of each slice's oscillation"),
  };
  return table;
}

// Runs `check`; an InputError "<table>.<key> …" from it is re-thrown at that key's file and line.
template <typename Check>
void CheckAt(TomlTable& t, const std::string& table, Check&& check) {
  try {
    check();
  } catch (const InputError& e) {
    const std::string msg = e.what(), prefix = table + ".";
    const std::string key =
        msg.rfind(prefix, 0) == 0 ? msg.substr(prefix.size(), msg.find(' ') - prefix.size()) : "";
    throw InputError(t.Where(key) + ": " + msg);
  }
}

SceneConfig FromTable(toml::table& root, const std::string& name,
                      const std::vector<std::string>& overrides) {
  for (const std::string& o : overrides) ApplyTomlOverride(root, o);
  SceneConfig c;
  TomlTable top(root, name, "");
  if (auto s = top.Table("scene")) {
    c.scene.kind = dem::ParseSceneKind(s->GetString("kind", "settle"), s->Where("kind"));
    c.scene.particles = s->GetInt("particles", c.scene.particles);
    c.scene.width_x_m = 1e-6 * s->GetDouble("width_x_um", 1e6 * c.scene.width_x_m);
    c.scene.width_y_m = 1e-6 * s->GetDouble("width_y_um", 1e6 * c.scene.width_y_m);
    const std::int64_t seed = s->GetInt("seed", 1);
    if (seed < 0) s->Fail("seed", "must be >= 0");
    c.scene.seed = static_cast<std::uint64_t>(seed);
    c.scene.sizes.median_m = 1e-6 * s->GetDouble("median_radius_um", 1e6 * c.scene.sizes.median_m);
    c.scene.sizes.sigma_ln = s->GetDouble("sigma_ln", c.scene.sizes.sigma_ln);
    c.scene.sizes.min_m = 1e-6 * s->GetDouble("min_radius_um", 1e6 * c.scene.sizes.min_m);
    c.scene.sizes.max_m = 1e-6 * s->GetDouble("max_radius_um", 1e6 * c.scene.sizes.max_m);
    c.scene.speed_m_s = 1e-3 * s->GetDouble("speed_mm_s", 1e3 * c.scene.speed_m_s);
    c.scene.impact_angle_deg = s->GetDouble("impact_angle_deg", c.scene.impact_angle_deg);
    c.scene.pull_rate_n_s = s->GetDouble("pull_rate_n_s", c.scene.pull_rate_n_s);
    if (c.scene.kind == dem::SceneKind::kSpread) {
      dem::SpreadOptions& p = c.spread;
      ReadTable(SpreadSceneTable(), *s, p);
      c.scene.particles = p.particles;
      p.seed = c.scene.seed;
      p.sizes = c.scene.sizes;
    }
    s->CheckNoUnknownKeys();
    try {
      c.scene.Check();
    } catch (const InputError& e) {
      throw InputError(s->Where("kind") + ": " + e.what());
    }
  }
  if (auto d = top.Table("dem")) {
    ReadTable(DemTable(), *d, c.dem);
    d->CheckNoUnknownKeys();
    CheckAt(*d, "dem", [&] { c.dem.Check(); });
  }
  if (c.scene.kind == dem::SceneKind::kSpread) c.scene.ke_per_particle_j = 1e-18;  // the pile's
  if (auto s = top.Table("settle")) {
    c.scene.ke_per_particle_j = s->GetDouble("ke_per_particle_j", c.scene.ke_per_particle_j);
    c.scene.max_time_s = s->GetDouble("max_time_s", c.scene.max_time_s);
    c.scene.max_steps = s->GetInt("max_steps", c.scene.max_steps);
    if (c.scene.max_steps < 0) s->Fail("max_steps", "must be >= 0 (0: from max_time_s)");
    if (!(c.scene.ke_per_particle_j > 0)) s->Fail("ke_per_particle_j", "must be > 0 J");
    if (!(c.scene.max_time_s > 0)) s->Fail("max_time_s", "must be > 0 s");
    if (c.scene.kind == dem::SceneKind::kSpread) {
      const double gamma = s->GetDouble("surface_energy", 0.0);
      if (!(gamma >= 0 && gamma < 1000)) s->Fail("surface_energy", "must be in [0, 1000) mJ/m²");
      c.spread.pile_surface_energy_j_m2 = 1e-3 * gamma;
      c.spread.pile_rolling_friction = s->GetDouble("rolling_friction", -1.0);
      if (!(c.spread.pile_rolling_friction < 10))
        s->Fail("rolling_friction", "must be < 10 (< 0: dem.rolling_friction)");
    }
    s->CheckNoUnknownKeys();
  }
  c.spread.pile_ke_per_particle_j = c.scene.ke_per_particle_j;
  c.spread.pile_max_time_s = c.scene.max_time_s;
  c.spread.pile_max_steps = c.scene.max_steps;
  if (c.scene.kind == dem::SceneKind::kSpread) {
    dem::ToolOptions& t = c.spread.tool;
    if (auto s = top.Table("tool")) {
      ReadTable(ToolTable(), *s, t);
      s->CheckNoUnknownKeys();
      CheckAt(*s, "tool", [&] { t.Check(); });
    }
    try {
      c.spread.Check();
    } catch (const InputError& e) {
      throw InputError(name + ": " + e.what());
    }
  }
  if (auto o = top.Table("output")) {
    c.snapshot = o->GetBool("snapshot", c.snapshot);
    c.restart = o->GetBool("restart", c.restart);
    if (c.restart && c.scene.kind == dem::SceneKind::kSpread)
      o->Fail("restart", "is not available for the spread scene (its pile is stored as the bed)");
    o->CheckNoUnknownKeys();
  }
  top.CheckNoUnknownKeys();
  return c;
}

}  // namespace

SceneConfig ParseScene(const std::string& text, const std::string& name,
                       const std::vector<std::string>& overrides) {
  toml::table root = ParseTomlText(text, name);
  return FromTable(root, name, overrides);
}

SceneConfig LoadScene(const std::filesystem::path& path,
                      const std::vector<std::string>& overrides) {
  toml::table root = ParseTomlFile(path);
  return FromTable(root, path.string(), overrides);
}

namespace {

nlohmann::json SpreadSceneJson(const dem::SpreadOptions& p) {
  nlohmann::json j = TableJson(SpreadSceneTable(), p);
  j["kind"] = "spread";
  return j;
}

}  // namespace

nlohmann::json BedKeyJson(const SceneConfig& c) {
  nlohmann::json j = SceneToJson(c);
  j.erase("tool");
  j.erase("output");
  j["dem"].erase("surface_energy");
  if (c.spread.pile_rolling_friction >= 0) j["dem"].erase("rolling_friction");  // settle's
  for (const char* k : {"margin_um", "pixel_um", "material", "final_ke_per_particle_j",
                        "final_max_time_s", "force_interval_s", "freeze", "freeze_behind_um",
                        "freeze_ahead_um", "freeze_rest_speed_mm_s", "freeze_rest_s"}) {
    j["scene"].erase(k);
  }
  j["bed_format"] = 1;
  return j;
}

std::filesystem::path BedCacheDir(const std::filesystem::path& db_path) {
  const std::filesystem::path parent = db_path.parent_path();
  return (parent.empty() ? std::filesystem::path(".") : parent) / "spreadlab-cache" / "beds";
}

nlohmann::json SceneToJson(const SceneConfig& c) {
  const dem::SceneOptions& s = c.scene;
  const dem::DemOptions& o = c.dem;
  if (s.kind == dem::SceneKind::kSpread) {
    nlohmann::json j = SceneToJson([&] {
      SceneConfig d = c;
      d.scene.kind = dem::SceneKind::kSettle;
      return d;
    }());
    j["scene"] = SpreadSceneJson(c.spread);
    j["tool"] = TableJson(ToolTable(), c.spread.tool);
    j["settle"]["surface_energy"] = 1e3 * c.spread.pile_surface_energy_j_m2;
    // Only when set, so that the configs (and hashes) of scenes without it stay as they were.
    if (c.spread.pile_rolling_friction >= 0)
      j["settle"]["rolling_friction"] = c.spread.pile_rolling_friction;
    return j;
  }
  return {{"scene",
           {{"kind", dem::ToString(s.kind)},
            {"particles", s.particles},
            {"width_x_um", 1e6 * s.width_x_m},
            {"width_y_um", 1e6 * s.width_y_m},
            {"seed", s.seed},
            {"median_radius_um", 1e6 * s.sizes.median_m},
            {"sigma_ln", s.sizes.sigma_ln},
            {"min_radius_um", 1e6 * s.sizes.min_m},
            {"max_radius_um", 1e6 * s.sizes.max_m},
            {"speed_mm_s", 1e3 * s.speed_m_s},
            {"impact_angle_deg", s.impact_angle_deg},
            {"pull_rate_n_s", s.pull_rate_n_s}}},
          {"dem", TableJson(DemTable(), o)},
          {"settle",
           {{"ke_per_particle_j", s.ke_per_particle_j},
            {"max_time_s", s.max_time_s},
            {"max_steps", s.max_steps}}},
          {"output", {{"snapshot", c.snapshot}, {"restart", c.restart}}}};
}

const std::string& DefaultSpreadToml() {
  static const std::string kText =
      std::string(
          R"toml(# A spreading scene with every key and its default (spreadlab config defaults spread).
# Units at the boundary: µm, mm/s, mJ/m², kg/m³, MPa; SI inside.
[scene]
kind = "spread"
)toml") +
      TableToml(SpreadSceneTable(), dem::SpreadOptions{}) +
      R"toml(
[dem]
)toml" +
      TableToml(DemTable(), dem::DemOptions{}) + R"toml(
[tool]
)toml" +
      TableToml(ToolTable(), dem::ToolOptions{}) + R"toml(
[settle]
surface_energy = 0.0           # the pile's γ, mJ/m² (the stored bed leaves dem.surface_energy out)
rolling_friction = -1.0        # the pile's μ_R (< 0: dem.rolling_friction; ≥ 0: the bed leaves it out)
ke_per_particle_j = 1e-18      # the pile has settled below this mean translational energy
max_time_s = 0.5               # or after this much simulated time
max_steps = 0                  # or exactly this many steps (0: from max_time_s)

[output]
snapshot = true                # the final state (HDF5 + XDMF for ParaView)
restart = false                # not available for spread scenes
)toml";
  return kText;
}

}  // namespace spreadlab::pipeline
