// bench_calibration [--quick] [--section coverage|beam|joint|all]
//
// coverage: the calibration loop against analytic simulators, many repetitions each — the
//   share of nominal 68/95/99 % intervals that hold the truth, the median 95 % width, the runs
//   used and the time per calibration: (i) a linear response with known Gaussian noise,
//   (ii) a response flat below 0.06 mJ/m² and rising above, noise growing with γ, seeds
//   correlated by ρ, the noise estimated from replicates (truth 0.2: coverage; truth 0.025, in
//   the flat region: how often the answer is a bound).
// beam: the beam-path fit over repeated noisy sets of foils through a hidden path (plate
//   2.1 mm, 49 kV, escape fraction 0.6): depth errors of 10–100 µm Ti-6Al-4V against their
//   stated σ (pulls), for four Ti-6Al-4V foils at 50 kV, and with foils at 40 kV and Al foils
//   added; the singular-value ratio that flags unidentifiable parameters.
// joint: γ with a second parameter θ (joint.h) over repetitions — (a) statistics that separate
//   them: coverage of each parameter's 68/95/99 % profile intervals, median widths, the
//   correlation; (b) statistics that see only u + ln θ: how often the warning says so.
// The intervals are those of the profile likelihood (calibrate.h, joint.h).

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <string>
#include <thread>

#include "bench/summary.h"
#include "calibration/analytic.h"
#include "calibration/beam_fit.h"
#include "calibration/calibrate.h"
#include "calibration/distributions.h"
#include "calibration/joint.h"
#include "pipeline/run_record.h"
#include "xray/forward_model.h"

using namespace spreadlab;
using namespace spreadlab::calibration;

