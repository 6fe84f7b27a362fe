// libFuzzer target for multi-page TIFF frame stacks (`invert --bare B.tif --layer L.tif …`): the
// input is the file's bytes, opened as one role's stack (our directory walk, then OpenCV's
// decoder) and read page by page. Seeds: small stacks written by `xray synth --format tiff`.
// Oracle (fuzz_common.h): the reader returns or throws InputError.

#include "fuzz_common.h"
#include "layer/error.h"
#include "xray/frames.h"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  using namespace spreadlab;
  const auto path = fuzz::WriteScratch("input.tif", data, size);
  try {
    auto stack = xray::FrameStack::Open({path, "", 1.0}, "bare", {});
    for (int i = 0; i < stack->frames() && i < 16; ++i) (void)stack->Read(i);
  } catch (const InputError& e) {
    fuzz::Refused(e);
  }
  return 0;
}
