#!/usr/bin/env bash
# The ClothFold contact benchmark (issue 24): expert and random episodes at the `cpu` resolution,
# after every env step the mesh's self-intersections and the lowest particle, and the speed.
#
#   tools/cloth_contact_bench.sh OUT_DIR [--episodes N] [--chunk K] [--jobs J] [-- BENCH_FLAGS...]
#   tools/cloth_contact_bench.sh out/contact --episodes 500 --jobs 2        # 500 expert + 500 random
#   tools/cloth_contact_bench.sh out/contact_off -- --set env.projection.enabled=false
#
# N expert episodes (seed 101) and N random-action episodes (seed 8), run as chunks of K episodes
# (`loom_cloth_bench --policy P --seed S --first F --episodes K BENCH_FLAGS`; --first replays the
# episodes of one long run exactly). A chunk becomes OUT_DIR/<policy>_<first>.txt only when it has
# finished, so a killed run resumes with the missing chunks. The flags are recorded in
# OUT_DIR/flags; a rerun with other flags is refused. At the end, the totals per policy from every
# chunk's `summary:` line: episodes, steps, env steps per CPU-second, failed episodes, steps and
# episodes with a self-intersection (and those through another layer, >= 3 cells apart), steps
# with a particle below -1 mm, the lowest particle, the mean final normalized performance.
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
usage() { sed -n '5,7p' "$0" | sed 's/^# \{0,1\}//' >&2; exit 2; }
[[ $# -ge 1 && "$1" != -* ]] || usage
out=$1; shift
episodes=500 chunk=25 jobs=2
while [[ $# -gt 0 ]]; do
  case $1 in
    --episodes|--chunk|--jobs)
      [[ $# -ge 2 && "$2" =~ ^[0-9]+$ && "$2" -ge 1 ]] || { echo "cloth_contact_bench.sh: $1 needs a positive integer (got '${2:-}')" >&2; exit 2; }
      declare "${1#--}=$2"; shift 2 ;;
    --) shift; break ;;
    *) echo "cloth_contact_bench.sh: unknown argument '$1' (bench flags go after --)" >&2; usage ;;
  esac
done
bench=${LOOM_CLOTH_BENCH:-$root/build/release/tools/bench/loom_cloth_bench}
[[ -x $bench ]] || { echo "cloth_contact_bench.sh: no bench program at $bench (cmake --build --preset release)" >&2; exit 2; }
mkdir -p "$out"
flags="$*"
if [[ -f $out/flags ]]; then
  [[ "$(cat "$out/flags")" == "$flags" ]] || { echo "cloth_contact_bench.sh: $out was run with flags '$(cat "$out/flags")', not '$flags'" >&2; exit 2; }
else
  printf '%s' "$flags" > "$out/flags"
fi
jobs_list=()  # the two policies' chunks interleaved, so a partial run covers both
for ((first = 0; first < episodes; first += chunk)); do
  for policy in expert random; do
    seed=$([[ $policy == expert ]] && echo 101 || echo 8)
    n=$(( first + chunk <= episodes ? chunk : episodes - first ))
    f="$out/${policy}_$(printf '%05d' "$first").txt"
    [[ -f $f ]] && continue
    jobs_list+=("$policy $seed $first $n $f")
  done
done
run_chunk() {
  local policy=$1 seed=$2 first=$3 n=$4 f=$5
  local tmp="$f.partial"
  # shellcheck disable=SC2086
  if "$bench" --policy "$policy" --seed "$seed" --first "$first" --episodes "$n" --steps 100 $flags > "$tmp" 2>&1; then
    mv "$tmp" "$f"
  else
    echo "cloth_contact_bench.sh: chunk $policy $first failed (see $tmp)" >&2; return 1
  fi
}
export -f run_chunk; export bench flags
if [[ ${#jobs_list[@]} -gt 0 ]]; then
  printf '%s\n' "${jobs_list[@]}" | xargs -P "$jobs" -L 1 bash -c 'run_chunk $0 $1 $2 $3 $4'
fi
for policy in expert random; do
  cat "$out"/${policy}_*.txt 2>/dev/null | grep '^summary:' | awk -v p="$policy" '
    { for (i = 2; i < NF; i += 2) v[$i] = $(i + 1)
      e += v["episodes"]; s += v["steps"]; c += v["cpu_s"]; fl += v["failed"]; cs += v["crossing_steps"]; ce += v["crossing_episodes"]
      ls += v["layer_steps"]; le += v["layer_episodes"]; b += v["below_steps"]; ps += v["perf_sum"]
      if (NR == 1 || v["lowest"] + 0 < low) low = v["lowest"] + 0 }
    END { if (e == 0) { printf "%s: no finished chunks\n", p; exit }
          printf "%s: %d episodes, %d steps, %.1f env steps/CPU-s, %d failed steps; self-intersecting steps %d in %d episodes, through another layer %d steps in %d episodes; steps with a particle below -1 mm %d, lowest particle %.5f m; mean final normalized performance %.4f\n",
                 p, e, s, s / c, fl, cs, ce, ls, le, b, low, ps / e }'
done
