#include "dem/run_law.h"

#include <cmath>

#include "dem/contact/adhesion.h"

namespace spreadlab::dem {

RunLaw RunLaw::Make(const DemOptions& o, double min_radius_m) {
  RunLaw l;
  l.dt = ChooseTimeStep(o, min_radius_m);
  l.damping_ratio = DampingRatio(o);
  l.k_t = TangentialStiffness(o);
  l.k_r = o.rolling_stiffness_ratio * l.k_t;
  const double gamma = o.surface_energy_j_m2;
  l.adhesion = gamma > 0;
  l.rolling = o.rolling_friction > 0;
  l.search_extra = (l.adhesion ? o.adhesion_cutoff_m : 0.0) + o.skin_m;
  // (As the difference, not the cut-off itself: the list's rows count their partners within
  // exactly this reach.)
  l.contact_extra = l.search_extra - o.skin_m;
  const double two_zeta = 2.0 * l.damping_ratio;
  l.batch =
      contact::BatchLaw{.k_n = o.stiffness_n_m,
                        .k_t = l.k_t,
                        .k_r = l.k_r,
                        .dt = l.dt.dt_s,
                        .damp_n = two_zeta * std::sqrt(o.stiffness_n_m),
                        .damp_t = o.tangential_damping ? two_zeta * std::sqrt(l.k_t) : 0.0,
                        .damp_r = two_zeta * std::sqrt(l.k_r),
                        .friction = o.friction,
                        .rolling_friction = o.rolling_friction,
                        .pull_off_per_r = contact::PullOffForce(gamma, 1.0),
                        .join_gap = l.adhesion ? contact::AdhesionJoinGap(o.hamaker_j, gamma) : 0.0,
                        .hamaker_over_6 = o.hamaker_j / 6.0,
                        .cutoff = o.adhesion_cutoff_m};
  return l;
}

}  // namespace spreadlab::dem
