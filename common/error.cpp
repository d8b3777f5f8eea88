#include "common/error.h"

namespace loom {

namespace {

void append_escaped(std::string& out, char c) {
  const auto u = static_cast<unsigned char>(c);
  if (c == '\n') out += "\\n";
  else if (c == '\r') out += "\\r";
  else if (c == '\t') out += "\\t";
  else if (u < 0x20 || u == 0x7f) out += fmt::format("\\x{:02x}", u);
  else out += c;
}

}  // namespace

std::string escape_controls(std::string_view text) {
  std::string out;
  out.reserve(text.size());
  for (char c : text) append_escaped(out, c);
  return out;
}

std::string echo(std::string_view value, std::size_t max) {
  std::string out;
  for (char c : value) {
    if (out.size() >= max) return out + fmt::format("... ({} bytes)", value.size());
    append_escaped(out, c);
  }
  return out;
}

}  // namespace loom
