#include "ile/io/output.h"

#include <unistd.h>

#include <fstream>
#include <stdexcept>
#include <system_error>

namespace ile::io {

namespace fs = std::filesystem;

namespace {

[[noreturn]] void refuse(const fs::path& target, const std::string& why) {
  throw std::runtime_error(target.string() + ": " + why);
}

bool is_empty_folder(const fs::path& path) { return fs::is_directory(path) && fs::is_empty(path); }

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
      refuse(target_, "exists and is not " + kind.what + " written by ile; refusing to replace it (give --force "
                      "to replace it, or choose another --out)");
  }
  const fs::path parent = target_.has_parent_path() ? target_.parent_path() : fs::path(".");
  if (!fs::is_directory(parent)) refuse(target_, "its folder " + parent.string() + " does not exist");
  if (::access(parent.c_str(), W_OK | X_OK) != 0) refuse(target_, "its folder " + parent.string() + " is not writable");
  // Hidden, and keeping the target's extension, which some writers read (OpenCV's .yml.gz).
  staging_ = parent / (".ile-tmp-" + std::to_string(::getpid()) + "-" + target_.filename().string());
  fs::remove_all(staging_);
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
    const fs::path previous = target_.string() + ".old." + std::to_string(::getpid());
    fs::remove_all(previous);
    fs::rename(target_, previous);
    fs::rename(staging_, target_);
    fs::remove_all(previous);
  } else {
    fs::rename(staging_, target_);  // atomic over an existing file
  }
  committed_ = true;
}

}  // namespace ile::io
