#include "pipeline/dem_simulator.h"

#include <cmath>
#include <stdexcept>

#include <nlohmann/json.hpp>

#include "calibration/compare.h"
#include "pipeline/calibrate_stage.h"
#include "pipeline/format.h"

namespace spreadlab::pipeline {

namespace cal = spreadlab::calibration;

SimulatedLayerStatistics NamedStatistics(const std::vector<double>& stats) {
  return {stats.at(0), stats.at(1)};
}

CaseSpec EvaluationCase(const ConditionConfig& condition, double pixel_um, double gamma_mj_m2,
                        std::uint64_t seed, const std::string& key, double theta) {
  std::vector<std::string> o = condition.sets;
  o.push_back("scene.pixel_um=" + Num(pixel_um));
  o.push_back("dem.surface_energy=" + Num(gamma_mj_m2));
  std::string label = condition.name + " γ=" + Num(gamma_mj_m2);
  if (!key.empty() && std::isfinite(theta)) {
    if (condition.bed_rolling_friction >= 0)  // one bed for every μ_R
      o.push_back("settle.rolling_friction=" + Num(condition.bed_rolling_friction));
    o.push_back(key + "=" + Num(theta));
    label += " " + key + "=" + Num(theta);
  }
  o.push_back("scene.seed=" + std::to_string(seed));
  return MakeCaseSpec(condition.scene, o, label + " seed=" + std::to_string(seed), seed);
}

CaseSpec EvaluationCaseSpec(const PipelineCondition& condition, double pixel_um, double gamma_mj_m2,
                            std::uint64_t seed) {
  ConditionConfig c;
  c.name = condition.name;
  c.scene = condition.scene;
  c.sets = condition.sets;
  return EvaluationCase(c, pixel_um, gamma_mj_m2, seed);
}

std::string EvaluationBatch::Serialise() const {
  if (stop) return nlohmann::json{{"stop", true}}.dump();
  nlohmann::json list = nlohmann::json::array();
  for (const cal::Request& r : requests) {
    list.push_back({{"condition", r.condition},
                    {"gamma_mj_m2", r.gamma_mj_m2},
                    {"seed", r.seed},
                    {"theta", FiniteOrNull(r.theta)}});
  }
  return nlohmann::json{{"requests", list}}.dump();
}

EvaluationBatch EvaluationBatch::Parse(const std::string& wire) {
  EvaluationBatch b;
  try {
    const nlohmann::json j = nlohmann::json::parse(wire);
    if (j.contains("stop")) {
      b.stop = j.at("stop").get<bool>();
      return b;
    }
    for (const nlohmann::json& r : j.at("requests")) {
      cal::Request q;
      q.condition = r.at("condition").get<int>();
      q.gamma_mj_m2 = r.at("gamma_mj_m2").get<double>();
      q.seed = r.at("seed").get<std::uint64_t>();
      if (!r.at("theta").is_null()) q.theta = r.at("theta").get<double>();
      b.requests.push_back(q);
    }
  } catch (const nlohmann::json::exception& e) {
    throw std::runtime_error(std::string("malformed evaluation batch between ranks: ") + e.what());
  }
  return b;
}

std::vector<CaseResult> RunEvaluationBatch(CaseRunner& runner, const CalibrationConfig& config,
                                           const std::vector<double>& pixel_um,
                                           const std::vector<cal::Request>& requests,
                                           const ProgressLog& log) {
  const std::string key = config.second ? config.second->name : std::string();
  std::vector<CaseSpec> cases;
  for (const cal::Request& r : requests) {
    const auto c = static_cast<std::size_t>(r.condition);
    cases.push_back(EvaluationCase(config.conditions.at(c), pixel_um.at(c), r.gamma_mj_m2, r.seed,
                                   key, r.theta));
  }
  return runner.Run(cases, log);
}

DemSimulator::DemSimulator(const Mpi& mpi, CaseRunner& runner, const CalibrationConfig& config,
                           std::vector<double> pixel_um, ProgressLog log)
    : mpi_(mpi),
      runner_(runner),
      config_(config),
      pixel_um_(std::move(pixel_um)),
      log_(std::move(log)) {}

std::vector<std::vector<double>> DemSimulator::Evaluate(const std::vector<cal::Request>& batch) {
  mpi_.Broadcast(EvaluationBatch{false, batch}.Serialise());
  const std::vector<CaseResult> res = RunEvaluationBatch(runner_, config_, pixel_um_, batch, log_);
  std::vector<std::vector<double>> out;
  for (std::size_t i = 0; i < res.size(); ++i) {
    if (!res[i].ok) {
      throw std::runtime_error(
          "evaluation run " + std::to_string(res[i].run_id) + " (" +
          config_.conditions[static_cast<std::size_t>(batch[i].condition)].name +
          ", γ = " + Num(batch[i].gamma_mj_m2) + " mJ/m²) failed: " + res[i].error);
    }
    out.push_back(cal::SimulatedStatistics(res[i].layer->map, config_.psf_sigma_um));
    run_ids_.push_back(res[i].run_id);
    reused_ += res[i].skipped;
  }
  return out;
}

void DemSimulator::ServeBatches() {
  for (;;) {
    const EvaluationBatch b = EvaluationBatch::Parse(mpi_.Broadcast(std::string()));
    if (b.stop) break;
    RunEvaluationBatch(runner_, config_, pixel_um_, b.requests, {});
  }
}

void DemSimulator::Stop() { mpi_.Broadcast(EvaluationBatch{true, {}}.Serialise()); }

}  // namespace spreadlab::pipeline
