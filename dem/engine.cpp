#include "dem/engine.h"

#include <omp.h>

#include <algorithm>
#include <chrono>
#include <cmath>

#include "dem/integrate/drift.h"
#include "dem/neighbor/reorder.h"
#include "dem/parallel.h"
#include "layer/error.h"

namespace spreadlab::dem {

Engine::Engine(const DemOptions& options, Box box, std::vector<Plane> walls, Particles particles)
    : o_(options), image_(box), walls_(std::move(walls)), p_(std::move(particles)) {
  o_.Check();
  if (p_.size() == 0) throw InputError("the scene has no particles");
  for (int a = 0; a < 3; ++a) {
    if (!(image_.box.hi[a] > image_.box.lo[a]))
      throw InputError("the domain box is empty along an axis");
  }
  double r_min = p_.r[0];
  for (double r : p_.r) r_min = std::min(r_min, r);
  law_ = RunLaw::Make(o_, r_min);
  for (Plane& w : walls_) w.normal.normalize();
  for (Vec3& x : p_.x) image_.Wrap(x);
  wall_contacts_.hist_t.assign(p_.size() * walls_.size(), Vec3::Zero());
  wall_contacts_.hist_r.assign(p_.size() * walls_.size(), Vec3::Zero());
  MarkContactsLive();
  BuildNeighbors();
  ComputeForcesDispatch();
}

void Engine::MarkContactsLive() {
  wall_contacts_.live.assign(p_.size() * walls_.size(), 1);
  tool_contacts_.live.assign(tool_ ? p_.size() : 0, 1);
}

bool Engine::LiveMarksFit(std::size_t n) const {
  return wall_contacts_.live.size() == n * walls_.size() &&
         tool_contacts_.live.size() == (tool_ ? n : 0);
}

void Engine::BuildNeighbors() {
  if (p_.size() == 0) {  // every particle removed
    list_.start.assign(1, 0);
    list_.partners.clear();
    slots_.hist_t.clear();
    slots_.hist_r.clear();
    stash_.clear();
  } else {
    const SearchRequest request{.reach_m = law_.search_extra,
                                .contact_extra_m = law_.contact_extra,
                                .frozen = FrozenOrNull(),
                                .wide = isa_ == contact::BatchIsa::kV4};
    search_.Build(p_, image_, request, spare_list_, near_);
    CarryHistory(list_, slots_, stash_, p_.id, spare_list_, spare_hist_t_, spare_hist_r_);
    stash_.clear();
    // Swapped, so the old arrays keep their capacity for the next rebuild.
    list_.start.swap(spare_list_.start);
    list_.partners.swap(spare_list_.partners);
    slots_.hist_t.swap(spare_hist_t_);
    slots_.hist_r.swap(spare_hist_r_);
    rebuild_due_ = false;
  }
  slots_.Prepare(list_, p_, FrozenOrNull());
  masses_due_ = false;
  x_at_build_ = p_.x;
  ++rebuilds_;
  blocks_.Invalidate();  // the contacts across thread blocks are stale
}

void Engine::SortByCell() {
  double r_max = 0;
  for (double r : p_.r) r_max = std::max(r_max, r);
  const std::vector<std::size_t> perm = CellOrder(p_, image_.box, 2 * r_max + law_.search_extra);
  if (perm.empty()) return;  // in order already
  const std::size_t n = p_.size();
  StashHistory(list_, slots_, p_.id, stash_);
  auto apply = [&](auto& v, std::size_t stride) {
    auto old = v;
    for (std::size_t i = 0; i < n; ++i) {
      for (std::size_t c = 0; c < stride; ++c) v[i * stride + c] = old[perm[i] * stride + c];
    }
  };
  p_.ForEachArray([&](auto& a) { apply(a, 1); });
  apply(x_at_build_, 1);
  if (!walls_.empty()) {
    apply(wall_contacts_.hist_t, walls_.size());
    apply(wall_contacts_.hist_r, walls_.size());
  }
  if (tool_) {
    apply(tool_contacts_.hist_t, 1);
    apply(tool_contacts_.hist_r, 1);
  }
  if (!frozen_.empty()) apply(frozen_, 1);
  if (LiveMarksFit(n)) {  // the marks go with their particles
    apply(wall_contacts_.live, walls_.size());
    if (tool_) apply(tool_contacts_.live, 1);
  } else {
    MarkContactsLive();
  }
}

std::vector<std::uint32_t> Engine::TouchCounts() const {
  std::vector<std::uint32_t> n(p_.size(), 0);
  for (std::size_t i = 0; i + 1 < list_.start.size(); ++i) {
    for (std::int64_t k = list_.start[i]; k < list_.start[i + 1]; ++k) {
      const auto s = static_cast<std::size_t>(k);
      if (slots_.state[s] != kTouching) continue;
      ++n[i];
      ++n[static_cast<std::size_t>(list_.partners[s])];
    }
  }
  return n;
}

void Engine::SetTool(Tool tool) {
  tool.CheckStep(law_.dt.dt_s);
  tool_ = std::move(tool);
  tool_contacts_.hist_t.assign(p_.size(), Vec3::Zero());
  tool_contacts_.hist_r.assign(p_.size(), Vec3::Zero());
  MarkContactsLive();
}

void RefuseOverlapBeyondRadius(const Diagnostics& d, const std::string& what) {
  if (!(d.max_overlap_ratio > 1.0)) return;
  char buf[256];
  std::snprintf(buf, sizeof buf,
                "%s: an overlap reached %.2f radii at step %lld: the contacts are too soft for "
                "the speeds or the adhesion (raise dem.stiffness_n_m, or lower the speeds or "
                "dem.surface_energy)",
                what.c_str(), d.max_overlap_ratio, static_cast<long long>(d.step));
  throw InputError(buf);
}

void Engine::CheckState() const {
  const Box& box = image_.box;
  for (std::size_t i = 0; i < p_.size(); ++i) {
    if (!p_.x[i].allFinite() || !p_.v[i].allFinite() || !p_.w[i].allFinite()) {
      throw InputError("particle " + std::to_string(p_.id[i]) +
                       " has a non-finite position or velocity at step " + std::to_string(step_) +
                       " (time step too large or contacts too stiff?)");
    }
    for (int a = 0; a < 3; ++a) {
      if (box.periodic[a]) continue;
      const double len = box.hi[a] - box.lo[a];
      if (p_.x[i][a] < box.lo[a] - len || p_.x[i][a] > box.hi[a] + len) {
        throw InputError("particle " + std::to_string(p_.id[i]) + " left the domain along axis " +
                         std::string(1, "xyz"[a]) + " at step " + std::to_string(step_));
      }
    }
  }
}

void Engine::Drift(bool kick_first, double moved_out[2]) {
  using Clock = std::chrono::steady_clock;
  const std::size_t n = p_.size();
  const bool wide = isa_ == contact::BatchIsa::kV4;
  const DriftArrays da = MakeDriftArrays(p_, x_at_build_, FrozenOrNull(), image_, law_.dt.dt_s);
  Top2 moved;
#pragma omp parallel reduction(top2 : moved) if (n >= kParallelMin)
  {
    const bool timed = omp_get_num_threads() > 1 &&
                       work_.size() >= static_cast<std::size_t>(omp_get_num_threads());
    const Clock::time_point d_start = timed ? Clock::now() : Clock::time_point();
    const auto [i_lo, i_hi] = blocks_.ThreadRange(n);
    if (wide)
      DriftRangeV4(da, i_lo, i_hi, kick_first, moved);
    else
      DriftRange(da, i_lo, i_hi, kick_first, moved);
    if (timed) {
      work_[static_cast<std::size_t>(omp_get_thread_num())].drift_s +=
          std::chrono::duration<double>(Clock::now() - d_start).count();
    }
  }
  moved_out[0] = moved.first;
  moved_out[1] = moved.second;
}

void Engine::CloseKick() {
  const std::size_t n = p_.size();
  const std::uint8_t* frozen = FrozenOrNull();
#pragma omp parallel if (n >= kParallelMin)
  {
    const auto [i_lo, i_hi] = blocks_.ThreadRange(n);
    HalfKickRange(p_, frozen, law_.dt.dt_s, i_lo, i_hi);
  }
}

void Engine::Run(std::int64_t steps) {
  const double dt = law_.dt.dt_s;
  using Clock = std::chrono::steady_clock;
  auto lap = [](Clock::time_point& mark, double& into) {  // the time since mark, into
    const Clock::time_point now = Clock::now();
    into += std::chrono::duration<double>(now - mark).count();
    mark = now;
  };
  // The closing half kick of a step is put off into the next step's drift when that step
  // follows in this call (one pass over the particles instead of two; the same operations in the
  // same order, so the same bits). Not before a state check, nor after the last step. That drift
  // is then done in the force loop, each thread drifting its block once its forces are final
  // (no second parallel region, and the block's values still in its core's cache).
  bool kick_pending = false, drift_done = false;
  for (std::int64_t s = 0; s < steps; ++s) {
    Clock::time_point mark = Clock::now();
    // Drift, and the two largest squared displacements since the last rebuild (order-
    // independent); done at the end of the last step's force loop if that step fused it.
    double moved[2];
    if (drift_done) {
      moved[0] = fused_moved_[0];
      moved[1] = fused_moved_[1];
    } else {
      Drift(kick_pending, moved);
    }
    for (Plane& w : walls_) w.offset += dt * w.normal.dot(w.velocity);
    if (tool_) {
      tool_->HalfKick(dt);
      const bool was_active = tool_->active;
      tool_->Drift(dt);
      if (was_active && !tool_->active) {  // withdrawn: its contacts end
        std::fill(tool_contacts_.hist_t.begin(), tool_contacts_.hist_t.end(), Vec3::Zero());
        std::fill(tool_contacts_.hist_r.begin(), tool_contacts_.hist_r.end(), Vec3::Zero());
      }
    }
    // Two particles have closed their gap by at most the sum of their displacements, so the list
    // (built with the skin) stays complete until the two largest add up to the skin.
    lap(mark, timings_.drift_s);
    if (rebuild_due_ || std::sqrt(moved[0]) + std::sqrt(moved[1]) > o_.skin_m) {
      RemoveSunk();
      if (o_.sort_interval > 0 && rebuilds_ % o_.sort_interval == 0) {
        lap(mark, timings_.rebuild_s);  // the removal is part of the rebuild
        SortByCell();
        ++timings_.sorts;
        lap(mark, timings_.sort_s);
      }
      BuildNeighbors();
      ++timings_.rebuilds;
      lap(mark, timings_.rebuild_s);
    }
    if (masses_due_) {
      slots_.SetMasses(list_, p_, FrozenOrNull());
      masses_due_ = false;
    }
    kick_pending = s + 1 < steps && (step_ + 1) % kStateCheckSteps != 0;
    drift_done = kick_pending;
    ComputeForcesDispatch(drift_done);
    lap(mark, timings_.forces_s);
    if (drift_done) {  // (the fused drift's time, as thread 0 took it, counted as drift)
      timings_.forces_s -= work_[0].fused_drift_s;
      timings_.drift_s += work_[0].fused_drift_s;
    }
    if (!kick_pending) CloseKick();
    if (tool_) tool_->HalfKick(dt);
    lap(mark, timings_.kick_s);
    ++step_;
    time_s_ += dt;
    if (step_ % kStateCheckSteps == 0) CheckState();
  }
  CheckState();
}

Diagnostics Engine::Diagnose() const {
  Diagnostics d;
  d.step = step_;
  d.time_s = time_s_;
  d.rebuilds = rebuilds_;
  d.list_pairs = static_cast<std::int64_t>(list_.partners.size());
  for (std::size_t i = 0; i < p_.size(); ++i) {
    const double translational = 0.5 * p_.m[i] * p_.v[i].squaredNorm();
    d.translational_j += translational;
    d.kinetic_j += translational + 0.5 / p_.inv_i[i] * p_.w[i].squaredNorm();
  }
  for (std::size_t i = 0; i < p_.size(); ++i) {
    for (std::int64_t k = list_.start[i]; k < list_.start[i + 1]; ++k) {
      const auto s = static_cast<std::size_t>(k);
      if (slots_.state[s] != kTouching) continue;
      ++d.contacts;
      // The positions are those of the last force evaluation.
      const auto j = static_cast<std::size_t>(list_.partners[s]);
      const double overlap = p_.r[i] + p_.r[j] - image_.MinimumImage(p_.x[j] - p_.x[i]).norm();
      d.elastic_j += 0.5 * o_.stiffness_n_m * overlap * overlap;
      d.max_overlap_ratio = std::max(d.max_overlap_ratio, overlap / std::min(p_.r[i], p_.r[j]));
    }
    for (const Plane& w : walls_) {
      const double gap = w.normal.dot(p_.x[i]) - w.offset - p_.r[i];
      if (gap < 0) {
        ++d.contacts;
        d.elastic_j += 0.5 * o_.stiffness_n_m * gap * gap;
        d.max_overlap_ratio = std::max(d.max_overlap_ratio, -gap / p_.r[i]);
      }
    }
  }
  return d;
}

}  // namespace spreadlab::dem
