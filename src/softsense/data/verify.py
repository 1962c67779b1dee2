"""``softsense data verify``: attributes, schema, arrays, completeness, finiteness, checksums."""

from __future__ import annotations

import numpy as np

from .store import REPAIR_HINT, SCHEMA_VERSION, DatasetError, open_dataset


def verify(path: str) -> dict:
    """Check a store without writing to it; returns a report, raises `DatasetError` listing
    every problem found (missing attributes, missing or unreadable arrays, wrong shapes,
    incomplete or corrupted items), on one line."""
    store = open_dataset(path)  # raises for a missing attribute (an unfinished creation)
    problems: list[str] = []
    version = store.group.attrs.get("schema", {}).get("version")
    if version != SCHEMA_VERSION:
        problems.append(f"schema version {version}, this softsense reads {SCHEMA_VERSION}")
    problems += store.array_problems().values()
    if problems:
        raise DatasetError(f"{path}: " + "; ".join(problems) + f"; {REPAIR_HINT}")
    names = list(store.fields)
    done = store.done_mask()
    missing = np.nonzero(~done)[0]
    found: dict[str, list[int]] = {"unreadable": [], "checksum mismatch": []}
    non_finite = []
    for i in np.nonzero(done)[0]:
        problem = store.item_problem(int(i))
        if problem:
            found[problem].append(int(i))
            continue
        item = store.read_item(int(i))
        if not all(np.all(np.isfinite(v)) for v in item.values() if v.dtype.kind == "f"):
            non_finite.append(int(i))
    if len(missing):
        problems.append(
            f"{len(missing)} of {store.items} items not generated yet "
            f"(first: {missing[:5].tolist()}); rerun the generate command to finish"
        )
    for what, idx in (*found.items(), ("non-finite values", non_finite)):
        if idx:
            problems.append(f"{what} in {len(idx)} items (first: {idx[:5]})")
    if found["unreadable"] or found["checksum mismatch"]:
        problems.append(REPAIR_HINT)
    if problems:
        raise DatasetError(f"{path}: " + "; ".join(problems))
    return {
        "path": path,
        "kind": store.kind,
        "items": store.items,
        "verified": True,
        "fields": {n: store.fields[n].as_json() for n in names},
    }
