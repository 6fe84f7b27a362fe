#pragma once
// The DEM engine: spheres as structure-of-arrays, a box with periodic axes and plane walls, a
// cell grid → half neighbour list (CSR) with a skin, rebuilt when the two largest displacements
// since the last build add up to the skin (contact history carried over), particles reordered
// along a Morton curve of the cells every 25 rebuilds, and velocity-Verlet integration of
// translation and rotation (the neighbour search's candidate tests and the drift eight
// particles at a time where the CPU has AVX-512). Contacts are evaluated in batches by a
// vectorised kernel (contact/batch.h) and added to both particles in the order one thread walking
// the rows would add them (contacts across thread blocks go through per-contact slots), so results
// are bit-identical for any OpenMP thread count and any x86-64 instruction set. Parts a run does
// not need are not computed: no adhesion kernel or enlarged search radius when γ = 0, no rolling
// history when μ_R = 0 — chosen once per run (template flags), not per pair.

#include <array>
#include <cstdint>
#include <limits>
#include <optional>
#include <string>
#include <unordered_map>
#include <utility>
#include <vector>

#include <Eigen/Core>

#include "dem/contact/batch.h"
#include "dem/options.h"
#include "dem/tool.h"

namespace spreadlab::dem {

using Vec3 = Eigen::Vector3d;

struct Particles {
  std::vector<Vec3> x, v, w;               // position (m), velocity (m/s), angular velocity (rad/s)
  std::vector<Vec3> f, t;                  // force (N), torque (N m) of the last evaluation
  std::vector<Vec3> f_ext;                 // applied external force (N), e.g. a pull-off ramp
  std::vector<double> r, m, inv_m, inv_i;  // radius, mass, 1/mass, 1/moment of inertia
  std::vector<std::int64_t> id;            // stable identity (for messages and outputs)
  std::size_t size() const { return r.size(); }
  void Add(const Vec3& position, const Vec3& velocity, double radius, double density);
  // Calls f on every per-particle array (to reorder or compact them all alike).
  template <typename Fn>
  void ForEachArray(Fn&& fn) {
    fn(x);
    fn(v);
    fn(w);
    fn(f);
    fn(t);
    fn(f_ext);
    fn(r);
    fn(m);
    fn(inv_m);
    fn(inv_i);
    fn(id);
  }
};

// A plane wall: points with n·x = offset, n the unit normal into the domain; it may move.
struct Plane {
  Vec3 normal{0, 0, 1};
  double offset = 0.0;
  Vec3 velocity = Vec3::Zero();
};

struct Box {
  Vec3 lo = Vec3::Zero(), hi = Vec3::Ones();  // m
  std::array<bool, 3> periodic{false, false, false};
};

struct Diagnostics {
  std::int64_t step = 0;
  double time_s = 0.0;
  double kinetic_j = 0.0;  // translational + rotational
  // Translational only: a sphere spinning about its contact normal meets no resistance in this
  // contact law (no twisting friction), so settling is judged on this part.
  double translational_j = 0.0;
  double elastic_j = 0.0;          // ½ k δ² summed over contacts (normal springs)
  std::int64_t contacts = 0;       // pairs and wall contacts with overlap
  double max_overlap_ratio = 0.0;  // max δ / r_min of the pair
  std::int64_t rebuilds = 0;
  std::int64_t list_pairs = 0;  // entries of the neighbour list (pairs within reach + skin)
};

// A contact compressed by more than a radius is no contact the law describes (the spheres
// pass into or through each other): throws InputError naming the stiffness to raise, for
// `what` (the scene) at the diagnostics' step.
void RefuseOverlapBeyondRadius(const Diagnostics& d, const std::string& what);

// Wall time spent in each part of Run (seconds, since the engine was made or read), for
// profiles of long runs: the clock is read a few times per step, not per particle. A step's
// closing half kick is mostly done in the next step's drift loop (see Run), and timed there;
// that drift mostly runs at the end of the force loop, and the time thread 0 spends on it is
// counted as drift, not forces.
struct StepTimings {
  double drift_s = 0, rebuild_s = 0, sort_s = 0, forces_s = 0, kick_s = 0;
  std::int64_t rebuilds = 0, sorts = 0;
};

class Engine {
 public:
  Engine(const DemOptions& options, Box box, std::vector<Plane> walls, Particles particles);

  // Advances n steps. Throws InputError naming the particle if a position or velocity stops
  // being finite or a particle leaves the box along a non-periodic axis.
  void Run(std::int64_t steps);
  Diagnostics Diagnose() const;

  // A restart file holds everything the next steps depend on — particles in their order with
  // their last forces, walls, step, time, the neighbour list with its reference positions and
  // rebuild count, and every contact history — so a run continues bit-identically from it.
  void WriteRestart(const std::string& path) const;
  // Throws InputError if the file is not a restart or its time step differs from the options'.
  static Engine ReadRestart(const std::string& path, const DemOptions& options);

