// Config structs as field tables. Each config struct has one table (name, member, help, checks)
// found by ADL:
//
//   const config::Table<MyConfig>& config_table(const MyConfig*);   // declared beside the struct
//
// and JSON read/write come from it: to_json writes every field (the struct's defaults included),
// from_json starts from the struct's defaults, rejects unknown keys and wrong types, then runs the
// checks. Errors are one line naming the source and the key path, in the form the hand-written
// readers used ("cfg.json: policy.unet: field 'down_dims[1]' must be ..., got 0").
//
// Field types: bool, integers, float/double, std::string, enums with a config_enum() name table,
// std::vector / std::array of those, and nested structs with their own table (also in vectors).
// Other types get a Codec<T> specialization (e.g. Eigen vectors, in the code that uses them).
#pragma once

#include <nlohmann/json.hpp>

#include <array>
#include <concepts>
#include <cstdint>
#include <filesystem>
#include <functional>
#include <limits>
#include <string>
#include <type_traits>
#include <utility>
#include <vector>

#include "common/error.h"

namespace loom::config {

using Json = nlohmann::json;

template <typename S>
class Table;

// An enum's names, in order: config_enum(const E*) returns one (ADL, like config_table).
template <typename E>
using EnumNames = std::vector<std::pair<E, const char*>>;

template <typename T>
concept HasTable = requires(const T* p) {
  { config_table(p) };
};
template <typename T>
concept HasEnumNames = std::is_enum_v<T> && requires(const T* p) {
  { config_enum(p) };
};

// "section: field 'key'" for messages; section is the source plus the path to the object.
// A source ending in ':' ("run/config.json:") separates the key path: "run/config.json: policy.unet".
std::string field_name(const std::string& section, const std::string& key);
std::string join(const std::string& section, const std::string& key);  // "a.b" + "c" -> "a.b.c"
std::string label(const std::string& section);                         // the section without a trailing ':'
[[noreturn]] void wrong_type(const std::string& section, const std::string& key, const Json& v, const char* expected);

// Reads and writes one value type. read() leaves `out` as is on error (it throws).
template <typename T>
struct Codec;

template <>
struct Codec<bool> {
  static constexpr const char* kind = "true or false";
  static void read(const Json& j, bool& out, const std::string& sec, const std::string& key) {
    if (!j.is_boolean()) wrong_type(sec, key, j, kind);
    out = j.get<bool>();
  }
  static Json write(bool v) { return v; }
};

template <std::integral T>
  requires(!std::same_as<T, bool>)
struct Codec<T> {
  static constexpr const char* kind = std::is_signed_v<T> ? "an integer" : "a non-negative integer";
  static void read(const Json& j, T& out, const std::string& sec, const std::string& key) {
    if (j.is_number_unsigned()) {
      const auto v = j.get<std::uint64_t>();
      if (v > static_cast<std::uint64_t>(std::numeric_limits<T>::max())) wrong_type(sec, key, j, kind);
      out = static_cast<T>(v);
    } else if (j.is_number_integer()) {
      const auto v = j.get<std::int64_t>();
      if constexpr (std::is_unsigned_v<T>) {
        if (v < 0) wrong_type(sec, key, j, kind);
        out = static_cast<T>(v);
      } else {
        if (v < std::numeric_limits<T>::min() || v > std::numeric_limits<T>::max()) wrong_type(sec, key, j, kind);
        out = static_cast<T>(v);
      }
    } else {
      wrong_type(sec, key, j, kind);
    }
  }
  static Json write(T v) { return v; }
};

template <std::floating_point T>
struct Codec<T> {
  static constexpr const char* kind = "a number";
  static void read(const Json& j, T& out, const std::string& sec, const std::string& key) {
    if (!j.is_number()) wrong_type(sec, key, j, kind);
    out = j.get<T>();
  }
  static Json write(T v) { return v; }
};

template <>
struct Codec<std::string> {
  static constexpr const char* kind = "a string";
  static void read(const Json& j, std::string& out, const std::string& sec, const std::string& key) {
    if (!j.is_string()) wrong_type(sec, key, j, kind);
    out = j.get<std::string>();
  }
  static Json write(const std::string& v) { return v; }
};

template <HasEnumNames E>
struct Codec<E> {
  static constexpr const char* kind = "one of the names";
  static void read(const Json& j, E& out, const std::string& sec, const std::string& key) {
    const auto& names = config_enum(static_cast<const E*>(nullptr));
    std::string list;
    for (const auto& [v, n] : names) {
      if (j.is_string() && j.get<std::string>() == n) {
        out = v;
        return;
      }
      list += (list.empty() ? "\"" : ", \"") + std::string(n) + "\"";
    }
    fail("{} must be one of {}, got {}", field_name(sec, key), list, echo(j.dump()));
  }
  static Json write(E v) {
    for (const auto& [e, n] : config_enum(static_cast<const E*>(nullptr)))
      if (e == v) return n;
    fail("config: enum value {} has no name", static_cast<long long>(v));
  }
};

template <typename T>
struct Codec<std::vector<T>> {
  static constexpr const char* kind = "a list";
  static void read(const Json& j, std::vector<T>& out, const std::string& sec, const std::string& key) {
    if (!j.is_array()) wrong_type(sec, key, j, kind);
    std::vector<T> v(j.size());
    for (std::size_t i = 0; i < j.size(); ++i) Codec<T>::read(j[i], v[i], sec, key + "[" + std::to_string(i) + "]");
    out = std::move(v);
  }
  static Json write(const std::vector<T>& v) {
    Json a = Json::array();
    for (const auto& x : v) a.push_back(Codec<T>::write(x));
    return a;
  }
};

template <typename T, std::size_t N>
struct Codec<std::array<T, N>> {
  static constexpr const char* kind = "a list of fixed length";
  static void read(const Json& j, std::array<T, N>& out, const std::string& sec, const std::string& key) {
    if (!j.is_array() || j.size() != N)
      fail("{} must be a list of {} values, got {}", field_name(sec, key), N, echo(j.dump()));
    std::array<T, N> v = out;
    for (std::size_t i = 0; i < N; ++i) Codec<T>::read(j[i], v[i], sec, key + "[" + std::to_string(i) + "]");
    out = v;
  }
  static Json write(const std::array<T, N>& v) {
    Json a = Json::array();
    for (const auto& x : v) a.push_back(Codec<T>::write(x));
    return a;
  }
};

template <HasTable S>
struct Codec<S> {
  static constexpr const char* kind = "a JSON object";
  static void read(const Json& j, S& out, const std::string& sec, const std::string& key) {
    config_table(static_cast<const S*>(nullptr)).read(j, out, join(sec, key));
  }
  static Json write(const S& v) { return config_table(static_cast<const S*>(nullptr)).write(v); }
};

// One field of S as the table holds it (type-erased).
template <typename S>
struct Field {
  std::string name;
  std::string help;  // meaning and unit
  std::function<void(const Json&, S&, const std::string& section)> read;
  std::function<Json(const S&)>                                     write;
  std::vector<std::function<void(const S&, const std::string& section)>> checks;
  std::function<bool(const S&)>                                     written;  // empty: always
  bool settable = false;  // `--set` may name it while unwritten (written_unless_default)
};

// True while with_sets writes the config an assignment applies to: fields declared
// written_unless_default are written then even at their default, so `--set` can name them.
inline thread_local bool writing_for_set = false;
struct WritingForSet {
  WritingForSet() { writing_for_set = true; }
  ~WritingForSet() { writing_for_set = false; }
  WritingForSet(const WritingForSet&)            = delete;
  WritingForSet& operator=(const WritingForSet&) = delete;
};

// Adds checks and options to the field just declared.
template <typename S, typename M>
class FieldBuilder {
 public:
  FieldBuilder(Field<S>& f, M S::*m) : f_(f), m_(m) {}
  // ok(value) or ok(whole struct, value); the message is "field 'key' must be <expected>, got v".
  // Checks run after the whole object is read (defaults included), in table order.
  template <typename Ok>
  FieldBuilder& check(Ok ok, std::string expected) {
    f_.checks.push_back([m = m_, ok, expected, name = f_.name](const S& s, const std::string& sec) {
      bool good;
      if constexpr (std::is_invocable_r_v<bool, Ok, const S&, const M&>) good = ok(s, s.*m);
      else good = ok(s.*m);
      if (!good) fail("{} must be {}, got {}", field_name(sec, name), expected, echo(Codec<M>::write(s.*m).dump()));
    });
    return *this;
  }
  // Written only when pred(struct) holds (still read when present).
  FieldBuilder& write_if(std::function<bool(const S&)> pred) {
    f_.written = std::move(pred);
    return *this;
  }
  // Written only when its value is not a default-constructed struct's, so a key added to a struct
  // leaves every config, dataset and checkpoint made without it byte for byte as before; still
  // read when present, and `--set` may name it (with_sets writes it).
  FieldBuilder& written_unless_default() {
    f_.written  = [m = m_](const S& s) { return !(s.*m == S{}.*m); };
    f_.settable = true;
    return *this;
  }

