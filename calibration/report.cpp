// The results' reports: the summaries `spreadlab calibrate` prints, in one place for each loop.

#include <algorithm>
#include <cmath>
#include <cstdio>

#include "calibration/calibrate.h"
#include "calibration/joint.h"
#include "layer/text.h"

namespace spreadlab::calibration {

std::string CalibrationResult::BriefReport() const {
  std::string text;
  Appendf(text, "γ̂ = %.4g mJ/m², 95 %%: %s", gamma_hat_mj_m2, Gamma(0.95).Describe().c_str());
  return text;
}

std::string CalibrationResult::FullReport(const ReportedRun& run) const {
  std::string text;
  Appendf(text, "calibration run %lld: %zu DEM runs (%d done before), %.0f s; %s\n",
          static_cast<long long>(run.id), evaluations.size(), run.reused_evaluations, run.wall_s,
          StopMessage().c_str());
  for (const ConditionFit& c : conditions) {
    for (const StatisticFit& s : c.statistics) {
      Appendf(text, "  %s %s: model %s, noise σ %.3g (%s, ρ %.2f%s)\n", c.name.c_str(),
              s.name.c_str(), s.model.c_str(),
              std::sqrt(s.noise.Variance(std::log(gamma_hat_mj_m2))), s.noise.source.c_str(),
              s.noise.seed_correlation, s.noise.correlation_assumed ? ", assumed" : "");
      Appendf(text, "    %12s %5s %12s %12s %10s\n", "gamma_mJ_m2", "runs", "mean", "model",
              "model_sd");
      for (std::size_t i = 0; i < s.u.size(); ++i) {
        Appendf(text, "    %12.5g %5d %12.4f %12.4f %10.4f\n", std::exp(s.u[i]), s.runs[i],
                s.mean[i], s.prediction[i].mean, std::sqrt(s.prediction[i].variance));
      }
    }
  }
  Appendf(text, "  γ̂ = %.4g mJ/m²", gamma_hat_mj_m2);
  if (std::isfinite(sigma_ln_gamma)) Appendf(text, " (Ceres σ(ln γ) = %.3f)", sigma_ln_gamma);
  Appendf(text, "\n");
  for (const Interval& i : gamma_intervals)
    Appendf(text, "  %4.0f %%: %s\n", i.level * 100, i.Describe().c_str());
  for (const std::string& w : warnings) Appendf(text, "  warning: %s\n", w.c_str());
  Appendf(text, "  result: %s\n", run.result_path.c_str());
  return text;
}

std::string JointResult::ModelList() const {
  std::string list;
  for (const std::string& m : models) list += (list.empty() ? "" : ",") + m;
  return list;
}

std::string JointResult::BriefReport() const {
  std::string text;
  Appendf(text, "γ̂ = %.4g mJ/m², %s = %.4g; 95 %%: γ %s; %s %s", gamma_hat_mj_m2,
          second.name.c_str(), theta_hat, Gamma(0.95).Describe("γ", " mJ/m²", "over").c_str(),
          second.name.c_str(), Theta(0.95).Describe(second.name, "", "over").c_str());
  return text;
}

std::string JointResult::FullReport(const ReportedRun& run) const {
  const std::string& key = second.name;
  std::string text;
  Appendf(text, "joint calibration run %lld: γ and %s, %zu DEM runs (%d done before), %.0f s\n",
          static_cast<long long>(run.id), key.c_str(), evaluations.size(), run.reused_evaluations,
          run.wall_s);
  Appendf(text, "  models: %s\n", ModelList().c_str());
  Appendf(text,
          "  γ̂ = %.4g mJ/m², %s = %.4g; correlation of (ln γ, %s) %.3f; whitened "
          "sensitivities %.3g, %.3g\n",
          gamma_hat_mj_m2, key.c_str(), theta_hat, second.AxisName().c_str(), correlation,
          singular_values(0), singular_values(1));
  for (std::size_t k = 0; k < gamma_intervals.size(); ++k) {
    Appendf(text, "  %4.0f %%: γ %s; %s %s\n", gamma_intervals[k].level * 100,
            gamma_intervals[k].Describe("γ", " mJ/m²", "over").c_str(), key.c_str(),
            theta_intervals[k].Describe(key, "", "over").c_str());
  }
  for (const std::string& w : warnings) Appendf(text, "  warning: %s\n", w.c_str());
  Appendf(text, "  result: %s\n", run.result_path.c_str());
  return text;
}

}  // namespace spreadlab::calibration
