#pragma once
// An analytic Simulator for tests and benchmarks: each statistic is a given curve of
// u = ln γ plus Gaussian noise of a given (u-dependent) standard deviation, the noise of runs
// that share a seed correlated by ρ (like runs from one prepared bed). Reproducible: the noise
// of (condition, statistic, γ, seed) is a counter-based deviate of `noise_seed`.

#include <cstdint>
#include <functional>
#include <vector>

#include "calibration/calibrate.h"

namespace spreadlab::calibration {

struct AnalyticResponse {
  std::function<double(double)> mean;  // of u
  std::function<double(double)> sd;    // of one run, of u
};

class AnalyticSimulator final : public Simulator {
 public:
  // responses[condition][statistic].
  AnalyticSimulator(std::vector<std::vector<AnalyticResponse>> responses, double seed_correlation,
                    std::uint64_t noise_seed);
  std::vector<std::vector<double>> Evaluate(const std::vector<Request>& batch) override;
  int runs() const { return runs_; }

 private:
  std::vector<std::vector<AnalyticResponse>> responses_;
  double rho_;
  std::uint64_t noise_seed_;
  int runs_ = 0;
};

// The same with a second parameter: curves of (u, θ) (Request::theta), for joint calibration.
struct AnalyticResponse2 {
  std::function<double(double, double)> mean;  // of u, θ
  std::function<double(double, double)> sd;
};

class AnalyticSimulator2 final : public Simulator {
 public:
  AnalyticSimulator2(std::vector<std::vector<AnalyticResponse2>> responses, double seed_correlation,
                     std::uint64_t noise_seed);
  std::vector<std::vector<double>> Evaluate(const std::vector<Request>& batch) override;
  int runs() const { return runs_; }

 private:
  std::vector<std::vector<AnalyticResponse2>> responses_;
  double rho_;
  std::uint64_t noise_seed_;
  int runs_ = 0;
};

}  // namespace spreadlab::calibration
