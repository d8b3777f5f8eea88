#!/usr/bin/env python3
"""Where the scripted ClothFold expert loses its score, from `loom_cloth_bench --trace 1` output.

  build/release/tools/bench/loom_cloth_bench --policy expert --episodes 100 --seed 101 --trace 1 > t.txt
  python3 tools/cloth_expert_phases.py t.txt [more traces ...] [--friction MU]

Per cloth width (dimx, the fold axis): the mean final normalized performance, the initial group
distance (|perf_init|), the final group and fixation distances (equation 1's two terms), the
fixation distance when the carry (phase 3) starts, i.e. how far the lift alone dragged the fixed
half G_b, what an inextensible cloth must slide by for that lift (`catenary`, below), and how
many episodes reached the drop corners (phase 4) before the forced release.

The catenary model. An inextensible cloth of length L (along the fold axis) lies on the ground;
its edge is lifted straight up by h and held. With no bending stiffness the lifted part hangs as a
catenary touching down tangentially at distance d from the edge, and the part still on the ground
(length L_g) slides toward the edge as one piece, against Coulomb friction MU (loom's ground
friction, FleX's dynamicFriction: 0.75). So the horizontal tension where the cloth touches down is
MU times the weight of the part on the ground, and the catenary's parameter is a = MU L_g. With
h = a (cosh(d/a) - 1), the hanging length s = a sinh(d/a) and L_g = L - s, the part on the ground,
G_b included, has slid by s - d: the length the arc holds beyond its span. Quasi-static, one
number per episode from L (from |perf_init| and dimx) and h (the held corners' height when the
carry starts). A cloth that stretches (as FleX's position-based cloth does under load) slides less.

The last line is the mean and standard error of the final normalized performance over every
finished episode in the files, traced or not, each episode counted once (tools/cloth_sample.sh).
"""
import math
import re
import statistics
import sys

STEP = re.compile(r"group (\S+) fix (\S+) t (\d+) .* pk (\S+),(\S+),(\S+) (\S+),(\S+),(\S+) held .* phase (\d)")
END = re.compile(r"episode (\d+): (\d+)x(\d+) final normalized performance (\S+)")
PICK_HEIGHT = 0.05        # m: the pickers pick at the workspace's lowest centre height (y >= 0.05)
CORNER_HEIGHT = 0.00456   # m: a particle at rest on the ground (0.005 m minus the contact penetration)


def catenary_slide(length, lift, mu):
    """How far the part of an inextensible cloth still on the ground slides when its edge is lifted by `lift`."""
    if lift <= 0.0:
        return 0.0

    def hanging(a):  # the catenary's span and arc length for parameter a
        d = a * math.acosh(1.0 + lift / a)
        return d, a * math.sinh(d / a)

    lo, hi = 1e-6, mu * length  # a - mu (length - s) rises with a: bisect for its root
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        d, s = hanging(mid)
        if mid - mu * (length - s) > 0.0:
            hi = mid
        else:
            lo = mid
    d, s = hanging(0.5 * (lo + hi))
    return s - d if s < length else float("nan")  # nan: the whole cloth hangs


def cloth_length(group0, dimx):
    """The cloth's length along the fold axis from its flat initial group distance (pairs j, dimx-1-j)."""
    mean_pair_columns = dimx / 2 if dimx % 2 == 0 else (dimx + 1) / 2  # mean of dimx-1-2j over the pairs
    return group0 * (dimx - 1) / mean_pair_columns


