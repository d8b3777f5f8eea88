#!/usr/bin/env python3
"""Summarize tools/peer_compare.sh: per workload the best round of each side (median ms of a
round; loom's sampling at its better thread count) and their ratio, and the ratio within each
round (both sides minutes apart: the fairer figure on a host that drifts). usage: peer_table.py OUT_DIR"""
import collections, glob, json, os, re, sys

out = sys.argv[1] if len(sys.argv) > 1 else 'out/peer'
peer, loom = collections.defaultdict(list), collections.defaultdict(list)
by_round = collections.defaultdict(dict)  # (workload, side) -> {round: best ms of that round}
def note(key, side, f, ms):
    r = int(re.search(r'_r(\d+)_', os.path.basename(f)).group(1))
    d = by_round[(key, side)]
    d[r] = min(d.get(r, ms), ms)
for f in glob.glob(os.path.join(out, 'peer_r*.json')):
    d = json.load(open(f))
    for kind in ('train', 'infer'):
        for e in d.get(kind, []):
            peer[(kind, e['config'], e['batch'])].append(e['median_ms'])
            note((kind, e['config'], e['batch']), 'peer', f, e['median_ms'])
peer_name = {'unet-small': 'state-small', 'unet-paper': 'state-paper', 'image-small': 'image-small'}
for f in glob.glob(os.path.join(out, 'loom_r*.md')):
    text = open(f).read()
    m = re.search(r'loom_r\d+_(.+?)_(b\d+|sample)_t\d\.md$', f)
    model = m.group(1)
    if m.group(2) != 'sample':
        row = re.search(r'^\| %s \| \d+ \| (\d+) \| \d \| ([\d.]+) \|' % re.escape(model), text, re.M)
        if row:
            loom[('train', peer_name[model], int(row.group(1)))].append(float(row.group(2)))
            note(('train', peer_name[model], int(row.group(1))), 'loom', f, float(row.group(2)))
    s = re.search(r'^\| DDPM \| 100 \| 1 \| ([\d.]+) \|', text, re.M)
    if s:
        loom[('infer', peer_name[model], 1)].append(float(s.group(1)))
        note(('infer', peer_name[model], 1), 'loom', f, float(s.group(1)))
machine = os.path.join(out, 'machine.txt')
if os.path.exists(machine):
    print(open(machine).read().strip() + '\n')
print('| workload | PyTorch ms (best round) | loom ms (best round) | ratio | ratio in each round | rounds: PyTorch / loom |')
print('|---|---:|---:|---:|---|---|')
for k in sorted(set(peer) | set(loom)):
    p, l = min(peer[k], default=float('nan')), min(loom[k], default=float('nan'))
    what = f'training step, {k[1]}, B={k[2]}' if k[0] == 'train' else f'DDPM-100 sampling, {k[1]}, B=1'
    ratio = f'{p / l:.2f}x speed' if k[0] == 'train' else f'{l / p:.2f} of the latency'
    rounds = ', '.join(f'{v:.0f}' for v in sorted(peer[k])) + ' / ' + ', '.join(f'{v:.0f}' for v in sorted(loom[k]))
    pr, lr = by_round[(k, 'peer')], by_round[(k, 'loom')]
    fmt = (lambda a, b: f'{a / b:.2f}') if k[0] == 'train' else (lambda a, b: f'{b / a:.2f}')
    each = ', '.join(fmt(pr[r], lr[r]) for r in sorted(set(pr) & set(lr)))
    print(f'| {what} | {p:.1f} | {l:.1f} | {ratio} | {each} | {rounds} |')
