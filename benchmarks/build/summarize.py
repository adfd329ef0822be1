#!/usr/bin/env python3
"""Summarise time_tu.sh logs: CPU seconds (user + sys) per translation unit, grouped by kind.

usage: summarize.py BEFORE.log [AFTER.log] [--top N]
Each log line: wall user sys maxrss_kib object (benchmarks/build/time_tu.sh). An object is keyed by
its target and source name, so the same source compiled before and after lines up; the kind is
taken from the target's name (test_*, bench_*/qp_*/arena_callgrind, NN_* examples, pch, tools).
"""
import re
import statistics
import sys


def kind_of(key):
    target = key.split('/')[0]
    if target.startswith('failbank_pch'):
        return 'pch'
    if target.startswith('test_') or target == 'failbank_catch_main':
        return 'tests'
    if re.match(r'\d\d_', target):
        return 'examples'
    if target.startswith(('bench_', 'qp_', 'arena_callgrind')):
        return 'benchmarks'
    return 'tools'


def load(path):
    rows = {}
    for line in open(path):
        parts = line.split()
        if len(parts) != 5 or not parts[0][0].isdigit():
            continue
        wall, user, sys_, rss, obj = float(parts[0]), float(parts[1]), float(parts[2]), int(parts[3]), parts[4]
        m = re.search(r'CMakeFiles/([^/]+)\.dir/(.*)\.o$', obj)
        key = f"{m.group(1)}/{m.group(2)}" if m else obj
        rows[key] = (user + sys_, wall, rss)
    return rows


def main():
    args = sys.argv[1:]
    top = 15
    if '--top' in args:
        i = args.index('--top')
        top = int(args[i + 1])
        del args[i:i + 2]
    logs = [load(p) for p in args]
    kinds = ['pch', 'tests', 'examples', 'benchmarks', 'tools']
    print('| kind | ' + ' | '.join(f'{p}: TUs, CPU s' for p in args) + ' |')
    print('|---|' + '---|' * len(args))
    for k in kinds + ['all']:
        cells = []
        for rows in logs:
            sel = [v[0] for key, v in rows.items() if k == 'all' or kind_of(key) == k]
            cells.append(f'{len(sel)}, {sum(sel):.0f}')
        print(f'| {k} | ' + ' | '.join(cells) + ' |')
    if len(logs) > 1:
        common = set(logs[0]).intersection(*logs[1:])
        print('| units in every log | ' + ' | '.join(f'{len(common)}, {sum(rows[k][0] for k in common):.0f}' for rows in logs) + ' |')
    print()
    first = logs[0]
    print(f'Top {top} translation units by CPU s in {args[0]}' + (' (and the same unit in the others)' if len(logs) > 1 else ''))
    print()
    print('| unit | ' + ' | '.join(args) + ' | peak RSS MiB |')
    print('|---|' + '---|' * len(args) + '---|')
    for key, v in sorted(first.items(), key=lambda kv: -kv[1][0])[:top]:
        cells = [f'{rows[key][0]:.1f}' if key in rows else '-' for rows in logs]
        print(f'| {key} | ' + ' | '.join(cells) + f' | {v[2] / 1024:.0f} |')


if __name__ == '__main__':
    main()
