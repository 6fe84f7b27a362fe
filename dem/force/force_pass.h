#pragma once
// One thread's part of the force loop (force_loop.cpp), as its passes: phase A, this thread's
// share of the contacts across thread blocks, into their slots; phase B, for its own block, the
// start values (gravity, applied force, the contacts of earlier blocks), its rows of pair
// contacts, its wall contacts and its tool contacts. Contacts are collected as lanes of a batch
// (contact/batch.h) and entries saying in which order their results are added; a full batch is
// evaluated and scattered at once.
//
// The passes and their steps are forced inline (Scatter is not): a pass is one loop whose
// per-contact steps (Pair, Fill, Entry, Push) must compile into it, as most slots end after a few
// instructions. The box lengths and the reach are held in the passes' locals (`Reach`), not in
// members: this object's address reaches Scatter, so the compiler would have to reload a double
// member after every store of a double.
//
// Internal to dem/force/: included by force_loop.cpp only.

#include <cmath>
#include <cstdint>

#include "dem/contact/batch.h"
#include "dem/engine.h"

namespace spreadlab::dem {

template <bool kAdhesion, bool kRolling>
class ForcePass {
 public:
  ForcePass(Engine& e, BatchWork& w, bool any_frozen)
      : e_(e), w_(w), bt_(w.batch), any_frozen_(any_frozen) {
    bt_.count = 0;
    w_.entries = 0;
    w_.mixed = 0;
  }

  // The lengths a pair test needs, copied into the pass's locals.
  struct Reach {
    double half[3], len[3];  // the box's half lengths (∞ on a closed axis) and lengths
    double cutoff;           // the adhesion range beyond touching (0 without adhesion)
  };
  Reach MakeReach() const {
    const BoxImage& im = e_.image_;
    return {{im.half[0], im.half[1], im.half[2]},
            {im.len[0], im.len[1], im.len[2]},
            kAdhesion ? e_.o_.adhesion_cutoff_m : 0.0};
  }

  // Phase A: the contacts across blocks this thread is handed, into their slots.
  [[gnu::always_inline]] void CrossContacts() {
    const Reach reach = MakeReach();
    const Particles& p = e_.p_;
    const ThreadBlocks& blocks = e_.blocks_;
#pragma omp for schedule(dynamic, 256) nowait
    for (std::size_t c = 0; c < blocks.cross.size(); ++c) {
      const auto [i, slot] = blocks.cross[c];
      Pair(reach, i, p.x[i].data(), p.r[i], p.v[i], p.w[i], any_frozen_ && e_.frozen_[i], slot,
           static_cast<std::size_t>(e_.list_.partners[slot]), kToSlot);
    }
    Scatter();
  }

  // Phase B, first: each particle's gravity and applied force, and the contacts of earlier
  // blocks where it is the partner (ascending slot).
  [[gnu::always_inline]] void StartValues(std::size_t lo, std::size_t hi, std::size_t blk) {
    Particles& p = e_.p_;
    const ThreadBlocks& blocks = e_.blocks_;
    const PairSlots& slots = e_.slots_;
    const Vec3 gravity = e_.o_.gravity;
    for (std::size_t m = lo; m < hi; ++m) {
      Vec3 f = any_frozen_ && e_.frozen_[m] ? Vec3::Zero() : Vec3(p.m[m] * gravity + p.f_ext[m]);
      Vec3 t = Vec3::Zero();
      if (blk > 0) {
        const std::size_t k = m - blocks.block[1];
        for (std::int64_t q = blocks.cross_in_start[k]; q < blocks.cross_in_start[k + 1]; ++q) {
          const std::size_t s = blocks.cross_in[static_cast<std::size_t>(q)];
          if (slots.state[s] == kNoForce) continue;
          f -= slots.f[s];
          t += slots.tj[s];
        }
      }
      p.f[m] = f;
      p.t[m] = t;
    }
  }

