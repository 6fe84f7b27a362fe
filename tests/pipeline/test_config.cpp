#include <catch2/catch.hpp>

#include <filesystem>
#include <fstream>
#include <sstream>

#include "layer/error.h"
#include "pipeline/beam_config.h"
#include "pipeline/cli.h"
#include "pipeline/config.h"
#include "pipeline/scene_config.h"

using namespace spreadlab;

TEST_CASE("the default beam TOML parses to exactly the built-in default, and the example is it") {
  const xray::BeamOptions parsed = pipeline::ParseBeam(pipeline::DefaultBeamToml(), "defaults");
  CHECK(pipeline::BeamToJson(parsed) == pipeline::BeamToJson(xray::BeamOptions::Default()));
  std::ifstream in(std::string(SPREADLAB_SOURCE_DIR) + "/examples/beam_default.toml");
  REQUIRE(in);
  std::stringstream ss;
  ss << in.rdbuf();
  CHECK(ss.str() == pipeline::DefaultBeamToml());
}

TEST_CASE("config errors name the file, the line and the key") {
  CHECK_THROWS_WITH(pipeline::ParseBeam("[spectrum]\nkv = 50\nkvv = 3\n", "b.toml"),
                    Catch::Contains("b.toml:3") && Catch::Contains("unknown key 'spectrum.kvv'"));
  CHECK_THROWS_WITH(
      pipeline::ParseBeam("[spectrum]\n\nkv = \"fifty\"\n", "b.toml"),
      Catch::Contains("b.toml:3") && Catch::Contains("'spectrum.kv'") && Catch::Contains("number"));
  CHECK_THROWS_WITH(pipeline::ParseBeam("[spectrum\nkv = 50\n", "b.toml"),
                    Catch::Contains("b.toml:1") && Catch::Contains("syntax"));
  CHECK_THROWS_WITH(pipeline::ParseBeam("[spectrum]\nkv = 5000\n", "b.toml"),
                    Catch::Contains("b.toml") && Catch::Contains("spectrum.kv"));
  CHECK_THROWS_WITH(
      pipeline::ParseBeam("[[path]]\nmaterial = \"be\"\nthickness_um = 1\n", "b.toml"),
      Catch::Contains("exactly one item with layer = true"));
  CHECK_THROWS_WITH(
      pipeline::ParseBeam("[[path]]\nlayer = true\n[[path]]\nmaterial = \"kryptonite\"\n"
                          "thickness_um = 1\n",
                          "b.toml"),
      Catch::Contains("b.toml:4") && Catch::Contains("unknown material 'kryptonite'"));
  CHECK_THROWS_WITH(pipeline::ParseBeam("[materials.x]\nelements = { Ti = 0.5, Al = 0.4 }\n"
                                        "density_kg_m3 = 4000\n",
                                        "b.toml"),
                    Catch::Contains("sum to"));
  CHECK_THROWS_WITH(pipeline::ParseBeam("[materials.x]\nelements = { Ti = 0.5, Zz = 0.5 }\n"
                                        "density_kg_m3 = 4000\n",
                                        "b.toml"),
                    Catch::Contains("unknown element 'Zz'"));
  CHECK_THROWS_WITH(pipeline::LoadBeam(std::filesystem::path("/nonexistent/beam.toml")),
                    Catch::Contains("/nonexistent/beam.toml"));
}

TEST_CASE("a user material from mass fractions or a formula can be the layer") {
  const xray::BeamOptions b = pipeline::ParseBeam(
      "[materials.tio2]\nformula = \"TiO2\"\ndensity_kg_m3 = 4230\n"
      "[materials.mix]\nelements = { Ti = 0.7, Al = 0.3 }\ndensity_kg_m3 = 4000.0\n",
      "b.toml");
  CHECK(b.materials.Get("tio2").density_g_cm3 == Approx(4.23));
  CHECK(b.materials.Get("mix").elements.size() == 2);
}