namespace {

std::string g_speed, g_error;  // the summary line: the first coverage case

double Softplus(double x) { return 0.3 * std::log1p(std::exp(x / 0.3)); }

std::vector<AnalyticResponse> Linear() {
  return {{[](double u) { return 60.0 + 8.0 * u; }, [](double) { return 1.5; }},
          {[](double u) { return 300.0 - 40.0 * u; }, [](double) { return 12.0; }}};
}

std::vector<AnalyticResponse> Hinge() {
  const double uf = std::log(0.06);
  return {{[uf](double u) { return 50.0 + 12.0 * Softplus(u - uf); },
           [](double u) { return 0.8 * std::exp(0.25 * (u + 2.0)); }},
          {[uf](double u) { return 200.0 + 60.0 * Softplus(u - uf); },
           [](double u) { return 8.0 * std::exp(0.25 * (u + 2.0)); }}};
}

struct Case {
  const char* name;
  std::vector<AnalyticResponse> resp;
  double gamma0, rho;
  bool known_noise;
  int layers, budget, seeds;
};

void Coverage(bool quick) {
  const int reps = quick ? 300 : 2000;
  const std::vector<Case> cases = {
      {"(i) linear, known noise", Linear(), 0.11, 0.0, true, 3, 9, 1},
      {"(i) linear, known noise", Linear(), 0.11, 0.0, true, 3, 15, 1},
      {"(ii) flat+rise, rho 0.2", Hinge(), 0.2, 0.2, false, 5, 15, 2},
      {"(ii) flat+rise, rho 0.5", Hinge(), 0.2, 0.5, false, 5, 15, 2},
      {"(ii) flat+rise, rho 0.8", Hinge(), 0.2, 0.8, false, 5, 15, 2},
      {"(ii) flat+rise, rho 0.9", Hinge(), 0.2, 0.9, false, 5, 15, 2},
      {"(ii) flat+rise, rho 0.5", Hinge(), 0.2, 0.5, false, 5, 21, 3},
      {"(ii) truth in flat region", Hinge(), 0.025, 0.5, false, 5, 15, 2},
  };
  std::printf("coverage of the nominal intervals (%d repetitions each)\n", reps);
  std::printf("%-28s %6s %5s %6s %6s %6s %7s %7s %6s %8s\n", "case", "budget", "seeds", "68%",
              "95%", "99%", "bound95", "w95_ln", "runs", "ms/calib");
  for (const Case& k : cases) {
    int c68 = 0, c95 = 0, c99 = 0, bounds = 0;
    double runs = 0;
    std::vector<double> widths;
    const auto t0 = std::chrono::steady_clock::now();
    for (int rep = 0; rep < reps; ++rep) {
      const std::uint64_t key = 300000 + static_cast<std::uint64_t>(rep);
      Condition c;
      c.name = "bench";
      c.statistics = {"mean_um", "variance_um2"};
      AnalyticSimulator measured({k.resp}, k.rho, key);
      std::vector<Request> req;
      for (int i = 0; i < k.layers; ++i)
        req.push_back({0, k.gamma0, 1000 + static_cast<std::uint64_t>(i)});
      const auto out = measured.Evaluate(req);
      c.target = Eigen::VectorXd::Zero(2);
      for (const auto& y : out) {
        c.target(0) += y[0] / k.layers;
        c.target(1) += y[1] / k.layers;
      }
      c.target_cov = Eigen::MatrixXd::Zero(2, 2);
      const double u0 = std::log(k.gamma0);
      if (k.known_noise) {
        for (int s = 0; s < 2; ++s) c.target_cov(s, s) = std::pow(k.resp[s].sd(u0), 2) / k.layers;
        c.known_noise_sd = {k.resp[0].sd(u0), k.resp[1].sd(u0)};
      } else {
        for (const auto& y : out)
          for (int a = 0; a < 2; ++a)
            for (int b = 0; b < 2; ++b)
              c.target_cov(a, b) +=
                  (y[a] - c.target(a)) * (y[b] - c.target(b)) / (k.layers - 1) / k.layers;
        c.target_dof = k.layers - 1;
      }
      CalibrationOptions o;
      o.budget = k.budget;
      o.seeds.clear();
      for (int s = 1; s <= k.seeds; ++s) o.seeds.push_back(static_cast<std::uint64_t>(s));
      o.profile_points = 201;
      AnalyticSimulator sim({k.resp}, k.rho, key + 777777);
      const CalibrationResult r = Calibrate({c}, o, sim);
      auto in = [&](double level) {
        const Interval& i = r.Gamma(level);
        return k.gamma0 >= i.lo && k.gamma0 <= i.hi;
      };
      c68 += in(0.6827);
      c95 += in(0.95);
      c99 += in(0.99);
      bounds += r.Gamma(0.95).kind != IntervalKind::kInterval;
      widths.push_back(std::log(r.Gamma(0.95).hi / r.Gamma(0.95).lo));
      runs += static_cast<double>(r.evaluations.size());
    }
    const double ms =
        std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count() /
        reps;
    std::nth_element(widths.begin(), widths.begin() + reps / 2, widths.end());
    if (g_speed.empty()) {
      g_speed = bench::Format("%.1f ms per calibration (%s)", ms, k.name);
      g_error = bench::Format("95 %% coverage %.3f", c95 / double(reps));
    }
    std::printf("%-28s %6d %5d %6.3f %6.3f %6.3f %7.3f %7.3f %6.1f %8.1f\n", k.name, k.budget,
                k.seeds, c68 / double(reps), c95 / double(reps), c99 / double(reps),
                bounds / double(reps), widths[static_cast<std::size_t>(reps / 2)], runs / reps, ms);
  }
  std::printf("\n");
}

void Beam(bool quick) {
  const int reps = quick ? 40 : 300;
  xray::BeamOptions hidden = xray::BeamOptions::Default();
  xray::ParameterRef(hidden, xray::BeamParameter::kPlateThickness) = 2100.0;
  hidden.spectrum.kv = 49.0;
  hidden.detector.escape_fraction = 0.6;
  struct Spec {
    std::string material;
    double um, kv;
  };
  const std::vector<Spec> ti = {
      {"ti64", 10, NAN}, {"ti64", 25, NAN}, {"ti64", 50, NAN}, {"ti64", 100, NAN}};
  std::vector<Spec> more = ti;
  for (double d : {10.0, 25.0, 50.0, 100.0}) more.push_back({"ti64", d, 40.0});
  for (double d : {200.0, 500.0, 1000.0}) more.push_back({"al6061", d, NAN});
  const double tol = 0.1, sigma_t = 1e-4;
  const xray::TransmissionModel truth(hidden, hidden.materials.Get("ti64"));
  const xray::BeamOptions start = xray::BeamOptions::Default();
  std::printf(
      "beam-path fit: hidden plate 2100 µm, 49 kV, escape 0.6; foil tolerance %.2f µm "
      "(1σ), σ_T %.0e; %d noisy foil sets\n",
      tol, sigma_t, reps);
  std::printf("start path (defaults) depth error:");
  for (double d : {10.0, 25.0, 50.0, 100.0})
    std::printf("  %g µm: %+.2f", d,
                DepthFromTransmission(start, "ti64", truth.Transmission(d)) - d);
  std::printf(" µm\n");
  std::printf("%-26s %8s %8s %8s %8s %8s %10s %9s %8s\n", "foils", "d_um", "rms_err", "p95_err",
              "max_err", "rms_pull", "|pull|<3", "sv_ratio", "ms/fit");
  for (const auto& [name, specs] :
       {std::pair<const char*, const std::vector<Spec>*>{"4 ti64 @50kV", &ti},
        {"+4 ti64 @40kV, 3 al6061", &more}}) {
    std::vector<std::vector<double>> err(3), pull(3);
    double sv = 0, ms = 0;
    for (int rep = 0; rep < reps; ++rep) {
      const std::uint64_t seed = 5000 + static_cast<std::uint64_t>(rep);
      std::vector<FoilMeasurement> foils;
      for (std::size_t i = 0; i < specs->size(); ++i) {
        const Spec& s = (*specs)[i];
        xray::BeamOptions b = hidden;
        if (std::isfinite(s.kv)) b.spectrum.kv = s.kv - 1.0;
        const xray::TransmissionModel m(b, b.materials.Get(s.material));
        FoilMeasurement f;
        f.material = s.material;
        f.nominal_um = s.um;
        f.tolerance_um = tol;
        f.transmission = m.Transmission(s.um + tol * CounterNormal(seed, 1, i)) +
                         sigma_t * CounterNormal(seed, 2, i);
        f.sigma = sigma_t;
        f.kv_setting = s.kv;
        foils.push_back(f);
      }
      const auto t0 = std::chrono::steady_clock::now();
      const BeamFitResult fit = FitBeam(start, foils);
      ms +=
          std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
      sv += fit.singular_values.back() / fit.singular_values.front();
      const double ds[] = {10.0, 50.0, 100.0};
      for (int q = 0; q < 3; ++q) {
        const double t = truth.Transmission(ds[q]);
        const double e = DepthFromTransmission(fit.beam, "ti64", t) - ds[q];
        err[q].push_back(e);
        pull[q].push_back(e / DepthSigma(fit, BeamFitOptions{}.parameters, "ti64", t));
      }
    }
    const double ds[] = {10.0, 50.0, 100.0};
    for (int q = 0; q < 3; ++q) {
      double s2 = 0, p2 = 0, mx = 0;
      int in3 = 0;
      std::vector<double> ae;
      for (std::size_t i = 0; i < err[q].size(); ++i) {
        s2 += err[q][i] * err[q][i];
        p2 += pull[q][i] * pull[q][i];
        mx = std::max(mx, std::abs(err[q][i]));
        in3 += std::abs(pull[q][i]) < 3;
        ae.push_back(std::abs(err[q][i]));
      }
      std::sort(ae.begin(), ae.end());
      std::printf("%-26s %8.0f %8.3f %8.3f %8.3f %8.2f %10.3f %9.2g %8.1f\n", q == 0 ? name : "",
                  ds[q], std::sqrt(s2 / reps), ae[static_cast<std::size_t>(0.95 * (reps - 1))], mx,
                  std::sqrt(p2 / reps), in3 / double(reps), sv / reps, ms / reps);
    }
  }
  std::printf("\n");
}

void Joint(bool quick) {
  const int reps = quick ? 30 : 400;
  const double g_true = 0.11, th_true = 0.07;
  struct Case {
    const char* name;
    std::vector<AnalyticResponse2> resp;
  };
  const std::vector<Case> cases = {
      {"separable",
       {{[](double u, double th) { return 60.0 + 6.0 * u + 5.0 * std::log(th); },
         [](double, double) { return 0.6; }},
        {[](double u, double th) { return 150.0 - 20.0 * u + 25.0 * std::log(th); },
         [](double, double) { return 4.0; }}}},
      {"only u + ln θ",
       {{[](double u, double th) { return 60.0 + 6.0 * (u + std::log(th)); },
         [](double, double) { return 0.6; }},
        {[](double u, double th) { return 150.0 - 20.0 * (u + std::log(th)); },
         [](double, double) { return 4.0; }}}}};
  std::printf(
      "joint calibration of γ and θ (rolling resistance 0.02–0.2, log scale): truth γ %.2f, θ "
      "%.2f; budget 20 × seeds {1, 2}, ρ 0.5 (assumed 0.8), target σ 0.4 µm / 3 µm², 10 "
      "layers; %d repetitions\n",
      g_true, th_true, reps);
  std::printf("%-14s %5s %8s %8s %8s %8s %8s %8s %9s %10s %8s\n", "case", "param", "cov68", "cov95",
              "cov99", "med_w95", "bounds", "|corr|", "warned", "s2/s1", "s/calib");
  for (const Case& c : cases) {
    int in[2][3] = {{0, 0, 0}, {0, 0, 0}}, bound[2] = {0, 0}, warned = 0;
    std::vector<double> w95[2], corr, ratio;
    double secs = 0;
    for (int rep = 0; rep < reps; ++rep) {
      AnalyticSimulator2 sim({c.resp}, 0.5, 9000 + static_cast<std::uint64_t>(rep));
      Condition cond;
      cond.name = "b";
      cond.statistics = {"mean_um", "variance_um2"};
      cond.target.resize(2);
      // The measured targets: the truth plus the measurement's own error.
      cond.target(0) = c.resp[0].mean(std::log(g_true), th_true) +
                       0.4 * CounterNormal(77, 1, static_cast<std::uint64_t>(rep));
      cond.target(1) = c.resp[1].mean(std::log(g_true), th_true) +
                       3.0 * CounterNormal(77, 2, static_cast<std::uint64_t>(rep));
      cond.target_cov = Eigen::Matrix2d::Zero();
      cond.target_cov(0, 0) = 0.16;
      cond.target_cov(1, 1) = 9.0;
      cond.target_dof = 9;
      JointOptions o;
      o.base.budget = 20;
      o.base.seeds = {1, 2};
      const auto t0 = std::chrono::steady_clock::now();
      const JointResult r = CalibrateJoint({cond}, o, sim);
      secs += std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
      const double truth[2] = {g_true, th_true};
      for (int p = 0; p < 2; ++p) {
        const std::vector<Interval>& iv = p == 0 ? r.gamma_intervals : r.theta_intervals;
        for (int l = 0; l < 3; ++l) in[p][l] += iv[l].lo <= truth[p] && truth[p] <= iv[l].hi;
        w95[p].push_back(std::log(iv[1].hi / iv[1].lo));
        bound[p] += iv[1].kind != IntervalKind::kInterval;
      }
      corr.push_back(std::abs(r.correlation));
      ratio.push_back(r.singular_values(1) / r.singular_values(0));
      warned += !r.identifiable;
    }
    auto median = [](std::vector<double> v) {
      std::sort(v.begin(), v.end());
      return v[v.size() / 2];
    };
    for (int p = 0; p < 2; ++p) {
      std::printf("%-14s %5s %8.3f %8.3f %8.3f %8.2f %8.3f %8.2f %9.3f %10.3f %8.2f\n",
                  p == 0 ? c.name : "", p == 0 ? "γ" : "θ", in[p][0] / double(reps),
                  in[p][1] / double(reps), in[p][2] / double(reps), median(w95[p]),
                  bound[p] / double(reps), median(corr), warned / double(reps), median(ratio),
                  secs / reps);
    }
  }
  std::printf(
      "med_w95: median ln(hi/lo) of the 95 %% interval (prior: γ %.2f, θ %.2f); bounds: share "
      "of 95 %% answers that are bounds; warned: share flagged not separately identifiable\n\n",
      std::log(64.0), std::log(10.0));
}

}  // namespace

int main(int argc, char** argv) {
  bool quick = false;
  std::string section = "all";
  for (int i = 1; i < argc; ++i) {
    if (!std::strcmp(argv[i], "--quick")) quick = true;
    if (!std::strcmp(argv[i], "--section") && i + 1 < argc) section = argv[++i];
  }
  std::printf("bench_calibration  commit %s  cores %u%s\n\n", pipeline::CodeVersion(),
              std::thread::hardware_concurrency(), quick ? "  (quick)" : "");
  if (section == "all" || section == "coverage") Coverage(quick);
  if (section == "all" || section == "beam") Beam(quick);
  if (section == "all" || section == "joint") Joint(quick);
  bench::Summary("calibration loop", g_speed.empty() ? "—" : g_speed,
                 g_error.empty() ? "—" : g_error);
  return 0;
}
