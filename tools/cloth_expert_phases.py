#!/usr/bin/env python3
"""Where the scripted ClothFold expert loses its score, from `loom_cloth_bench --trace 1` output.

  build/release/envs/cloth/loom_cloth_bench --policy expert --episodes 100 --seed 101 --trace 1 > t.txt
  python3 tools/cloth_expert_phases.py t.txt [more traces ...]

Per cloth width (dimx, the fold axis): the mean final normalized performance, the initial group
distance (|perf_init|), the final group and fixation distances (equation 1's two terms), the
fixation distance when the carry (phase 3) starts, i.e. how far the lift alone dragged the fixed
half G_b, and how many episodes reached the drop corners (phase 4) before the forced release.
"""
import re
import statistics
import sys

STEP = re.compile(r"group (\S+) fix (\S+) t (\d+) .* phase (\d)")
END = re.compile(r"episode (\d+): (\d+)x(\d+) final normalized performance (\S+)")


def episodes(paths):
    for path in paths:
        steps = []
        with (sys.stdin if path == "-" else open(path)) as f:
            for line in f:
                m = STEP.match(line)
                if m:
                    steps.append((float(m[1]), float(m[2]), int(m[4])))
                    continue
                m = END.match(line)
                if m and steps:
                    phases = [s[2] for s in steps]
                    carry = phases.index(3) if 3 in phases else None
                    release = phases.index(4) if 4 in phases else None
                    yield {
                        "dimx": int(m[2]),
                        "score": float(m[4]),
                        "group0": steps[0][0],
                        "group": steps[-1][0],
                        "fix": steps[-1][1],
                        "fix_lift": steps[carry][1] if carry is not None else None,
                        "early": release is not None and release < 91,
                    }
                    steps = []


def main():
    if len(sys.argv) < 2:
        sys.exit(__doc__)
    rows = list(episodes(sys.argv[1:]))
    if not rows:
        sys.exit("no traced episodes found (run loom_cloth_bench with --policy expert --trace 1)")
    print("dimx   episodes  score  |perf0|  group  fixation  fixation after lift  reached drop corners")
    for lo, hi in ((16, 20), (21, 25), (26, 31), (0, 10**9)):
        b = [r for r in rows if lo <= r["dimx"] <= hi]
        if not b:
            continue
        lifts = [r["fix_lift"] for r in b if r["fix_lift"] is not None]
        label = "all" if hi == 10**9 else f"{lo}-{hi}"
        print(f"{label:6} {len(b):9d}  {statistics.mean(r['score'] for r in b):.3f}  {statistics.mean(r['group0'] for r in b):.3f}"
              f"    {statistics.mean(r['group'] for r in b):.3f}  {statistics.mean(r['fix'] for r in b):.3f}"
              f"     {statistics.mean(lifts) if lifts else float('nan'):.3f}                {sum(r['early'] for r in b)}")


if __name__ == "__main__":
    main()
