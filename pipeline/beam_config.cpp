#include "pipeline/beam_config.h"

#include <sstream>

#include "layer/error.h"
#include "pipeline/config.h"

namespace spreadlab::pipeline {

const std::string& DefaultBeamToml() {
  static const std::string kText =
      R"toml(# spreadlab beam path (docs/xray_model.md). Every key is optional; these are the defaults.
# The hardware values are assumptions where the source does not state them.

[spectrum]
model = "birch_marshall"     # birch_marshall | kramers | mono
kv = 50.0                    # tube voltage, kV
takeoff_deg = 45.0           # take-off angle to the target surface, degrees
step_kev = 0.5               # energy bin width, keV
min_kev = 5.0                # lowest bin edge, keV
l_lines = true               # tungsten L lines (birch_marshall only)
l_line_scale = 1.0           # L vacancies per bremsstrahlung photon above the edge (assumption)
mono_kev = 30.0              # photon energy for model = "mono", keV

# Items in beam order; exactly one has layer = true. A [[path]] array replaces the whole
# default path. "plate" and "cover" name the items the beam calibration can fit.
[[path]]
name = "window"
material = "be"
thickness_um = 200.0
scatter_to_primary = 0.0     # uniform scatter background as a share of the primary

[[path]]
name = "layer"
layer = true

[[path]]
name = "plate"
material = "al6061"
thickness_um = 2000.0
scatter_to_primary = 0.0

[[path]]
name = "cover"
material = "cfrp"
thickness_um = 1000.0
scatter_to_primary = 0.0

[detector]
material = "csi"
thickness_um = 600.0
model = "escape_corrected"   # escape_corrected (escape fraction 1) | all_interacting (0)
# escape_fraction = 1.0      # share of escaping energy lost, in [0, 1]; overrides model
light_yield = 1.0            # cancels in T
gain = 1.0                   # cancels in T

[model]
min_bin_share = 1e-6         # drop spectral bins below this share of the detected signal
max_depth_um = 400.0         # extent of the inversion table, µm
table_step_um = 0.05         # largest depth step of the inversion table, µm

# User materials: a formula or mass fractions, and a density in kg/m³.
# [materials.tio2]
# formula = "TiO2"           # or: elements = { Ti = 0.5993, O = 0.4007 }
# density_kg_m3 = 4230.0
)toml";
  return kText;
}

