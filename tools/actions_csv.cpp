#include "tools/actions_csv.h"

#include <charconv>
#include <cmath>
#include <cstdlib>
#include <limits>
#include <sstream>

#include "common/error.h"

namespace loom::tools {

namespace {

std::string_view trim(std::string_view s) {
  while (!s.empty() && (s.front() == ' ' || s.front() == '\t')) s.remove_prefix(1);
  while (!s.empty() && (s.back() == ' ' || s.back() == '\t' || s.back() == '\r')) s.remove_suffix(1);
  return s;
}

// A CSV cell as a number: the whole cell (spaces around it allowed) parsed by strtod; nullopt
// when it is not one.
std::optional<double> parse_cell(const std::string& cell) {
  const auto lo = cell.find_first_not_of(" \t\r"), hi = cell.find_last_not_of(" \t\r");
  if (lo == std::string::npos) return std::nullopt;
  const std::string t = cell.substr(lo, hi - lo + 1);
  char*             end = nullptr;
  const double      v   = std::strtod(t.c_str(), &end);
  if (end != t.c_str() + t.size()) return std::nullopt;
  return v;
}

}  // namespace

std::vector<std::string_view> split_commas(std::string_view line) {
  std::vector<std::string_view> out;
  for (std::size_t start = 0;;) {
    const std::size_t comma = line.find(',', start);
    out.push_back(trim(line.substr(start, comma == std::string_view::npos ? std::string_view::npos : comma - start)));
    if (comma == std::string_view::npos) return out;
    start = comma + 1;
  }
}

std::optional<double> parse_finite(std::string_view s, std::string& why) {
  double v = 0.0;
  const auto [end, ec] = std::from_chars(s.data(), s.data() + s.size(), v);
  if (s.empty() || ec != std::errc() || end != s.data() + s.size()) {
    why = fmt::format("'{}' is not a number", s);
    return std::nullopt;
  }
  if (!std::isfinite(v)) {
    why = fmt::format("'{}' is not finite", s);
    return std::nullopt;
  }
  return v;
}

std::vector<std::array<double, 2>> read_pusht_actions(std::istream& in, const std::string& source, double max_abs) {
  std::vector<std::array<double, 2>> actions;
  std::string                        line;
  static constexpr const char*       kNames[2] = {"action_x", "action_y"};
  for (int lineno = 1; std::getline(in, line); ++lineno) {
    const std::string_view t = trim(line);
    if (t.empty()) continue;
    if (lineno == 1 && (t == "x,y" || t == "action_x,action_y")) continue;
    const auto fields = split_commas(t);
    if (fields.size() != 2)
      fail("{}: line {}: expected 2 fields (action_x,action_y), got {}", source, lineno, fields.size());
    std::array<double, 2> a{};
    for (std::size_t k = 0; k < 2; ++k) {
      std::string why;
      const auto  v = parse_finite(fields[k], why);
      if (!v) fail("{}: line {}, field {}: {} (expected a finite target in px)", source, lineno, kNames[k], why);
      if (std::abs(*v) > max_abs)
        fail("{}: line {}, field {}: {} is out of range (|target| <= {} px)", source, lineno, kNames[k], *v, max_abs);
      a[k] = *v;
    }
    actions.push_back(a);
  }
  if (in.bad()) fail("{}: read error", source);
  if (actions.empty()) fail("{}: no actions (expected rows of action_x,action_y)", source);
  return actions;
}

std::vector<std::array<float, 8>> read_cloth_actions(std::istream& in, const std::string& source, int horizon) {
  std::vector<std::array<float, 8>> rows;
  std::string                       line;
  int                               lineno = 0;
  while (std::getline(in, line)) {
    ++lineno;
    if (line.find_first_not_of(" \t\r") == std::string::npos) continue;
    if (lineno == 1 && !parse_cell(line.substr(0, line.find(',')))) continue;  // header
    std::array<float, 8> a{};
    std::stringstream    ss(line);
    std::string          cell;
    int                  k = 0;
    while (std::getline(ss, cell, ',')) {
      if (k >= 8) fail("{} line {}: expected 8 comma-separated actions, got more", source, lineno);
      const auto v = parse_cell(cell);
      if (!v) fail("{} line {} column {}: '{}' is not a number", source, lineno, k + 1, cell);
      if (!std::isfinite(*v)) fail("{} line {} column {}: '{}' is not a finite number", source, lineno, k + 1, cell);
      if (std::abs(*v) > std::numeric_limits<float>::max())
        fail("{} line {} column {}: '{}' is outside the float range", source, lineno, k + 1, cell);
      a[static_cast<std::size_t>(k)] = static_cast<float>(*v);
      ++k;
    }
    if (k != 8) fail("{} line {}: expected 8 comma-separated actions, got {}", source, lineno, k);
    rows.push_back(a);
  }
  if (rows.empty()) fail("actions file '{}' has no rows", source);
  if (static_cast<int>(rows.size()) > horizon)
    fail("actions file '{}' has {} rows, but an episode has at most {} steps (the config's horizon)", source,
         rows.size(), horizon);
  return rows;
}

}  // namespace loom::tools
