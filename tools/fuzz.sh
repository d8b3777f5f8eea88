#!/usr/bin/env bash
# Builds the libFuzzer targets (the fuzz preset: clang, ASan + UBSan; tests/fuzz/README.md), makes
# their seed corpora with loom's own writers (loom_fuzz_seeds), runs each target for a bounded
# time and prints one summary line per target. Exits 1 on any finding (a crash, an escaped
# non-loom exception, a sanitizer report, a leak, a timeout, running out of memory) and names the
# reproducer; 2 on a bad flag.
#   bash tools/fuzz.sh [--time SECONDS] [--jobs N] [--out DIR] [--no-build] [TARGET...]
# --time: per target (default 60); --jobs: targets run at once (default 1); --out: where the grown
# corpora (DIR/<target>/) and findings (DIR/artifacts/<target>/) are kept (default build/fuzz/corpus,
# outside the source tree; reruns continue from it). TARGETs: safetensors checkpoint config
# hdf5_dataset zarr actions_csv (default: all). Reproduce a finding: build/fuzz/tests/fuzz/<target>_fuzz FILE
# (with LSAN_OPTIONS=suppressions=tests/fuzz/lsan.supp for HDF5's own leaks).
set -euo pipefail
cd "$(dirname "$0")/.."

all_targets=(safetensors checkpoint config hdf5_dataset zarr actions_csv)
time_per_target=60
jobs=1
out=build/fuzz/corpus
build=1
targets=()
usage() { sed -n '2,12p' "$0" | sed 's/^# \{0,1\}//' >&2; exit 2; }
while [[ $# -gt 0 ]]; do
  case "$1" in
    --time) [[ $# -ge 2 && "$2" =~ ^[1-9][0-9]*$ ]] || usage; time_per_target=$2; shift 2 ;;
    --jobs) [[ $# -ge 2 && "$2" =~ ^[1-9][0-9]*$ ]] || usage; jobs=$2; shift 2 ;;
    --out) [[ $# -ge 2 ]] || usage; out=$2; shift 2 ;;
    --no-build) build=0; shift ;;
    -h|--help) usage ;;
    -*) echo "fuzz: unknown flag $1" >&2; usage ;;
    *) [[ " ${all_targets[*]} " == *" $1 "* ]] || { echo "fuzz: unknown target $1 (known: ${all_targets[*]})" >&2; exit 2; }
       targets+=("$1"); shift ;;
  esac
done
[[ ${#targets[@]} -gt 0 ]] || targets=("${all_targets[@]}")

start=$(date +%s)
if [[ $build -eq 1 ]]; then
  # clang and its libFuzzer/sanitizer runtimes besides the project's own packages
  bash tools/setup.sh clang libclang-rt-14-dev
  cmake --preset fuzz
  cmake --build --preset fuzz
fi
built=$(date +%s)

bin=build/fuzz/tests/fuzz
# Leaks inside HDF5 itself on damaged files are HDF5's (tests/fuzz/lsan.supp says which). malloc
# returns NULL for an impossible size, as glibc's does without ASan: HDF5 checks it and fails
# cleanly on a damaged header that declares 7e18 bytes, where ASan would abort first. A single
# malloc over 1 GB returns NULL too: the real build caps the address space of the child that reads
# HDF5's variable-length data (envs/dataset/hdf5_util.h), which ASan's reserved terabytes rule
# out, so this is the same cap for the fuzz build. C++ `new` still reports (a huge allocation of
# loom's own is a finding), and libFuzzer's -rss_limit_mb (2 GB) still reports a process that
# grows past it.
export LSAN_OPTIONS="suppressions=$PWD/tests/fuzz/lsan.supp:print_suppressions=0${LSAN_OPTIONS:+:$LSAN_OPTIONS}"
export ASAN_OPTIONS="allocator_may_return_null=1:max_allocation_size_mb=1024${ASAN_OPTIONS:+:$ASAN_OPTIONS}"
seeds=build/fuzz/seeds
"$bin/loom_fuzz_seeds" "$seeds"
mkdir -p "$out"
out=$(cd "$out" && pwd)

# One target: libFuzzer on the grown corpus (new inputs go to the first directory) plus the fresh
# seeds and the committed inputs of past findings (tests/fuzz/regressions/<target>/), its log in
# DIR/logs/<target>.log.
run_target() {
  local t=$1
  local regressions=()
  [[ -d tests/fuzz/regressions/$t ]] && regressions=("tests/fuzz/regressions/$t")
  mkdir -p "$out/$t" "$out/artifacts/$t" "$out/logs"
  # -timeout: one input taking 10 s is a hang; -rss_limit_mb: 2 GB is far beyond any valid small
  # input (and the loaders check declared sizes before allocating)
  "$bin/${t}_fuzz" -max_total_time="$time_per_target" -timeout=10 -rss_limit_mb=2048 -print_final_stats=1 \
    -dict="$seeds/$t.dict" -artifact_prefix="$out/artifacts/$t/" "$out/$t" "$seeds/$t" "${regressions[@]}" \
    >"$out/logs/$t.log" 2>&1 || true
}

running=0
for t in "${targets[@]}"; do
  rm -rf "$out/artifacts/$t"  # findings of an earlier run were reported then; a rerun reports its own
  run_target "$t" &
  running=$((running + 1))
  if [[ $running -ge $jobs ]]; then wait -n || true; running=$((running - 1)); fi
done
wait

findings=0
echo "fuzz: ${time_per_target} s per target, corpora in $out (build $((built - start)) s, total $(( $(date +%s) - start )) s)"
printf '%-13s %12s %8s %8s %8s %s\n' target inputs cov ft corpus findings
for t in "${targets[@]}"; do
  log=$out/logs/$t.log
  runs=$(grep -o 'stat::number_of_executed_units: [0-9]*' "$log" | tail -1 | grep -o '[0-9]*$' || true)
  cov=$(grep -o ' cov: [0-9]*' "$log" | tail -1 | grep -o '[0-9]*$' || true)
  ft=$(grep -o ' ft: [0-9]*' "$log" | tail -1 | grep -o '[0-9]*$' || true)
  corpus=$(find "$out/$t" -type f | wc -l)
  mapfile -t found < <(find "$out/artifacts/$t" -type f \( -name 'crash-*' -o -name 'leak-*' -o -name 'timeout-*' \
                         -o -name 'oom-*' \) 2>/dev/null | sort)
  printf '%-13s %12s %8s %8s %8s %s\n' "$t" "${runs:--}" "${cov:--}" "${ft:--}" "$corpus" "${#found[@]}"
  for f in "${found[@]}"; do
    echo "  finding: $f (reproduce: $bin/${t}_fuzz $f; log $log)"
    findings=$((findings + 1))
  done
  # a run that ended without its final stats and without a reproducer (killed, or libFuzzer itself
  # failed) is a finding too
  if [[ -z "$runs" && ${#found[@]} -eq 0 ]]; then
    echo "  finding: $t ended without final stats (see $log)"
    findings=$((findings + 1))
  fi
done
if [[ $findings -gt 0 ]]; then
  echo "fuzz: $findings finding(s)"
  exit 1
fi
echo "fuzz: no findings"
