#include "common/config.h"

#include <fstream>
#include <set>
#include <sstream>

namespace loom::config {

std::string field_name(const std::string& section, const std::string& key) {
  return fmt::format("{}: field '{}'", label(section), key);
}

std::string join(const std::string& section, const std::string& key) {
  if (key.empty()) return section;
  if (section.empty()) return key;
  return section.back() == ':' ? section + " " + key : section + "." + key;
}

std::string label(const std::string& section) {
  return !section.empty() && section.back() == ':' ? section.substr(0, section.size() - 1) : section;
}

void wrong_type(const std::string& section, const std::string& key, const Json& v, const char* expected) {
  fail("{} has the wrong type ({}; expected {})", field_name(section, key), echo(v.dump()), expected);
}

namespace {

// Path of the value being parsed, kept by the parser callback to name duplicate keys.
struct Frame {
  bool                  array = false;
  std::size_t           index = 0;  // arrays: the next element
  std::string           key;        // objects: the current key
  std::set<std::string> seen;  // objects: the keys so far (a header of 10k tensors stays fast)
};

std::string path_of(const std::vector<Frame>& stack, std::size_t depth) {
  std::string p;
  for (std::size_t i = 0; i < depth && i < stack.size(); ++i) {
    const auto& f = stack[i];
    if (f.array) p += "[" + std::to_string(f.index) + "]";
    else p += (p.empty() ? "" : ".") + f.key;
  }
  return p;
}

}  // namespace

Json parse(const std::string& text, const std::string& source) {
  std::vector<Frame> stack;
  std::string        duplicate;
  // Advances the enclosing array's index after one of its elements ends.
  auto element_done = [&] {
    if (!stack.empty() && stack.back().array) ++stack.back().index;
  };
  const nlohmann::json::parser_callback_t cb = [&](int, nlohmann::json::parse_event_t ev, Json& parsed) {
    using E = nlohmann::json::parse_event_t;
    if ((ev == E::object_start || ev == E::array_start) && stack.size() >= kMaxDepth)
      fail("{}: JSON nested deeper than {} levels (at {})", source, kMaxDepth, echo(path_of(stack, stack.size())));
    switch (ev) {
      case E::object_start: stack.push_back({}); break;
      case E::array_start:
        stack.emplace_back();
        stack.back().array = true;
        break;
      case E::object_end:
      case E::array_end:
        stack.pop_back();
        element_done();
        break;
      case E::key: {
        auto&             top = stack.back();
        const std::string k   = parsed.get<std::string>();
        top.key = k;
        if (!top.seen.insert(k).second && duplicate.empty()) duplicate = path_of(stack, stack.size());
        break;
      }
      case E::value: element_done(); break;
    }
    return true;
  };
  Json j;
  try {
    j = Json::parse(text, cb);
  } catch (const nlohmann::json::exception& e) {
    fail("{}: not valid JSON ({})", source, echo(e.what(), 2 * kEchoMax));
  }
  if (!duplicate.empty()) fail("{}: duplicate key '{}'", source, echo(duplicate));
  return j;
}

Json parse_file(const std::filesystem::path& path) {
  std::ifstream in(path);
  if (!in) fail("{}: cannot read the file", path.string());
  std::stringstream ss;
  ss << in.rdbuf();
  return parse(ss.str(), path.string());
}

namespace {

// "a.b[1].c" -> {"a", "b", 1, "c"} (strings are keys, numbers indices).
std::vector<Json> split_path(const std::string& path, const std::string& assignment) {
  std::vector<Json> out;
  std::size_t       i = 0;
  while (i < path.size()) {
    if (path[i] == '.') {
      ++i;
      continue;
    }
    if (path[i] == '[') {
      const auto close = path.find(']', i);
      if (close == std::string::npos) fail("--set {}: unclosed '[' in the key path", echo(assignment));
      const std::string n = path.substr(i + 1, close - i - 1);
      if (n.empty() || n.size() > 9 || n.find_first_not_of("0123456789") != std::string::npos)
        fail("--set {}: '[{}]' is not a list index", echo(assignment), echo(n));
      out.emplace_back(std::stoull(n));
      i = close + 1;
      continue;
    }
    const auto end = path.find_first_of(".[", i);
    out.emplace_back(path.substr(i, end == std::string::npos ? std::string::npos : end - i));
    i = end == std::string::npos ? path.size() : end;
  }
  return out;
}

}  // namespace

void apply_set(Json& j, const std::string& assignment) {
  const auto eq = assignment.find('=');
  if (eq == std::string::npos || eq == 0) fail("--set {}: expected KEY=VALUE (e.g. train.steps=3)", echo(assignment));
  const std::string path = assignment.substr(0, eq), text = assignment.substr(eq + 1);
  const auto        keys = split_path(path, assignment);
  Json*             at   = &j;
  std::string       done;  // the path so far, for messages
  for (const auto& k : keys) {
    if (k.is_string()) {
      const auto key = k.get<std::string>();
      if (!at->is_object()) fail("--set {}: '{}' is not an object, so it has no key '{}'", echo(assignment), echo(done), echo(key));
      if (!at->contains(key)) {
        std::string known;
        for (const auto& [name, v] : at->items()) known += (known.empty() ? "" : ", ") + name;
        fail("--set {}: unknown key '{}' (known{}: {})", echo(assignment), echo(join(done, key)), done.empty() ? "" : " in " + done,
             known);
      }
      at   = &(*at)[key];
      done = join(done, key);
    } else {
      const auto idx = k.get<std::size_t>();
      if (!at->is_array() || idx >= at->size())
        fail("--set {}: '{}' has no element [{}] ({})", echo(assignment), done, idx,
             at->is_array() ? fmt::format("{} elements", at->size()) : "not a list");
      at = &(*at)[idx];
      done += "[" + std::to_string(idx) + "]";
    }
  }
  // not JSON: a string (e.g. --set policy.sampler=ddim); JSON goes through parse() for its limits
  Json value = Json::accept(text) ? parse(text, "--set " + echo(assignment)) : Json(text);
  // parse() rejects invalid UTF-8, but a raw string would keep it, and every later dump() of the
  // config (an error message, a run's config.json) would throw (found by tests/fuzz/config_fuzz)
  if (value.is_string()) try {
      (void)value.dump();
    } catch (const Json::type_error&) {
      fail("--set {}: the value is not valid UTF-8", echo(assignment));
    }
  *at = std::move(value);
}

void apply_sets(Json& j, const std::vector<std::string>& assignments) {
  for (const auto& a : assignments) apply_set(j, a);
}

}  // namespace loom::config