  // Phase B: the rows of the block in order, each contact added to both ends at once (a
  // partner in a later block was computed in phase A and is added to the row's particle here).
  [[gnu::always_inline]] void Rows(std::size_t lo, std::size_t hi) {
    const Reach reach = MakeReach();
    const Particles& p = e_.p_;
    const NeighborRows& list = e_.list_;
    for (std::size_t i = lo; i < hi; ++i) {
      const auto k_begin = static_cast<std::size_t>(list.start[i]);
      const auto k_end = static_cast<std::size_t>(list.start[i + 1]);
      if (k_begin == k_end) continue;
      const double xi[3] = {p.x[i].x(), p.x[i].y(), p.x[i].z()};
      const double ri = p.r[i];
      const Vec3 vi = p.v[i], wi = p.w[i];
      const bool frozen_i = any_frozen_ && e_.frozen_[i];
      for (std::size_t s = k_begin; s < k_end; ++s) {
        const auto j = static_cast<std::size_t>(list.partners[s]);
        if (j < hi) {
          Pair(reach, i, xi, ri, vi, wi, frozen_i, s, j, kWithin);
        } else if (e_.slots_.state[s] != kNoForce) {  // computed in phase A
          Push(kFromSlot, i, 0, s, -1);
        }
      }
    }
    Scatter();
  }

  // Phase B: the walls (j with r_j = 0, ω_j = 0, infinite mass: r_eff = r_i, m_eff = m_i).
  [[gnu::always_inline]] void Walls(std::size_t lo, std::size_t hi) {
    const double cutoff = MakeReach().cutoff;
    const Particles& p = e_.p_;
    const std::vector<Plane>& walls = e_.walls_;
    SurfaceContacts& c = e_.wall_contacts_;
    const std::size_t nw = walls.size();
    for (std::size_t i = lo; i < hi && nw > 0; ++i) {
      if (any_frozen_ && e_.frozen_[i]) continue;
      for (std::size_t k = 0; k < nw; ++k) {
        const Plane& wall = walls[k];
        const double gap = wall.normal.dot(p.x[i]) - wall.offset - p.r[i];
        const std::size_t s = i * nw + k;
        if (gap >= cutoff) {
          EndSurfaceContact(c, s);
          continue;
        }
        c.live[s] = 1;
        const int l = Lane(i, -wall.normal, 1.0, 1.0, gap, 0.0, p.r[i], std::sqrt(p.m[i]),
                           wall.velocity, Vec3::Zero(), c.hist_t[s], c.hist_r[s]);
        Push(kWall, i, i, s, l);
      }
    }
  }

  // Phase B: the tool, one contact per particle from the signed distance of its solid, r_eff =
  // r or r·R/(r + R) on a rounded edge (a wall of infinite mass with the surface velocity).
  [[gnu::always_inline]] void ToolContacts(std::size_t lo, std::size_t hi, const Tool& tool) {
    const double cutoff = MakeReach().cutoff;
    const Particles& p = e_.p_;
    SurfaceContacts& c = e_.tool_contacts_;
    const bool compliant = !tool.u.empty();
    for (std::size_t i = lo; i < hi; ++i) {
      if (any_frozen_ && e_.frozen_[i]) continue;
      const Vec3& x = p.x[i];
      // A rigid tool's slice is needed only where it touches (below).
      std::size_t slice = compliant ? tool.Slice(x.y()) : 0;
      double px = x.x() - tool.x_m, pz = x.z();
      if (compliant) {
        const Eigen::Vector2d b = Tool::BendDirection();
        px -= tool.u[slice] * b.x();
        pz -= tool.u[slice] * b.y();
      }
      const double ri = p.r[i];
      // Cheap bounds first; the distance to the profile only for particles near it.
      double gap = tool.profile.BoxBound(px, pz) - ri;
      if (gap < cutoff) gap = tool.profile.LowerBound(px, pz) - ri;
      ProfilePoint pp;
      if (gap < cutoff) {
        pp = tool.profile.Distance(px, pz);
        gap = pp.distance - ri;
      }
      if (gap >= cutoff) {
        EndSurfaceContact(c, i);
        continue;
      }
      c.live[i] = 1;
      if (!compliant) slice = tool.Slice(x.y());
      const double reff = pp.radius_m > 0 ? ri * pp.radius_m / (ri + pp.radius_m) : ri;
      const int l = Lane(i, Vec3(-pp.nx, 0, -pp.nz), 1.0, 1.0, gap, 0.0, reff, std::sqrt(p.m[i]),
                         tool.SurfaceVelocity(slice), Vec3::Zero(), c.hist_t[i], c.hist_r[i]);
      Push(kTool, i, slice, i, l);
    }
  }

  // Evaluates the batch and adds its results in the entries' order.
  void Scatter();

