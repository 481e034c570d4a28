"""Merge shards written by OGBench's generators into one dataset in the official layout.

Used by scripts/ogbench-generate.sh --shards K. Each shard is a generator output pair SHARD.npz and
SHARD-val.npz; the merged pair is OUT.npz and OUT-val.npz: every key concatenated along the first axis in
shard order, so episodes stay contiguous exactly as one generator call would have written them.

Refuses (exit 1, one message naming the shard, key and what differs, nothing written) when the shards do not
have the same keys, dtypes and per-row shapes, when a key's row count differs from the others in its file,
or when an episode is longer than --max-episode-steps or the file does not end on a terminal.
"""

import argparse
import os
import sys

import numpy as np


def fail(msg):
    sys.exit(f'merge_shards: error: {msg}')


def load(path):
    if not os.path.isfile(path):
        fail(f'{path}: no such shard file')
    with np.load(path) as d:
        data = {k: d[k] for k in d.files}
    if 'terminals' not in data:
        fail(f'{path}: no "terminals" key, so its episodes cannot be checked')
    rows = {k: v.shape[0] for k, v in data.items()}
    if len(set(rows.values())) != 1:
        fail(f'{path}: keys have different row counts {rows}; the shard is damaged, regenerate it')
    return data


def check_episodes(path, terminals, max_steps):
    ends = np.flatnonzero(terminals)
    if len(terminals) and (len(ends) == 0 or ends[-1] != len(terminals) - 1):
        fail(f'{path}: the last row is not a terminal, so the last episode is cut short; regenerate the shard')
    lengths = np.diff(np.concatenate([[-1], ends]))
    if len(lengths) and lengths.max() > max_steps:
        fail(f'{path}: an episode has {lengths.max()} steps, more than --max-episode-steps {max_steps}')
    return len(ends)


def merge(paths, max_steps):
    shards = [load(p) for p in paths]
    first = shards[0]
    for p, s in zip(paths[1:], shards[1:]):
        if set(s) != set(first):
            fail(f'{p}: keys {sorted(s)} differ from {paths[0]}: {sorted(first)}')
        for k in first:
            if s[k].dtype != first[k].dtype or s[k].shape[1:] != first[k].shape[1:]:
                fail(f'{p}: key "{k}" is {s[k].dtype}{list(s[k].shape[1:])}, '
                     f'{paths[0]} has {first[k].dtype}{list(first[k].shape[1:])}')
    episodes = sum(check_episodes(p, s['terminals'], max_steps) for p, s in zip(paths, shards))
    return {k: np.concatenate([s[k] for s in shards]) for k in first}, episodes


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--out', required=True, help='merged train file (its -val file goes beside it)')
    ap.add_argument('--max-episode-steps', type=int, required=True)
    ap.add_argument('shards', nargs='+', help='shard train files (each with its -val file beside it)')
    args = ap.parse_args()
    if not args.out.endswith('.npz'):
        fail(f'--out {args.out}: must end in .npz')
    merged = []
    for suffix in ['', '-val']:
        paths = [p[: -len('.npz')] + suffix + '.npz' for p in args.shards]
        merged.append(merge(paths, args.max_episode_steps))
    for suffix, (data, episodes) in zip(['', '-val'], merged):
        out = args.out[: -len('.npz')] + suffix + '.npz'
        tmp = out[: -len('.npz')] + '.partial.npz'
        np.savez_compressed(tmp, **data)
        os.replace(tmp, out)
        print(f'merge_shards: {out}: {episodes} episodes from {len(args.shards)} shards', file=sys.stderr)


if __name__ == '__main__':
    main()
