// The actions CSVs `loom env pusht --actions` and `loom env clothfold --actions` read, as functions
// of a stream so that the commands, their tests and the fuzz target (tests/fuzz/) share one parser.
// `source` names the input in errors (the file's path). Every bad row is a loom::Error naming the
// source, line and field.
#pragma once

#include <array>
#include <istream>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

namespace loom::tools {

// Comma-separated fields with spaces, tabs (and a trailing '\r') around each trimmed.
std::vector<std::string_view> split_commas(std::string_view line);
// A finite double (the whole of s), or nullopt with `why` saying what is wrong.
std::optional<double> parse_finite(std::string_view s, std::string& why);

// PushT: rows "x,y" (target px, |value| <= max_abs); an optional header line "x,y" or
// "action_x,action_y"; blank lines skipped; at least one row.
std::vector<std::array<double, 2>> read_pusht_actions(std::istream& in, const std::string& source, double max_abs);

// ClothFold: rows of 8 normalized actions (finite, in the float range), at most `horizon` rows;
// line 1 is a header when its first cell is not a number; blank lines skipped; at least one row.
std::vector<std::array<float, 8>> read_cloth_actions(std::istream& in, const std::string& source, int horizon);

}  // namespace loom::tools
