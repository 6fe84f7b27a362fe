#pragma once
// Shared parts of the libFuzzer targets: a scratch folder of this process for the files a reader
// is given, and the oracle. A reader may return or throw the project's InputError (its message
// names the input and the fix); anything else — another exception, a crash, a sanitizer report,
// a hang — is a finding.

#include <unistd.h>

#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <exception>
#include <filesystem>
#include <fstream>
#include <string>

namespace spreadlab::fuzz {

// A folder of this process, removed at exit (the path is never destroyed, so that the exit
// handler may still use it after the statics are gone).
inline const std::filesystem::path& ScratchDir() {
  static const std::filesystem::path* dir = [] {
    auto* d = new std::filesystem::path(
        std::filesystem::temp_directory_path() /
        ("spreadlab-fuzz-" + std::to_string(static_cast<long>(::getpid()))));
    std::filesystem::create_directories(*d);
    std::atexit([] {
      std::error_code ec;
      std::filesystem::remove_all(ScratchDir(), ec);
    });
    return d;
  }();
  return *dir;
}

inline std::filesystem::path WriteScratch(const std::string& name, const std::uint8_t* data,
                                          std::size_t size) {
  const auto p = ScratchDir() / name;
  std::ofstream(p, std::ios::binary | std::ios::trunc)
      .write(reinterpret_cast<const char*>(data), static_cast<std::streamsize>(size));
  return p;
}

// With SPREADLAB_FUZZ_VERBOSE set, prints a refusal (to check that the seeds are accepted).
inline void Refused(const std::exception& e) {
  if (std::getenv("SPREADLAB_FUZZ_VERBOSE")) std::fprintf(stderr, "refused: %s\n", e.what());
}

}  // namespace spreadlab::fuzz