 private:
  Field<S>& f_;
  M S::*    m_;
};

template <typename S>
class Table {
 public:
  template <typename M>
  FieldBuilder<S, M> field(const char* name, M S::*m, std::string help = {}) {
    Field<S> f;
    f.name  = name;
    f.help  = std::move(help);
    f.read  = [m, name](const Json& j, S& s, const std::string& sec) { Codec<M>::read(j, s.*m, sec, name); };
    f.write = [m](const S& s) { return Codec<M>::write(s.*m); };
    fields_.push_back(std::move(f));
    return FieldBuilder<S, M>(fields_.back(), m);
  }
  // A check over the whole object after the field checks; it fails with its own message (use `section`).
  Table& check(std::function<void(const S&, const std::string& section)> c) {
    checks_.push_back(std::move(c));
    return *this;
  }
  // Derived members set after reading (and before the checks).
  Table& finish(std::function<void(S&)> f) {
    finish_ = std::move(f);
    return *this;
  }

  // Overlays j onto `out` (absent keys keep out's values), then checks. `section` names the
  // source and path ("cfg.json.unet").
  void read(const Json& j, S& out, const std::string& section) const {
    if (!j.is_object()) fail("{}: must be a JSON object, got {}", label(section), echo(j.dump()));
    for (const auto& [k, v] : j.items())
      if (!find(k)) fail("{}: unknown field '{}' (known: {})", label(section), echo(k), names());
    S s = out;
    for (const auto& f : fields_)
      if (j.contains(f.name)) f.read(j.at(f.name), s, section);
    if (finish_) finish_(s);
    for (const auto& f : fields_)
      for (const auto& c : f.checks) c(s, section);
    for (const auto& c : checks_) c(s, label(section));
    out = std::move(s);
  }
  Json write(const S& s) const {
    Json j = Json::object();
    for (const auto& f : fields_)
      if (!f.written || f.written(s) || (f.settable && writing_for_set)) j[f.name] = f.write(s);
    return j;
  }
  const std::vector<Field<S>>& fields() const { return fields_; }
  const Field<S>*              find(const std::string& name) const {
    for (const auto& f : fields_)
      if (f.name == name) return &f;
    return nullptr;
  }
  std::string names() const {
    std::string out;
    for (const auto& f : fields_) out += (out.empty() ? "" : ", ") + f.name;
    return out;
  }

