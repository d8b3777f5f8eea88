// Write-then-rename: a reader (or a killed run) never sees a half-written file. Datasets,
// checkpoints and result files all go through here.
#pragma once

#include <filesystem>
#include <functional>
#include <string>
#include <string_view>

namespace loom {

// Calls write(tmp_path) to produce the file at a temporary path beside `path`, fsyncs it, then
// renames it over `path`. If write throws, the temporary is removed and `path` is untouched.
void write_atomically(const std::filesystem::path&                         path,
                      const std::function<void(const std::filesystem::path&)>& write);

// For writers that produce a file over time (e.g. a video): a unique temporary path beside `path`
// that keeps its extension (some libraries pick the format from it), and the commit that fsyncs the
// temporary, renames it over `path` and fsyncs the directory.
std::filesystem::path temp_path_beside(const std::filesystem::path& path);
void commit_temp_file(const std::filesystem::path& tmp, const std::filesystem::path& path);

// Creates `dir` (and its parents) for a command's outputs and checks it is writable; errors name
// `what` (a flag such as "--out") and the reason (e.g. "Read-only file system").
void ensure_output_dir(const std::filesystem::path& dir, const std::string& what);

// Temporaries left by a killed writer: ".<stem>.tmp.<pid>.<n><ext>" files whose process <pid> no
// longer runs (a live writer's, in this or another process, are kept). remove_stale_temps_beside
// removes those of one output (its stem and extension, in its directory); remove_stale_temps_in
// those of every output in a directory the caller owns (a run directory). Neither recurses.
// Returns the number of files removed.
int remove_stale_temps_beside(const std::filesystem::path& path);
int remove_stale_temps_in(const std::filesystem::path& dir);

// Convenience: atomically replace `path` with `contents`.
void write_file_atomically(const std::filesystem::path& path, std::string_view contents);

}  // namespace loom
