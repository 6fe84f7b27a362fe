#pragma once
// printf into a string, for summaries and reports (the CLI's, calibration's).

#include <string>

namespace spreadlab {

// Appends the formatted text to `out`: one call at most 2047 bytes.
void Appendf(std::string& out, const char* format, ...) __attribute__((format(printf, 2, 3)));

}  // namespace spreadlab
