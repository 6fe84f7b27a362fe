#include "dem/force/blocks.h"

#include <omp.h>

namespace spreadlab::dem {

namespace {

// Cuts [0, n) into share.size() contiguous ranges, block b holding about share[b] of the total
// work(i): out[b] is the first particle of block b, out[blocks] = n.
template <typename Work>
void CutByWork(std::size_t n, const std::vector<double>& share, Work&& work,
               std::vector<std::size_t>& out) {
  const std::size_t blocks = share.size();
  std::int64_t total = 0;
  for (std::size_t i = 0; i < n; ++i) total += work(i);
  out.assign(blocks + 1, n);
  out[0] = 0;
  std::size_t b = 1;
  std::int64_t sum = 0;
  double until = share[0] * static_cast<double>(total);  // the work before block b
  for (std::size_t i = 0; i < n && b < blocks; ++i) {
    // Block b starts at the first particle at or past its blocks' shares of the total.
    while (b < blocks && static_cast<double>(sum) >= until) {
      out[b] = i;
      until += share[b++] * static_cast<double>(total);
    }
    sum += work(i);
  }
}

}  // namespace

void ThreadBlocks::FixShares(std::vector<double> shares) {
  shares_fixed_ = !shares.empty();
  force_share_ = shares;
  drift_share_ = std::move(shares);
  cut_for_ = 0;
}

void ThreadBlocks::CutByModel(std::size_t n, const BlockWorkModel& model) {
  // A particle's work in units of one slot of its row out of reach (a distance test): each
  // slot, several more for one within reach at the last rebuild (a lane: its fill, the contact
  // law and the scatter of its results), and a few for a particle that moves (its start
  // values, walls, tool and integration). A moving particle's contacts with walls and the tool
  // at the last step are lanes too (after a reordering or a removal the marks go with their
  // particles; set all, as after a restart, they add the same to every moving particle).
  constexpr std::int64_t kMoving = 3, kNear = 8;
  const std::vector<std::int64_t>& start = model.rows->start;
  const std::vector<std::uint32_t>& near = *model.near;
  const bool have_near = near.size() == n;  // (not after reading a restart)
  const std::uint8_t* const frozen = model.frozen;
  const std::size_t nw = model.walls;
  const std::vector<std::uint8_t>& wall_live = *model.wall_live;
  const std::vector<std::uint8_t>& tool_live = *model.tool_live;
  const bool have_tool = tool_live.size() == n;
  CutByWork(
      n, force_share_,
      [&](std::size_t i) {
        const std::int64_t slots = start[i + 1] - start[i] + (have_near ? kNear * near[i] : 0);
        if (frozen && frozen[i]) return slots;
        std::int64_t lanes = have_tool ? tool_live[i] : 0;
        for (std::size_t k = 0; k < nw; ++k) lanes += wall_live[i * nw + k];
        return slots + kMoving + kNear * lanes;
      },
      block);
  // Integration: the particles that move (a frozen one costs a byte test).
  CutByWork(
      n, drift_share_, [&](std::size_t i) -> std::int64_t { return frozen && frozen[i] ? 1 : 16; },
      move_block);
}

void ThreadBlocks::ListCrossContacts(std::size_t n, const NeighborRows& rows) {
  const std::size_t blocks = block.size() - 1;
  const std::vector<std::int64_t>& start = rows.start;
  const std::vector<std::int64_t>& nbr = rows.partners;
  cross.clear();
  for (std::size_t b = 0; b + 1 < blocks; ++b) {
    const std::size_t b_hi = block[b + 1];
    for (std::size_t i = block[b]; i < b_hi; ++i) {
      for (std::int64_t k = start[i]; k < start[i + 1]; ++k) {
        if (static_cast<std::size_t>(nbr[static_cast<std::size_t>(k)]) >= b_hi)
          cross.push_back({i, static_cast<std::size_t>(k)});
      }
    }
  }
  // The same slots by partner (from block 1 on), ascending slot for each: cross is in slot
  // order, and a counting sort keeps it.
  const std::size_t m0 = blocks > 1 ? block[1] : n;
  cross_in_start.assign(n - m0 + 1, 0);
  for (const auto& c : cross) ++cross_in_start[static_cast<std::size_t>(nbr[c.second]) - m0 + 1];
  for (std::size_t m = 0; m + m0 < n; ++m) cross_in_start[m + 1] += cross_in_start[m];
  cross_in.resize(cross.size());
  next_.assign(cross_in_start.begin(), cross_in_start.end() - 1);  // per partner, its next place
  for (const auto& c : cross) {
    cross_in[static_cast<std::size_t>(next_[static_cast<std::size_t>(nbr[c.second]) - m0]++)] =
        c.second;
  }
}

std::pair<std::size_t, std::size_t> ThreadBlocks::ThreadRange(std::size_t n) const {
  const auto threads = static_cast<std::size_t>(omp_get_num_threads());
  const auto t = static_cast<std::size_t>(omp_get_thread_num());
  if (move_block.size() == threads + 1 && move_block.back() == n)
    return {move_block[t], move_block[t + 1]};
  return {n * t / threads, n * (t + 1) / threads};
}

}  // namespace spreadlab::dem