namespace {

xray::BeamOptions FromTable(const toml::table& root, const std::string& name) {
  xray::BeamOptions b = xray::BeamOptions::Default();
  TomlTable top(root, name, "");
  if (auto mats = top.Table("materials")) {
    const xray::MaterialLibrary builtins;
    for (const std::string& mname : mats->Keys()) {
      auto m = mats->Table(mname);
      if (builtins.Has(mname)) {
        mats->Fail(mname, "is a built-in material; give yours another name");
      }
      const double rho = m->GetDouble("density_kg_m3", 0.0);
      if (!(rho > 0)) m->Fail("density_kg_m3", "is required and must be > 0 (kg/m³)");
      const double rho_g_cm3 = rho / 1000.0;
      const std::string what = m->Where("density_kg_m3");
      if (m->Has("formula")) {
        if (m->Has("elements")) m->Fail("elements", "give either formula or elements, not both");
        b.materials.Add(
            xray::MaterialFromFormula(mname, m->GetString("formula", ""), rho_g_cm3, what));
      } else if (auto el = m->Table("elements")) {
        std::map<std::string, double> fractions;
        for (const std::string& sym : el->Keys()) fractions[sym] = el->GetDouble(sym, 0.0);
        b.materials.Add(xray::MaterialFromFractions(mname, fractions, rho_g_cm3, what));
      } else {
        m->Fail("formula", "material needs formula = \"…\" or elements = { Sym = fraction, … }");
      }
      m->CheckNoUnknownKeys();
    }
  }
  if (auto s = top.Table("spectrum")) {
    b.spectrum.model = xray::ParseSpectrumModel(
        s->GetString("model", xray::ToString(b.spectrum.model)), s->Where("model"));
    b.spectrum.kv = s->GetDouble("kv", b.spectrum.kv);
    b.spectrum.takeoff_deg = s->GetDouble("takeoff_deg", b.spectrum.takeoff_deg);
    b.spectrum.step_kev = s->GetDouble("step_kev", b.spectrum.step_kev);
    b.spectrum.min_kev = s->GetDouble("min_kev", b.spectrum.min_kev);
    b.spectrum.l_lines = s->GetBool("l_lines", b.spectrum.l_lines);
    b.spectrum.l_line_scale = s->GetDouble("l_line_scale", b.spectrum.l_line_scale);
    b.spectrum.mono_kev = s->GetDouble("mono_kev", b.spectrum.mono_kev);
    s->CheckNoUnknownKeys();
    try {
      b.spectrum.Check();
    } catch (const InputError& e) {
      // Check() names the field as "spectrum.<key> …": report it at that key's line.
      const std::string msg = e.what();
      const std::string key =
          msg.rfind("spectrum.", 0) == 0 ? msg.substr(9, msg.find(' ') - 9) : "";
      throw InputError(s->Where(key) + ": " + msg);
    }
  }
  if (top.Has("path")) {
    b.path.clear();
    for (TomlTable& it : top.ArrayOfTables("path")) {
      xray::PathItem item;
      item.is_layer = it.GetBool("layer", false);
      item.name = it.GetString("name", item.is_layer ? "layer" : "");
      item.scatter_to_primary = it.GetDouble("scatter_to_primary", 0.0);
      if (!item.is_layer) {
        if (!it.Has("material")) it.Fail("material", "is required for a path item");
        if (!it.Has("thickness_um")) it.Fail("thickness_um", "is required for a path item (µm)");
        item.material = it.GetString("material", "");
        item.thickness_um = it.GetDouble("thickness_um", 0.0);
        if (!b.materials.Has(item.material)) {
          try {
            b.materials.Get(item.material);
          } catch (const InputError& e) {
            throw InputError(it.Where("material") + ": " + e.what());
          }
        }
        if (!(item.thickness_um >= 0 && item.thickness_um < 1e6)) {
          it.Fail("thickness_um", "must be in 0..1e6 µm");
        }
        if (item.name.empty()) item.name = item.material;
      }
      if (!(item.scatter_to_primary >= 0 && item.scatter_to_primary <= 10)) {
        it.Fail("scatter_to_primary", "must be in 0..10");
      }
      it.CheckNoUnknownKeys();
      b.path.push_back(item);
    }
  }
  if (auto d = top.Table("detector")) {
    b.detector.material = d->GetString("material", b.detector.material);
    if (!b.materials.Has(b.detector.material)) {
      try {
        b.materials.Get(b.detector.material);
      } catch (const InputError& e) {
        throw InputError(d->Where("material") + ": " + e.what());
      }
    }
    b.detector.thickness_um = d->GetDouble("thickness_um", b.detector.thickness_um);
    const std::string model = d->GetString("model", "escape_corrected");
    if (model == "escape_corrected") {
      b.detector.escape_fraction = 1.0;
    } else if (model == "all_interacting") {
      b.detector.escape_fraction = 0.0;
    } else {
      d->Fail("model", "must be escape_corrected or all_interacting");
    }
    b.detector.escape_fraction = d->GetDouble("escape_fraction", b.detector.escape_fraction);
    if (!(b.detector.escape_fraction >= 0 && b.detector.escape_fraction <= 1)) {
      d->Fail("escape_fraction", "must be in [0, 1]");
    }
    if (!(b.detector.thickness_um > 0)) d->Fail("thickness_um", "must be > 0 µm");
    b.detector.light_yield = d->GetDouble("light_yield", b.detector.light_yield);
    b.detector.gain = d->GetDouble("gain", b.detector.gain);
    if (!(b.detector.light_yield > 0)) d->Fail("light_yield", "must be > 0");
    if (!(b.detector.gain > 0)) d->Fail("gain", "must be > 0");
    d->CheckNoUnknownKeys();
  }
  if (auto m = top.Table("model")) {
    b.min_bin_share = m->GetDouble("min_bin_share", b.min_bin_share);
    b.max_depth_um = m->GetDouble("max_depth_um", b.max_depth_um);
    b.table_step_um = m->GetDouble("table_step_um", b.table_step_um);
    if (!(b.min_bin_share >= 0 && b.min_bin_share < 0.01))
      m->Fail("min_bin_share", "must be in [0, 0.01)");
    if (!(b.max_depth_um >= 1 && b.max_depth_um <= 1e5))
      m->Fail("max_depth_um", "must be in 1..1e5 µm");
    if (!(b.table_step_um >= 1e-4 && b.table_step_um <= 10))
      m->Fail("table_step_um", "must be in 1e-4..10 µm");
    m->CheckNoUnknownKeys();
  }
  top.CheckNoUnknownKeys();
  try {
    b.Check();
  } catch (const InputError& e) {
    throw InputError(name + ": " + e.what());
  }
  return b;
}

}  // namespace

