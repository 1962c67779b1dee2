"""``softsense data verify``: schema, shapes, completeness, finiteness and checksums."""

from __future__ import annotations

import numpy as np

from .store import SCHEMA_VERSION, DatasetError, item_checksum, open_dataset


def verify(path: str) -> dict:
    """Check a store without writing to it; returns a report, raises `DatasetError` listing
    every problem found (missing arrays, wrong shapes, incomplete or corrupted items)."""
    store = open_dataset(path)
    problems: list[str] = []
    version = store.group.attrs.get("schema", {}).get("version")
    if version != SCHEMA_VERSION:
        problems.append(f"schema version {version}, this softsense reads {SCHEMA_VERSION}")
    names = list(store.fields)
    for name in [*names, "done", "checksum"]:
        if name not in store.group:
            problems.append(f"array {name!r} is missing")
    for name, f in store.fields.items():
        if name in store.group:
            arr = store.group[name]
            want = (store.items, *f.shape)
            if tuple(arr.shape) != want or str(arr.dtype) != f.dtype:
                problems.append(
                    f"array {name!r} is {arr.dtype}{tuple(arr.shape)}, "
                    f"the schema says {f.dtype}{want}"
                )
    if problems:
        raise DatasetError(f"{path}: " + "; ".join(problems))
    done = store.done_mask()
    missing = np.nonzero(~done)[0]
    bad_sum, non_finite, unreadable = [], [], []
    sums = store.group["checksum"]
    for i in np.nonzero(done)[0]:
        try:
            item = {n: np.asarray(store.group[n][i]) for n in names}
            stored = int(sums[i])
        except Exception:
            unreadable.append(int(i))
            continue
        if item_checksum(item, names) != stored:
            bad_sum.append(int(i))
        if not all(np.all(np.isfinite(v)) for v in item.values() if v.dtype.kind == "f"):
            non_finite.append(int(i))
    if len(missing):
        problems.append(
            f"{len(missing)} of {store.items} items not generated yet "
            f"(first: {missing[:5].tolist()}); rerun the generate command to finish"
        )
    for what, idx in (
        ("unreadable", unreadable),
        ("checksum mismatch", bad_sum),
        ("non-finite values", non_finite),
    ):
        if idx:
            problems.append(f"{what} in {len(idx)} items (first: {idx[:5]})")
    if problems:
        raise DatasetError(f"{path}: " + "; ".join(problems))
    return {
        "path": path,
        "kind": store.kind,
        "items": store.items,
        "verified": True,
        "fields": {n: store.fields[n].as_json() for n in names},
    }