TEST_CASE("canonical JSON is key-order independent and hashed with SHA-256") {
  const nlohmann::json a = nlohmann::json::parse(R"({"b": 1, "a": [1, 2.5]})");
  const nlohmann::json b = nlohmann::json::parse(R"({"a": [1, 2.5], "b": 1})");
  CHECK(pipeline::Canonical(a) == pipeline::Canonical(b));
  CHECK(pipeline::Canonical(a) == R"({"a":[1,2.5],"b":1})");
  // FIPS 180-2 test vector.
  CHECK(pipeline::Sha256Hex("abc") ==
        "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad");
}

TEST_CASE("the default spread scene states every key at the value the code defaults to") {
  const pipeline::SceneConfig full =
      pipeline::ParseScene(pipeline::DefaultSpreadToml(), "defaults", {});
  const pipeline::SceneConfig bare =
      pipeline::ParseScene("[scene]\nkind = \"spread\"\n", "bare", {});
  const nlohmann::json j_full = pipeline::SceneToJson(full), j_bare = pipeline::SceneToJson(bare);
  INFO("defaults text: " << j_full.dump() << "\ncode: " << j_bare.dump());
  // The same values (to the rounding of µm → m → µm).
  for (const auto& [table, keys] : j_bare.items()) {
    for (const auto& [key, value] : keys.items()) {
      INFO(table << "." << key);
      REQUIRE(j_full[table].contains(key));
      const nlohmann::json& v = j_full[table][key];
      if (value.is_number_float()) {
        CHECK(v.get<double>() == Approx(value.get<double>()).epsilon(1e-12));
      } else {
        CHECK(v == value);
      }
    }
  }
  // Every key the canonical config holds is in the text (none left out).
  for (const auto& [table, keys] : j_full.items()) {
    for (const auto& [key, value] : keys.items()) {
      INFO(table << "." << key);
      CHECK(pipeline::DefaultSpreadToml().find("\n" + key + " = ") != std::string::npos);
    }
  }
}

namespace {
std::string ReadExample(const std::string& name) {
  std::ifstream in(std::string(SPREADLAB_SOURCE_DIR) + "/examples/" + name);
  std::stringstream ss;
  ss << in.rdbuf();
  return ss.str();
}
}  // namespace

TEST_CASE(
    "the default calibrate and calibrate-beam configs are the examples, at the code's "
    "defaults") {
  CHECK(ReadExample("calib_blade45_quick.toml") == pipeline::DefaultCalibrateToml());
  CHECK(ReadExample("foils_ti64_synthetic.toml") == pipeline::DefaultFoilsToml());
  // Every [calibration] key of the defaults is at the value the code takes when it is absent.
  const std::string examples = std::string(SPREADLAB_SOURCE_DIR) + "/examples/";
  const nlohmann::json full =
      pipeline::CalibrateConfigJson(examples + "calib_blade45_quick.toml", {});
  const std::string bare = (std::filesystem::temp_directory_path() / "calib_bare.toml").string();
  std::ofstream(bare) << "[[condition]]\nname = \"blade45\"\nscene = \"" << examples
                      << "spread_blade45_ti64_quick.toml\"\n[condition.synthetic]\n";
  const nlohmann::json minimal = pipeline::CalibrateConfigJson(bare, {});
  CHECK(full["calibration"] == minimal["calibration"]);
  CHECK(full["conditions"][0]["synthetic"] == minimal["conditions"][0]["synthetic"]);
  // The foil defaults fit the three parameters the fit takes by default.
  const nlohmann::json foils =
      pipeline::CalibrateBeamConfigJson(examples + "foils_ti64_synthetic.toml", {});
  CHECK(foils["parameters"] ==
        nlohmann::json::array({"plate_thickness_um", "kv", "escape_fraction"}));
  CHECK(foils["foils"].size() == 4);
}