xray::BeamOptions ParseBeam(const std::string& text, const std::string& name) {
  return FromTable(ParseTomlText(text, name), name);
}

xray::BeamOptions LoadBeam(const std::optional<std::filesystem::path>& path) {
  if (!path) return xray::BeamOptions::Default();
  return FromTable(ParseTomlFile(*path), path->string());
}

nlohmann::json BeamToJson(const xray::BeamOptions& b, const std::string& layer_material) {
  nlohmann::json j;
  j["spectrum"] = {{"model", xray::ToString(b.spectrum.model)},
                   {"kv", b.spectrum.kv},
                   {"takeoff_deg", b.spectrum.takeoff_deg},
                   {"step_kev", b.spectrum.step_kev},
                   {"min_kev", b.spectrum.min_kev},
                   {"l_lines", b.spectrum.l_lines},
                   {"l_line_scale", b.spectrum.l_line_scale},
                   {"mono_kev", b.spectrum.mono_kev}};
  j["path"] = nlohmann::json::array();
  std::set<std::string> used = {b.detector.material};
  if (!layer_material.empty()) used.insert(layer_material);
  for (const xray::PathItem& it : b.path) {
    nlohmann::json item = {{"name", it.name}, {"scatter_to_primary", it.scatter_to_primary}};
    if (it.is_layer) {
      item["layer"] = true;
    } else {
      item["material"] = it.material;
      item["thickness_um"] = it.thickness_um;
      used.insert(it.material);
    }
    j["path"].push_back(item);
  }
  j["detector"] = {{"material", b.detector.material},
                   {"thickness_um", b.detector.thickness_um},
                   {"escape_fraction", b.detector.escape_fraction},
                   {"light_yield", b.detector.light_yield},
                   {"gain", b.detector.gain}};
  j["model"] = {{"min_bin_share", b.min_bin_share},
                {"max_depth_um", b.max_depth_um},
                {"table_step_um", b.table_step_um}};
  // The compositions of the materials the path uses, so the record is self-contained.
  nlohmann::json mats = nlohmann::json::object();
  for (const std::string& name : used) {
    const xray::Material& m = b.materials.Get(name);
    nlohmann::json el = nlohmann::json::object();
    for (const auto& e : m.elements) el[std::to_string(e.z)] = e.mass_fraction;
    mats[name] = {{"density_kg_m3", m.density_g_cm3 * 1000.0}, {"elements_by_z", el}};
  }
  j["materials"] = mats;
  return j;
}

std::string FittedBeamToml(const std::string& start_text, const std::string& start_name,
                           const xray::BeamOptions& fitted, const std::string& header) {
  toml::table root = ParseTomlText(start_text, start_name);
  if (!root.contains("spectrum")) root.insert("spectrum", toml::table{});
  toml::table& sp = *root["spectrum"].as_table();
  sp.insert_or_assign("kv", fitted.spectrum.kv);
  sp.insert_or_assign("takeoff_deg", fitted.spectrum.takeoff_deg);
  if (!root.contains("detector")) root.insert("detector", toml::table{});
  toml::table& det = *root["detector"].as_table();
  det.insert_or_assign("escape_fraction", fitted.detector.escape_fraction);
  toml::array path;
  for (const xray::PathItem& it : fitted.path) {
    toml::table t;
    t.insert("name", it.name);
    if (it.is_layer) {
      t.insert("layer", true);
    } else {
      t.insert("material", it.material);
      t.insert("thickness_um", it.thickness_um);
    }
    t.insert("scatter_to_primary", it.scatter_to_primary);
    path.push_back(std::move(t));
  }
  root.insert_or_assign("path", std::move(path));
  std::ostringstream out;
  out << header << root << "\n";
  return out.str();
}

}  // namespace spreadlab::pipeline
