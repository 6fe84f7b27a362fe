#pragma once
// Enum ↔ string at the edges (config files, databases, messages): each enum has one table of
// its values and their names, and these functions are the only code that walks such a table.

#include <array>
#include <cstddef>
#include <optional>
#include <string>
#include <string_view>
#include <utility>

namespace spreadlab {

template <typename E, std::size_t N>
using EnumNames = std::array<std::pair<E, std::string_view>, N>;

// The name of `value` (the table's first entry for it; for a value outside the table, which
// only a cast can make, the first entry's name: the enum's default).
template <typename E, std::size_t N>
std::string NameOf(const EnumNames<E, N>& names, E value) {
  for (const auto& [v, name] : names) {
    if (v == value) return std::string(name);
  }
  return std::string(names[0].second);
}

// The value named `text`, or nothing.
template <typename E, std::size_t N>
std::optional<E> ValueNamed(const EnumNames<E, N>& names, std::string_view text) {
  for (const auto& [v, name] : names) {
    if (name == text) return v;
  }
  return std::nullopt;
}

// The names as a list for a message: "a, b or c" (with last = " or "), "a, b, c" (", ").
template <typename E, std::size_t N>
std::string NameList(const EnumNames<E, N>& names, std::string_view last = " or ") {
  std::string out;
  for (std::size_t k = 0; k < N; ++k) {
    if (k > 0) out += k + 1 == N ? last : std::string_view(", ");
    out += names[k].second;
  }
  return out;
}

}  // namespace spreadlab