 private:
  // The minimum image of one component (half = ∞ on a closed axis): a pair across the seam is
  // rare, so one well-predicted branch.
  [[gnu::always_inline]] static double Image(const Reach& r, double d, int a) {
    if (__builtin_expect(std::fabs(d) > r.half[a], 0)) d = d > 0 ? d - r.len[a] : d + r.len[a];
    return d;
  }
  // Out of reach of a wall or the tool: its histories end (once: the mark says if they may
  // hold anything).
  [[gnu::always_inline]] static void EndSurfaceContact(SurfaceContacts& c, std::size_t s) {
    if (!c.live[s]) return;
    c.live[s] = 0;
    c.hist_t[s].setZero();
    if (kRolling) c.hist_r[s].setZero();
  }
  // A pair's state from its lane's touching flag, kAttracting + 1 = kTouching by a conversion:
  // a branch here is mispredicted for a third of a cohesive bed's contacts.
  [[gnu::always_inline]] static PairState StateOf(std::uint8_t touching) {
    return static_cast<PairState>(kAttracting + static_cast<int>(touching));
  }

  // Lane l for contact (i, j) along d (see contact::ContactBatch); `ht`, `hr` the slot's or the
  // wall's histories.
  [[gnu::always_inline]] void Fill(int l, double ri, const Vec3& vi, const Vec3& wi, const Vec3& d,
                                   double dist2, double rsum, double gap_add, double rj,
                                   double reff, double sqm, const Vec3& vj, const Vec3& wj,
                                   const Vec3& ht, const Vec3& hr) {
    contact::Batch& bt = bt_;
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
  }
  // The next lane, for particle i's contact with a wall or the tool.
  [[gnu::always_inline]] int Lane(std::size_t i, const Vec3& d, double dist2, double rsum,
                                  double gap_add, double rj, double reff, double sqm,
                                  const Vec3& vj, const Vec3& wj, const Vec3& ht, const Vec3& hr) {
    const int l = bt_.count++;
    const Particles& p = e_.p_;
    Fill(l, p.r[i], p.v[i], p.w[i], d, dist2, rsum, gap_add, rj, reff, sqm, vj, wj, ht, hr);
    return l;
  }
  // Entry e: its particles, slot (or particle × wall), lane and kind.
  [[gnu::always_inline]] void Entry(int e, EntryKind kind, std::size_t i, std::size_t j,
                                    std::size_t s, int l) {
    w_.ei[e] = i;
    w_.ej[e] = j;
    w_.es[e] = s;
    w_.elane[e] = l;
    w_.ekind[e] = kind;
  }
  [[gnu::always_inline]] void Push(EntryKind kind, std::size_t i, std::size_t j, std::size_t s,
                                   int l) {
    Entry(w_.entries++, kind, i, j, s, l);
    ++w_.mixed;  // (never kWithin)
    if (bt_.count == contact::Batch::kSize || w_.entries == BatchWork::kEntries) Scatter();
  }
  // A pair slot s = (i, j): a lane when in reach; otherwise only its state (and a history, if
  // it had one at the last step) is touched. The row's particle i comes loaded.
  [[gnu::always_inline]] void Pair(const Reach& reach, std::size_t i, const double* xi, double ri,
                                   const Vec3& vi, const Vec3& wi, bool frozen_i, std::size_t s,
                                   std::size_t j, EntryKind kind) {
    PairSlots& slots = e_.slots_;
    const Particles& p = e_.p_;
    if (frozen_i && e_.frozen_[j]) {  // frozen since the list was built
      slots.state[s] = kNoForce;      // (the history is kept as it was)
      return;
    }
    const double* xj = p.x[j].data();
    const double dx = Image(reach, xj[0] - xi[0], 0), dy = Image(reach, xj[1] - xi[1], 1),
                 dz = Image(reach, xj[2] - xi[2], 2);
    const double dist2 = (dx * dx + dy * dy) + dz * dz;  // as Vec3::squaredNorm sums
    const double rj = p.r[j];
    const double rsum = ri + rj;
    const double limit = rsum + reach.cutoff;
    const bool in_reach = dist2 < limit * limit;
    // Left reach (rare): the slot's state and histories are cleared. With adhesion, one branch
    // on both conditions together, nearly never taken: a branch on the state first would be
    // unpredictable, about 60 % of a cohesive bed's slots being live. Without adhesion the split
    // form: the branch on being in reach follows below anyway.
    bool leaving;
    if constexpr (kAdhesion) {
      static_assert(kNoForce == 0, "every other state is live");
      leaving = ((static_cast<unsigned>(in_reach) - 1u) & slots.state[s]) != 0;
    } else {
      leaving = !in_reach & (slots.state[s] != kNoForce);
    }
    if (kAdhesion ? __builtin_expect(leaving, 0) : leaving) {
      slots.state[s] = kNoForce;
      slots.hist_t[s].setZero();
      if (kRolling) slots.hist_r[s].setZero();
    }
    // Without adhesion about a third of the slots are in reach, and a branch on it costs less
    // than the stores below. With adhesion's reach most are, too many for a predictable branch:
    // the lane and entry are written either way, and kept only if in reach.
    if constexpr (!kAdhesion) {
      if (!in_reach) return;
    }
    const PairSlots::Pair& sp = slots.pair[s];
    const int l = bt_.count;
    Fill(l, ri, vi, wi, Vec3(dx, dy, dz), dist2, rsum, 0.0, rj, sp.r_eff, sp.sqrt_m_eff, p.v[j],
         p.w[j], slots.hist_t[s], slots.hist_r[s]);
    Entry(w_.entries, kind, i, j, s, l);
    bt_.count += in_reach;
    w_.entries += in_reach;
    if (kind != kWithin) w_.mixed += in_reach;
    if (bt_.count == contact::Batch::kSize || w_.entries == BatchWork::kEntries) Scatter();
  }