def episodes(paths, mu):
    """Every finished episode in the files, in order: its index, score and file, plus (when the
    episode was traced) the per-phase quantities of the width table."""
    for path in paths:
        steps = []
        with (sys.stdin if path == "-" else open(path)) as f:
            for line in f:
                m = STEP.match(line)
                if m:
                    steps.append((float(m[1]), float(m[2]), int(m[10]), 0.5 * (float(m[5]) + float(m[8]))))
                    continue
                m = END.match(line)
                if not m:
                    continue
                row = {"episode": int(m[1]), "score": float(m[4]), "path": path, "traced": bool(steps)}
                if steps:
                    phases = [s[2] for s in steps]
                    carry = phases.index(3) if 3 in phases else None
                    release = phases.index(4) if 4 in phases else None
                    dimx = int(m[2])
                    lift = steps[carry][3] - PICK_HEIGHT + CORNER_HEIGHT if carry is not None else None
                    row.update({
                        "dimx": dimx,
                        "group0": steps[0][0],
                        "group": steps[-1][0],
                        "fix": steps[-1][1],
                        "fix_lift": steps[carry][1] if carry is not None else None,
                        "catenary": catenary_slide(cloth_length(steps[0][0], dimx), lift, mu) if lift else None,
                        "early": release is not None and release < 91,
                    })
                yield row
                steps = []


def final_scores(rows):
    """{episode: (score, path)}, each episode once.

    The same episode in two files (a rerun) must have the same score: a different one means the
    files come from different configurations, which one sample must not mix."""
    scores = {}
    for r in rows:
        e, score, path = r["episode"], r["score"], r["path"]
        if e in scores and scores[e][0] != score:
            sys.exit(f"episode {e}: final normalized performance {scores[e][0]} in {scores[e][1]} "
                     f"but {score} in {path}: these files are not one configuration's sample")
        scores.setdefault(e, (score, path))
    return scores


def ranges(ids):
    """[0, 1, 2, 5, 7, 8] -> '0-2, 5, 7-8'."""
    runs, start = [], ids[0]
    for prev, cur in zip(ids, ids[1:] + [None]):
        if cur is None or cur != prev + 1:
            runs.append(f"{start}" if start == prev else f"{start}-{prev}")
            start = cur
    return ", ".join(runs)


def mean_of(rows, key):
    xs = [r[key] for r in rows if r[key] is not None and not math.isnan(r[key])]
    return statistics.mean(xs) if xs else float("nan")


def main():
    args = sys.argv[1:]
    mu = 0.75
    if "--friction" in args:
        i = args.index("--friction")
        if i + 1 >= len(args):
            sys.exit("--friction needs a value (the ground's Coulomb coefficient, e.g. 0.75)")
        mu = float(args[i + 1])
        del args[i:i + 2]
    if not args:
        sys.exit(__doc__)
    finished = list(episodes(args, mu))
    if not finished:
        sys.exit("no finished episodes found (run loom_cloth_bench with --policy expert [--trace 1])")
    scores = final_scores(finished)
    traced = [r for r in finished if r["traced"]]
    if traced:
        print_width_table(traced)
    xs = [v[0] for v in scores.values()]
    se = statistics.stdev(xs) / math.sqrt(len(xs)) if len(xs) > 1 else float("nan")
    print(f"all finished episodes (traced or not, each once): {len(xs)}, mean final normalized performance "
          f"{statistics.mean(xs):.4f} (se {se:.4f}); episodes {ranges(sorted(scores))}")


def print_width_table(rows):
    """Per cloth width: the traced episodes' score, distances, drag after the lift and the catenary model."""
    bins = sorted({r["dimx"] for r in rows})
    # the cpu preset's widths (16..31) in three bins; the softgym preset's (60..119) in three as well
    edges = ((16, 20), (21, 25), (26, 31)) if bins[-1] <= 31 else ((60, 79), (80, 99), (100, 119))
    print("dimx     episodes  score  |perf0|  group  fixation  fixation after lift  catenary  reached drop corners")
    for lo, hi in edges + ((0, 10**9),):
        b = [r for r in rows if lo <= r["dimx"] <= hi]
        if not b:
            continue
        label = "all" if hi == 10**9 else f"{lo}-{hi}"
        print(f"{label:8} {len(b):9d}  {mean_of(b, 'score'):.3f}  {mean_of(b, 'group0'):.3f}"
              f"    {mean_of(b, 'group'):.3f}  {mean_of(b, 'fix'):.3f}"
              f"     {mean_of(b, 'fix_lift'):.3f}                {mean_of(b, 'catenary'):.3f}     {sum(r['early'] for r in b)}")


if __name__ == "__main__":
    main()
