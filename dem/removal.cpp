// Removal and freezing: particles past the sink or above the ceiling leave the run at a
// rebuild, walls can be taken away, and particles frozen in place or released again.

#include "dem/engine.h"
#include "layer/error.h"

namespace spreadlab::dem {

bool Engine::RemoveSunk() {
  const std::size_t n = p_.size();
  auto gone = [&](std::size_t i) { return p_.x[i].x() > sink_x_ || p_.x[i].z() > ceiling_z_; };
  bool any = false;
  for (std::size_t i = 0; i < n && !any; ++i) any = gone(i);
  if (!any) return false;
  std::vector<std::size_t> keep;
  keep.reserve(n);
  std::int64_t up = 0;
  for (std::size_t i = 0; i < n; ++i) {
    up += p_.x[i].z() > ceiling_z_;
    if (!gone(i)) keep.push_back(i);
  }
  ejected_ += up;
  // The list keeps the pairs of particles that stay, renumbered: the numbering keeps its order,
  // so rows stay ascending and the next BuildNeighbors carries their histories over by merging
  // (no stash by ids).
  if (!list_.start.empty()) {
    std::vector<std::int64_t> renumber(n, -1);
    for (std::size_t k = 0; k < keep.size(); ++k) renumber[keep[k]] = static_cast<std::int64_t>(k);
    std::size_t out = 0;
    for (std::size_t k = 0; k < keep.size(); ++k) {
      const std::size_t i = keep[k];
      const auto b = static_cast<std::size_t>(list_.start[i]),
                 e = static_cast<std::size_t>(list_.start[i + 1]);
      list_.start[k] = static_cast<std::int64_t>(out);
      for (std::size_t q = b; q < e; ++q) {
        const std::int64_t j = renumber[static_cast<std::size_t>(list_.partners[q])];
        if (j < 0) continue;
        list_.partners[out] = j;
        slots_.hist_t[out] = slots_.hist_t[q];
        slots_.hist_r[out] = slots_.hist_r[q];
        ++out;
      }
    }
    list_.start[keep.size()] = static_cast<std::int64_t>(out);
    list_.start.resize(keep.size() + 1);
    list_.partners.resize(out);
    slots_.hist_t.resize(out);
    slots_.hist_r.resize(out);
  }
  // Every per-particle array (stride values per particle) keeps the rows in `keep`, in order.
  auto compact = [&](auto& v, std::size_t stride) {
    for (std::size_t k = 0; k < keep.size(); ++k) {
      for (std::size_t c = 0; c < stride; ++c) v[k * stride + c] = v[keep[k] * stride + c];
    }
    v.resize(keep.size() * stride);
  };
  p_.ForEachArray([&](auto& a) { compact(a, 1); });
  compact(x_at_build_, 1);
  compact(wall_contacts_.hist_t, walls_.size());
  compact(wall_contacts_.hist_r, walls_.size());
  if (tool_) {
    compact(tool_contacts_.hist_t, 1);
    compact(tool_contacts_.hist_r, 1);
  }
  if (!frozen_.empty()) {
    compact(frozen_, 1);
    frozen_count_ = 0;
    for (std::uint8_t f : frozen_) frozen_count_ += f != 0 ? 1 : 0;
  }
  if (LiveMarksFit(n)) {  // the marks go with their particles
    compact(wall_contacts_.live, walls_.size());
    if (tool_) compact(tool_contacts_.live, 1);
  } else {
    MarkContactsLive();
  }
  removed_ += static_cast<std::int64_t>(n - keep.size());
  return true;
}

void Engine::RemoveWall(std::size_t k) {
  const std::size_t nw = walls_.size();
  if (k >= nw) throw InputError("no wall " + std::to_string(k) + " to remove");
  std::vector<Vec3> ht, hr;
  ht.reserve(p_.size() * (nw - 1));
  hr.reserve(p_.size() * (nw - 1));
  for (std::size_t i = 0; i < p_.size(); ++i) {
    for (std::size_t w = 0; w < nw; ++w) {
      if (w == k) continue;
      ht.push_back(wall_contacts_.hist_t[i * nw + w]);
      hr.push_back(wall_contacts_.hist_r[i * nw + w]);
    }
  }
  wall_contacts_.hist_t.swap(ht);
  wall_contacts_.hist_r.swap(hr);
  walls_.erase(walls_.begin() + static_cast<std::ptrdiff_t>(k));
  MarkContactsLive();
}

void Engine::SetFrozen(std::size_t i, std::uint8_t kind) {
  if (frozen_.empty()) {
    if (kind == 0) return;
    frozen_.assign(p_.size(), 0);
  }
  if ((frozen_[i] != 0) == (kind != 0)) {
    frozen_[i] = kind;
    return;
  }
  frozen_[i] = kind;
  blocks_.Invalidate();  // the thread blocks' work has changed
  if (kind != 0) {
    ++frozen_count_;
    p_.v[i].setZero();
    p_.w[i].setZero();
    masses_due_ = true;  // its contacts are now with a wall
  } else {
    --frozen_count_;
    rebuild_due_ = true;
  }
}

}  // namespace spreadlab::dem
