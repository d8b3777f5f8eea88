#!/usr/bin/env bash
# A resumable, parallel sample of scripted-expert ClothFold episodes, one bench process per episode.
#
#   tools/cloth_sample.sh OUT_DIR [--episodes N] [--seed S] [--jobs J] [--steps T] [-- BENCH_FLAGS...]
#   tools/cloth_sample.sh out/sg101 --episodes 100 --seed 101 --jobs 2 -- --resolution softgym
#
# Why. At the reference resolution one expert episode takes 3-14 CPU-minutes (100: ~10 CPU-hours),
# longer than a session. Each episode E runs as `loom_cloth_bench --policy expert --episodes 1
# --first E --steps 100 --seed S --trace 1 BENCH_FLAGS` (--first replays episode E of a longer run
# exactly; --steps shortens episodes, for tests) and becomes OUT_DIR/ep_E.txt only when it has
# finished (a killed run leaves no ep_E.txt for an unfinished episode), so a rerun with the same
# arguments does only the missing episodes. Episodes already in any OUT_DIR/*.txt (e.g. the log of
# an earlier multi-episode run) count as done. The flags are recorded in OUT_DIR/flags on the first
# run; a rerun with other flags is refused, so one sample is one configuration. At the end:
# tools/cloth_expert_phases.py over OUT_DIR/*.txt (per-width table of the traced episodes, mean and
# standard error over all finished ones).
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)

usage() { sed -n '2,5p' "$0" | sed 's/^# \{0,1\}//' >&2; exit 2; }
[[ $# -ge 1 && "$1" != -* ]] || usage
out=$1; shift
episodes=100 seed=101 jobs=2 steps=100
while [[ $# -gt 0 ]]; do
  case $1 in
    --episodes|--seed|--jobs|--steps)
      [[ $# -ge 2 && "$2" =~ ^[0-9]+$ ]] || { echo "cloth_sample.sh: $1 needs a non-negative integer (got '${2:-}')" >&2; exit 2; }
      declare "${1#--}=$2"; shift 2 ;;
    --) shift; break ;;
    *) echo "cloth_sample.sh: unknown argument '$1' (bench flags go after --)" >&2; usage ;;
  esac
done
[[ $episodes -ge 1 && $jobs -ge 1 && $steps -ge 1 ]] || { echo "cloth_sample.sh: --episodes, --jobs and --steps must be at least 1" >&2; exit 2; }
for f in "$@"; do
  case $f in --policy|--episodes|--first|--seed|--trace|--steps)
    echo "cloth_sample.sh: $f is set by the script (pass --episodes/--seed/--steps to it, not to the bench)" >&2; exit 2 ;;
  esac
done

bench=${LOOM_CLOTH_BENCH:-$root/build/release/tools/bench/loom_cloth_bench}  # the tests pass the debug build's
if [[ -z ${LOOM_CLOTH_BENCH:-} && ! -x $bench ]]; then
  (cd "$root" && cmake --preset release >/dev/null && cmake --build --preset release -j2 --target loom_cloth_bench >/dev/null)
fi
[[ -x $bench ]] || { echo "cloth_sample.sh: no bench program at $bench" >&2; exit 2; }

mkdir -p "$out"
flags="seed $seed steps $steps flags $*"
if [[ -f $out/flags ]]; then
  [[ "$(cat "$out/flags")" == "$flags" ]] || {
    echo "cloth_sample.sh: $out/flags says '$(cat "$out/flags")', this run asks for '$flags': use another OUT_DIR" >&2; exit 2; }
else
  echo "$flags" > "$out/flags"
fi

done_list=$(cat "$out"/*.txt 2>/dev/null | sed -n 's/^episode \([0-9]*\): .*/\1/p' | sort -un || true)
todo=()
for ((e = 0; e < episodes; ++e)); do
  grep -qx "$e" <<<"$done_list" || todo+=("$e")
done
echo "cloth_sample.sh: $((episodes - ${#todo[@]})) of $episodes episodes done in $out, running ${#todo[@]} on $jobs processes" >&2

run_one() {  # episode out bench seed steps flags...
  local e=$1 out=$2 bench=$3 seed=$4 steps=$5; shift 5
  "$bench" --policy expert --episodes 1 --first "$e" --steps "$steps" --seed "$seed" --trace 1 "$@" \
    > "$out/.ep_$e.part" 2> "$out/.ep_$e.err" && mv "$out/.ep_$e.part" "$out/ep_$e.txt" && rm -f "$out/.ep_$e.err" \
    || { echo "cloth_sample.sh: episode $e failed, see $out/.ep_$e.err" >&2; return 1; }
}
export -f run_one
if [[ ${#todo[@]} -gt 0 ]]; then
  printf '%s\n' "${todo[@]}" | xargs -P "$jobs" -I{} bash -c 'run_one "$@"' _ {} "$out" "$bench" "$seed" "$steps" "$@"
fi
python3 "$root/tools/cloth_expert_phases.py" "$out"/*.txt
