#pragma once
#include <filesystem>
#include <string_view>

namespace ile::io {

// Writes `bytes` to a temporary file beside `path`, fsyncs it, renames it over `path` and fsyncs the folder:
// readers see the old file or the new one, never a torn one, even across a power cut. Throws
// std::runtime_error naming the path; the temporary file is removed on failure.
void write_file_atomically(const std::filesystem::path& path, std::string_view bytes);

}  // namespace ile::io
