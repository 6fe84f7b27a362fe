#include "dem/options.h"

#include <cmath>
#include <cstdio>
#include <numbers>

#include "dem/contact/normal.h"
#include "dem/contact/tangential.h"
#include "layer/error.h"

namespace spreadlab::dem {

void DemOptions::Check() const {
  auto bad = [](const std::string& field, const std::string& range) {
    throw InputError("dem." + field + " must be " + range);
  };
  if (!(stiffness_n_m > 0 && stiffness_n_m < 1e9)) bad("stiffness_n_m", "in (0, 1e9) N/m");
  if (!(restitution > 0 && restitution <= 1)) bad("restitution", "in (0, 1]");
  if (!(friction >= 0 && friction < 10)) bad("friction", "in [0, 10)");
  if (!(rolling_friction >= 0 && rolling_friction < 10)) bad("rolling_friction", "in [0, 10)");
  if (!(poisson >= 0 && poisson < 0.5)) bad("poisson", "in [0, 0.5)");
  if (!(rolling_stiffness_ratio > 0)) bad("rolling_stiffness_ratio", "> 0");
  if (!(surface_energy_j_m2 >= 0 && surface_energy_j_m2 < 10))
    bad("surface_energy", "in [0, 10000) mJ/m²");
  if (!(hamaker_j > 0)) bad("hamaker_j", "> 0 J");
  if (!(adhesion_cutoff_m > 0)) bad("adhesion_cutoff_um", "> 0");
  if (!(density_kg_m3 > 0)) bad("density", "> 0 kg/m³");
  if (!gravity.allFinite()) bad("gravity_z_m_s2", "finite");
  if (!(dt_factor > 0 && dt_factor < 2)) bad("dt_factor", "in (0, 2)");
  if (!(dt_s >= 0)) bad("dt_s", ">= 0 s");
  if (!(skin_m > 0)) bad("skin_um", "> 0");
  if (!(sort_interval >= 0)) bad("sort_interval", ">= 0");
  // The pull-off force alone compresses a wall contact by 4πγr/k_N, a fraction 4πγ/k_N of the
  // radius whatever its size: beyond half a radius the law is far outside its range and the
  // bed collapses into itself or blows apart.
  const double squeeze = 4 * std::numbers::pi * surface_energy_j_m2 / stiffness_n_m;
  if (squeeze > 0.5) {
    char buf[320];
    std::snprintf(buf, sizeof buf,
                  "dem.surface_energy %.4g mJ/m² with dem.stiffness_n_m %.4g N/m: the adhesion "
                  "alone would compress a contact by %.2f radii (4πγ/k_N); raise "
                  "dem.stiffness_n_m to at least %.4g N/m or lower dem.surface_energy",
                  1e3 * surface_energy_j_m2, stiffness_n_m, squeeze,
                  8 * std::numbers::pi * surface_energy_j_m2);
    throw InputError(buf);
  }
}

double DampingRatio(const DemOptions& o) {
  // ζ depends on e only: evaluate the damping for k = m = 1.
  const double d = o.damping == DampingModel::kSource
                       ? contact::DampingFromRestitution(o.restitution, 1.0, 1.0)
                       : contact::DampingForRealisedRestitution(o.restitution, 1.0, 1.0);
  return d / 2.0;
}

double TangentialStiffness(const DemOptions& o) {
  return o.stiffness_n_m * contact::TangentialStiffnessRatio(o.poisson);
}

TimeStep ChooseTimeStep(const DemOptions& o, double min_radius_m) {
  o.Check();
  TimeStep t;
  const double m_min = 4.0 / 3.0 * std::numbers::pi * std::pow(min_radius_m, 3) * o.density_kg_m3;
  t.t0_s = std::sqrt(m_min / o.stiffness_n_m);
  const double m_eff = 0.5 * m_min;  // two of the lightest
  const double k_t = TangentialStiffness(o);
  const double w_n = std::sqrt(o.stiffness_n_m / m_eff);
  const double w_t = o.friction > 0 ? std::sqrt(3.5 * k_t / m_eff) : 0.0;
  const double w_r =
      o.rolling_friction > 0 ? std::sqrt(3.5 * o.rolling_stiffness_ratio * k_t / m_eff) : 0.0;
  const double w = std::max({w_n, w_t, w_r});
  const double zeta = DampingRatio(o);
  t.critical_s = 2.0 * (std::sqrt(1.0 + zeta * zeta) - zeta) / w;
  t.dt_s = o.dt_s > 0 ? o.dt_s : o.dt_factor * t.t0_s;
  if (t.dt_s > t.critical_s) {
    char buf[256];
    std::snprintf(
        buf, sizeof buf,
        "dem time step %.4g s is above the critical step %.4g s (= %.3f t0, t0 = %.4g s for "
        "the smallest radius %.4g m); lower dem.dt_s or dem.dt_factor below %.3f",
        t.dt_s, t.critical_s, t.critical_s / t.t0_s, t.t0_s, min_radius_m, t.critical_s / t.t0_s);
    throw InputError(buf);
  }
  return t;
}

}  // namespace spreadlab::dem
