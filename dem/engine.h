#pragma once
// The DEM engine: spheres in a box with periodic axes and plane walls, a spreading tool, and
// velocity-Verlet integration of translation and rotation. A step is made of passes, each in a
// folder of its own (docs/architecture.md):
//
//   drift (integrate/)  →  rebuild the neighbour list if due (neighbor/)  →  forces (force/,
//   with the contact law of contact/)  →  closing half kick (integrate/)
//
// The list is a half neighbour list with a skin, rebuilt when the two largest displacements
// since the last build add up to the skin (contact histories carried over), the particles
// reordered along a Morton curve of the cells every few rebuilds. Contacts are evaluated in
// batches by a vectorised kernel and added to both particles in the order one thread walking the
// rows would add them, so results are bit-identical for any OpenMP thread count and any x86-64
// instruction set. Parts a run does not need are not computed (run_law.h): no adhesion kernel or
// enlarged search radius when γ = 0, no rolling history when μ_R = 0 — chosen once per run
// (template flags), not per pair. Removal (sink, ceiling) and freezing are in removal.cpp, restart
// files in restart.cpp.

#include <array>
#include <cstdint>
#include <limits>
#include <optional>
#include <string>
#include <utility>
#include <vector>

#include "dem/box_image.h"
#include "dem/contact/batch.h"
#include "dem/force/batch_work.h"
#include "dem/force/blocks.h"
#include "dem/force/pair_slots.h"
#include "dem/neighbor/neighbor_list.h"
#include "dem/options.h"
#include "dem/particles.h"
#include "dem/run_law.h"
#include "dem/tool.h"

namespace spreadlab::dem {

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
  // being finite or a particle leaves the box along a non-periodic axis (checked every
  // kStateCheckSteps steps and at the end).
  void Run(std::int64_t steps);
  static constexpr std::int64_t kStateCheckSteps = 1000;
  Diagnostics Diagnose() const;

  // A restart file holds everything the next steps depend on — particles in their order with
  // their last forces, walls, step, time, the neighbour list with its reference positions and
  // rebuild count, and every contact history — so a run continues bit-identically from it.
  void WriteRestart(const std::string& path) const;
  // Throws InputError if the file is not a restart or its time step differs from the options'.
  static Engine ReadRestart(const std::string& path, const DemOptions& options);

  const Particles& particles() const { return p_; }
  Particles& mutable_particles() { return p_; }
  const TimeStep& time_step() const { return law_.dt; }
  const DemOptions& options() const { return o_; }
  const Box& box() const { return image_.box; }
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
  using NeighborList = NeighborRows;
  NeighborList neighbor_list() const { return list_; }
  // The threads' shares of the work of the force loop and of drift and kick follow each
  // thread's measured speed (a core can run slower than the other for seconds on end). For
  // tests: fixed shares instead (one per thread, summing to 1; empty: measured again). The
  // results do not depend on the shares, only the time does.
  void FixThreadShares(std::vector<double> shares) { blocks_.FixShares(std::move(shares)); }

 private:
  Engine() = default;
  // Neighbour list (neighbor/): a new list, the histories carried over to it, the per-slot
  // arrays prepared.
  void BuildNeighbors();
  // Reorders the particles by cell (then id) for memory locality, every few rebuilds; contact
  // histories follow the particles by id.
  void SortByCell();
  // Removal (removal.cpp): the particles past the sink or the ceiling; true if any were.
  bool RemoveSunk();
  // Forces (force/): with drift_next, also the closing half kick of this step and the half
  // kick and drift of the next, each thread for its block once its forces are final (Run), the
  // two largest squared displacements since the last rebuild into fused_moved_.
  template <bool kAdhesion, bool kRolling>
  void ComputeForces(bool drift_next);
  void ComputeForcesDispatch(bool drift_next = false);
  template <bool kAdhesion, bool kRolling>
  friend class ForcePass;  // one thread's passes of the force loop (force/force_pass.h)
  void CutBlocks(std::size_t threads);
  void SumToolForce(Tool& tool, std::size_t threads);  // from the threads' tool hits
  // Integration (integrate/): the drift of every particle that moves (with the last step's
  // closing kick if kick_first), its two largest squared displacements since the rebuild into
  // moved; the closing half kick.
  void Drift(bool kick_first, double moved[2]);
  void CloseKick();
  void CheckState() const;
  void MarkContactsLive();  // every wall and tool contact mark set (none known to be zero)
  // Whether the wall and tool contact marks are sized for n particles.
  bool LiveMarksFit(std::size_t n) const;

  DemOptions o_;
  RunLaw law_;
  BoxImage image_;
  std::vector<Plane> walls_;
  Particles p_;
  contact::BatchIsa isa_ = contact::BestBatchIsa();

  // The neighbour list, the spare whose arrays the next build reuses, per particle its row's
  // slots within contact reach at the build, and the positions it was built at.
  NeighborSearch search_;
  NeighborRows list_, spare_list_;
  std::vector<std::uint32_t> near_;
  std::vector<Vec3> x_at_build_;
  std::int64_t rebuilds_ = 0;
  bool rebuild_due_ = false;  // a particle was unfrozen: its pairs must be back in the list
  bool masses_due_ = false;   // a particle was frozen: its slots' masses are stale

  // Contact state (force/pair_slots.h): per slot of the list, per particle × wall, per
  // particle for the tool; histories by ids while particles are reordered.
  PairSlots slots_;
  std::vector<Vec3> spare_hist_t_, spare_hist_r_;
  SurfaceContacts wall_contacts_, tool_contacts_;
  StashedHistory stash_;
  std::optional<Tool> tool_;

  // The force loop's thread blocks and per-thread batches; the two largest squared
  // displacements of the drift it did (as Drift's).
  ThreadBlocks blocks_;
  std::vector<BatchWork> work_;
  std::array<double, 2> fused_moved_{};

  // Removal and freezing.
  double sink_x_ = std::numeric_limits<double>::infinity();
  double ceiling_z_ = std::numeric_limits<double>::infinity();
  std::int64_t ejected_ = 0;
  std::int64_t removed_ = 0;
  std::vector<std::uint8_t> frozen_;  // per particle, 0 = active (empty: none ever frozen)
  std::size_t frozen_count_ = 0;
  const std::uint8_t* FrozenOrNull() const { return frozen_count_ > 0 ? frozen_.data() : nullptr; }

  double time_s_ = 0.0;
  std::int64_t step_ = 0;
  StepTimings timings_;
};

}  // namespace spreadlab::dem
