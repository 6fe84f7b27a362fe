#include "dem/force/pair_slots.h"

#include <cmath>

#include "dem/parallel.h"

namespace spreadlab::dem {

namespace {

// Exactly Vec3::isZero(0) (−0 is zero, NaN is not), without its general-precision machinery.
[[gnu::always_inline]] inline bool AllZero(const Vec3& v) {
  return v.x() == 0 && v.y() == 0 && v.z() == 0;
}

std::uint64_t PairKey(std::int64_t id_a, std::int64_t id_b) {
  const auto a = static_cast<std::uint64_t>(id_a), b = static_cast<std::uint64_t>(id_b);
  return a < b ? (a << 32 | b) : (b << 32 | a);
}

}  // namespace

void PairSlots::Prepare(const NeighborRows& rows, const Particles& p, const std::uint8_t* frozen) {
  const std::size_t slots = rows.partners.size();
  // A slot's force and torques are read only when its state says so: no zeroing.
  f.resize(slots);
  ti.resize(slots);
  tj.resize(slots);
  state.assign(slots, kStale);  // may hold a carried-over history
  pair.resize(slots);
  SetMasses(rows, p, frozen);
}

void PairSlots::SetMasses(const NeighborRows& rows, const Particles& p,
                          const std::uint8_t* frozen) {
  const std::size_t n = p.size();
#pragma omp parallel for schedule(dynamic, 512) if (n >= kParallelMin)
  for (std::size_t i = 0; i < n; ++i) {
    for (std::int64_t k = rows.start[i]; k < rows.start[i + 1]; ++k) {
      const auto s = static_cast<std::size_t>(k);
      const auto j = static_cast<std::size_t>(rows.partners[s]);
      pair[s] = {p.r[i] * p.r[j] / (p.r[i] + p.r[j]), std::sqrt(PairMass(p, i, j, frozen))};
    }
  }
}

void StashHistory(NeighborRows& rows, const PairSlots& slots, const std::vector<std::int64_t>& ids,
                  StashedHistory& stash) {
  if (rows.start.empty()) return;  // already stashed
  for (std::size_t i = 0; i + 1 < rows.start.size(); ++i) {
    for (std::int64_t k = rows.start[i]; k < rows.start[i + 1]; ++k) {
      const auto s = static_cast<std::size_t>(k);
      if (AllZero(slots.hist_t[s]) && AllZero(slots.hist_r[s])) continue;
      stash[PairKey(ids[i], ids[static_cast<std::size_t>(rows.partners[s])])] = {slots.hist_t[s],
                                                                                 slots.hist_r[s]};
    }
  }
  rows.start.clear();
  rows.partners.clear();
}

void CarryHistory(const NeighborRows& old, const PairSlots& slots, const StashedHistory& stash,
                  const std::vector<std::int64_t>& ids, const NeighborRows& now,
                  std::vector<Vec3>& hist_t, std::vector<Vec3>& hist_r) {
  const std::size_t n = now.start.empty() ? 0 : now.start.size() - 1;
  const std::vector<std::int64_t>& start = now.start;
  const std::vector<std::int64_t>& nbr = now.partners;
  hist_t.resize(nbr.size());  // every slot is written below, once
  hist_r.resize(nbr.size());
#pragma omp parallel for schedule(dynamic, 512) if (n >= kParallelMin)
  for (std::size_t i = 0; i < n; ++i) {
    if (!stash.empty()) {
      for (std::int64_t k = start[i]; k < start[i + 1]; ++k) {
        const auto s = static_cast<std::size_t>(k);
        const auto it = stash.find(PairKey(ids[i], ids[static_cast<std::size_t>(nbr[s])]));
        const bool found = it != stash.end();
        hist_t[s] = found ? it->second.first : Vec3::Zero();
        hist_r[s] = found ? it->second.second : Vec3::Zero();
      }
    } else if (!old.start.empty()) {
      std::int64_t o = old.start[i];
      const std::int64_t o_end = old.start[i + 1];
      for (std::int64_t k = start[i]; k < start[i + 1]; ++k) {
        const auto s = static_cast<std::size_t>(k);
        const std::int64_t j = nbr[s];
        while (o < o_end && old.partners[static_cast<std::size_t>(o)] < j) ++o;
        if (o < o_end && old.partners[static_cast<std::size_t>(o)] == j) {
          hist_t[s] = slots.hist_t[static_cast<std::size_t>(o)];
          hist_r[s] = slots.hist_r[static_cast<std::size_t>(o)];
        } else {
          hist_t[s].setZero();
          hist_r[s].setZero();
        }
      }
    } else {
      for (std::int64_t k = start[i]; k < start[i + 1]; ++k) {
        hist_t[static_cast<std::size_t>(k)].setZero();
        hist_r[static_cast<std::size_t>(k)].setZero();
      }
    }
  }
}

}  // namespace spreadlab::dem
