#!/usr/bin/env bash
# Builds ILE and its whole unit suite under AddressSanitizer and UndefinedBehaviorSanitizer into
# build/sanitize/ and runs the suite once. Slow: a full build without the Release build's ccache hits, then
# every test 2-3x slower. Needs what scripts/setup.sh installs.
# Leak checking is off: LibTorch and OpenMP keep process-lifetime allocations that LeakSanitizer reports.
set -euo pipefail
cd "$(dirname "$0")/.."

flags="-fsanitize=address,undefined -fno-sanitize-recover=undefined -fno-omit-frame-pointer"
cmake -S . -B build/sanitize -G Ninja -DCMAKE_BUILD_TYPE=RelWithDebInfo \
  -DCMAKE_CXX_FLAGS="$flags" -DCMAKE_EXE_LINKER_FLAGS="-fsanitize=address,undefined"
cmake --build build/sanitize -j "$(nproc)"
export ASAN_OPTIONS=detect_leaks=0:abort_on_error=1 UBSAN_OPTIONS=print_stacktrace=1:halt_on_error=1
# fuzz-parsers is left out: it builds the clang fuzz targets, which carry ASan and UBSan themselves
# (scripts/fuzz.sh), into the shared build/fuzz.
ctest --test-dir build/sanitize --output-on-failure -j2 -E '^fuzz-parsers$'
