#include "calibration/analytic.h"

#include <bit>
#include <cmath>

#include "calibration/distributions.h"
#include "layer/counter_rng.h"

namespace spreadlab::calibration {

AnalyticSimulator::AnalyticSimulator(std::vector<std::vector<AnalyticResponse>> responses,
                                     double seed_correlation, std::uint64_t noise_seed)
    : responses_(std::move(responses)), rho_(seed_correlation), noise_seed_(noise_seed) {}

std::vector<std::vector<double>> AnalyticSimulator::Evaluate(const std::vector<Request>& batch) {
  std::vector<std::vector<double>> out;
  for (const Request& r : batch) {
    const auto& resp = responses_.at(static_cast<std::size_t>(r.condition));
    const double u = std::log(r.gamma_mj_m2);
    std::vector<double> y;
    for (std::size_t s = 0; s < resp.size(); ++s) {
      const std::uint64_t stream = static_cast<std::uint64_t>(r.condition) * 64 + s;
      const double common = CounterNormal(noise_seed_, stream, r.seed);
      const double own = CounterNormal(CounterKey(noise_seed_, stream, r.seed), 7,
                                       std::bit_cast<std::uint64_t>(u));
      const double z = std::sqrt(rho_) * common + std::sqrt(1.0 - rho_) * own;
      y.push_back(resp[s].mean(u) + resp[s].sd(u) * z);
    }
    out.push_back(std::move(y));
    ++runs_;
  }
  return out;
}

}  // namespace spreadlab::calibration
