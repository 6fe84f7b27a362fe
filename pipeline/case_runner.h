#pragma once
// Spread cases fanned out over MPI ranks, shared by `sweep` and `calibrate`.
//
// Under `mpirun -n N` every rank calls CaseRunner::Run with the same list of cases; case k of
// those still to run goes to rank k mod N. Rank 0 alone writes the database: it records each
// case as a child run (`simulate`) before any starts and commits each as its outcome arrives (a
// rank's outcome travels as JSON; its files are in the case's folder). A case already done
// with the same config (seed included) and code version, whose depth map is still on disk, is
// not run again but read back. Beds are prepared first, shared out over the ranks, so that no
// two ranks settle the same pile. A case that fails is recorded failed; the others go on.

#include <cstdint>
#include <functional>
#include <optional>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "pipeline/cli.h"
#include "pipeline/run_record.h"
#include "pipeline/scene_config.h"
#include "pipeline/spread_stage.h"

namespace spreadlab::pipeline {

// The MPI runtime, only when started by mpirun (a plain run needs none).
class Mpi {
 public:
  Mpi();
  ~Mpi();
  Mpi(const Mpi&) = delete;
  Mpi& operator=(const Mpi&) = delete;
  bool on() const { return on_; }
  int rank() const { return rank_; }
  int size() const { return size_; }
  void SendString(const std::string& s, int to, int tag) const;
  std::optional<std::string> TryReceive(int tag) const;  // from any rank, if one is waiting
  std::vector<int> Broadcast(std::vector<int> v) const;  // from rank 0
  std::string Broadcast(std::string s) const;            // from rank 0
  void SleepyBarrier() const;                            // a barrier that does not spin a core
  // OpenMP threads per rank: --threads, else cores / ranks on this node.
  int ThreadsPerRank(int requested) const;
  // Under mpirun with more than one rank: prints the error and aborts the whole job (an error
  // that one rank meets alone would otherwise leave the others waiting for it). Does nothing
  // otherwise, and the caller rethrows.
  void AbortOnError(const std::exception& e) const;

  // Starts the MPI runtime (if under mpirun) and runs `body(mpi)` on every rank; an error is
  // rethrown after AbortOnError.
  template <typename Body>
  static void RunOnRanks(Body&& body) {
    Mpi mpi;
    try {
      body(mpi);
    } catch (const std::exception& e) {
      mpi.AbortOnError(e);
      throw;
    }
  }

 private:
  bool on_ = false;
  int rank_ = 0, size_ = 1;
};

struct CaseSpec {
  std::vector<std::string> overrides;  // on the scene file
  std::string label;                   // "dem.surface_energy=0.02 seed=1"
  std::uint64_t seed = 1;
  std::string scene_file;
  SceneConfig config;
  nlohmann::json config_json;
  std::string sha;
};

// Loads the scene with the overrides and fills config, config_json and sha.
CaseSpec MakeCaseSpec(const std::string& scene_file, std::vector<std::string> overrides,
                      std::string label, std::uint64_t seed);

struct CaseResult {
  bool ok = false;
  bool skipped = false;  // done before: read back, not run
  db::RunId run_id = 0;
  std::string error;
  nlohmann::json outcome;              // SpreadCaseOutcome JSON (run now) or the dem_runs figures
  std::optional<RecordedLayer> layer;  // the depth map and its statistics
};

class CaseRunner {
 public:
  // `parent` (rank 0 only; null elsewhere) is the run the cases are children of.
  CaseRunner(const Mpi& mpi, const CommonOptions& common, RunRecorder* parent);
  // Every rank calls this with the same cases; rank 0 gets the results (others: empty).
  // `log` (rank 0) gets one line per case as it ends.
  std::vector<CaseResult> Run(const std::vector<CaseSpec>& cases,
                              const std::function<void(const std::string&)>& log = {});

 private:
  const Mpi& mpi_;
  CommonOptions common_;
  RunRecorder* parent_;
};

}  // namespace spreadlab::pipeline