 private:
  std::vector<Field<S>>                                           fields_;
  std::vector<std::function<void(const S&, const std::string&)>> checks_;
  std::function<void(S&)>                                         finish_;
};

// A table built once on first use: `static const auto& t = make_table<S>([](Table<S>& t) {...});`
template <typename S, typename F>
const Table<S>& make_table(F build) {
  static const Table<S> t = [&] {
    Table<S> t;
    build(t);
    return t;
  }();
  return t;
}

template <HasTable T>
Json to_json(const T& v) {
  return Codec<T>::write(v);
}
// Reads j over T's defaults; `what` names the source (and path) in errors.
template <HasTable T>
T from_json(const Json& j, const std::string& what) {
  T v{};
  config_table(static_cast<const T*>(nullptr)).read(j, v, what);
  return v;
}
// Reads j over `v` (absent keys keep v's values).
template <HasTable T>
void read_into(const Json& j, T& v, const std::string& what) {
  config_table(static_cast<const T*>(nullptr)).read(j, v, what);
}

// JSON text with duplicate keys rejected (nlohmann keeps the last one silently) and nesting bounded
// by kMaxDepth (deeper text is an error before anything recursive, such as dump() in an error
// message, can overflow the stack). Errors name the source, and for a duplicate the key path.
// Every JSON loom reads from a file goes through here.
inline constexpr std::size_t kMaxDepth = 64;
Json parse(const std::string& text, const std::string& source);
Json parse_file(const std::filesystem::path& path);

// One `--set a.b[1].c=value` assignment on a config's JSON: the key path must already exist in j
// (a complete, resolved config), value is parsed as JSON, else taken as a string. Errors name the
// assignment and the key path.
void apply_set(Json& j, const std::string& assignment);
void apply_sets(Json& j, const std::vector<std::string>& assignments);

}  // namespace loom::config