  Engine& e_;
  BatchWork& w_;
  contact::Batch& bt_;
  const bool any_frozen_;
};

template <bool kAdhesion, bool kRolling>
void ForcePass<kAdhesion, kRolling>::Scatter() {
  contact::Batch& bt = bt_;
  BatchWork& w = w_;
  contact::Evaluate(e_.isa_, kAdhesion, kRolling, e_.law_.batch, bt);
  Particles& p = e_.p_;
  PairSlots& slots = e_.slots_;
  if (w.mixed == 0) {
    // Pairs within the block only (all of one thread's batches but those at the block's edges):
    // entry l is lane l. Plain double arithmetic through pointers held in locals: Eigen's vector
    // stores may alias anything, and after each the compiler would reload every array's address.
    const std::size_t* const ei = w.ei;
    const std::size_t* const ej = w.ej;
    const std::size_t* const es = w.es;
    double* const pf = Flat(p.f);
    double* const pt = Flat(p.t);
    double* const hts = Flat(slots.hist_t);
    double* const hrs = Flat(slots.hist_r);
    PairState* const state = slots.state.data();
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
      state[s] = StateOf(bt.touching[l]);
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
  SurfaceContacts& walls = e_.wall_contacts_;
  SurfaceContacts& tool = e_.tool_contacts_;
  for (int e = 0; e < w.entries; ++e) {
    const EntryKind kind = w.ekind[e];
    const std::size_t i = w.ei[e], s = w.es[e];
    const int l = w.elane[e];
    if (kind == kFromSlot) {
      p.f[i] += slots.f[s];
      p.t[i] += slots.ti[s];
      continue;
    }
    const Vec3 f(bt.fx[l], bt.fy[l], bt.fz[l]), ti(bt.tix[l], bt.tiy[l], bt.tiz[l]);
    Vec3& ht = kind == kWall ? walls.hist_t[s] : kind == kTool ? tool.hist_t[s] : slots.hist_t[s];
    ht = Vec3(bt.htx[l], bt.hty[l], bt.htz[l]);
    if (kRolling) {
      Vec3& hr = kind == kWall ? walls.hist_r[s] : kind == kTool ? tool.hist_r[s] : slots.hist_r[s];
      hr = Vec3(bt.hrx[l], bt.hry[l], bt.hrz[l]);
    }
    if (kind == kWall || kind == kTool) {
      p.f[i] += f;
      p.t[i] += ti;
      if (kind == kTool) w.tool_hits.push_back({i, w.ej[e], f});
      continue;
    }
    slots.state[s] = StateOf(bt.touching[l]);
    const Vec3 tj(bt.tjx[l], bt.tjy[l], bt.tjz[l]);
    if (kind == kToSlot) {
      slots.f[s] = f;
      slots.ti[s] = ti;
      slots.tj[s] = tj;
    } else {
      const std::size_t j = w.ej[e];
      p.f[i] += f;
      p.t[i] += ti;
      p.f[j] -= f;
      p.t[j] += tj;
    }
  }
  bt.count = 0;
  w.entries = 0;
  w.mixed = 0;
}

}  // namespace spreadlab::dem
