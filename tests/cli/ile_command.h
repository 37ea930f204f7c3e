#pragma once
#include <nlohmann/json.hpp>

#include <array>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <stdexcept>
#include <string>

#include <sys/wait.h>

// Runs the `ile` binary under test (ILE_BINARY, set by CTest) and captures what it prints.
namespace ile::testing {

struct Command {
  int status;
  std::string output;  // stdout and stderr together, unless run_ile was given a file for stderr
};

// `environment`: assignments ("NAME=value ...") for this command only.
// `output` is stdout and stderr together, or stdout alone with `stderr_to` naming a file for stderr.
inline Command run_ile(const std::string& arguments, const std::string& environment = "",
                       const std::string& stderr_to = "") {
  const char* binary = std::getenv("ILE_BINARY");
  if (binary == nullptr) throw std::runtime_error("ILE_BINARY is not set: run through ctest");
  const std::string command =
      (environment.empty() ? "" : "env " + environment + " ") + std::string(binary) + " " + arguments +
      (stderr_to.empty() ? " 2>&1" : " 2>" + stderr_to);
  FILE* pipe = popen(command.c_str(), "r");
  std::string output;
  std::array<char, 4096> buffer{};
  while (std::fgets(buffer.data(), buffer.size(), pipe) != nullptr) output += buffer.data();
  const int status = pclose(pipe);
  return {WEXITSTATUS(status), output};
}

inline nlohmann::json read_json(const std::filesystem::path& path) {
  std::ifstream in(path);
  return nlohmann::json::parse(in);
}

}  // namespace ile::testing
