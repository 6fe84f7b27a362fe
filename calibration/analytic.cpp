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

// Every request's statistics: value(response, request, z), z the request's noise at point(r).
template <typename Response, typename Point, typename Value>
std::vector<std::vector<double>> Simulate(const std::vector<Request>& batch,
                                          const std::vector<std::vector<Response>>& responses,
                                          double rho, std::uint64_t noise_seed, int& runs,
                                          Point point, Value value) {
  std::vector<std::vector<double>> out;
  for (const Request& r : batch) {
    const auto& resp = responses.at(static_cast<std::size_t>(r.condition));
    std::vector<double> y;
    for (std::size_t s = 0; s < resp.size(); ++s)
      y.push_back(value(resp[s], r, Deviate(noise_seed, rho, r, s, point(r))));
    out.push_back(std::move(y));
    ++runs;
  }
  return out;
}

}  // namespace

AnalyticSimulator::AnalyticSimulator(std::vector<std::vector<AnalyticResponse>> responses,
                                     double seed_correlation, std::uint64_t noise_seed)
    : responses_(std::move(responses)), rho_(seed_correlation), noise_seed_(noise_seed) {}

std::vector<std::vector<double>> AnalyticSimulator::Evaluate(const std::vector<Request>& batch) {
  return Simulate(
      batch, responses_, rho_, noise_seed_, runs_,
      [](const Request& r) { return std::bit_cast<std::uint64_t>(std::log(r.gamma_mj_m2)); },
      [](const AnalyticResponse& a, const Request& r, double z) {
        const double u = std::log(r.gamma_mj_m2);
        return a.mean(u) + a.sd(u) * z;
      });
}

AnalyticSimulator2::AnalyticSimulator2(std::vector<std::vector<AnalyticResponse2>> responses,
                                       double seed_correlation, std::uint64_t noise_seed)
    : responses_(std::move(responses)), rho_(seed_correlation), noise_seed_(noise_seed) {}

std::vector<std::vector<double>> AnalyticSimulator2::Evaluate(const std::vector<Request>& batch) {
  return Simulate(
      batch, responses_, rho_, noise_seed_, runs_,
      [](const Request& r) {
        return CounterKey(std::bit_cast<std::uint64_t>(std::log(r.gamma_mj_m2)),
                          std::bit_cast<std::uint64_t>(r.theta), 11);
      },
      [](const AnalyticResponse2& a, const Request& r, double z) {
        const double u = std::log(r.gamma_mj_m2);
        return a.mean(u, r.theta) + a.sd(u, r.theta) * z;
      });
}

}  // namespace spreadlab::calibration
