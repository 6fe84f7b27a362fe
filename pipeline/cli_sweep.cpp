// `spreadlab sweep scene.toml --set dem.surface_energy=0.02,0.04,… [--set dem.density=4430,2670]
// [--seeds N]`: the cross product of the comma lists (first --set outermost, seeds innermost),
// each case a child run `simulate` of the sweep's run, with its depth map, statistics and
// dem_runs row; a summary table at the end.
//
// Under `mpirun -n N` the cases are spread over the ranks (case k on rank k mod N); rank 0
// alone writes the database: it records every case as `running` before any starts, and commits
// each as its outcome arrives (a rank's outcome travels as JSON; its files are in the case's
// folder). Open MPI aborts the job if a rank dies; the cases not committed then show as
// interrupted, and the same command run again skips every case already done with the same
// config (seed included) and code version. Beds are prepared first, shared out over the ranks,
// so that no two ranks settle the same pile. Each rank uses cores / local ranks threads unless
// --threads says otherwise. A case that fails is recorded as failed and the sweep goes on; the
// sweep then exits non-zero.

#include <omp.h>

#include <cstdio>
#include <exception>
#include <memory>

#include "layer/error.h"
#include "layer/moments.h"
#include "pipeline/case_runner.h"
#include "pipeline/cli.h"
#include "pipeline/config.h"
#include "pipeline/run_record.h"
#include "pipeline/scene_config.h"
#include "pipeline/spread_stage.h"

