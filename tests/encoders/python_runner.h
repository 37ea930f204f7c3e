#pragma once
// Runs Debian's python (with torch and torchvision) from tests, as CTest configures it.
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <sstream>
#include <stdexcept>
#include <string>

namespace ile::testing {

inline std::string environment(const char* name) {
  const char* value = std::getenv(name);
  if (value == nullptr) throw std::runtime_error(std::string(name) + " is not set: run the test through ctest");
  return value;
}

inline std::string quoted(const std::string& text) { return "'" + text + "'"; }

// Runs $ILE_PYTHON with `arguments`; returns "" on success, else the command and its output.
inline std::string run_python(const std::string& arguments, const std::filesystem::path& log) {
  const std::string command =
      quoted(environment("ILE_PYTHON")) + " " + arguments + " > " + quoted(log.string()) + " 2>&1";
  if (std::system(command.c_str()) == 0) return "";
  std::ifstream in(log);
  std::ostringstream output;
  output << in.rdbuf();
  return command + " failed; scripts/setup.sh installs python3-torch and python3-torchvision:\n" + output.str();
}

}  // namespace ile::testing
