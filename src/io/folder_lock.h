#pragma once
// An exclusive flock of a folder's directory, shared by the writers that replace a folder or update it in place
// (StagedOutput::commit, write_bundle_update), so that they take turns.
#include <spdlog/spdlog.h>

#include <cerrno>
#include <filesystem>
#include <string>
#include <system_error>

#include <fcntl.h>
#include <sys/file.h>
#include <sys/stat.h>
#include <unistd.h>

namespace ile::io {

class FolderLock {
 public:
  // Waits for another holder. Where the file system cannot lock a directory (NFS emulates flock with POSIX locks,
  // which a read-only descriptor cannot take) it warns and holds nothing: the callers' own checks remain.
  explicit FolderLock(const std::filesystem::path& folder)
      : folder_(folder), fd_(::open(folder.c_str(), O_RDONLY | O_DIRECTORY | O_CLOEXEC)) {
    if (fd_ < 0) throw std::system_error(errno, std::generic_category(), folder.string() + ": cannot be opened to lock it");
    if (::flock(fd_, LOCK_EX) == 0) return;
    const int error = errno;
    if (error == EBADF || error == ENOLCK || error == EOPNOTSUPP) {
      spdlog::warn("{}: its file system cannot lock it ({}); a writer in another process is not waited for",
                   folder.string(), std::generic_category().message(error));
      return;
    }
    ::close(fd_);
    throw std::system_error(error, std::generic_category(), folder.string() + ": cannot be locked");
  }
  ~FolderLock() { ::close(fd_); }  // releases the lock
  FolderLock(const FolderLock&) = delete;
  FolderLock& operator=(const FolderLock&) = delete;

  // Whether the folder locked is still the one at its path (a folder exchanged into its place is another).
  bool still_in_place() const {
    struct stat locked {}, now {};
    return ::fstat(fd_, &locked) == 0 && ::stat(folder_.c_str(), &now) == 0 && locked.st_dev == now.st_dev &&
           locked.st_ino == now.st_ino;
  }

 private:
  std::filesystem::path folder_;
  int fd_;
};

}  // namespace ile::io
