#!/usr/bin/env bash
# tools/cloth_sample.sh: one file per finished episode, a rerun does only the missing episodes and
# reproduces them exactly, and mixed configurations are refused (ctest: cloth_sample_script).
#   tests/tools/cloth_sample_test.sh BENCH_PROGRAM
set -euo pipefail
sample=$(cd "$(dirname "$0")/../.." && pwd)/tools/cloth_sample.sh
export LOOM_CLOTH_BENCH=$1
dir=$(mktemp -d)
trap 'rm -rf "$dir"' EXIT
fail() { echo "FAIL: $*" >&2; exit 1; }
# an episode file without its timings: the per-step trace, the final score, the mean line
outcome() { sed -n -e '/^group /p' -e 's/^\(episode .* final normalized performance [^ ]*\).*/\1/p' -e '/^mean final/p' "$1"; }

"$sample" "$dir/s" --episodes 2 --jobs 2 --steps 12 > "$dir/first.txt" 2> "$dir/first.err" || fail "first run: $(cat "$dir/first.err")"
[[ -f $dir/s/ep_0.txt && -f $dir/s/ep_1.txt ]] || fail "no ep_0.txt / ep_1.txt after the first run"
grep -q "^all finished episodes (traced or not, each once): 2, mean" "$dir/first.txt" || fail "no summary of 2 episodes"
[[ -z $(ls -A "$dir/s" | grep '^\.' || true) ]] || fail "partial files left behind: $(ls -A "$dir/s")"

# resume: a deleted episode is redone, bit for bit; the finished one is not rerun
cp "$dir/s/ep_1.txt" "$dir/ep_1.before"
rm "$dir/s/ep_1.txt"
touch -d '2000-01-01' "$dir/s/ep_0.txt"
"$sample" "$dir/s" --episodes 2 --jobs 1 --steps 12 > "$dir/second.txt" 2> "$dir/second.err" || fail "rerun: $(cat "$dir/second.err")"
grep -q "1 of 2 episodes done" "$dir/second.err" || fail "the rerun did not count episode 0 as done: $(cat "$dir/second.err")"
[[ $(stat -c %Y "$dir/s/ep_0.txt") -lt 1000000000 ]] || fail "episode 0 was rerun"
[[ $(outcome "$dir/s/ep_1.txt" | wc -l) -ge 12 ]] || fail "episode 1's file has no 12-step trace"
cmp -s <(outcome "$dir/s/ep_1.txt") <(outcome "$dir/ep_1.before") || fail "the redone episode 1 differs from the first run's"
cmp -s <(tail -1 "$dir/first.txt") <(tail -1 "$dir/second.txt") || fail "the summaries differ"

# another configuration in the same directory is refused, naming both
if "$sample" "$dir/s" --episodes 2 --steps 12 -- --lift-speed 1 2> "$dir/third.err"; then fail "other flags were accepted"; fi
grep -q "flags says 'seed 101 steps 12 flags '.*--lift-speed 1" "$dir/third.err" || fail "unclear error: $(cat "$dir/third.err")"
# a file with the same episode but another score is refused by the summary
sed 's/final normalized performance [0-9.-]*/final normalized performance 0.1234/' "$dir/s/ep_1.txt" > "$dir/s/other.txt"
if python3 "$(dirname "$sample")/cloth_expert_phases.py" "$dir/s"/*.txt > /dev/null 2> "$dir/fourth.err"; then
  fail "conflicting scores for one episode were accepted"
fi
grep -q "episode 1: final normalized performance .* but 0.1234 in .*other.txt" "$dir/fourth.err" || fail "unclear error: $(cat "$dir/fourth.err")"
# bad arguments
if "$sample" "$dir/t" --episodes x 2> "$dir/fifth.err"; then fail "--episodes x was accepted"; fi
grep -q -- "--episodes needs a non-negative integer (got 'x')" "$dir/fifth.err" || fail "unclear error: $(cat "$dir/fifth.err")"
if "$sample" "$dir/t" -- --first 3 2> "$dir/sixth.err"; then fail "--first among the bench flags was accepted"; fi
grep -q -- "--first is set by the script" "$dir/sixth.err" || fail "unclear error: $(cat "$dir/sixth.err")"
echo "cloth_sample.sh: ok"
