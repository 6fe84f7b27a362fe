#pragma once
// The contact state the force loop keeps between steps: per slot of the neighbour list (a pair
// within reach + skin), its tangential and rolling history, its state at the last evaluation,
// the pair's constants and, for contacts across thread blocks, its force and torques; per
// particle × wall and per particle for the tool, their histories. Histories follow the list
// through rebuilds and removals (carried over by index: a removal renumbers the list in order)
// and through reorderings (stashed by particle ids).

#include <cstdint>
#include <unordered_map>
#include <utility>
#include <vector>

#include "dem/neighbor/neighbor_list.h"
#include "dem/particles.h"

namespace spreadlab::dem {

// A slot's state from the last force evaluation: no force (then no history either; the slot's
// force and torques are stale and not read), attracting (adhesion range, not touching) or
// touching; stale until the first evaluation after a rebuild. Stored as this enum, not as
// std::uint8_t: a store through an unsigned char may change any object as far as the compiler
// knows, one through an enum only that enum's, so the force loop need not reload around it.
enum PairState : std::uint8_t { kNoForce = 0, kAttracting = 1, kTouching = 2, kStale = 3 };
static_assert(kTouching == kAttracting + 1, "the force loop sets the state by an addition");

struct PairSlots {
  std::vector<Vec3> hist_t, hist_r;  // tangential and rolling history (m)
  std::vector<PairState> state;
  // For contacts across thread blocks only: the force on i and the torques on i and j.
  std::vector<Vec3> f, ti, tj;
  struct Pair {
    double r_eff, sqrt_m_eff;  // reduced radius (m), √(the contact's mass) (√kg)
  };
  std::vector<Pair> pair;

  // Sizes the per-slot arrays for `rows` (the histories must already match it) and fills the
  // pairs' constants, once per list instead of once per step; every state becomes kStale.
  // `frozen` (null: none is) as for PairMass.
  void Prepare(const NeighborRows& rows, const Particles& p, const std::uint8_t* frozen);
  // The pairs' masses again, after particles were frozen.
  void SetMasses(const NeighborRows& rows, const Particles& p, const std::uint8_t* frozen);
};

// The mass a contact's dashpots are set from (kg): the reduced mass m_i m_j / (m_i + m_j) of two
// particles that move, or the moving particle's own mass against a frozen one — a frozen
// particle is an immovable wall for its partners (DESIGN.md: infinite mass, like a plane wall),
// so its finite mass would under-damp the contact by √(1 + m_i / m_j).
inline double PairMass(const Particles& p, std::size_t i, std::size_t j,
                       const std::uint8_t* frozen) {
  if (frozen && frozen[j]) return p.m[i];
  if (frozen && frozen[i]) return p.m[j];
  return p.m[i] * p.m[j] / (p.m[i] + p.m[j]);
}

// Contact histories by the ids of their pairs, while particles are reordered.
using StashedHistory = std::unordered_map<std::uint64_t, std::pair<Vec3, Vec3>>;

// Moves the non-zero histories of `rows` into `stash` by ids and drops the list (before the
// particles are reordered; the next rebuild takes them back).
void StashHistory(NeighborRows& rows, const PairSlots& slots, const std::vector<std::int64_t>& ids,
                  StashedHistory& stash);

// The histories of the slots of `now`: from `stash` by ids if it holds any, else from `old`
// (the same particle numbering, both lists' rows ascending), else zero. Into hist_t, hist_r.
void CarryHistory(const NeighborRows& old, const PairSlots& slots, const StashedHistory& stash,
                  const std::vector<std::int64_t>& ids, const NeighborRows& now,
                  std::vector<Vec3>& hist_t, std::vector<Vec3>& hist_r);

// Per particle × wall (or per particle, for the tool): the histories of its contact, and a
// mark that is 0 only if both are zero (1 may still hold zeros), so that a particle away from
// the walls and the tool costs a byte test each, not six vector compares.
struct SurfaceContacts {
  std::vector<Vec3> hist_t, hist_r;
  std::vector<std::uint8_t> live;
};

}  // namespace spreadlab::dem
