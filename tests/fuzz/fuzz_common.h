#pragma once
// Shared by the fuzz targets: ILE's parsers take paths, so each input is written to a file in a scratch folder
// of this process (an ile::TempDir under $TMPDIR), removed at a normal exit. An exception that a parser does not
// document is a finding: report_unexpected() prints its type and message and aborts, which libFuzzer records as a
// crash.
#include "ile/data/temp_dir.h"

#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <exception>
#include <filesystem>
#include <fstream>
#include <stdexcept>
#include <string>
#include <typeinfo>

#include <cxxabi.h>

namespace ile_fuzz {

// The scratch folder of this process (made on first use).
inline const std::filesystem::path& scratch_dir(const std::string& target) {
  static const ile::TempDir dir("ile-fuzz-" + target);
  return dir.path();
}

inline void write_file(const std::filesystem::path& file, const std::uint8_t* data, std::size_t size) {
  std::ofstream out(file, std::ios::binary | std::ios::trunc);
  if (size > 0) out.write(reinterpret_cast<const char*>(data), static_cast<std::streamsize>(size));
  out.close();
  if (!out) {
    std::fprintf(stderr, "ile-fuzz: cannot write %s\n", file.c_str());
    std::abort();
  }
}

// The HDF5 targets' input as a file. Every HDF5 file of ILE is sealed (src/data/hdf5.cpp): a mutated input fails
// the seal, so fuzzing tests the seal's check. ILE_FUZZ_BEHIND_SEAL=1 seals each input before the parser sees it,
// to fuzz libhdf5 and ILE's checks behind the seal by hand. CI does not: it finds libhdf5's own crashes
// (README.md), which a damaged file cannot reach.
template <typename Seal>
void write_hdf5_input(const std::filesystem::path& file, const std::uint8_t* data, std::size_t size, Seal seal) {
  static const bool behind_seal = std::getenv("ILE_FUZZ_BEHIND_SEAL") != nullptr;
  if (!behind_seal) return write_file(file, data, size);
  std::string sealed(reinterpret_cast<const char*>(data), size);
  seal(sealed);
  write_file(file, reinterpret_cast<const std::uint8_t*>(sealed.data()), sealed.size());
}

inline std::string demangled(const char* name) {
  int status = 0;
  char* readable = abi::__cxa_demangle(name, nullptr, nullptr, &status);
  std::string result = status == 0 && readable != nullptr ? readable : name;
  std::free(readable);
  return result;
}

// ILE_FUZZ_VERBOSE=1 prints how each input ended (to check what the seeds reach): run a target on single files.
inline bool verbose() {
  static const bool on = std::getenv("ILE_FUZZ_VERBOSE") != nullptr;
  return on;
}

// An expected, documented exception: printed under ILE_FUZZ_VERBOSE only.
inline void expected(const std::exception& e) {
  if (verbose()) std::fprintf(stderr, "ile-fuzz: rejected: %s\n", e.what());
}

inline void accepted(const char* what) {
  if (verbose()) std::fprintf(stderr, "ile-fuzz: accepted: %s\n", what);
}

// Call from a catch block: the exception in flight is not one the parser documents.
[[noreturn]] inline void report_unexpected(const char* parser) {
  try {
    throw;
  } catch (const std::exception& e) {
    std::fprintf(stderr, "==ile-fuzz== %s threw an undocumented %s: %s\n", parser, demangled(typeid(e).name()).c_str(),
                 e.what());
  } catch (...) {
    const std::type_info* type = abi::__cxa_current_exception_type();
    std::fprintf(stderr, "==ile-fuzz== %s threw an undocumented non-std exception %s\n", parser,
                 type != nullptr ? demangled(type->name()).c_str() : "(unknown)");
  }
  std::fflush(stderr);
  std::abort();
}

}  // namespace ile_fuzz
