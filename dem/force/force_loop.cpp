// The force loop (Engine::ComputeForces): gravity and applied forces, then every pair contact,
// wall contact and tool contact of the step, each thread for its block of particles.

#include <omp.h>

#include <chrono>
#include <cmath>

#include "dem/contact/batch.h"
#include "dem/engine.h"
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
  const contact::BatchLaw& law = law_.batch;
  const double cutoff = kAdhesion ? o_.adhesion_cutoff_m : 0.0;
  const std::size_t nw = walls_.size();
  // The sums are those of one thread walking the rows in order and adding each contact to
  // both particles at once: for every particle, gravity and applied force, then the contacts
  // where it is the partner (ascending row), then its own row (ascending partner), then the
  // walls. With T threads each takes a contiguous block of particles; a contact whose partner
  // lies in a later block is computed first into its slot (phase A), and after a barrier each
  // block adds those from earlier blocks before walking its rows (phase B): the same additions
  // in the same order, so the result does not depend on the thread count. Contacts are
  // evaluated in batches (contact::Evaluate), their results added in the order they came.
  const auto threads = static_cast<std::size_t>(n >= kParallelMin ? omp_get_max_threads() : 1);
  if (work_.size() < threads) work_.resize(threads);
  if (blocks_.shares_fixed() && blocks_.fixed_shares().size() != threads) {
    throw InputError("fixed thread shares are for " +
                     std::to_string(blocks_.fixed_shares().size()) + " threads; the run has " +
                     std::to_string(threads));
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
    contact::Batch& bt = w.batch;
    bt.count = 0;
    w.entries = 0;
    w.mixed = 0;
    // The minimum image of one component, as MinimumImage (half = ∞ on a closed axis): a pair
    // across the seam is rare, so one well-predicted branch; the lengths in locals, kept in
    // registers instead of reloaded after every store.
    const double half[3] = {image_.half[0], image_.half[1], image_.half[2]};
    const double len[3] = {image_.len[0], image_.len[1], image_.len[2]};
    auto image = [&half, &len](double d, int a) {
      if (__builtin_expect(std::fabs(d) > half[a], 0)) d = d > 0 ? d - len[a] : d + len[a];
      return d;
    };
    // A pair's state from its lane's touching flag, kAttracting + 1 = kTouching by a conversion:
    // a branch here is mispredicted for a third of a cohesive bed's contacts.
    auto state_of = [](std::uint8_t touching) {
      return static_cast<PairState>(kAttracting + static_cast<int>(touching));
    };
    auto scatter = [&] {
      contact::Evaluate(isa_, kAdhesion, kRolling, law, bt);
      if (w.mixed == 0) {
        // Pairs within the block only (all of one thread's batches but those at the block's
        // edges): entry l is lane l. Plain double arithmetic through pointers held in locals:
        // Eigen's vector stores may alias anything, and after each the compiler would reload
        // every array's address.
        const std::size_t* const ei = w.ei;
        const std::size_t* const ej = w.ej;
        const std::size_t* const es = w.es;
        double* const pf = Flat(p_.f);
        double* const pt = Flat(p_.t);
        double* const hts = Flat(slots_.hist_t);
        double* const hrs = Flat(slots_.hist_r);
        PairState* const state = slots_.state.data();
        const int count = bt.count;
        for (int l = 0; l < count; ++l) {
          const std::size_t i = 3 * ei[l], j = 3 * ej[l], s = es[l];
          double* const ht = hts + 3 * s;
          ht[0] = bt.htx[l];
          ht[1] = bt.hty[l];
          ht[2] = bt.htz[l];
          if (kRolling) {
            double* const hr = hrs + 3 * s;
            hr[0] = bt.hrx[l];
            hr[1] = bt.hry[l];
            hr[2] = bt.hrz[l];
          }
          state[s] = state_of(bt.touching[l]);
          const double fx = bt.fx[l], fy = bt.fy[l], fz = bt.fz[l];
          pf[i] += fx;
          pf[i + 1] += fy;
          pf[i + 2] += fz;
          pt[i] += bt.tix[l];
          pt[i + 1] += bt.tiy[l];
          pt[i + 2] += bt.tiz[l];
          pf[j] -= fx;
          pf[j + 1] -= fy;
          pf[j + 2] -= fz;
          pt[j] += bt.tjx[l];
          pt[j + 1] += bt.tjy[l];
          pt[j + 2] += bt.tjz[l];
        }
        bt.count = 0;
        w.entries = 0;
        return;
      }
      for (int e = 0; e < w.entries; ++e) {
        const EntryKind kind = w.ekind[e];
        const std::size_t i = w.ei[e], s = w.es[e];
        const int l = w.elane[e];
        if (kind == kFromSlot) {
          p_.f[i] += slots_.f[s];
          p_.t[i] += slots_.ti[s];
          continue;
        }
        const Vec3 f(bt.fx[l], bt.fy[l], bt.fz[l]), ti(bt.tix[l], bt.tiy[l], bt.tiz[l]);
        Vec3& ht = kind == kWall   ? wall_contacts_.hist_t[s]
                   : kind == kTool ? tool_contacts_.hist_t[s]
                                   : slots_.hist_t[s];
        ht = Vec3(bt.htx[l], bt.hty[l], bt.htz[l]);
        if (kRolling) {
          Vec3& hr = kind == kWall   ? wall_contacts_.hist_r[s]
                     : kind == kTool ? tool_contacts_.hist_r[s]
                                     : slots_.hist_r[s];
          hr = Vec3(bt.hrx[l], bt.hry[l], bt.hrz[l]);
        }
        if (kind == kWall || kind == kTool) {
          p_.f[i] += f;
          p_.t[i] += ti;
          if (kind == kTool) w.tool_hits.push_back({i, w.ej[e], f});
          continue;
        }
        slots_.state[s] = state_of(bt.touching[l]);
        const Vec3 tj(bt.tjx[l], bt.tjy[l], bt.tjz[l]);
        if (kind == kToSlot) {
          slots_.f[s] = f;
          slots_.ti[s] = ti;
          slots_.tj[s] = tj;
        } else {
          const std::size_t j = w.ej[e];
          p_.f[i] += f;
          p_.t[i] += ti;
          p_.f[j] -= f;
          p_.t[j] += tj;
        }
      }
      bt.count = 0;
      w.entries = 0;
      w.mixed = 0;
    };
    // Lane l for contact (i, j) along d (see contact::ContactBatch); `ht`, `hr` the slot's or
    // the wall's histories.
    auto fill = [&](int l, double ri, const Vec3& vi, const Vec3& wi, const Vec3& d, double dist2,
                    double rsum, double gap_add, double rj, double reff, double sqm, const Vec3& vj,
                    const Vec3& wj, const Vec3& ht, const Vec3& hr) {
      bt.dx[l] = d.x();
      bt.dy[l] = d.y();
      bt.dz[l] = d.z();
      bt.dist2[l] = dist2;
      bt.rsum[l] = rsum;
      bt.gap_add[l] = gap_add;
      bt.ri[l] = ri;
      bt.rj[l] = rj;
      bt.reff[l] = reff;
      bt.sqm[l] = sqm;
      const Vec3 v = vi - vj;
      bt.vx[l] = v.x();
      bt.vy[l] = v.y();
      bt.vz[l] = v.z();
      bt.wix[l] = wi.x();
      bt.wiy[l] = wi.y();
      bt.wiz[l] = wi.z();
      bt.wjx[l] = wj.x();
      bt.wjy[l] = wj.y();
      bt.wjz[l] = wj.z();
      bt.htx[l] = ht.x();
      bt.hty[l] = ht.y();
      bt.htz[l] = ht.z();
      if (kRolling) {
        bt.hrx[l] = hr.x();
        bt.hry[l] = hr.y();
        bt.hrz[l] = hr.z();
      }
    };
    // The next lane, for particle i's contact with a wall or the tool.
    auto lane = [&](std::size_t i, const Vec3& d, double dist2, double rsum, double gap_add,
                    double rj, double reff, double sqm, const Vec3& vj, const Vec3& wj,
                    const Vec3& ht, const Vec3& hr) {
      const int l = bt.count++;
      fill(l, p_.r[i], p_.v[i], p_.w[i], d, dist2, rsum, gap_add, rj, reff, sqm, vj, wj, ht, hr);
      return l;
    };
    // Entry e: its particles, slot (or particle × wall), lane and kind.
    auto entry = [&](int e, EntryKind kind, std::size_t i, std::size_t j, std::size_t s, int l) {
      w.ei[e] = i;
      w.ej[e] = j;
      w.es[e] = s;
      w.elane[e] = l;
      w.ekind[e] = kind;
    };
    auto push = [&](EntryKind kind, std::size_t i, std::size_t j, std::size_t s, int l) {
      entry(w.entries++, kind, i, j, s, l);
      ++w.mixed;  // (never kWithin)
      if (bt.count == contact::Batch::kSize || w.entries == BatchWork::kEntries) scatter();
    };
    // A pair slot s = (i, j): a lane when in reach; otherwise only its state (and a history,
    // if it had one at the last step) is touched. The row's particle i comes loaded. Forced
    // inline: GCC kept it a function, called per slot with nine arguments, while most slots
    // (out of reach, without adhesion) end after a few instructions; inlined, the 21 000-particle
    // bed without cohesion took 13 % less time (1 thread), with cohesion the same.
    auto pair = [&](std::size_t i, const double* xi, double ri, const Vec3& vi, const Vec3& wi,
                    bool frozen_i, std::size_t s, std::size_t j, EntryKind kind)
        __attribute__((always_inline)) {
      if (frozen_i && frozen_[j]) {  // frozen since the list was built
        slots_.state[s] = kNoForce;  // (the history is kept as it was)
        return;
      }
      const double* xj = p_.x[j].data();
      const double dx = image(xj[0] - xi[0], 0), dy = image(xj[1] - xi[1], 1),
                   dz = image(xj[2] - xi[2], 2);
      const double dist2 = (dx * dx + dy * dy) + dz * dz;  // as Vec3::squaredNorm sums
      const double rj = p_.r[j];
      const double rsum = ri + rj;
      const double reach = rsum + cutoff;
      const bool in_reach = dist2 < reach * reach;
      // Left reach (rare): the slot's state and histories are cleared. With adhesion this is one
      // branch on both conditions together, nearly never taken. GCC compiled `!in_reach & live`
      // as a branch on the state first, unpredictable with about 60 % of a cohesive bed's slots
      // live (21 000-particle bed, 1 thread: 10 % less time with the one branch).
      // Without adhesion the split form is kept: the branch on being in reach follows below
      // anyway, and with the one branch that bed took 17 % longer.
      bool leaving;
      if constexpr (kAdhesion) {
        static_assert(kNoForce == 0, "every other state is live");
        leaving = ((static_cast<unsigned>(in_reach) - 1u) & slots_.state[s]) != 0;
      } else {
        leaving = !in_reach & (slots_.state[s] != kNoForce);
      }
      if (kAdhesion ? __builtin_expect(leaving, 0) : leaving) {
        slots_.state[s] = kNoForce;
        slots_.hist_t[s].setZero();
        if (kRolling) slots_.hist_r[s].setZero();
      }
      // Without adhesion about a third of the slots are in reach, and a branch on it costs less
      // than the stores below. With adhesion's reach most are, too many for a predictable
      // branch (a third or more of its outcomes would be mispredicted): the lane and entry are
      // written either way, and kept only if in reach.
      if constexpr (!kAdhesion) {
        if (!in_reach) return;
      }
      const PairSlots::Pair& sp = slots_.pair[s];
      const int l = bt.count;
      fill(l, ri, vi, wi, Vec3(dx, dy, dz), dist2, rsum, 0.0, rj, sp.r_eff, sp.sqrt_m_eff, p_.v[j],
           p_.w[j], slots_.hist_t[s], slots_.hist_r[s]);
      entry(w.entries, kind, i, j, s, l);
      bt.count += in_reach;
      w.entries += in_reach;
      if (kind != kWithin) w.mixed += in_reach;
      if (bt.count == contact::Batch::kSize || w.entries == BatchWork::kEntries) scatter();
    };
      // Phase A: the contacts across blocks, into their slots, handed out in chunks to threads as
      // they come free (the list of them is kept until the next rebuild or a change of thread
      // count).
#pragma omp single
    if (!blocks_.CutFor(blocks)) CutBlocks(blocks);
    // (implicit barrier)
    const std::size_t lo = blocks_.block[blk], hi = blocks_.block[blk + 1];
#pragma omp for schedule(dynamic, 256) nowait
    for (std::size_t c = 0; c < blocks_.cross.size(); ++c) {
      const auto [i, slot] = blocks_.cross[c];
      pair(i, p_.x[i].data(), p_.r[i], p_.v[i], p_.w[i], any_frozen && frozen_[i], slot,
           static_cast<std::size_t>(list_.partners[slot]), kToSlot);
    }
    scatter();
#pragma omp barrier
    using Clock = std::chrono::steady_clock;
    const Clock::time_point b_start = blocks > 1 ? Clock::now() : Clock::time_point();
    // Phase B: start values and the contacts from earlier blocks (none for the first), ...
    for (std::size_t m = lo; m < hi; ++m) {
      Vec3 f = any_frozen && frozen_[m] ? Vec3::Zero() : Vec3(p_.m[m] * o_.gravity + p_.f_ext[m]);
      Vec3 t = Vec3::Zero();
      if (blk > 0) {
        const std::size_t k = m - blocks_.block[1];
        for (std::int64_t q = blocks_.cross_in_start[k]; q < blocks_.cross_in_start[k + 1]; ++q) {
          const std::size_t s = blocks_.cross_in[static_cast<std::size_t>(q)];
          if (slots_.state[s] == kNoForce) continue;
          f -= slots_.f[s];
          t += slots_.tj[s];
        }
      }
      p_.f[m] = f;
      p_.t[m] = t;
    }
    // ... the rows of this block in order, each contact added to both ends at once ...
    for (std::size_t i = lo; i < hi; ++i) {
      const auto k_begin = static_cast<std::size_t>(list_.start[i]);
      const auto k_end = static_cast<std::size_t>(list_.start[i + 1]);
      if (k_begin == k_end) continue;
      const double xi[3] = {p_.x[i].x(), p_.x[i].y(), p_.x[i].z()};
      const double ri = p_.r[i];
      const Vec3 vi = p_.v[i], wi = p_.w[i];
      const bool frozen_i = any_frozen && frozen_[i];
      for (std::size_t s = k_begin; s < k_end; ++s) {
        const auto j = static_cast<std::size_t>(list_.partners[s]);
        if (j < hi) {
          pair(i, xi, ri, vi, wi, frozen_i, s, j, kWithin);
        } else if (slots_.state[s] != kNoForce) {  // computed in phase A
          push(kFromSlot, i, 0, s, -1);
        }
      }
    }
    scatter();
    // ... and the walls (j with r_j = 0, ω_j = 0, infinite mass: r_eff = r_i, m_eff = m_i).
    for (std::size_t i = lo; i < hi && nw > 0; ++i) {
      if (any_frozen && frozen_[i]) continue;
      for (std::size_t wi = 0; wi < nw; ++wi) {
        const Plane& wall = walls_[wi];
        const double gap = wall.normal.dot(p_.x[i]) - wall.offset - p_.r[i];
        const std::size_t s = i * nw + wi;
        if (gap >= cutoff) {
          if (wall_contacts_.live[s]) {
            wall_contacts_.live[s] = 0;
            wall_contacts_.hist_t[s].setZero();
            if (kRolling) wall_contacts_.hist_r[s].setZero();
          }
          continue;
        }
        wall_contacts_.live[s] = 1;
        const int l =
            lane(i, -wall.normal, 1.0, 1.0, gap, 0.0, p_.r[i], std::sqrt(p_.m[i]), wall.velocity,
                 Vec3::Zero(), wall_contacts_.hist_t[s], wall_contacts_.hist_r[s]);
        push(kWall, i, i, s, l);
      }
    }
    // ... and the tool: one contact per particle from the signed distance of its solid, r_eff
    // = r or r·R/(r + R) on a rounded edge (a wall of infinite mass with the surface velocity).
    for (std::size_t i = lo; i < hi && tool; ++i) {
      if (any_frozen && frozen_[i]) continue;
      const Vec3& x = p_.x[i];
      const bool compliant = !tool->u.empty();
      // A rigid tool's slice is needed only where it touches (below).
      std::size_t slice = compliant ? tool->Slice(x.y()) : 0;
      double px = x.x() - tool->x_m, pz = x.z();
      if (compliant) {
        const Eigen::Vector2d b = Tool::BendDirection();
        px -= tool->u[slice] * b.x();
        pz -= tool->u[slice] * b.y();
      }
      const double ri = p_.r[i];
      double gap = tool->profile.BoxBound(px, pz) - ri;
      if (gap < cutoff) gap = tool->profile.LowerBound(px, pz) - ri;
      ProfilePoint pp;
      if (gap < cutoff) {
        pp = tool->profile.Distance(px, pz);
        gap = pp.distance - ri;
      }
      if (gap >= cutoff) {
        if (tool_contacts_.live[i]) {
          tool_contacts_.live[i] = 0;
          tool_contacts_.hist_t[i].setZero();
          if (kRolling) tool_contacts_.hist_r[i].setZero();
        }
        continue;
      }
      tool_contacts_.live[i] = 1;
      if (!compliant) slice = tool->Slice(x.y());
      const double reff = pp.radius_m > 0 ? ri * pp.radius_m / (ri + pp.radius_m) : ri;
      const int l = lane(i, Vec3(-pp.nx, 0, -pp.nz), 1.0, 1.0, gap, 0.0, reff, std::sqrt(p_.m[i]),
                         tool->SurfaceVelocity(slice), Vec3::Zero(), tool_contacts_.hist_t[i],
                         tool_contacts_.hist_r[i]);
      push(kTool, i, slice, i, l);
    }
    scatter();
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
    // The force on the tool, summed in particle order (the blocks' lists concatenated), so
    // that it does not depend on the thread count either.
    tool->force.setZero();
    std::fill(tool->f_b.begin(), tool->f_b.end(), 0.0);
    const Eigen::Vector2d b = Tool::BendDirection();
    for (std::size_t t = 0; t < threads; ++t) {
      for (const ToolHit& h : work_[t].tool_hits) {
        tool->force -= h.f;
        if (!tool->f_b.empty()) tool->f_b[h.slice] -= h.f.x() * b.x() + h.f.z() * b.y();
      }
    }
    tool->force_sum += tool->force;
    ++tool->force_steps;
  } else if (tool_) {
    tool_->force.setZero();
  }
}

}  // namespace spreadlab::dem
