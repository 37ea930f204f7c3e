#include "ile/io/output.h"

#include "folder_lock.h"

#include <fcntl.h>
#include <signal.h>
#include <stdio.h>
#include <unistd.h>

#include <spdlog/spdlog.h>

#include <algorithm>
#include <cerrno>
#include <fstream>
#include <regex>
#include <stdexcept>
#include <system_error>

namespace ile::io {

namespace fs = std::filesystem;

namespace {

[[noreturn]] void refuse(const fs::path& target, const std::string& why) {
  throw std::runtime_error(target.string() + ": " + why);
}

bool is_empty_folder(const fs::path& path) { return fs::is_directory(path) && fs::is_empty(path); }

// Where commit keeps what a replaced folder held that ile did not write, for messages.
const std::string kAsideHint = "a folder beside it named <name>.old.<process id>";

// Siblings of `name` that an ile no longer running left: a temporary one (killed while writing) or a folder it
// replaced (killed while emptying it, or kept for what ile did not write): named, not removed. A sibling of this
// process's id is another's too, since this one has made none yet.
void warn_of_earlier_siblings(const fs::path& parent, const std::string& name) {
  static const std::regex kStaging(R"(\.ile-tmp-([0-9]{1,9})(\.[0-9]+)?-(.*))"), kAside(R"((.*)\.old\.([0-9]{1,9}))");
  std::error_code error;
  for (const fs::directory_entry& entry : fs::directory_iterator(parent, error)) {
    std::smatch m;
    const std::string sibling = entry.path().filename().string();
    std::string pid;
    if (std::regex_match(sibling, m, kStaging) && m[3] == name) pid = m[1];
    else if (std::regex_match(sibling, m, kAside) && m[1] == name) pid = m[2];
    if (pid.empty()) continue;
    const int id = std::stoi(pid);
    if (id == ::getpid() || (::kill(id, 0) != 0 && errno == ESRCH))
      spdlog::warn("{}: left by an earlier ile (process {}) beside {}; remove it once nothing in it is needed",
                   entry.path().string(), pid, name);
  }
}

// `base`, or base.1, base.2, ... : the first name nothing has.
fs::path unused_name(const std::string& base, const std::string& suffix = "") {
  fs::path name = base + suffix;
  for (int n = 1; fs::exists(fs::symlink_status(name)); ++n) name = base + "." + std::to_string(n) + suffix;
  return name;
}

}  // namespace

StagedOutput::StagedOutput(fs::path target, OutputKind kind, bool force)
    : target_(std::move(target)), folder_(kind.folder) {
  if (target_.empty()) throw std::runtime_error("--out: no path given");
  if (!target_.has_filename()) target_ = target_.parent_path();  // "bundle/" names the folder "bundle"
  const fs::file_status status = fs::symlink_status(target_);
  if (fs::exists(status)) {
    const bool is_folder = fs::is_directory(status);
    const bool is_file = fs::is_regular_file(status);
    if (!is_folder && !is_file) {
      if (!force)
        refuse(target_, "exists and is not a regular file or folder (a device, FIFO or link); give --force to "
                        "write into it anyway");
      if (folder_) refuse(target_, "is not a folder, and " + kind.what + " is one");
      // Written beside it would mean renaming over a device: the output is copied into it instead.
      device_ = true;
      staging_ = fs::temp_directory_path() / ("ile-out-" + std::to_string(::getpid()) + "-" +
                                              target_.filename().string());
      return;
    }
    if (is_folder != folder_)
      refuse(target_, std::string("exists and is a ") + (is_folder ? "folder" : "file") + ", but " + kind.what +
                          " is a " + (folder_ ? "folder" : "file") + "; remove it or choose another --out");
    const bool ours = (folder_ && is_empty_folder(target_)) || (kind.recognises && kind.recognises(target_));
    if (!ours && !force)
      refuse(target_, "exists and is not " + kind.what + " written by ile; refusing to replace it (give --force " +
                          (folder_ ? "to put " + kind.what + " there, its present contents moved to " + kAsideHint
                                   : std::string("to replace it")) +
                          ", or choose another --out)");
    if (folder_ && ours && !is_empty_folder(target_)) {
      old_entries_ = kind.entries(target_);
      std::vector<std::string> foreign;
      for (const fs::directory_entry& entry : fs::directory_iterator(target_))
        if (std::find(old_entries_.begin(), old_entries_.end(), entry.path().filename().string()) == old_entries_.end())
          foreign.push_back(entry.path().filename().string());
      if (!foreign.empty() && !force)
        refuse(target_, "is " + kind.what + ", but it also holds " + std::to_string(foreign.size()) +
                            " entr" + (foreign.size() == 1 ? "y" : "ies") + " that ile did not write there (" +
                            foreign.front() + (foreign.size() > 1 ? ", ..." : "") +
                            "); move them away, give --force to keep them in " + kAsideHint +
                            ", or choose another --out");
    }
  }
  const fs::path parent = target_.has_parent_path() ? target_.parent_path() : fs::path(".");
  if (!fs::is_directory(parent)) refuse(target_, "its folder " + parent.string() + " does not exist");
  if (::access(parent.c_str(), W_OK | X_OK) != 0) refuse(target_, "its folder " + parent.string() + " is not writable");
  warn_of_earlier_siblings(parent, target_.filename().string());
  // Hidden, and keeping the target's extension, which some writers read (OpenCV's .yml.gz); never one that exists.
  staging_ = unused_name((parent / (".ile-tmp-" + std::to_string(::getpid()))).string(),
                         "-" + target_.filename().string());
  if (folder_) fs::create_directory(staging_);
}

StagedOutput::~StagedOutput() {
  std::error_code ignored;
  if (!committed_ || device_) fs::remove_all(staging_, ignored);
}

void StagedOutput::commit() {
  if (committed_) return;
  if (!fs::exists(staging_)) throw std::runtime_error(target_.string() + ": the command wrote nothing");
  if (device_) {
    std::ifstream in(staging_, std::ios::binary);
    std::ofstream out(target_, std::ios::binary);
    out << in.rdbuf();
    if (!out.flush()) refuse(target_, "cannot be written");
  } else if (folder_ && fs::exists(target_)) {
    replace_folder();
    return;
  } else {
    fs::rename(staging_, target_);  // atomic over an existing file
  }
  committed_ = true;
}

void StagedOutput::replace_folder() {
  // A save into the old folder (write_bundle_update) finishes first, or starts after and sees it replaced.
  const FolderLock lock(target_);
  const fs::path aside = unused_name(target_.string() + ".old." + std::to_string(::getpid()));
  // One step where the file system can exchange two names: the target is the old folder or the new one at every
  // moment. Else two renames, the old one put back if the second fails.
  if (::renameat2(AT_FDCWD, staging_.c_str(), AT_FDCWD, target_.c_str(), RENAME_EXCHANGE) == 0) {
    committed_ = true;  // staging_ holds the old folder now: the destructor must not remove it
    std::error_code not_moved;
    fs::rename(staging_, aside, not_moved);
    if (not_moved) {
      spdlog::warn("{}: the folder it replaced stays in {} ({})", target_.string(), staging_.string(),
                   not_moved.message());
      return;
    }
  } else {
    if (errno != EINVAL && errno != ENOSYS && errno != ENOTSUP)
      throw std::system_error(errno, std::generic_category(), target_.string() + ": cannot be replaced");
    fs::rename(target_, aside);
    std::error_code failed;
    fs::rename(staging_, target_, failed);
    if (failed) {
      fs::rename(aside, target_);
      throw std::system_error(failed, target_.string() + ": cannot be replaced");
    }
    committed_ = true;
  }
  // The target is replaced: what follows only tidies, and warns when it cannot.
  try {
    for (const std::string& name : old_entries_) fs::remove_all(aside / name);
    if (fs::is_empty(aside)) {
      fs::remove(aside);
      return;
    }
    std::vector<std::string> kept;
    for (const fs::directory_entry& entry : fs::directory_iterator(aside)) kept.push_back(entry.path().filename().string());
    spdlog::warn("{}: kept {} entr{} that ile did not write there, or that appeared while it was being replaced "
                 "({}{}), in {}",
                 target_.string(), kept.size(), kept.size() == 1 ? "y" : "ies", kept.front(),
                 kept.size() > 1 ? ", ..." : "", aside.string());
  } catch (const std::exception& e) {
    spdlog::warn("{}: replaced, but the folder it replaced, {}, could not be emptied: {}", target_.string(),
                 aside.string(), e.what());
  }
}

}  // namespace ile::io
