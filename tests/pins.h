#pragma once
// Regression pins: a text (a canonical config, a state fingerprint) that must stay byte-identical
// across refactors, stored in tests/data/pins/NAME. A change that alters it on purpose re-pins
// in one commit that says why: run the test with SPREADLAB_REPIN=1, which writes the new text
// and fails (so a re-pinning run never passes), then commit the files it wrote.

#include <catch2/catch.hpp>

#include <cstdint>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <sstream>
#include <string>

namespace spreadlab::testing {

inline std::filesystem::path PinPath(const std::string& name) {
  return std::filesystem::path(SPREADLAB_SOURCE_DIR) / "tests" / "data" / "pins" / name;
}

// Checks `text` against pin `name` (or, with SPREADLAB_REPIN set, writes it and fails).
inline void CheckPin(const std::string& name, const std::string& text) {
  const std::filesystem::path path = PinPath(name);
  if (std::getenv("SPREADLAB_REPIN")) {
    std::ofstream(path, std::ios::binary) << text;
    FAIL("re-pinned " << path.string() << " (unset SPREADLAB_REPIN to check against it)");
  }
  std::ifstream in(path, std::ios::binary);
  INFO("pin " << path.string() << " (missing? re-pin with SPREADLAB_REPIN=1 and commit it)");
  REQUIRE(in.good());
  std::stringstream ss;
  ss << in.rdbuf();
  const std::string pinned = ss.str();
  if (pinned != text) {
    // The first difference, with some context on both sides.
    std::size_t k = 0;
    while (k < pinned.size() && k < text.size() && pinned[k] == text[k]) ++k;
    const std::size_t from = k > 80 ? k - 80 : 0;
    INFO("first difference at byte " << k << "\n  pinned: …" << pinned.substr(from, 200)
                                     << "\n  now:    …" << text.substr(from, 200));
    CHECK(pinned == text);
  }
}

// FNV-1a (64 bit) over bytes: a fingerprint of a state, for pins.
class Fingerprint {
 public:
  void Add(const void* data, std::size_t bytes) {
    const auto* p = static_cast<const unsigned char*>(data);
    for (std::size_t k = 0; k < bytes; ++k) {
      h_ ^= p[k];
      h_ *= 0x100000001b3ULL;
    }
  }
  template <typename T>
  void AddValue(const T& v) {
    Add(&v, sizeof v);
  }
  template <typename Vector>
  void AddArray(const Vector& v) {
    AddValue(v.size());
    if (!v.empty()) Add(v.data(), v.size() * sizeof v[0]);
  }
  std::string Hex() const {
    char b[17];
    std::snprintf(b, sizeof b, "%016llx", static_cast<unsigned long long>(h_));
    return b;
  }

 private:
  std::uint64_t h_ = 0xcbf29ce484222325ULL;
};

}  // namespace spreadlab::testing
