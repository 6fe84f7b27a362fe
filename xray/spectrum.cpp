#include "xray/spectrum.h"

#include <xraylib.h>

#include <algorithm>
#include <array>
#include <cmath>
#include <numbers>

#include "layer/enum_names.h"
#include "layer/error.h"
#include "xray/material.h"

namespace spreadlab::xray {

namespace {
constexpr EnumNames<SpectrumModel, 3> kModelNames = {
    {{SpectrumModel::kBirchMarshall, "birch_marshall"},
     {SpectrumModel::kKramers, "kramers"},
     {SpectrumModel::kMono, "mono"}}};
}  // namespace

std::string ToString(SpectrumModel model) { return NameOf(kModelNames, model); }

SpectrumModel ParseSpectrumModel(const std::string& text, const std::string& what) {
  if (const auto m = ValueNamed(kModelNames, text)) return *m;
  throw InputError(what + ": spectrum model '" + text + "' is not one of " +
                   NameList(kModelNames, ", "));
}

void SpectrumOptions::Check() const {
  auto bad = [](const std::string& field, const std::string& range) {
    throw InputError("spectrum." + field + " must be " + range);
  };
  if (!(kv >= 5 && kv <= 300)) bad("kv", "in 5..300 kV");
  if (!(takeoff_deg > 0 && takeoff_deg <= 90)) bad("takeoff_deg", "in (0, 90] degrees");
  if (!(step_kev >= 0.001 && step_kev <= 10)) bad("step_kev", "in 0.001..10 keV");
  if (!(min_kev >= 1 && min_kev < kv)) bad("min_kev", "in 1 keV..kv");
  if (!(l_line_scale >= 0)) bad("l_line_scale", ">= 0");
  if (model == SpectrumModel::kMono && !(mono_kev >= 1 && mono_kev <= 1000)) {
    bad("mono_kev", "in 1..1000 keV");
  }
}

namespace {

constexpr double kElectronRestKev = 510.99895;

// 24-point Gauss–Legendre nodes and weights on [-1, 1] (positive half; symmetric).
constexpr std::array<double, 12> kGlX = {
    0.0640568928626056, 0.1911188674736163, 0.3150426796961634, 0.4337935076260451,
    0.5454214713888396, 0.6480936519369755, 0.7401241915785544, 0.8200019859739029,
    0.8864155270044011, 0.9382745520027328, 0.9747285559713095, 0.9951872199970214};
constexpr std::array<double, 12> kGlW = {
    0.1279381953467522, 0.1258374563468283, 0.1216704729278034, 0.1155056680537256,
    0.1074442701159656, 0.0976186521041139, 0.0861901615319533, 0.0733464814110803,
    0.0592985849154368, 0.0442774388174198, 0.0285313886289337, 0.0123412297999872};

template <typename F>
double GaussLegendre(double a, double b, F&& f) {
  const double mid = 0.5 * (a + b), half = 0.5 * (b - a);
  double s = 0.0;
  for (std::size_t i = 0; i < kGlX.size(); ++i) {
    s += kGlW[i] * (f(mid - half * kGlX[i]) + f(mid + half * kGlX[i]));
  }
  return s * half;
}

double InvBeta2(double t_kev) {
  const double g = (t_kev + kElectronRestKev) / kElectronRestKev;
  return 1.0 / (1.0 - 1.0 / (g * g));
}

double TungstenMu(double e_kev) {
  xrl_error* err = nullptr;
  const double mu = CS_Total(74, e_kev, &err);
  if (err) {
    xrl_error_free(err);
    throw InputError("xraylib has no W cross section at " + std::to_string(e_kev) + " keV");
  }
  return mu;
}

}  // namespace

double TungstenStoppingPower(double t_kev) {
  constexpr double kK = 307.075;  // keV cm²/mol  (0.307075 MeV cm²/mol)
  constexpr double kZ = 74.0, kA = 183.84, kI_kev = 0.727;
  const double tau = t_kev / kElectronRestKev;
  const double ib2 = InvBeta2(t_kev);
  const double beta2 = 1.0 / ib2;
  const double i_rel = kI_kev / kElectronRestKev;
  const double f =
      1.0 - beta2 +
      (tau * tau / 8.0 - (2.0 * tau + 1.0) * std::numbers::ln2) / ((tau + 1) * (tau + 1));
  return 0.5 * kK * (kZ / kA) * ib2 *
         (std::log(tau * tau * (tau + 2.0) / (2.0 * i_rel * i_rel)) + f);
}

double ThomsonWhiddingtonConstant(double t0_kev) {
  // Birch and Marshall's tabulated constant for tungsten (keV² cm²/g).
  constexpr std::array<double, 5> kT = {50, 75, 100, 150, 200};
  constexpr std::array<double, 5> kC = {5.40e5, 6.25e5, 7.00e5, 8.40e5, 1.00e6};
  std::size_t i = 0;
  if (t0_kev >= kT.back()) {
    i = kT.size() - 2;
  } else {
    while (i + 2 < kT.size() && t0_kev > kT[i + 1]) ++i;
  }
  const double s = (kC[i + 1] - kC[i]) / (kT[i + 1] - kT[i]);
  return kC[i] + s * (t0_kev - kT[i]);
}

std::vector<double> AbsorptionEdges(const std::vector<const Material*>& materials) {
  std::vector<double> edges;
  for (const Material* m : materials) {
    for (const ElementFraction& el : m->elements) {
      for (int shell : {K_SHELL, L1_SHELL, L2_SHELL, L3_SHELL}) {
        xrl_error* err = nullptr;
        const double e = EdgeEnergy(el.z, shell, &err);
        if (err) {
          xrl_error_free(err);
          continue;
        }
        if (e > 0) edges.push_back(e);
      }
    }
  }
  std::sort(edges.begin(), edges.end());
  edges.erase(std::unique(edges.begin(), edges.end()), edges.end());
  return edges;
}

Spectrum ComputeSpectrum(const SpectrumOptions& o, const std::vector<double>& split_edges_kev) {
  o.Check();
  Spectrum s;
  if (o.model == SpectrumModel::kMono) {
    s.energy_kev.push_back(o.mono_kev);
    s.photons.push_back(1.0);
    return s;
  }
  const double t0 = o.kv;
  const double c_tw = ThomsonWhiddingtonConstant(t0);
  const double inv_sin = 1.0 / std::sin(o.takeoff_deg * std::numbers::pi / 180.0);
  auto brems = [&](double e) {
    if (o.model == SpectrumModel::kKramers) return (t0 - e) / e;
    const double mu = TungstenMu(e);
    const double integral = GaussLegendre(e, t0, [&](double t) {
      const double rho_x = (t0 * t0 - t * t) / c_tw;
      return InvBeta2(t) * std::exp(-mu * rho_x * inv_sin) / TungstenStoppingPower(t);
    });
    return integral / e;
  };
  std::vector<double> edges;
  for (double e : split_edges_kev) {
    if (e > o.min_kev && e < t0) edges.push_back(e);
  }
  std::sort(edges.begin(), edges.end());
  const int n_bins = static_cast<int>(std::ceil((t0 - o.min_kev) / o.step_kev - 1e-9));
  for (int b = 0; b < n_bins; ++b) {
    const double lo = o.min_kev + b * o.step_kev;
    const double hi = std::min(lo + o.step_kev, t0);
    // Split the bin at absorption edges inside it, so that no midpoint stands for both sides.
    double a = lo;
    for (double e : edges) {
      if (e <= a || e >= hi) continue;
      s.energy_kev.push_back(0.5 * (a + e));
      s.photons.push_back(brems(0.5 * (a + e)) * (e - a));
      a = e;
    }
    s.energy_kev.push_back(0.5 * (a + hi));
    s.photons.push_back(brems(0.5 * (a + hi)) * (hi - a));
  }
  if (o.model == SpectrumModel::kBirchMarshall && o.l_lines) {
    struct Line {
      int shell;
      int line;
    };
    const std::array<Line, 8> lines = {{{L3_SHELL, L3M5_LINE},
                                        {L3_SHELL, L3M4_LINE},
                                        {L3_SHELL, L3N5_LINE},
                                        {L3_SHELL, L3M1_LINE},
                                        {L2_SHELL, L2M4_LINE},
                                        {L2_SHELL, L2N4_LINE},
                                        {L1_SHELL, L1M3_LINE},
                                        {L1_SHELL, L1M2_LINE}}};
    auto unabsorbed = [&](double e) {
      return GaussLegendre(e, t0,
                           [&](double t) { return InvBeta2(t) / TungstenStoppingPower(t); }) /
             e;
    };
    for (const Line& l : lines) {
      xrl_error* err = nullptr;
      const double edge = EdgeEnergy(74, l.shell, &err);
      const double omega = FluorYield(74, l.shell, &err);
      const double rate = RadRate(74, l.line, &err);
      const double e_line = LineEnergy(74, l.line, &err);
      if (err) {
        xrl_error_free(err);
        throw InputError("xraylib lacks W L-line data");
      }
      if (!(edge < t0) || e_line < o.min_kev) continue;
      const double above = GaussLegendre(edge, t0, unabsorbed);
      const double mu = TungstenMu(e_line);
      const double absorbed = GaussLegendre(edge, t0, [&](double t) {
        return std::exp(-mu * (t0 * t0 - t * t) / c_tw * inv_sin) / TungstenStoppingPower(t);
      });
      const double plain =
          GaussLegendre(edge, t0, [&](double t) { return 1.0 / TungstenStoppingPower(t); });
      s.energy_kev.push_back(e_line);
      s.photons.push_back(o.l_line_scale * omega * rate * above * absorbed / plain);
    }
  }
  return s;
}

}  // namespace spreadlab::xray