namespace spreadlab::pipeline {

namespace {

struct SweepArgs {
  CommonOptions common;
  std::string scene;
  std::vector<std::string> sets;
  int seeds = 1;
};

// Splits "table.key=v1,v2" into the key and its values (a TOML array stays one value).
std::pair<std::string, std::vector<std::string>> SplitList(const std::string& set) {
  const auto eq = set.find('=');
  if (eq == std::string::npos) {
    throw InputError("--set '" + set + "' must be table.key=value or table.key=v1,v2,…");
  }
  const std::string key = set.substr(0, eq), value = set.substr(eq + 1);
  std::vector<std::string> values;
  if (!value.empty() && value[0] == '[') {
    values.push_back(value);
  } else {
    std::size_t a = 0;
    for (;;) {
      const auto b = value.find(',', a);
      values.push_back(value.substr(a, b == std::string::npos ? std::string::npos : b - a));
      if (b == std::string::npos) break;
      a = b + 1;
    }
  }
  for (const std::string& v : values) {
    if (v.empty()) throw InputError("--set '" + set + "': an empty value in the list");
  }
  return {key, values};
}

std::vector<CaseSpec> MakeCases(const SweepArgs& a) {
  std::vector<std::string> fixed;
  std::vector<std::pair<std::string, std::vector<std::string>>> lists;
  for (const std::string& s : a.sets) {
    auto [key, values] = SplitList(s);
    if (values.size() == 1) {
      fixed.push_back(key + "=" + values[0]);
    } else {
      lists.emplace_back(key, values);
    }
  }
  if (a.seeds < 1 || a.seeds > 10000) throw InputError("--seeds must be in 1..10000");
  // The base seed: --seed, or the scene's.
  const SceneConfig base = LoadScene(a.scene, fixed);
  if (base.scene.kind != dem::SceneKind::kSpread) {
    throw InputError(a.scene + ": sweep runs spread scenes (scene.kind = \"spread\")");
  }
  const std::uint64_t seed0 =
      a.common.seed ? static_cast<std::uint64_t>(*a.common.seed) : base.spread.seed;
  std::vector<CaseSpec> cases;
  std::vector<std::size_t> index(lists.size(), 0);
  for (;;) {
    for (int k = 0; k < a.seeds; ++k) {
      std::vector<std::string> overrides = fixed;
      std::string label;
      for (std::size_t l = 0; l < lists.size(); ++l) {
        const std::string o = lists[l].first + "=" + lists[l].second[index[l]];
        overrides.push_back(o);
        label += (label.empty() ? "" : " ") + o;
      }
      const std::uint64_t seed = seed0 + static_cast<std::uint64_t>(k);
      overrides.push_back("scene.seed=" + std::to_string(seed));
      label += (label.empty() ? "" : " ") + ("seed=" + std::to_string(seed));
      cases.push_back(MakeCaseSpec(a.scene, std::move(overrides), std::move(label), seed));
    }
    std::size_t l = lists.size();
    while (l > 0) {
      --l;
      if (++index[l] < lists[l].second.size()) break;
      index[l] = 0;
      if (l == 0) return cases;
    }
    if (lists.empty()) return cases;
  }
}

void SweepOnRanks(const SweepArgs& a, const Mpi& mpi);

void Sweep(const SweepArgs& a) {
  Mpi::RunOnRanks([&](const Mpi& mpi) { SweepOnRanks(a, mpi); });
}

void SweepOnRanks(const SweepArgs& a, const Mpi& mpi) {
  omp_set_num_threads(mpi.ThreadsPerRank(a.common.threads));
  const std::vector<CaseSpec> cases = MakeCases(a);  // every rank, the same list
  std::unique_ptr<RunRecorder> parent;
  if (mpi.rank() == 0) {
    parent = std::make_unique<RunRecorder>(
        a.common.db, "sweep", ArgvJson(),
        cases.empty() ? std::nullopt
                      : std::optional<std::int64_t>(static_cast<std::int64_t>(cases[0].seed)));
    nlohmann::json labels = nlohmann::json::array();
    for (const CaseSpec& c : cases) labels.push_back(c.label);
    parent->SetConfig({{"scene_file", a.scene},
                       {"sets", a.sets},
                       {"seeds", a.seeds},
                       {"cases", labels},
                       {"base", cases.empty() ? nlohmann::json() : cases[0].config_json}});
    parent->AddInput("scene", a.scene);
  }
  std::FILE* log = SummaryStream(a.common);
  CaseRunner runner(mpi, a.common, parent.get());
  const std::vector<CaseResult> results = runner.Run(cases, [&](const std::string& line) {
    if (!a.common.quiet) std::fprintf(log, "%s\n", line.c_str());
  });
  if (mpi.rank() != 0) return;
  // The summary, cases done before included.
  int failed = 0, skipped = 0;
  for (const CaseResult& r : results) {
    failed += !r.ok;
    skipped += r.skipped;
  }
  nlohmann::json out = {{"sweep_run_id", parent->id()}, {"cases", nlohmann::json::array()}};
  std::string table;
  Appendf(table, "sweep run %lld: %zu cases (%zu run, %d already done, %d failed)\n",
          static_cast<long long>(parent->id()), cases.size(), cases.size() - skipped, skipped,
          failed);
  Appendf(table, "  %-44s %8s %9s %10s %12s %9s %8s\n", "case", "run", "deposited", "mean_um",
          "variance_um2", "packing", "wall_s");
  for (std::size_t k = 0; k < cases.size(); ++k) {
    const CaseResult& r = results[k];
    nlohmann::json row = {{"case", cases[k].label},
                          {"run_id", r.run_id},
                          {"skipped", r.skipped},
                          {"status", r.ok ? "done" : "failed"}};
    if (r.ok) {
      const layer::Moments& m = r.layer->stats.moments;
      row["deposited"] = r.outcome["deposited"];
      row["mean_um"] = m.mean_um;
      row["variance_um2"] = m.variance_um2;
      row["packing_fraction"] = m.packing_fraction;
      row["wall_s"] = r.outcome["wall_s"];
    } else {
      row["error"] = r.error;
    }
    auto f = [&](const char* key) {
      return row.contains(key) && row[key].is_number() ? row[key].get<double>() : std::nan("");
    };
    Appendf(table, "  %-44s %8lld %9.0f %10.3f %12.3f %9.4f %8.1f%s\n", cases[k].label.c_str(),
            static_cast<long long>(r.run_id), f("deposited"), f("mean_um"), f("variance_um2"),
            f("packing_fraction"), f("wall_s"),
            r.skipped ? "  (done before)" : (r.ok ? "" : "  FAILED"));
    out["cases"].push_back(row);
  }
  if (failed > 0) {
    parent->Fail(std::to_string(failed) + " of " + std::to_string(cases.size() - skipped) +
                 " cases failed (see their runs)");
    if (!a.common.quiet) std::fprintf(log, "%s", table.c_str());
    WriteJsonResult(a.common, out);
    ExitCode() = 1;
    return;
  }
  parent->Done();
  if (!a.common.quiet) std::fprintf(log, "%s", table.c_str());
  WriteJsonResult(a.common, out);
}

}  // namespace

void RegisterSweepCommand(CLI::App& app) {
  auto a = std::make_shared<SweepArgs>();
  CLI::App* s = app.add_subcommand(
      "sweep", "run a spread scene over the cross product of --set lists (mpirun spreads them)");
  AddCommonOptions(s, a->common, true);
  s->add_option("scene", a->scene, "spread scene file (TOML)")->required();
  s->add_option("--set", a->sets,
                "table.key=value, or table.key=v1,v2,… for one case per value (repeatable)");
  s->add_option("--seeds", a->seeds, "cases per combination, seeds base, base+1, …")
      ->check(CLI::Range(1, 10000));
  s->callback([a] { Sweep(*a); });
}

}  // namespace spreadlab::pipeline
