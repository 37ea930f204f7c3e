#!/usr/bin/env bash
# Builds the libFuzzer targets of tests/fuzz into build/fuzz and runs each one in turn: first over its seed corpus
# (tests/fuzz/corpus/<target>, once), then fuzzing for SECONDS (default 60), with tests/fuzz/<target>.dict if there
# is one, from a scratch copy of the seeds under build/fuzz/runs/<target>/, so that the seeds in the repository are
# never written to. Prints one line per target (executions, new corpus units, crashes) and exits non-zero if any
# target crashed. A crash's input and log are copied to build/fuzz/findings/<target>/.
#
#   scripts/fuzz.sh [SECONDS]
#
# Needs the main build (build/libile_*.a, which the targets link for the code not under test) and clang 14 with
# libFuzzer: apt-get install -y clang libfuzzer-14-dev libclang-rt-14-dev. Everything runs under nice (FUZZ_NICE,
# default 19), the build with one job (FUZZ_BUILD_JOBS), one fuzzer at a time. Environment:
#   ILE_BUILD_DIR    the main build folder (default build/)
#   FUZZ_TARGETS     a space-separated subset of the targets
#   FUZZ_ARGS        extra libFuzzer flags for the fuzzing runs (e.g. -dict=..., -seed=1)
set -euo pipefail

seconds=${1:-60}
if [[ ! $seconds =~ ^[1-9][0-9]*$ ]]; then
  echo "usage: scripts/fuzz.sh [SECONDS]   (seconds of fuzzing per target, default 60)" >&2
  exit 2
fi

cd "$(dirname "${BASH_SOURCE[0]}")/.."
root=$PWD
main_build=${ILE_BUILD_DIR:-$root/build}
main_build=$(cd "$main_build" 2>/dev/null && pwd || echo "$main_build")
fuzz_build=$root/build/fuzz
niceness=${FUZZ_NICE:-19}
jobs=${FUZZ_BUILD_JOBS:-1}
all_targets=(manifest core50 idx config bundle checkpoint image-pack)
read -r -a targets <<< "${FUZZ_TARGETS:-${all_targets[*]}}"
read -r -a extra_args <<< "${FUZZ_ARGS:-}"

if [[ ! -f $main_build/libile_data.a ]]; then
  echo "fuzz.sh: $main_build/libile_data.a is missing: the fuzz targets link the main build's libraries." >&2
  echo "         Build the main project first: cmake -S . -B build -G Ninja && ninja -C build" >&2
  exit 2
fi
if ! command -v clang++ > /dev/null; then
  echo "fuzz.sh: clang++ not found: apt-get install -y clang libfuzzer-14-dev libclang-rt-14-dev" >&2
  exit 2
fi

# Configure once (ninja re-runs cmake itself when tests/fuzz/CMakeLists.txt changes), then build: fast when up
# to date.
build_start=$SECONDS
if [[ ! -f $fuzz_build/build.ninja ]]; then
  launcher=()
  if command -v ccache > /dev/null; then launcher=(-DCMAKE_CXX_COMPILER_LAUNCHER=ccache); fi
  nice -n "$niceness" cmake -S tests/fuzz -B "$fuzz_build" -G Ninja -DCMAKE_CXX_COMPILER=clang++ "${launcher[@]}" \
    -DCMAKE_BUILD_TYPE=RelWithDebInfo -DILE_BUILD_DIR="$main_build" > "$root/build/fuzz-configure.log" 2>&1 || {
    cat "$root/build/fuzz-configure.log" >&2
    echo "fuzz.sh: configuring $fuzz_build failed (log above)" >&2
    exit 2
  }
  mv "$root/build/fuzz-configure.log" "$fuzz_build/configure.log"
fi
build_targets=()
for target in "${targets[@]}"; do build_targets+=("fuzz-$target"); done
# Keys relative to the checkout, so that a fresh clone elsewhere (CI's) reuses what an earlier build compiled.
CCACHE_BASEDIR=$root nice -n "$niceness" ninja -C "$fuzz_build" -j "$jobs" "${build_targets[@]}"
echo "fuzz.sh: build took $((SECONDS - build_start)) s"

# libFuzzer turns ASan and UBSan reports into crashes; UBSan also aborts (the targets are built with
# -fno-sanitize-recover=undefined), with a stack. A single allocation over 1 GiB is a finding too (an input of a
# few KB needs no such buffer): such an allocation fails instead (malloc returns null, operator new throws
# std::bad_alloc, which the targets count as an undocumented exception). libhdf5 allocates by sizes read from the
# file (a damaged chunk record asks for 4 GiB): it handles the failed malloc as a read error, which ILE reports
# naming the file, as the real `ile` does where such an allocation succeeds and the read then fails.
export ASAN_OPTIONS=${ASAN_OPTIONS:-abort_on_error=1:max_allocation_size_mb=1024:allocator_may_return_null=1}
export UBSAN_OPTIONS=${UBSAN_OPTIONS:-print_stacktrace=1:halt_on_error=1}
# Leaks inside libhdf5 on corrupt files are the library's (see the file).
export LSAN_OPTIONS=${LSAN_OPTIONS:-suppressions=$root/tests/fuzz/lsan.supp:print_suppressions=0}
unset ILE_FUZZ_VERBOSE
common_args=(-rss_limit_mb=2048 -timeout=25)

