// `spreadlab simulate scene.toml`: runs a DEM scene, records it (the run and its dem_runs row
// in the run's final transaction), writes the final snapshot (HDF5 + XDMF).

#include <unistd.h>

#include <chrono>
#include <cstdio>

#include "dem/snapshot.h"
#include "layer/error.h"
#include "pipeline/cli.h"
#include "pipeline/run_record.h"
#include "pipeline/scene_config.h"
#include "pipeline/spread_stage.h"

namespace spreadlab::pipeline {

namespace {

struct SimulateArgs {
  CommonOptions common;
  std::string scene;
  std::vector<std::string> overrides;
  std::string restart_from;  // continue from this restart file instead of building the scene
};

void Simulate(const SimulateArgs& a) {
  ApplyThreads(a.common);
  RunRecorder record(a.common.db, "simulate", ArgvJson(), a.common.seed);
  RecordOutcome(record, [&] {
    CheckJsonTarget(a.common);
    SceneConfig c = LoadScene(a.scene, a.overrides);
    if (a.common.seed) c.scene.seed = static_cast<std::uint64_t>(*a.common.seed);
    record.SetConfig(SceneToJson(c));
    record.AddInput("scene", a.scene);
    if (c.scene.kind == dem::SceneKind::kSpread) {
      if (!a.restart_from.empty())
        throw InputError("--restart-from: the spread scene starts from its stored bed");
      const std::filesystem::path dir =
          a.common.output.empty() ? RunDir(record.id()) : std::filesystem::path(a.common.output);
      const bool tty = !a.common.quiet && ::isatty(STDERR_FILENO);
      const auto t0 = std::chrono::steady_clock::now();
      const SpreadCaseOutcome o = ComputeSpreadCase(
          c, dir, BedCacheDir(a.common.db), c.snapshot, [&](const char* stage, double f) {
            if (!tty) return;
            const double el =
                std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
            std::fprintf(stderr, "\r  %s: %.0f%%, %.0f s   ", stage, 100 * f, el);
          });
      if (tty) std::fprintf(stderr, "\n");
      const RecordedLayer recorded = QueueSpreadCaseRecord(record, c, o);
      std::string s;
      Appendf(s, "run %lld: spread\n", static_cast<long long>(record.id()));
      s += SpreadCaseSummary(c, o, recorded);
      nlohmann::json j = o.ToJson();
      j["run_id"] = record.id();
      ReportAfterCommit(record, a.common, s, j);
      return;
    }
    const std::filesystem::path out = a.common.output.empty()
                                          ? RunDir(record.id()) / "snapshot.h5"
                                          : std::filesystem::path(a.common.output);
    if (c.snapshot || c.restart) CheckOutputFile(out, ".h5", "-o");
    if (!a.restart_from.empty()) record.AddInput("restart", a.restart_from);
    dem::Engine engine = a.restart_from.empty() ? dem::BuildScene(c.scene, c.dem)
                                                : dem::Engine::ReadRestart(a.restart_from, c.dem);
    const bool tty = !a.common.quiet && ::isatty(STDERR_FILENO);
    const auto t0 = std::chrono::steady_clock::now();
    const dem::SceneReport r = dem::RunScene(c.scene, engine, [&](double fraction) {
      if (!tty) return;
      const double el =
          std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
      const double eta = fraction > 0 ? el * (1 - fraction) / fraction : 0;
      std::fprintf(stderr, "\r  %s: step %lld, t = %.4g s, %.0f%%, ETA %.0f s   ",
                   dem::ToString(c.scene.kind).c_str(), static_cast<long long>(engine.step()),
                   engine.time_s(), 100 * fraction, eta);
    });
    if (tty) std::fprintf(stderr, "\n");
    if (c.snapshot) {
      dem::WriteSnapshot(engine, out);
      record.AddOutput("snapshot", out);
      std::filesystem::path xdmf = out;
      xdmf.replace_extension(".xdmf");
      record.AddOutput("snapshot_xdmf", xdmf);
    }
    if (c.restart) {
      std::filesystem::path rp = out;
      rp.replace_extension(".restart.h5");
      engine.WriteRestart(rp.string());
      record.AddOutput("restart", rp);
    }
    db::DemRunRow row = MakeDemRunRow(
        c, {static_cast<std::int64_t>(engine.particles().size()), r.steps, engine.time_step().dt_s,
            engine.time_step().t0_s, r.simulated_s, r.wall_s, r.particle_steps_per_s});
    if (c.scene.kind == dem::SceneKind::kSettle) {
      row.converged = r.converged;
      row.packing_fraction = r.packing_fraction;
      row.bed_height_um = 1e6 * r.bed_height_m;
    } else if (c.scene.kind == dem::SceneKind::kCollision) {
      row.restitution = r.restitution;
    } else {
      row.pull_off_ratio = r.pull_off_ratio;
    }
    record.AddFinalWrite([row](db::Database& d, db::RunId run) mutable {
      row.run_id = run;
      d.InsertDemRun(row);
    });
    std::string s;
    Appendf(s,
            "run %lld: %s, %zu particles, %lld steps of %.4g s (f = %.3f, critical %.3f t0), %.3g "
            "s simulated\n",
            static_cast<long long>(record.id()), row.scene.c_str(), engine.particles().size(),
            static_cast<long long>(r.steps), row.dt_s, row.dt_s / row.t0_s,
            engine.time_step().critical_s / row.t0_s, r.simulated_s);
    Appendf(
        s, "  wall %.2f s, %.3g particle-steps/s, %lld contacts, max overlap %.3g %% of a radius\n",
        r.wall_s, r.particle_steps_per_s, static_cast<long long>(r.last.contacts),
        100 * r.last.max_overlap_ratio);
    if (c.scene.kind == dem::SceneKind::kSettle) {
      Appendf(s, "  bed height %.1f µm, packing fraction %.4f (interior)%s\n", 1e6 * r.bed_height_m,
              r.packing_fraction, r.converged ? "" : "; NOT settled within settle.max_time_s");
    } else if (c.scene.kind == dem::SceneKind::kCollision) {
      Appendf(s, "  realised normal restitution %.5f\n", r.restitution);
    } else {
      Appendf(s, "  pull-off force / 4πγr = %.5f\n", r.pull_off_ratio);
    }
    if (c.snapshot) Appendf(s, "  snapshot %s (+ .xdmf for ParaView)\n", out.c_str());
    if (r.max_overlap_ratio_seen > 0.05) {
      Appendf(
          s,
          "  warning: overlaps reached %.1f %% of a radius (stiffer contacts or a smaller step?)\n",
          100 * r.max_overlap_ratio_seen);
    }
    nlohmann::json j = {{"run_id", record.id()},
                        {"scene", row.scene},
                        {"particles", row.particles},
                        {"steps", row.steps},
                        {"dt_s", row.dt_s},
                        {"wall_s", row.wall_s},
                        {"particle_steps_per_s", r.particle_steps_per_s},
                        {"packing_fraction", r.packing_fraction},
                        {"bed_height_um", 1e6 * r.bed_height_m},
                        {"converged", r.converged},
                        {"restitution", r.restitution},
                        {"pull_off_ratio", r.pull_off_ratio}};
    ReportAfterCommit(record, a.common, s, j);
  });
}

}  // namespace

void RegisterSimulateCommand(CLI::App& app) {
  auto a = std::make_shared<SimulateArgs>();
  CLI::App* s =
      app.add_subcommand("simulate", "run a DEM scene (collision, pulloff, settle, spread)");
  AddCommonOptions(s, a->common, true);
  s->add_option("scene", a->scene, "scene file (TOML)")->required();
  s->add_option("--set", a->overrides, "override a key: table.key=value (repeatable)");
  s->add_option("--restart-from", a->restart_from,
                "continue from a restart file (written with [output] restart = true)");
  s->callback([a] { Simulate(*a); });
}

}  // namespace spreadlab::pipeline
