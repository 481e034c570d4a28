"""Check that a gas-etl transitions.parquet equals ogbench.load_dataset(path) value for value.

Usage: python check_ingest.py NAME.npz transitions.parquet
Needs numpy and pyarrow; uses the real `ogbench.load_dataset` (pinned ogbench==1.2.2) when importable, and
otherwise prints that it fell back to a transcription of that function's regular-layout branch.
Exit 0 when equal, 1 with the first difference otherwise.
"""
import sys

import numpy as np
import pyarrow.parquet as pq


def load_reference(path):
    try:
        from ogbench.utils import load_dataset
    except Exception as e:  # ogbench not installed
        print(f"ogbench not importable ({e.__class__.__name__}); using the transcription of load_dataset")
        load_dataset = None
    raw = np.load(path)
    ob_dtype = np.uint8 if raw["observations"].dtype == np.uint8 else np.float32
    if load_dataset is not None:
        print("reference: ogbench.utils.load_dataset")
        return load_dataset(path, ob_dtype=ob_dtype, add_info=True)
    d = {k: raw[k][...] for k in raw.files}
    terminals = d["terminals"].astype(np.float32)
    ob_mask = (1.0 - terminals).astype(bool)
    next_ob_mask = np.concatenate([[False], ob_mask[:-1]])
    out = {
        "observations": d["observations"].astype(ob_dtype)[ob_mask],
        "next_observations": d["observations"].astype(ob_dtype)[next_ob_mask],
        "actions": d["actions"].astype(np.float32)[ob_mask],
        "terminals": np.concatenate([terminals[1:], [1.0]])[ob_mask].astype(np.float32),
    }
    for k in ["qpos", "qvel", "button_states"]:
        if k in d:
            out[k] = d[k][ob_mask]
    return out


def main():
    npz, table_path = sys.argv[1], sys.argv[2]
    ref = load_reference(npz)
    table = pq.read_table(table_path)
    n = table.num_rows
    meta = pq.read_metadata(table_path).metadata or {}
    assert meta.get(b"gas.schema") == b"transitions.v1", meta.get(b"gas.schema")

    def matrix(col):
        arr = table.column(col).combine_chunks()
        width = arr.type.list_size
        return arr.values.to_numpy(zero_copy_only=False).reshape(n, width)

    pairs = [
        ("observation", "observations"),
        ("next_observation", "next_observations"),
        ("action", "actions"),
    ]
    for k in ["qpos", "qvel", "button_states"]:
        if k in ref:
            pairs.append((k, k))
    for col, key in pairs:
        mine, theirs = matrix(col), ref[key].reshape(len(ref[key]), -1)
        if mine.shape != theirs.shape or mine.dtype != theirs.dtype or not np.array_equal(mine, theirs):
            print(f"MISMATCH {col} vs {key}: {mine.shape} {mine.dtype} vs {theirs.shape} {theirs.dtype}")
            return 1
    term = table.column("terminal").to_numpy().astype(np.float32)
    if not np.array_equal(term, ref["terminals"]):
        print("MISMATCH terminal vs terminals")
        return 1
    ep = table.column("episode").to_numpy()
    t = table.column("t").to_numpy()
    ends = np.nonzero(term)[0]
    starts = np.concatenate([[0], ends[:-1] + 1])
    for e, (s, f) in enumerate(zip(starts, ends)):
        if not (np.all(ep[s:f + 1] == e) and np.array_equal(t[s:f + 1], np.arange(f - s + 1))):
            print(f"MISMATCH episode/t numbering in trajectory {e}")
            return 1
    print(f"equal: {n} rows, {len(ends)} trajectories, columns {[c for c, _ in pairs] + ['terminal']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
