// Regression pins of the configs (tests/pins.h): the canonical config JSON that every example
// records (and so its SHA-256, which keys a sweep's "already done" and `rerun`), the bed key of
// every spread scene, a calibration's evaluation case, and the text of `config defaults` for
// every kind. A refactor of the config code keeps them byte-identical; a new key changes them
// on purpose, in a commit that re-pins and says why.

#include <catch2/catch.hpp>

#include <algorithm>
#include <filesystem>
#include <string>
#include <vector>

#include "cli_helpers.h"
#include "pins.h"
#include "pipeline/beam_config.h"
#include "pipeline/calibrate_stage.h"
#include "pipeline/cli.h"
#include "pipeline/config.h"
#include "pipeline/scene_config.h"
#include "temp_dir.h"

using namespace spreadlab;

namespace {

const std::filesystem::path kExamples = std::filesystem::path(SPREADLAB_SOURCE_DIR) / "examples";

// Every example config, relative to examples/, in a fixed order.
std::vector<std::string> ExampleFiles() {
  std::vector<std::string> files;
  for (const auto& e : std::filesystem::recursive_directory_iterator(kExamples)) {
    if (e.is_regular_file() && e.path().extension() == ".toml")
      files.push_back(std::filesystem::relative(e.path(), kExamples).string());
  }
  std::sort(files.begin(), files.end());
  return files;
}

}  // namespace

TEST_CASE("pin: the canonical config JSON of every example, byte for byte") {
  const std::vector<std::string> files = ExampleFiles();
  REQUIRE(files.size() >= 40);
  std::string text;
  for (const std::string& name : files) {
    const std::string path = (kExamples / name).string();
    const std::string body = testing::Slurp(path);
    INFO(name);
    // The stress examples are refused on purpose: their messages are pinned instead.
    try {
      if (body.find("\n[scene]") != std::string::npos || body.rfind("[scene]", 0) == 0) {
        const pipeline::SceneConfig c = pipeline::LoadScene(path, {});
        text += name + " config " + pipeline::Canonical(pipeline::SceneToJson(c)) + "\n";
        if (c.scene.kind == dem::SceneKind::kSpread)
          text += name + " bed " + pipeline::Canonical(pipeline::BedKeyJson(c)) + "\n";
      } else if (body.find("[[condition]]") != std::string::npos) {
        text +=
            name + " config " + pipeline::Canonical(pipeline::CalibrateConfigJson(path, {})) + "\n";
      } else if (body.find("[[foil]]") != std::string::npos) {
        text += name + " config " +
                pipeline::Canonical(pipeline::CalibrateBeamConfigJson(path, {})) + "\n";
      } else {
        text += name + " config " +
                pipeline::Canonical(pipeline::BeamToJson(pipeline::LoadBeam(path))) + "\n";
      }
    } catch (const std::exception& ex) {
      std::string message = ex.what();
      for (std::size_t k; (k = message.find(kExamples.string())) != std::string::npos;)
        message.replace(k, kExamples.string().size(), "examples");
      text += name + " error " + message + "\n";
    }
  }
  // A calibration's evaluation case (the overrides it adds to its scene, and so the key of a
  // DEM run that a resumed calibration finds done).
  const pipeline::PipelineCondition blade45{
      "blade45", (kExamples / "spread_blade45_ti64_tiny.toml").string(), {"tool.speed_mm_s=5"}, {}};
  const pipeline::CaseSpec e = pipeline::EvaluationCaseSpec(blade45, 24.93, 0.08, 2);
  text += "evaluation " + e.label + " " + e.sha + " " + pipeline::Canonical(e.config_json) + "\n";
  testing::CheckPin("configs.txt", text);
}

TEST_CASE("pin: config defaults, every kind, and the JSON of the defaults") {
  std::string text;
  for (const std::string kind : {"beam", "spread", "calibrate", "calibrate-beam"}) {
    const auto dir = testing::TempDir("pins");
    const testing::Result r = testing::RunSpreadlab(dir, "config defaults " + kind);
    REQUIRE(r.code == 0);
    text += "## config defaults " + kind + "\n" + r.out;
  }
  text += "## spread defaults as JSON\n" +
          pipeline::Canonical(pipeline::SceneToJson(
              pipeline::ParseScene(pipeline::DefaultSpreadToml(), "defaults", {}))) +
          "\n";
  text += "## beam defaults as JSON\n" +
          pipeline::Canonical(
              pipeline::BeamToJson(pipeline::ParseBeam(pipeline::DefaultBeamToml(), "defaults"))) +
          "\n";
  testing::CheckPin("config_defaults.txt", text);
}