# The number after "stat::NAME:" in a libFuzzer log (-print_final_stats=1), or 0.
final_stat() { sed -n "s/^stat::$1: *\([0-9]*\).*/\1/p" "$2" | tail -n 1 | grep . || echo 0; }

summary=()
crashed=0
run_start=$SECONDS
for target in "${targets[@]}"; do
  binary=$fuzz_build/fuzz-$target
  seeds=$root/tests/fuzz/corpus/$target
  work=$fuzz_build/runs/$target
  rm -rf "$work"
  mkdir -p "$work/corpus" "$work/artifacts" "$work/tmp"
  if [[ -d $seeds ]]; then cp -a "$seeds/." "$work/corpus/"; fi
  seed_count=$(find "$work/corpus" -type f | wc -l)
  echo "fuzz.sh: $target: replaying $seed_count seeds, then fuzzing for $seconds s"

  # The parsers take paths: each target writes its inputs into a folder of its own under TMPDIR.
  replay_rc=0
  TMPDIR=$work/tmp nice -n "$niceness" "$binary" "${common_args[@]}" -runs=0 -print_final_stats=1 \
    -artifact_prefix="$work/artifacts/" "$work/corpus" > "$work/replay.log" 2>&1 || replay_rc=$?
  execs=$(final_stat number_of_executed_units "$work/replay.log")
  fuzz_rc=0
  dict_args=()
  if [[ -f $root/tests/fuzz/$target.dict ]]; then dict_args=(-dict="$root/tests/fuzz/$target.dict"); fi
  if [[ $replay_rc -eq 0 ]]; then
    TMPDIR=$work/tmp nice -n "$niceness" "$binary" "${common_args[@]}" -max_total_time="$seconds" \
      -print_final_stats=1 -artifact_prefix="$work/artifacts/" "${dict_args[@]}" "${extra_args[@]}" "$work/corpus" \
      > "$work/fuzz.log" 2>&1 || fuzz_rc=$?
    execs=$((execs + $(final_stat number_of_executed_units "$work/fuzz.log")))
  else
    echo "fuzz.sh: $target: a seed fails (exit $replay_rc), not fuzzing; see $work/replay.log" >&2
  fi
  new_units=$(final_stat new_units_added "$work/fuzz.log" 2> /dev/null || echo 0)
  # crash-, leak-, timeout- and oom- files; slow-unit- ones are no failure.
  mapfile -t findings < <(find "$work/artifacts" -type f ! -name 'slow-unit-*' | sort)
  if [[ ${#findings[@]} -eq 0 && ($replay_rc -ne 0 || $fuzz_rc -ne 0) ]]; then
    findings=("(none written: exit $replay_rc/$fuzz_rc)")  # e.g. a fuzzer that died without an artifact
  fi
  if [[ ${#findings[@]} -gt 0 ]]; then
    crashed=1
    mkdir -p "$fuzz_build/findings/$target"
    for finding in "${findings[@]}"; do
      if [[ -f $finding ]]; then cp "$finding" "$fuzz_build/findings/$target/"; fi
    done
    for log in replay.log fuzz.log; do
      if [[ -f $work/$log ]]; then cp "$work/$log" "$fuzz_build/findings/$target/$(date +%Y%m%d-%H%M%S)-$log"; fi
    done
    echo "fuzz.sh: $target: CRASH, input and log in build/fuzz/findings/$target/:" >&2
    grep -m 3 -E '^==[0-9]+==ERROR|==ile-fuzz==|runtime error:|^SUMMARY|deadly signal|timeout after|out-of-memory' \
      "$work/replay.log" "$work/fuzz.log" 2> /dev/null | sed 's/^/    /' >&2 || true
  fi
  summary+=("$(printf '%-11s executions %9s   new corpus units %5s   crashes %s' "$target" "$execs" "$new_units" \
    "${#findings[@]}")")
done

echo "fuzz.sh: ${#targets[@]} targets in $((SECONDS - run_start)) s ($seconds s of fuzzing each):"
printf '  %s\n' "${summary[@]}"
if [[ $crashed -ne 0 ]]; then
  echo "fuzz.sh: FAILED: crashes above; reproduce with build/fuzz/fuzz-<target> build/fuzz/findings/<target>/<file>" >&2
  exit 1
fi
echo "fuzz.sh: no crashes"
