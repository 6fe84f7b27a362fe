// libFuzzer target for the TOML readers, one binary per reader (FUZZ_READER_*): a scene
// (`simulate`, `sweep`), a beam file (`--beam`, and the fitted path `calibrate-beam` writes), a
// calibration config (`calibrate`), a foil config (`calibrate-beam`) and a pipeline (`run`).
// Oracle (fuzz_common.h): the reader returns or throws InputError.

#include "fuzz_common.h"
#include "layer/depth_map.h"
#include "layer/error.h"
#include "pipeline/beam_config.h"
#include "pipeline/cli.h"
#include "pipeline/pipeline.h"
#include "pipeline/scene_config.h"

// Files a config may name, beside it in the scratch folder: the examples' TOML files (scenes,
// beam, foils, calibrations) and a depth map `layer.h5`.
extern "C" int LLVMFuzzerInitialize(int*, char***) {
  using namespace spreadlab;
  for (const auto& e : std::filesystem::directory_iterator(SPREADLAB_SOURCE_DIR "/examples")) {
    if (e.path().extension() == ".toml") {
      std::filesystem::copy_file(e.path(), fuzz::ScratchDir() / e.path().filename(),
                                 std::filesystem::copy_options::overwrite_existing);
    }
  }
  layer::DepthMap m;
  m.Resize(8, 6, true);
  m.material = "ti64";
  for (std::size_t i = 0; i < m.size(); ++i) {
    m.depth_um[i] = 60.0f + static_cast<float>(i % 5);
    m.sigma_um[i] = 2.0f;
  }
  layer::WriteDepthMap(m, fuzz::ScratchDir() / "layer.h5");
  return 0;
}

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  using namespace spreadlab;
  const std::string text(reinterpret_cast<const char*>(data), size);
  try {
#if defined(FUZZ_READER_SCENE)
    (void)pipeline::ParseScene(text, "scene.toml", {});
#elif defined(FUZZ_READER_BEAM)
    (void)pipeline::ParseBeam(text, "beam.toml");
#else
    const auto path = fuzz::WriteScratch("config.toml", data, size);
#if defined(FUZZ_READER_CALIBRATE)
    (void)pipeline::CalibrateConfigJson(path.string(), {});
#elif defined(FUZZ_READER_FOILS)
    (void)pipeline::CalibrateBeamConfigJson(path.string(), {});
#elif defined(FUZZ_READER_PIPELINE)
    (void)pipeline::LoadPipeline(path.string(), {});
#else
#error "define one FUZZ_READER_*"
#endif
#endif
  } catch (const InputError& e) {
    fuzz::Refused(e);
  }
  return 0;
}
