// The force loop (Engine::ComputeForces): gravity and applied forces, then every pair contact,
// wall contact and tool contact of the step, each thread for its block of particles.

#include <omp.h>

#include <chrono>
#include <cmath>

#include "dem/contact/batch.h"
#include "dem/engine.h"
#include "dem/force/force_pass.h"
#include "dem/integrate/drift.h"
#include "dem/parallel.h"
#include "layer/error.h"

namespace spreadlab::dem {

void Engine::CutBlocks(std::size_t threads) {
  const std::size_t nw = walls_.size();
  const BlockWorkModel model{.rows = &list_,
                             .near = &near_,
                             .frozen = FrozenOrNull(),
                             .wall_live = &wall_contacts_.live,
                             .walls = nw,
                             .tool_live = &tool_contacts_.live};
  blocks_.Cut(
      p_.size(), threads, model, [&](std::size_t t) { return work_[t].force_s; },
      [&](std::size_t t) { return work_[t].drift_s; });
  for (std::size_t t = 0; t < threads; ++t) work_[t].force_s = work_[t].drift_s = 0;
}

void Engine::ComputeForcesDispatch(bool drift_next) {
  const bool adhesion = law_.adhesion, rolling = law_.rolling;
  if (adhesion && rolling)
    ComputeForces<true, true>(drift_next);
  else if (adhesion)
    ComputeForces<true, false>(drift_next);
  else if (rolling)
    ComputeForces<false, true>(drift_next);
  else
    ComputeForces<false, false>(drift_next);
}

template <bool kAdhesion, bool kRolling>
void Engine::ComputeForces(bool drift_next) {
  const std::size_t n = p_.size();
  // The sums are those of one thread walking the rows in order and adding each contact to
  // both particles at once: for every particle, gravity and applied force, then the contacts
  // where it is the partner (ascending row), then its own row (ascending partner), then the
  // walls, then the tool. With T threads each takes a contiguous block of particles; a contact
  // whose partner lies in a later block is computed first into its slot (phase A), and after a
  // barrier each block adds those from earlier blocks before walking its rows (phase B): the
  // same additions in the same order, so the result does not depend on the thread count.
  const auto threads = static_cast<std::size_t>(n >= kParallelMin ? omp_get_max_threads() : 1);
  if (work_.size() < threads) work_.resize(threads);
  if (blocks_.shares_fixed() && blocks_.shares().size() != threads) {
    throw InputError("fixed thread shares are for " + std::to_string(blocks_.shares().size()) +
                     " threads; the run has " + std::to_string(threads));
  }
  Tool* tool = tool_ && tool_->active ? &*tool_ : nullptr;
  const bool any_frozen = frozen_count_ > 0;
  for (BatchWork& w : work_) w.tool_hits.clear();
  fused_moved_ = {0.0, 0.0};
  if (n == 0) {
    if (tool_) tool_->force.setZero();
    return;
  }
  const DriftArrays drift = MakeDriftArrays(p_, x_at_build_, FrozenOrNull(), image_, law_.dt.dt_s);
  std::size_t used_blocks = 1;
  const bool wide_drift = isa_ == contact::BatchIsa::kV4;
#pragma omp parallel if (n >= kParallelMin)
  {
    const auto blocks = static_cast<std::size_t>(omp_get_num_threads());
    const auto blk = static_cast<std::size_t>(omp_get_thread_num());
    BatchWork& w = work_[blk];
    ForcePass<kAdhesion, kRolling> pass(*this, w, any_frozen);
    // Phase A: the contacts across blocks, into their slots, handed out in chunks to threads as
    // they come free (the list of them is kept until the next rebuild or a change of thread
    // count).
#pragma omp single
    if (!blocks_.CutFor(blocks)) CutBlocks(blocks);
    // (implicit barrier)
    const std::size_t lo = blocks_.block[blk], hi = blocks_.block[blk + 1];
    pass.CrossContacts();
#pragma omp barrier
    using Clock = std::chrono::steady_clock;
    const Clock::time_point b_start = blocks > 1 ? Clock::now() : Clock::time_point();
    // Phase B: this block's start values, rows, walls and tool.
    pass.StartValues(lo, hi, blk);
    pass.Rows(lo, hi);
    pass.Walls(lo, hi);
    if (tool) pass.ToolContacts(lo, hi, *tool);
    pass.Scatter();
    if (drift_next) {
      // The next step's kicks and drift of this block: its forces are final (a row adds to its
      // particle and to later ones of the block only), and no other thread reads its particles
      // after the barrier above (phase A's contacts across blocks were computed before it).
      const Clock::time_point d_start = blk == 0 ? Clock::now() : Clock::time_point();
      Top2 top;
      if (wide_drift)
        DriftRangeV4(drift, lo, hi, true, top);
      else
        DriftRange(drift, lo, hi, true, top);
      w.moved_first = top.first;
      w.moved_second = top.second;
      if (blk == 0) w.fused_drift_s = std::chrono::duration<double>(Clock::now() - d_start).count();
    }
    if (blk == 0) used_blocks = blocks;
    if (blocks > 1) w.force_s += std::chrono::duration<double>(Clock::now() - b_start).count();
  }
  if (drift_next) {
    Top2 moved;
    for (std::size_t t = 0; t < used_blocks; ++t) {
      moved.Add(work_[t].moved_first);
      moved.Add(work_[t].moved_second);
    }
    fused_moved_ = {moved.first, moved.second};
  }
  if (tool) {
    SumToolForce(*tool, threads);
  } else if (tool_) {
    tool_->force.setZero();
  }
}

void Engine::SumToolForce(Tool& tool, std::size_t threads) {
  // Summed in particle order (the blocks' lists concatenated), so that the force on the tool
  // does not depend on the thread count either.
  tool.force.setZero();
  std::fill(tool.f_b.begin(), tool.f_b.end(), 0.0);
  const Eigen::Vector2d b = Tool::BendDirection();
  for (std::size_t t = 0; t < threads; ++t) {
    for (const ToolHit& h : work_[t].tool_hits) {
      tool.force -= h.f;
      if (!tool.f_b.empty()) tool.f_b[h.slice] -= h.f.x() * b.x() + h.f.z() * b.y();
    }
  }
  tool.force_sum += tool.force;
  ++tool.force_steps;
}

}  // namespace spreadlab::dem
