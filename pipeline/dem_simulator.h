#pragma once
// The DEM side of calibration's Simulator seam (calibration/calibrate.h): a request
// (condition, γ, seed, and the second parameter's value) becomes a spread case of the
// condition's scene, run through the CaseRunner (a child run `simulate` of the calibration's
// run, reused if done before, fanned out over the MPI ranks) and reduced to the statistics
// calibration compares (calibration::SimulatedStatistics).
//
// Under mpirun rank 0 runs the calibration loop: each Evaluate broadcasts its batch, and the
// other ranks, in ServeBatches, run their share of it until rank 0 sends Stop.

#include <cstdint>
#include <functional>
#include <limits>
#include <string>
#include <vector>

#include "calibration/calibrate.h"
#include "db/database.h"
#include "pipeline/calibrate_config.h"
#include "pipeline/case_runner.h"

namespace spreadlab::pipeline {

using ProgressLog = std::function<void(const std::string&)>;

// The statistics of a simulated layer by name: calibration::SimulatedStatistics gives them in
// the order of calibration::DefaultStatistics(), and this is the one place that knows it.
struct SimulatedLayerStatistics {
  double mean_um = 0.0;       // mean effective depth, µm
  double variance_um2 = 0.0;  // spatial variance of effective depth, µm²
};
SimulatedLayerStatistics NamedStatistics(const std::vector<double>& stats);

// The spread case of `condition` at γ (mJ/m²) and `seed`, its layer projected at `pixel_um`;
// with a second parameter (`key` = `theta`, θ finite) its value too, and the condition's beds
// settled at its bed μ_R if it has one (so that points differing in μ_R share beds). The label
// reads "NAME γ=… [key=…] seed=…".
CaseSpec EvaluationCase(const ConditionConfig& condition, double pixel_um, double gamma_mj_m2,
                        std::uint64_t seed, const std::string& key = "",
                        double theta = std::numeric_limits<double>::quiet_NaN());

// A batch of evaluations as rank 0 sends it to the other ranks, or the word to stop them. The
// wire format (JSON with named keys) is internal to one job: every rank runs the same build.
struct EvaluationBatch {
  bool stop = false;
  std::vector<calibration::Request> requests;

  std::string Serialise() const;
  // Throws std::runtime_error on a message Serialise did not write.
  static EvaluationBatch Parse(const std::string& wire);
};

// Runs the cases of `requests` of `config`'s conditions (each at its condition's pixel size in
// `pixel_um`) over the ranks; every rank calls it with the same requests, rank 0 gets the
// results in request order (the others: empty).
std::vector<CaseResult> RunEvaluationBatch(CaseRunner& runner, const CalibrationConfig& config,
                                           const std::vector<double>& pixel_um,
                                           const std::vector<calibration::Request>& requests,
                                           const ProgressLog& log);

class DemSimulator final : public calibration::Simulator {
 public:
  // `config`, `runner` and `mpi` must outlive the simulator; `pixel_um` is the pixel size of
  // each condition's measured layers, µm; `log` (rank 0) gets a line per case as it ends.
  DemSimulator(const Mpi& mpi, CaseRunner& runner, const CalibrationConfig& config,
               std::vector<double> pixel_um, ProgressLog log);

  // Rank 0: broadcasts the batch, runs its share and returns the statistics of each request,
  // in request order. Throws std::runtime_error naming the run if a case failed.
  std::vector<std::vector<double>> Evaluate(
      const std::vector<calibration::Request>& batch) override;

  // The other ranks: run their share of each batch rank 0 sends until it sends Stop.
  void ServeBatches();
  // Rank 0: ends the other ranks' ServeBatches (call it once, also when the loop throws).
  void Stop();

  // Of every evaluation so far, in order: the run that made its layer.
  const std::vector<db::RunId>& run_ids() const { return run_ids_; }
  // Evaluations whose run was done before (read back, not run).
  int reused() const { return reused_; }

 private:
  const Mpi& mpi_;
  CaseRunner& runner_;
  const CalibrationConfig& config_;
  std::vector<double> pixel_um_;
  ProgressLog log_;
  std::vector<db::RunId> run_ids_;
  int reused_ = 0;
};

}  // namespace spreadlab::pipeline
