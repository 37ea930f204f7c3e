#pragma once
#include <cstddef>
#include <filesystem>
#include <stdexcept>
#include <string>

namespace ile::data {

// An input problem that points at its origin, formatted "file:line: message" (line 0 = the file as a whole),
// so a user can open the file at the offending line.
class InputError : public std::runtime_error {
 public:
  InputError(const std::filesystem::path& file, std::size_t line, const std::string& message);
  const std::filesystem::path& file() const { return file_; }
  std::size_t line() const { return line_; }

 private:
  std::filesystem::path file_;
  std::size_t line_;
};

}  // namespace ile::data
