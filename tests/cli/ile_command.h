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

inline std::string ile_binary() {
  const char* binary = std::getenv("ILE_BINARY");
  if (binary == nullptr) throw std::runtime_error("ILE_BINARY is not set: run through ctest");
  return binary;
}

// Runs a shell command line and captures its stdout.
inline Command run_shell(const std::string& command) {
  FILE* pipe = popen(command.c_str(), "r");
  if (pipe == nullptr) throw std::runtime_error("cannot start: " + command);
  std::string output;
  std::array<char, 4096> buffer{};
  while (std::fgets(buffer.data(), buffer.size(), pipe) != nullptr) output += buffer.data();
  const int status = pclose(pipe);
  return {WEXITSTATUS(status), output};
}

// `environment`: assignments ("NAME=value ...") for this command only.
// `output` is stdout and stderr together, or stdout alone with `stderr_to` naming a file for stderr.
inline Command run_ile(const std::string& arguments, const std::string& environment = "",
                       const std::string& stderr_to = "") {
  return run_shell((environment.empty() ? "" : "env " + environment + " ") + ile_binary() + " " + arguments +
                   (stderr_to.empty() ? " 2>&1" : " 2>" + stderr_to));
}

// `ile arguments` on a pseudo-terminal (util-linux `script`), for what ile shows only on a terminal; `output`
// is what the terminal received.
inline Command run_ile_on_terminal(const std::string& arguments) {
  return run_shell("script -qefc '" + ile_binary() + " " + arguments + "' /dev/null");
}

inline nlohmann::json read_json(const std::filesystem::path& path) {
  std::ifstream in(path);
  return nlohmann::json::parse(in);
}

}  // namespace ile::testing
