#pragma once
// Numbers as text and as JSON, the same way in every command: overrides, labels and messages
// print a double with ten significant digits, and JSON, which has no NaN or ∞, gets null for a
// value that is not finite.

#include <cmath>
#include <cstdio>
#include <string>

#include <nlohmann/json.hpp>

namespace spreadlab::pipeline {

// `v` as "%.10g": short for round values (0.08, 24.93), and what scene overrides are built from
// (the same text gives the same config and hence the same run key).
inline std::string Num(double v) {
  char b[64];
  std::snprintf(b, sizeof b, "%.10g", v);
  return b;
}

// `v` as a JSON number if finite, else null.
inline nlohmann::json FiniteOrNull(double v) {
  return std::isfinite(v) ? nlohmann::json(v) : nlohmann::json();
}

}  // namespace spreadlab::pipeline
