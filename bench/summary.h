#pragma once
// The line each benchmark ends with, for the one table `spreadlab bench` prints: its headline
// speed and the error that speed comes with ("SUMMARY<TAB>name<TAB>speed<TAB>error").

#include <cstdarg>
#include <cstdio>
#include <string>

namespace spreadlab::bench {

inline std::string Format(const char* format, ...) __attribute__((format(printf, 1, 2)));
inline std::string Format(const char* format, ...) {
  char b[256];
  va_list a;
  va_start(a, format);
  std::vsnprintf(b, sizeof b, format, a);
  va_end(a);
  return b;
}

inline void Summary(const char* name, const std::string& speed, const std::string& error) {
  std::printf("SUMMARY\t%s\t%s\t%s\n", name, speed.c_str(), error.c_str());
  std::fflush(stdout);
}

}  // namespace spreadlab::bench
