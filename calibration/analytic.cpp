#include "calibration/analytic.h"

#include <bit>
#include <cmath>

#include "calibration/distributions.h"
#include "layer/counter_rng.h"

namespace spreadlab::calibration {

namespace {

// The standard normal noise of statistic s of request r at the point keyed `point`: a part
// common to the request's seed (weight √ρ) and one of its own.
double Deviate(std::uint64_t noise_seed, double rho, const Request& r, std::size_t s,
               std::uint64_t point) {
  const std::uint64_t stream = static_cast<std::uint64_t>(r.condition) * 64 + s;
  const double common = CounterNormal(noise_seed, stream, r.seed);
  const double own = CounterNormal(CounterKey(noise_seed, stream, r.seed), 7, point);
  return std::sqrt(rho) * common + std::sqrt(1.0 - rho) * own;
}

}  // namespace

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
      const double z = Deviate(noise_seed_, rho_, r, s, std::bit_cast<std::uint64_t>(u));
      y.push_back(resp[s].mean(u) + resp[s].sd(u) * z);
    }
    out.push_back(std::move(y));
    ++runs_;
  }
  return out;
}

AnalyticSimulator2::AnalyticSimulator2(std::vector<std::vector<AnalyticResponse2>> responses,
                                       double seed_correlation, std::uint64_t noise_seed)
    : responses_(std::move(responses)), rho_(seed_correlation), noise_seed_(noise_seed) {}

std::vector<std::vector<double>> AnalyticSimulator2::Evaluate(const std::vector<Request>& batch) {
  std::vector<std::vector<double>> out;
  for (const Request& r : batch) {
    const auto& resp = responses_.at(static_cast<std::size_t>(r.condition));
    const double u = std::log(r.gamma_mj_m2);
    std::vector<double> y;
    for (std::size_t s = 0; s < resp.size(); ++s) {
      const double z = Deviate(
          noise_seed_, rho_, r, s,
          CounterKey(std::bit_cast<std::uint64_t>(u), std::bit_cast<std::uint64_t>(r.theta), 11));
      y.push_back(resp[s].mean(u, r.theta) + resp[s].sd(u, r.theta) * z);
    }
    out.push_back(std::move(y));
    ++runs_;
  }
  return out;
}

}  // namespace spreadlab::calibration
