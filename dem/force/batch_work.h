#pragma once
// A thread's work area in the force loop: the batch of contacts being evaluated by the
// vectorised kernel (contact/batch.h), and the order their results are added in — the order one
// thread walking the rows would add them, so that the sums do not depend on the thread count.

#include <cstddef>
#include <vector>

#include "dem/contact/batch.h"
#include "dem/particles.h"

namespace spreadlab::dem {

// What an entry's result is: a pair within the thread's block (added to both particles), a
// pair across blocks (into its slot, phase A), a slot's result added to its row's particle
// (phase B), a wall contact or a tool contact.
enum EntryKind : std::uint8_t { kWithin, kToSlot, kFromSlot, kWall, kTool };

struct ToolHit {
  std::size_t i, slice;
  Vec3 f;  // on the particle
};

struct BatchWork {
  static constexpr int kEntries = 2 * contact::Batch::kSize;
  contact::Batch batch;
  // The order the results are added in: per entry, its particles, slot (or particle × wall),
  // lane (−1 for a result already in its slot) and kind. While `mixed`, the count of entries
  // of another kind than kWithin, is 0, entry e is lane e.
  std::size_t ei[kEntries], ej[kEntries], es[kEntries];
  int elane[kEntries];
  EntryKind ekind[kEntries];
  int entries = 0, mixed = 0;
  std::vector<ToolHit> tool_hits;   // this block's tool contacts, in particle order
  double force_s = 0, drift_s = 0;  // this thread's time in phase B and in drift, since the cut
  // The block's two largest squared displacements, of a drift in the force loop, and the time
  // it took.
  double moved_first = 0, moved_second = 0, fused_drift_s = 0;
};

}  // namespace spreadlab::dem