  const Particles& particles() const { return p_; }
  Particles& mutable_particles() { return p_; }
  const TimeStep& time_step() const { return dt_; }
  const DemOptions& options() const { return o_; }
  const Box& box() const { return box_; }
  double time_s() const { return time_s_; }
  std::int64_t step() const { return step_; }
  std::vector<Plane>& walls() { return walls_; }
  // Removes wall k (its contact histories with it).
  void RemoveWall(std::size_t k);

  // A spreading tool (dem/tool.h), moving and, if compliant, deflecting with the particles;
  // its contacts come after the walls' in every particle's sum. Throws InputError if the time
  // step is above the limit of its compliant edge.
  void SetTool(Tool tool);
  const Tool* tool() const { return tool_ ? &*tool_ : nullptr; }
  Tool* mutable_tool() { return tool_ ? &*tool_ : nullptr; }
  // Particles whose centre passes x > sink are removed (at the next neighbour-list rebuild,
  // which comes before any of them has moved a skin further) and counted.
  void SetSink(double x_m) { sink_x_ = x_m; }
  // Particles whose centre rises above z > ceiling are removed the same way and counted in
  // removed() and in ejected(): thrown out of the domain's top (a fast tool), they would
  // otherwise end the run as lost.
  void SetCeiling(double z_m) { ceiling_z_ = z_m; }
  std::int64_t removed() const { return removed_; }
  std::int64_t ejected() const { return ejected_; }
  // Freezing (DESIGN.md: skip what the scene does not need). A frozen particle keeps its place,
  // with zero velocity; nothing acts on it (no gravity, wall, tool or contact with another
  // frozen particle is computed), but active particles still meet it as an immovable sphere.
  // `kind` is the caller's tag (0 = active); unfreezing rebuilds the neighbour list at the next
  // step, which leaves out pairs of two frozen particles.
  void SetFrozen(std::size_t i, std::uint8_t kind);
  std::uint8_t frozen(std::size_t i) const { return frozen_.empty() ? 0 : frozen_[i]; }
  std::size_t frozen_count() const { return frozen_count_; }
  const StepTimings& timings() const { return timings_; }
  // Per particle, how many other particles it touched at the last force evaluation.
  std::vector<std::uint32_t> TouchCounts() const;
  // The neighbour list as built (for tests): particle i's partners, all of higher index and
  // ascending, are partners[start[i] .. start[i + 1]).
  struct NeighborList {
    std::vector<std::int64_t> start, partners;
  };
  NeighborList neighbor_list() const { return {start_, nbr_}; }
  // The threads' shares of the work of the force loop and of drift and kick follow each
  // thread's measured speed (a core can run slower than the other for seconds on end). For
  // tests: fixed shares instead (one per thread, summing to 1; empty: measured again). The
  // results do not depend on the shares, only the time does.
  void FixThreadShares(std::vector<double> shares);

 private:
  Engine() = default;
  void PrepareSlots();  // sizes the per-slot arrays after the list changed
  // The forces; with drift_next, also the closing half kick of this step and the half kick and
  // drift of the next, each thread for its block once its forces are final (Run), the two
  // largest displacements since the last rebuild into fused_moved_.
  template <bool kAdhesion, bool kRolling>
  void ComputeForces(bool drift_next);
  void ComputeForcesDispatch(bool drift_next = false);
  void CutBlocks(std::size_t blocks);  // block_ for that many threads
  // This thread's particles in a parallel region over n (drift and kick): an equal share of the
  // particles that move, as cut with the force loop's blocks, or an even share if there is no
  // such cut.
  std::pair<std::size_t, std::size_t> ThreadRange(std::size_t n) const;
  void BuildNeighbors();
  // Reorders the particles by cell (then id) for memory locality, every few rebuilds; contact
  // history follows the particles by id.
  void SortByCell();
  // Keeps the contact histories by the ids of their pairs and drops the list (before particles
  // are reordered or removed; the next BuildNeighbors restores them).
  void StashHistory();
  // Removes the particles past the sink; true if any were.
  bool RemoveSunk();
  Vec3 MinimumImage(Vec3 d) const;
  void SetImageLengths();  // box_len_, half_len_ from box_
  void Wrap(Vec3& x) const;
  void CheckState() const;

