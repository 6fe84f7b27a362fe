#pragma once
// The force loop's thread blocks. Thread b takes the particles [block[b], block[b + 1]), cut so
// that each has its thread's share of the modelled work (its rows' slots, those within reach at
// the last rebuild weighted as the lanes they become, a share for each particle that moves and
// its wall and tool contacts), so that dense or frozen parts of the domain do not leave a thread
// idle; move_block likewise for drift and kick (the particles that move). The shares follow
// each thread's measured speed, since one core can run slower than the other for seconds or
// minutes on end; the
// results do not depend on the cut, only the time does.
//
// A contact whose partner lies in a later block is computed first into its slot (phase A of the
// force loop); `cross` lists those slots, and `cross_in` the same by partner.

#include <cstdint>
#include <utility>
#include <vector>

#include "dem/neighbor/neighbor_list.h"

namespace spreadlab::dem {

// What a particle's share of the force loop's work is estimated from.
struct BlockWorkModel {
  const NeighborRows* rows = nullptr;
  const std::vector<std::uint32_t>* near = nullptr;      // per row, its slots within reach (may be
                                                         // empty: after a restart)
  const std::uint8_t* frozen = nullptr;                  // null: none is frozen
  const std::vector<std::uint8_t>* wall_live = nullptr;  // per particle × wall
  std::size_t walls = 0;
  const std::vector<std::uint8_t>* tool_live = nullptr;  // per particle (empty: no tool)
};

class ThreadBlocks {
 public:
  std::vector<std::size_t> block, move_block;
  // The slots (row, slot) whose partner lies in a later block, in slot order; the same slots by
  // partner m ≥ block[1]: cross_in[cross_in_start[m − block[1]] .. cross_in_start[m − block[1] +
  // 1]), ascending (the contacts phase B adds to m first).
  std::vector<std::pair<std::size_t, std::size_t>> cross;
  std::vector<std::int64_t> cross_in_start;
  std::vector<std::size_t> cross_in;

  // Whether the blocks are cut for this many threads (false after Invalidate).
  bool CutFor(std::size_t threads) const { return cut_for_ == threads; }
  // The blocks must be cut again: the list was rebuilt, or the frozen set or the shares changed.
  void Invalidate() { cut_for_ = 0; }
  // Fixed shares instead of measured ones (for tests: one per thread, summing to 1; empty:
  // measured again).
  void FixShares(std::vector<double> shares);
  // The force loop's shares now (the fixed ones while shares_fixed()).
  const std::vector<double>& shares() const { return force_share_; }
  bool shares_fixed() const { return shares_fixed_; }

  // Cuts the n particles into `threads` blocks, first moving the shares towards the threads'
  // speeds from the seconds each took for its share since the last cut (force_s(t) in the
  // force loop, drift_s(t) in the drift); then lists the contacts across blocks.
  template <typename ForceSeconds, typename DriftSeconds>
  void Cut(std::size_t n, std::size_t threads, const BlockWorkModel& model, ForceSeconds&& force_s,
           DriftSeconds&& drift_s) {
    if (force_share_.size() != threads || drift_share_.size() != threads) {
      force_share_.assign(threads, 1.0 / static_cast<double>(threads));
      drift_share_ = force_share_;
    } else if (!shares_fixed_ && threads > 1) {
      FollowSpeeds(force_share_, force_s);
      FollowSpeeds(drift_share_, drift_s);
    }
    CutByModel(n, model);
    ListCrossContacts(n, *model.rows);
    cut_for_ = threads;
  }

  // This thread's particles of [0, n) in a parallel region (drift and kick): its share of the
  // particles that move, as cut with the force loop's blocks, or an even share if there is none.
  std::pair<std::size_t, std::size_t> ThreadRange(std::size_t n) const;

 private:
  // New shares for threads that took busy(t) seconds for share[t] of the work: each thread's
  // speed is share / busy, and the shares move halfway towards those that equal the times
  // (halfway against the noise of one interval). Kept above a tenth of an even share.
  template <typename Busy>
  static void FollowSpeeds(std::vector<double>& share, Busy&& busy) {
    const std::size_t n = share.size();
    double sum = 0;
    for (std::size_t t = 0; t < n; ++t) {
      if (!(busy(t) > 0)) return;  // nothing measured
      sum += share[t] / busy(t);
    }
    double total = 0;
    for (std::size_t t = 0; t < n; ++t) {
      share[t] =
          std::max(0.1 / static_cast<double>(n), 0.5 * share[t] + 0.5 * share[t] / busy(t) / sum);
      total += share[t];
    }
    for (double& x : share) x /= total;
  }
  void CutByModel(std::size_t n, const BlockWorkModel& model);
  void ListCrossContacts(std::size_t n, const NeighborRows& rows);

  std::vector<double> force_share_, drift_share_;  // per thread, its share of the work
  bool shares_fixed_ = false;
  std::size_t cut_for_ = 0;
  std::vector<std::int64_t> next_;  // scratch of ListCrossContacts
};

}  // namespace spreadlab::dem
