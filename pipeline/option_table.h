#pragma once
// One key, one place: a table per options struct whose rows bind a config key to a field, with
// its unit at the boundary and its comment. The table drives reading the key from its TOML table
// (unknown keys refused by the caller's CheckNoUnknownKeys), writing it to the canonical config
// JSON, and the commented defaults text (`spreadlab config defaults`), so adding a key is one
// row plus its use. Ranges are checked by the struct's own Check(), whose messages name the key
// (an integer row may refuse a value its field cannot hold). The defaults text shows each
// default to 10 significant digits.

#include <algorithm>
#include <cstdint>
#include <cstdio>
#include <functional>
#include <string>
#include <type_traits>
#include <utility>
#include <vector>

#include <nlohmann/json.hpp>

#include "layer/enum_names.h"
#include "pipeline/config.h"

namespace spreadlab::pipeline {

// A value's unit at the boundary: SI = file value × to_si; file value = SI × from_si (two
// factors, not one and its inverse, so that each conversion is one exact-as-written product).
struct Unit {
  double to_si, from_si;
};
inline constexpr Unit kSi{1.0, 1.0}, kUm{1e-6, 1e6}, kMmPerS{1e-3, 1e3}, kMjPerM2{1e-3, 1e3},
    kMpa{1e6, 1e-6};

template <typename O>
struct OptionKey {
  std::string key;
  std::string comment;                           // for the defaults text ("": none)
  std::function<void(TomlTable&, O&)> read;      // from the table, the field as fallback
  std::function<nlohmann::json(const O&)> json;  // as the canonical config holds it
  std::function<std::string(const O&)> toml;     // as the defaults text shows it
};
template <typename O>
using OptionTable = std::vector<OptionKey<O>>;

// A number as TOML text: 10 significant digits (so that µm → m → µm shows 6.0, not
// 5.999999999999999), with ".0" on a whole number so that it stays a float.
inline std::string TomlNumber(double v) {
  char b[64];
  std::snprintf(b, sizeof b, "%.10g", v);
  std::string s = b;
  if (s.find_first_of(".eni") == std::string::npos) s += ".0";
  return s;
}

// A string as TOML text.
inline std::string TomlString(const std::string& s) {
  std::string q;
  q.reserve(s.size() + 2);
  q += '"';
  q += s;
  q += '"';
  return q;
}

// Access to a field for the factories below: a member pointer, or a generic lambda
// `[](auto& o) -> auto& { return o.a.b; }` for a nested one.
template <typename O, typename M>
auto Field(M O::*member) {
  return [member](auto& o) -> auto& { return o.*member; };
}

// A number field, reached through `ref`, in `unit` at the boundary.
template <typename O, typename Ref>
OptionKey<O> Number(std::string key, Ref ref, Unit unit, std::string comment) {
  const std::string k = key;
  return {std::move(key), std::move(comment),
          [=](TomlTable& t, O& o) {
            double& v = ref(o);
            v = unit.to_si * t.GetDouble(k, unit.from_si * v);
          },
          [=](const O& o) { return nlohmann::json(unit.from_si * ref(o)); },
          [=](const O& o) { return TomlNumber(unit.from_si * ref(o)); }};
}

template <typename O, typename Ref>
OptionKey<O> Flag(std::string key, Ref ref, std::string comment) {
  const std::string k = key;
  return {std::move(key), std::move(comment),
          [=](TomlTable& t, O& o) { ref(o) = t.GetBool(k, ref(o)); },
          [=](const O& o) { return nlohmann::json(ref(o)); },
          [=](const O& o) { return std::string(ref(o) ? "true" : "false"); }};
}

// An integer field in [lo, hi], refused with `message` outside.
template <typename O, typename Ref>
OptionKey<O> Integer(std::string key, Ref ref, std::int64_t lo, std::int64_t hi,
                     std::string message, std::string comment) {
  const std::string k = key;
  return {std::move(key), std::move(comment),
          [=](TomlTable& t, O& o) {
            auto& v = ref(o);
            const std::int64_t x = t.GetInt(k, static_cast<std::int64_t>(v));
            if (x < lo || x > hi) t.Fail(k, message);
            v = static_cast<std::remove_reference_t<decltype(v)>>(x);
          },
          [=](const O& o) { return nlohmann::json(ref(o)); },
          [=](const O& o) { return std::to_string(ref(o)); }};
}

// A text field.
template <typename O, typename Ref>
OptionKey<O> Text(std::string key, Ref ref, std::string comment) {
  const std::string k = key;
  return {std::move(key), std::move(comment),
          [=](TomlTable& t, O& o) { ref(o) = t.GetString(k, ref(o)); },
          [=](const O& o) { return nlohmann::json(ref(o)); },
          [=](const O& o) { return TomlString(ref(o)); }};
}

// An enum field named by `names` ("must be a, b or c" otherwise).
template <typename O, typename Ref, typename E, std::size_t N>
OptionKey<O> Choice(std::string key, Ref ref, const EnumNames<E, N>& names, std::string comment) {
  const std::string k = key;
  return {std::move(key), std::move(comment),
          [=](TomlTable& t, O& o) {
            const std::string text = t.GetString(k, NameOf(names, ref(o)));
            const auto v = ValueNamed(names, text);
            if (!v) t.Fail(k, "must be " + NameList(names));
            ref(o) = *v;
          },
          [=](const O& o) { return nlohmann::json(NameOf(names, ref(o))); },
          [=](const O& o) { return TomlString(NameOf(names, ref(o))); }};
}

// Reads every key of `table` into `o`.
template <typename O>
void ReadTable(const OptionTable<O>& table, TomlTable& t, O& o) {
  for (const OptionKey<O>& k : table) k.read(t, o);
}

// `o` as the canonical config's object of `table`'s keys.
template <typename O>
nlohmann::json TableJson(const OptionTable<O>& table, const O& o) {
  nlohmann::json j = nlohmann::json::object();
  for (const OptionKey<O>& k : table) j[k.key] = k.json(o);
  return j;
}

// `o` as commented TOML lines, "key = value" with the comments from column 32.
template <typename O>
std::string TableToml(const OptionTable<O>& table, const O& o) {
  std::string out;
  for (const OptionKey<O>& k : table) {
    std::string line = k.key + " = " + k.toml(o);
    if (!k.comment.empty()) {
      line.resize(std::max<std::size_t>(31, line.size() + 2), ' ');
      line += "# " + k.comment;
    }
    out += line + "\n";
  }
  return out;
}

}  // namespace spreadlab::pipeline
