// `spreadlab run`: the main job. For now the built-in demo: a random Ti-6Al-4V layer is turned
// into synthetic detector frames, the frames are inverted, and the recovered map is compared
// with the truth. Each stage that runs is a child run of the `run` record; a stage whose config
// and inputs are unchanged is taken from the stage cache (stage_cache.h) instead, and the run
// says which stages ran.

#include <cmath>
#include <cstdio>
#include <fstream>
#include <iostream>
#include <iterator>
#include <optional>

#include "layer/depth_map.h"
#include "layer/error.h"
#include "layer/moments.h"
#include "layer/random_layer.h"
#include "pipeline/beam_config.h"
#include "pipeline/cli.h"
#include "pipeline/invert_stage.h"
#include "pipeline/stage_cache.h"
#include "pipeline/synth_stage.h"

namespace spreadlab::pipeline {

namespace {

std::string Slurp(const std::filesystem::path& p) {
  std::ifstream f(p, std::ios::binary);
  if (!f) throw InputError("cannot read '" + p.string() + "'");
  return std::string(std::istreambuf_iterator<char>(f), {});
}

struct RunArgs {
  CommonOptions common;
  std::string demo = "default";
};

void RunDemo(const RunArgs& a) {
  ApplyThreads(a.common);
  const std::int64_t seed = a.common.seed.value_or(1);
  RunRecorder record(a.common.db, "run", ArgvJson(), seed);
  RecordOutcome(record, [&] {
    CheckJsonTarget(a.common);
    SynthArgs synth;
    synth.random = true;
    synth.layer.seed = static_cast<std::uint64_t>(seed);
    synth.synth.seed = static_cast<std::uint64_t>(seed);
    if (a.demo == "tiny") {
      synth.layer.nx = synth.layer.ny = 128;
      synth.synth.frames = 16;
    } else if (a.demo != "default") {
      throw InputError("--demo '" + a.demo + "' is not default or tiny");
    }
    const xray::BeamOptions beam = xray::BeamOptions::Default();
    nlohmann::json config = {
        {"demo", a.demo}, {"seed", seed}, {"synth", SynthConfigJson(synth, beam)}};
    record.SetConfig(config);
    const std::filesystem::path dir =
        a.common.output.empty() ? RunDir(record.id()) : std::filesystem::path(a.common.output);
    // Each stage's files come from the stage cache when its config and inputs are unchanged;
    // otherwise `compute` writes them into the entry's folder and returns its child run and
    // the (role, file) pairs it wrote.
    StageCache cache(a.common.db);
    db::Database& database = record.database();
    std::vector<std::pair<std::string, std::pair<std::string, bool>>> stages;  // name → key, hit
    using Written = std::pair<db::RunId, std::vector<std::pair<std::string, std::string>>>;
    auto stage = [&](const std::string& name, const nlohmann::json& config, auto&& compute) {
      const std::string key = StageCache::Key(name, config);
      std::optional<std::vector<StageFile>> files = cache.Find(database, key);
      stages.push_back({name, {key, files.has_value()}});
      if (files) return *files;
      const Written w = compute(cache.Prepare(key));
      return cache.Store(database, key, name, w.first, w.second);
    };

    // Stage 1: synthetic frames of a known layer.
    const layer::DepthMap truth = layer::MakeRandomLayer(synth.layer);
    const nlohmann::json synth_config = SynthConfigJson(synth, beam);
    const std::vector<StageFile> synth_files =
        stage("synth", synth_config, [&](const std::filesystem::path& edir) {
          RunRecorder child(a.common.db, "xray synth", ArgvJson(), seed, record.id());
          child.SetConfig(synth_config);
          RecordOutcome(child, [&] {
            RunSynthStage(truth, beam, synth.synth, edir / "frames.h5", xray::FrameFormat::kHdf5,
                          child);
          });
          return Written{child.id(), {{"frames", "frames.h5"}}};
        });
    const std::filesystem::path frames = FileOf(synth_files, "frames");
    // Stage 2: inversion.
    InvertStageOptions inv;
    inv.ingest.bare = {frames, "bare", std::nullopt};
    inv.ingest.layer = {frames, "layer", std::nullopt};
    inv.ingest.dark_before = {frames, "dark_before", std::nullopt};
    inv.ingest.dark_after = xray::FrameSpec{frames, "dark_after", std::nullopt};
    inv.material = synth.layer.material;
    inv.pixel_um = synth.layer.pixel_um;
    inv.nominal_um = synth.layer.nominal_um;
    inv.source = layer::LayerSource::kSynthetic;
    const nlohmann::json inv_config = InvertConfigJson(inv, beam);
    const std::vector<StageFile> inv_files =
        stage("invert", inv_config, [&](const std::filesystem::path& edir) {
          inv.output = edir / "depth.h5";
          InvertStageResult r;
          RunRecorder child(a.common.db, "invert", ArgvJson(), std::nullopt, record.id());
          child.SetConfig(inv_config);
          RecordOutcome(child, [&] { r = RunInvertStage(inv, beam, child); });
          {
            std::ofstream f(edir / "result.json");
            f << InvertResultJson(r).dump(2) << "\n";
            if (!f) throw InputError("cannot write " + (edir / "result.json").string());
          }
          return Written{child.id(),
                         {{"depth_map", "depth.h5"},
                          {"quicklook", r.png_path.filename().string()},
                          {"result", "result.json"}}};
        });
    // The outputs in the run's folder (hard links to the cache's files where the file system
    // allows, copies otherwise), and in its record.
    std::filesystem::create_directories(dir);
    auto place = [&](const std::filesystem::path& from, const std::string& name,
                     const std::string& role) {
      const std::filesystem::path to = dir / name;
      std::error_code ec;
      std::filesystem::remove(to, ec);
      std::filesystem::create_hard_link(from, to, ec);
      if (ec)
        std::filesystem::copy_file(from, to, std::filesystem::copy_options::overwrite_existing);
      record.AddOutput(role, to);
      return to;
    };
    place(frames, "frames.h5", "frames");
    const std::filesystem::path depth_path =
        place(FileOf(inv_files, "depth_map"), "depth.h5", "depth_map");
    const std::filesystem::path png_path =
        place(FileOf(inv_files, "quicklook"), "depth.png", "quicklook");
    const nlohmann::json res = nlohmann::json::parse(Slurp(FileOf(inv_files, "result")));
    const layer::DepthMap map = layer::ReadDepthMap(depth_path.string());
    record.AddFinalWrite([stages](db::Database& db, db::RunId run) {
      for (const auto& [name, ks] : stages)
        db.AddRunStage(run, name, ks.first, ks.second ? "cached" : "ran");
    });
    // Compare with the truth.
    const layer::MapError err = layer::CompareWithTruth(map, truth);
    const double rms = err.rms_um, bias = err.bias_um;
    const layer::Moments tm = layer::ComputeMoments(truth);
    const layer::Moments im = layer::ComputeMoments(map);
    std::string out;
    {
      Appendf(out,
              "spreadlab demo (%s): synthetic Ti-6Al-4V layer %d×%d, %d frames, %.0f "
              "photons/px/frame\n",
              a.demo.c_str(), truth.nx, truth.ny, synth.synth.frames, synth.synth.photons);
      Appendf(out, "                       truth      inverted\n");
      Appendf(out, "  mean depth, µm    %10.3f    %10.3f\n", tm.mean_um, im.mean_um);
      Appendf(out, "  std deviation, µm %10.3f    %10.3f\n", std::sqrt(tm.variance_um2),
              std::sqrt(im.variance_um2));
      Appendf(out, "  packing fraction  %10.4f    %10.4f\n", tm.packing_fraction,
              im.packing_fraction);
      Appendf(out, "  coverage          %10.4f    %10.4f\n", tm.coverage, im.coverage);
      Appendf(out, "  RMS error vs truth %9.3f µm, median reported σ %.3f µm, mean bias %+.3f µm\n",
              rms, im.median_sigma_um, bias);
      const nlohmann::json& m = res["masked"];
      long long masked = 0;
      for (const auto& [k, v] : m.items()) masked += v.get<long long>();
      Appendf(out, "  masked pixels     %lld of %zu (dead %lld, saturated %lld)\n", masked,
              map.size(), m["dead"].get<long long>(), m["saturated"].get<long long>());
      std::string ran, found;
      for (const auto& [name, ks] : stages) {
        std::string& list = ks.second ? found : ran;
        list += (list.empty() ? "" : ", ") + name;
      }
      if (ran.empty())
        Appendf(out, "  nothing changed: every stage (%s) from the cache\n", found.c_str());
      else
        Appendf(out, "  stages run: %s%s%s\n", ran.c_str(),
                found.empty() ? "" : "; from the cache: ", found.c_str());
      Appendf(out, "  run %lld, outputs in %s\n", static_cast<long long>(record.id()), dir.c_str());
    }
    nlohmann::json j = res;
    j["depth_map"] = depth_path.string();
    j["quicklook"] = png_path.string();
    j["run_id"] = record.id();
    j["truth_mean_um"] = tm.mean_um;
    j["rms_error_um"] = rms;
    j["mean_bias_um"] = bias;
    for (const auto& [name, ks] : stages) j["stages"][name] = ks.second ? "cached" : "ran";
    ReportAfterCommit(record, a.common, out, j);
  });
}

}  // namespace

void RegisterRunCommand(CLI::App& app) {
  auto a = std::make_shared<RunArgs>();
  CLI::App* s = app.add_subcommand("run", "the main job; with no config, the built-in demo");
  AddCommonOptions(s, a->common, true);
  s->add_option("--demo", a->demo, "default or tiny")->capture_default_str();
  s->callback([a] { RunDemo(*a); });
}

}  // namespace spreadlab::pipeline
