#include "ile/data/error.h"

namespace ile::data {
namespace {

std::string locate(const std::filesystem::path& file, std::size_t line, const std::string& message) {
  std::string location = file.string();
  if (line > 0) location += ":" + std::to_string(line);
  return location + ": " + message;
}

}  // namespace

InputError::InputError(const std::filesystem::path& file, std::size_t line, const std::string& message)
    : std::runtime_error(locate(file, line, message)), file_(file), line_(line) {}

}  // namespace ile::data
