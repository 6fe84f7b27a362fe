#pragma once
// The beam file: TOML → xray::BeamOptions and back to canonical JSON. The format is documented
// in docs/xray_model.md; DefaultBeamToml() is that default path with every key commented
// (printed by `spreadlab config defaults beam`, shipped as examples/beam_default.toml).

#include <filesystem>
#include <optional>

#include <nlohmann/json.hpp>

#include "xray/beam.h"

namespace spreadlab::pipeline {

const std::string& DefaultBeamToml();
// Reads a beam file; without a path, the built-in default. Throws InputError with file:line.
xray::BeamOptions LoadBeam(const std::optional<std::filesystem::path>& path);
xray::BeamOptions ParseBeam(const std::string& text, const std::string& name);
// The beam as canonical JSON, with the compositions of every material it uses — the path's,
// the detector's and, if given, the layer's — so that a record is self-contained.
nlohmann::json BeamToJson(const xray::BeamOptions& beam, const std::string& layer_material = {});
// A beam file for `fitted`: the start file's text (its materials and model settings kept) with
// the spectrum, the whole [[path]] and the detector's escape fraction of `fitted`, after a
// `header` of comment lines.
std::string FittedBeamToml(const std::string& start_text, const std::string& start_name,
                           const xray::BeamOptions& fitted, const std::string& header);

}  // namespace spreadlab::pipeline
