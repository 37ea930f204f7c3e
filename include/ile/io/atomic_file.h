#pragma once
#include <nlohmann/json_fwd.hpp>

#include <filesystem>
#include <string_view>

namespace ile::io {

// Writes `bytes` to a temporary file beside `path`, fsyncs it, renames it over `path` and fsyncs the folder:
// readers see the old file or the new one, never a torn one, even across a power cut. Throws
// std::runtime_error naming the path; the temporary file is removed on failure.
void write_file_atomically(const std::filesystem::path& path, std::string_view bytes);

// Parses the JSON file at `path`. Throws std::runtime_error naming it when it is missing, not a regular file
// (a folder, a FIFO), unreadable or not JSON (with the parser's position).
nlohmann::json read_json_file(const std::filesystem::path& path);

}  // namespace ile::io
