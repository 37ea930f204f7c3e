#pragma once
#include <filesystem>
#include <functional>
#include <string>
#include <vector>

// Every `--out` of ILE: an existing target is replaced only when it is what the command writes (or --force
// says so), and the new one is written beside it under a temporary name and renamed into place once complete,
// so that a failed or interrupted command leaves the old target as it was.
namespace ile::io {

struct OutputKind {
  std::string what;  // "a bundle folder", "an image pack", ... for messages
  bool folder = false;
  // Whether an existing target is one this command wrote (and so may be replaced). An empty folder always is.
  std::function<bool(const std::filesystem::path&)> recognises;
  // Folders: the names directly inside a recognised target that this command wrote there. Replacing the folder
  // removes only these; one that holds anything else is refused (unless --force, which keeps the rest aside).
  std::function<std::vector<std::string>(const std::filesystem::path&)> entries;
};

class StagedOutput {
 public:
  // Checks `target` before any work is done: throws std::runtime_error naming it when it exists and is not
  // `kind` (unless `force`), when it is a folder where a file is wanted or the reverse, or when its parent
  // folder is missing or cannot be written. A device or FIFO given with `force` gets a copy of the output. Warns
  // of siblings of the target that an earlier, interrupted ile left.
  StagedOutput(std::filesystem::path target, OutputKind kind, bool force);
  ~StagedOutput();  // removes the temporary sibling unless committed
  StagedOutput(const StagedOutput&) = delete;
  StagedOutput& operator=(const StagedOutput&) = delete;

  const std::filesystem::path& target() const { return target_; }
  // Where the command writes: a fresh temporary sibling of the target (a folder is created empty).
  const std::filesystem::path& path() const { return staging_; }
  // Renames the written output over the target. An old folder is exchanged with it in one step (renameat2's
  // RENAME_EXCHANGE, where the file system has it; else two renames), moved to <target>.old.<pid>, and the entries
  // it was found to hold are removed from it; anything else (what --force let through, or what appeared meanwhile)
  // stays there, and a warning names it: ile deletes only what it wrote. Once the target is replaced, a failure to
  // tidy is a warning.
  void commit();

 private:
  void replace_folder();  // commit's case of an existing folder

  std::filesystem::path target_;
  std::filesystem::path staging_;
  bool folder_ = false;
  bool device_ = false;
  std::vector<std::string> old_entries_;  // of an existing target folder, which commit removes
  bool committed_ = false;
};

}  // namespace ile::io
