#pragma once
// The constants of one run, made once from its options and smallest radius: the time step, the
// springs and dashpots of the contact law as the batch kernel takes them, the reach of contact
// beyond touching (the adhesion range) and of the neighbour list, and which parts of the law the
// run needs (DESIGN.md: no adhesion kernel when γ = 0, no rolling term when μ_R = 0).

#include "dem/contact/batch.h"
#include "dem/options.h"

namespace spreadlab::dem {

struct RunLaw {
  TimeStep dt;
  double damping_ratio = 0;  // ζ of every dashpot
  double k_t = 0, k_r = 0;   // tangential and rolling springs (N/m)
  contact::BatchLaw batch{};
  bool adhesion = false;  // γ > 0
  bool rolling = false;   // μ_R > 0
  // The adhesion range beyond touching, as (range + skin) − skin (m): the reach at which the
  // list counts a pair as near, for the force loop's work estimate.
  double contact_extra = 0;
  double search_extra = 0;  // the neighbour list's reach beyond r_i + r_j: that + the skin (m)

  // Throws InputError if the options are out of range or the time step above its limit.
  static RunLaw Make(const DemOptions& o, double min_radius_m);
};

}  // namespace spreadlab::dem
