#pragma once
#include <nlohmann/json.hpp>

#include <array>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <stdexcept>
#include <string>

#include <fcntl.h>
#include <sys/wait.h>
#include <unistd.h>

#include <sstream>
#include <vector>

extern char** environ;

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

// This source tree (ILE_SOURCE_DIR, set by CTest): its scripts.
inline std::string source_dir() {
  const char* dir = std::getenv("ILE_SOURCE_DIR");
  if (dir == nullptr) throw std::runtime_error("ILE_SOURCE_DIR is not set: run through ctest");
  return dir;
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

// Starts the program `words[0]` (looked up in PATH unless it holds a slash) with arguments `words[1...]` in the
// background, stdout and stderr into `log`, with `environment` ("NAME=value") added to this process's; returns its
// pid.
inline pid_t start_program(std::vector<std::string> words, const std::filesystem::path& log,
                           const std::vector<std::string>& environment = {}) {
  std::vector<char*> argv, envp;
  for (std::string& word : words) argv.push_back(word.data());
  argv.push_back(nullptr);
  std::vector<std::string> entries = environment;
  for (char** entry = environ; *entry != nullptr; ++entry) entries.emplace_back(*entry);
  for (std::string& entry : entries) envp.push_back(entry.data());
  envp.push_back(nullptr);
  const pid_t pid = fork();
  if (pid == 0) {
    const int fd = ::open(log.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0644);
    dup2(fd, 1);
    dup2(fd, 2);
    execvpe(argv[0], argv.data(), envp.data());
    _exit(127);
  }
  if (pid < 0) throw std::runtime_error("cannot fork to start " + words.front());
  return pid;
}

// Starts `ile arguments` (split at spaces) as start_program does; returns its pid.
inline pid_t start_ile(const std::string& arguments, const std::filesystem::path& log,
                       const std::vector<std::string>& environment = {}) {
  std::vector<std::string> words{ile_binary()};
  std::istringstream in(arguments);
  for (std::string word; in >> word;) words.push_back(word);
  return start_program(std::move(words), log, environment);
}

// The pid of a child of `parent` whose environment holds `entry` ("RANK=1"): a rank that `ile launch` started, or
// the worker of a supervised `ile run`; -1 while there is none.
inline pid_t child_with(pid_t parent, const std::string& entry) {
  for (const std::filesystem::directory_entry& process : std::filesystem::directory_iterator("/proc")) {
    const std::string name = process.path().filename().string();
    if (name.find_first_not_of("0123456789") != std::string::npos) continue;
    std::ifstream stat(process.path() / "stat");
    std::string line;
    std::getline(stat, line);
    const auto close = line.rfind(')');
    if (close == std::string::npos) continue;
    std::istringstream fields(line.substr(close + 2));
    std::string state;
    pid_t ppid = 0;
    fields >> state >> ppid;
    if (ppid != parent) continue;
    std::ifstream environment(process.path() / "environ", std::ios::binary);
    for (std::string variable; std::getline(environment, variable, '\0');)
      if (variable == entry) return static_cast<pid_t>(std::stol(name));
  }
  return -1;
}

// The value of `name` in the environment process `pid` started with ("" when it has none).
inline std::string environment_of(pid_t pid, const std::string& name) {
  std::ifstream environment("/proc/" + std::to_string(pid) + "/environ", std::ios::binary);
  for (std::string variable; std::getline(environment, variable, '\0');)
    if (variable.rfind(name + "=", 0) == 0) return variable.substr(name.size() + 1);
  return "";
}

// A small CNN run that finetunes after every batch (random flips, the random memory policy), so that every kind
// of state is in play: 5 batches of Fashion-MNIST, MobileNetV2 at 32 px.
inline const std::string kSmallFinetuningRun =
    "run --data.train_per_class 20 --data.test_per_class 10 --descriptor.kind mobilenet_v2 --encoder.input_size 32"
    " --learner.variant inc+d+r --memory.cap 10 --memory.policy random --train.head_epochs 1 --train.all_epochs 3"
    " --train.augment true";

inline std::string read_text(const std::filesystem::path& file) {
  std::ifstream in(file);
  return {std::istreambuf_iterator<char>(in), {}};
}

inline nlohmann::json read_json(const std::filesystem::path& path) {
  std::ifstream in(path);
  return nlohmann::json::parse(in);
}

// A bundle of a raw 16 px descriptor over 10 Fashion-MNIST classes (2 batches of 5, `per_class` train and
// `per_class` / 2 test images each), learned and exported in `folder`: what the robot-pipeline tests run on.
// Returns the bundle's path, or the failed command's output in `failure`.
inline std::filesystem::path make_raw_bundle(const std::filesystem::path& folder, int per_class, std::string& failure) {
  const Command trained = run_ile("run --data.train_per_class " + std::to_string(per_class) +
                                  " --data.test_per_class " + std::to_string(per_class / 2) +
                                  " --data.classes_per_batch 5 --descriptor.kind raw --descriptor.size 16"
                                  " --learner.variant inc --output.dir " + (folder / "run").string());
  const std::filesystem::path bundle = folder / "bundle";
  if (trained.status != 0) {
    failure = trained.output;
    return bundle;
  }
  const Command exported = run_ile("export --checkpoint " + (folder / "run" / "checkpoints" / "step-000002.h5").string() +
                                   " --out " + bundle.string());
  if (exported.status != 0) failure = exported.output;
  return bundle;
}

// A synthetic CORe50-shaped tree in `root`: 10 objects, sessions s1-s4 (s3 is test), 3 frames, 4 NICv2-style
// batches in run0. With `second_run`, run1 holds run0's batches 1-3 in reverse order (batch 0 stays first).
inline Command make_synthetic_core50(const std::filesystem::path& root, bool second_run = false) {
  Command synth = run_ile("data synth-core50 --out " + root.string() +
                          " --objects 10 --sessions 4 --frames 3 --size 32 --batches 4");
  if (synth.status != 0 || !second_run) return synth;
  const std::filesystem::path lists = root / "batches_filelists" / "NIC_v2_4";
  std::filesystem::create_directories(lists / "run1");
  std::filesystem::copy_file(lists / "run0" / "test_filelist.txt", lists / "run1" / "test_filelist.txt");
  const std::vector<std::pair<std::string, std::string>> order = {
      {"00", "00"}, {"03", "01"}, {"02", "02"}, {"01", "03"}};
  for (const auto& [from, to] : order)
    std::filesystem::copy_file(lists / "run0" / ("train_batch_" + from + "_filelist.txt"),
                               lists / "run1" / ("train_batch_" + to + "_filelist.txt"));
  return synth;
}

}  // namespace ile::testing