  DemOptions o_;
  Box box_;
  // Per axis: the box length, and half of it on a periodic axis (∞ on a closed one), for the
  // minimum image in the force loop.
  std::array<double, 3> box_len_{}, half_len_{};
  std::vector<Plane> walls_;
  Particles p_;
  TimeStep dt_;
  double zeta_ = 0.0, k_t_ = 0.0, k_r_ = 0.0, search_extra_ = 0.0;
  // Half neighbour list (CSR): partners of i are nbr_[start_[i] .. start_[i+1]), ascending.
  std::vector<std::int64_t> start_, nbr_;
  std::vector<Vec3> hist_t_, hist_r_;  // contact history per pair slot
  // Per slot, for contacts across thread blocks only: force on i, torques on i and j.
  std::vector<Vec3> pair_f_, pair_ti_, pair_tj_;
  struct SlotPair {
    double r_eff, sqrt_m_eff;
  };
  std::vector<SlotPair> slot_pair_;
  // Per thread: a batch of contacts being evaluated and the order their results are added in.
  enum EntryKind : std::uint8_t { kWithin, kToSlot, kFromSlot, kWall, kTool };
  static constexpr int kEntries = 2 * contact::Batch::kSize;
  struct ToolHit {
    std::size_t i, slice;
    Vec3 f;  // on the particle
  };
  struct BatchWork {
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
    // The block's two largest displacements and the time it took, of a drift in the force loop.
    double moved_first = 0, moved_second = 0, fused_drift_s = 0;
  };
  std::vector<BatchWork> work_;
  std::array<double, 2> fused_moved_{};  // of the force loop's drift, as Run's Top2
  // Work arrays of BuildNeighbors, kept between rebuilds.
  struct RebuildScratch {
    std::vector<double> radii, sx, sy, sz, sr;  // radii; positions and radii in cell order
    std::vector<double> cmax;                   // per cell, its largest radius
    std::vector<std::int64_t> cstart, astart, cpart, fill, start, nbr, row_end;
    std::vector<std::size_t> pcell, part_begin;
    std::vector<std::vector<std::uint64_t>> part_pairs;  // per part, (lower << 32 | higher)
    std::vector<Vec3> hist_t, hist_r;
  };
  RebuildScratch scratch_;
  // The force loop's thread blocks: block b takes particles [block_[b], block_[b + 1]), cut so
  // that each has its thread's share of the modelled work (its rows' slots, those within reach at
  // the last rebuild weighted as the lanes they become, a share for each particle that moves and
  // its wall and tool contacts), so that dense or frozen parts of the domain, or a slower core, do
  // not leave a thread idle; move_block_ likewise for drift and kick (the particles that move). The
  // slots (row, slot) whose partner lies in a later block; all for `cross_blocks_` blocks (0: to be
  // cut again, after a rebuild or a change of the frozen set).
  std::vector<std::size_t> block_, move_block_;
  // Per thread, its share of the modelled work of the blocks and of drift, updated at each cut
  // from the times the threads took since the last one.
  std::vector<double> force_share_, drift_share_;
  bool shares_fixed_ = false;
  std::vector<std::pair<std::size_t, std::size_t>> cross_;
  // The slots of cross_ by partner m ≥ block_[1]: cross_in_[cross_in_start_[m − block_[1]] ..
  // cross_in_start_[m − block_[1] + 1]), ascending (the contacts phase B adds to m first).
  std::vector<std::int64_t> cross_in_start_;
  std::vector<std::size_t> cross_in_;
  // Per particle, the slots of its row within contact reach when the list was built.
  std::vector<std::uint32_t> near_;
  std::size_t cross_blocks_ = 0;
  contact::BatchIsa isa_ = contact::BestBatchIsa();
  // Per slot, from the last force evaluation: no force (then no history either; the slot's
  // force and torques are stale and not read), attracting (adhesion range, not touching) or
  // touching; stale until the first evaluation after a rebuild.
  enum PairState : std::uint8_t { kNoForce = 0, kAttracting = 1, kTouching = 2, kStale = 3 };
  static_assert(kTouching == kAttracting + 1, "the force loop sets the state by an addition");
  // Held as PairState (and the entries' kinds as EntryKind), not std::uint8_t: the compiler
  // must assume that a store through an unsigned char changes any object, one through an enum
  // only that enum's (the cohesive 21 000-particle bed, 2 threads: 2-3 % less time).
  std::vector<PairState> pair_state_;
  std::vector<Vec3> wall_hist_t_, wall_hist_r_;  // per particle × wall
  std::optional<Tool> tool_;
  std::vector<Vec3> tool_hist_t_, tool_hist_r_;  // per particle
  // Per particle × wall and per particle: 0 only if both histories are zero (1 may still hold
  // zeros), so that a particle away from the walls and the tool costs a byte test each, not six
  // vector compares. Reordered and compacted with the particles; set to 1 throughout wherever
  // the history arrays are resized otherwise.
  std::vector<std::uint8_t> wall_live_, tool_live_;
  void MarkContactsLive();
  // Whether the wall and tool contact marks are sized for n particles.
  bool LiveMarksFit(std::size_t n) const;
  double sink_x_ = std::numeric_limits<double>::infinity();
  double ceiling_z_ = std::numeric_limits<double>::infinity();
  std::int64_t ejected_ = 0;
  std::int64_t removed_ = 0;
  std::vector<std::uint8_t> frozen_;  // per particle, 0 = active (empty: none ever frozen)
  std::size_t frozen_count_ = 0;
  bool rebuild_due_ = false;  // a particle was unfrozen: its pairs must be back in the list
  std::vector<Vec3> x_at_build_;
  // Contact history keyed by (id_i, id_j) while the particles are being reordered.
  std::unordered_map<std::uint64_t, std::pair<Vec3, Vec3>> moved_history_;
  double time_s_ = 0.0;
  std::int64_t step_ = 0, rebuilds_ = 0;
  StepTimings timings_;
};

}  // namespace spreadlab::dem
