"""Durable, resumable dataset stores on Zarr: one item (a simulation) per chunk.

Layout of a store (a Zarr v3 group, a folder on disk or any fsspec URL Zarr accepts):

- one array per field, first axis = item, chunked one item per chunk, so an item is written
  (and rewritten) without touching any other item;
- ``done`` (items,) uint8 and ``checksum`` (items,) uint32, also one chunk per item;
- group attributes: ``schema`` (kind and version), ``settings`` (everything the generator was
  run with), ``fields`` (name -> shape/dtype) and free ``meta`` (robot, candidates, ...).

Crash safety: an item's data chunks are written first and its ``done`` flag last, so an item is
either complete (``done == 1`` and its checksum matches) or it is regenerated on resume. A run
killed at any moment -- even inside a chunk write -- therefore resumes to exactly the store an
uninterrupted run gives: the generator is deterministic per item (per-item seeds).
"""

from __future__ import annotations

import json
import zlib
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import zarr

SCHEMA_VERSION = 1


class DatasetError(ValueError):
    """A store is missing, corrupted, truncated, or was made with other settings."""


@dataclass(frozen=True)
class Field:
    """One per-item array: ``shape`` excludes the item axis."""

    shape: tuple[int, ...]
    dtype: str

    def as_json(self) -> dict:
        return {"shape": list(self.shape), "dtype": self.dtype}


def item_checksum(arrays: Mapping[str, np.ndarray], names) -> int:
    """CRC32 over the item's fields in a fixed order (their raw little-endian bytes)."""
    crc = 0
    for name in names:
        a = np.ascontiguousarray(arrays[name])
        crc = zlib.crc32(a.astype(a.dtype.newbyteorder("<"), copy=False).tobytes(), crc)
    return crc & 0xFFFFFFFF


def _canonical(obj) -> str:
    return json.dumps(obj, sort_keys=True, default=str)


def settings_differences(want, have, prefix: str = "") -> list[str]:
    """Where two JSON settings differ: ``"key.sub: stored S, asked A"`` per differing leaf."""
    if isinstance(want, dict) and isinstance(have, dict):
        out = []
        for k in sorted(set(want) | set(have)):
            name = f"{prefix}{k}"
            if k not in have or k not in want:
                out.append(f"{name}: {'not stored' if k not in have else 'stored but not asked'}")
            else:
                out += settings_differences(want[k], have[k], name + ".")
        return out
    return [] if want == have else [f"{prefix.rstrip('.')}: stored {have}, asked {want}"]


class DatasetStore:
    """Open (or create) a store for ``items`` items of ``fields`` made with ``settings``.

    Use `create_or_resume` to start or continue a generation run, and `open_dataset` to read.
    """

    def __init__(self, group: zarr.Group, path: str) -> None:
        self.group = group
        self.path = path
        attrs = dict(group.attrs)
        try:
            self.kind = attrs["schema"]["kind"]
            self.settings = attrs["settings"]
            self.fields = {
                k: Field(tuple(v["shape"]), v["dtype"]) for k, v in attrs["fields"].items()
            }
            self.items = int(attrs["items"])
        except (KeyError, TypeError) as e:
            raise DatasetError(f"{path}: not a softsense dataset (missing attribute {e})") from None
        self.meta = attrs.get("meta", {})

    # -- creation / resumption ------------------------------------------------------------

    @classmethod
    def create_or_resume(
        cls,
        path: str | Path,
        kind: str,
        items: int,
        fields: Mapping[str, Field],
        settings: Mapping,
        meta: Mapping | None = None,
    ) -> DatasetStore:
        """Create the store, or reopen it if it already holds the same kind and settings.

        Raises:
            DatasetError: the path holds something else (another kind, other settings): it is
                never overwritten; choose another path or delete it.
        """
        path = str(path)
        try:
            existing = zarr.open_group(path, mode="r")
        except (FileNotFoundError, zarr.errors.GroupNotFoundError):
            existing = None
        except Exception as e:  # unreadable metadata: refuse rather than overwrite
            raise DatasetError(
                f"{path} exists but is not a readable Zarr store ({e}); "
                "delete it or choose another --out"
            ) from None
        if existing is not None:
            store = cls(zarr.open_group(path, mode="r+"), path)
            want = {"kind": kind, "items": items, "settings": _canonical(settings)}
            have = {
                "kind": store.kind,
                "items": store.items,
                "settings": _canonical(store.settings),
            }
            if want != have:
                diff = [k for k in want if want[k] != have[k]]
                detail = settings_differences(
                    json.loads(want["settings"]), json.loads(have["settings"])
                )
                raise DatasetError(
                    f"{path} already holds a dataset made with different {', '.join(diff)}"
                    + (f" ({'; '.join(detail)})" if "settings" in diff else "")
                    + "; it was not changed. Delete it or choose another --out to start anew."
                )
            return store
        if Path(path).exists() and any(Path(path).iterdir()):
            raise DatasetError(f"{path} exists and is not empty; it was not changed")
        g = zarr.open_group(path, mode="w")
        for name, f in fields.items():
            g.create_array(
                name, shape=(items, *f.shape), chunks=(1, *f.shape), dtype=f.dtype, fill_value=0
            )
        g.create_array("done", shape=(items,), chunks=(1,), dtype="uint8", fill_value=0)
        g.create_array("checksum", shape=(items,), chunks=(1,), dtype="uint32", fill_value=0)
        g.attrs.update(
            {
                "schema": {"kind": kind, "version": SCHEMA_VERSION},
                "items": items,
                "settings": json.loads(_canonical(settings)),
                "fields": {k: f.as_json() for k, f in fields.items()},
                "meta": json.loads(_canonical(meta or {})),
            }
        )
        return cls(g, path)

    # -- writing ------------------------------------------------------------------------------

    def done_mask(self) -> np.ndarray:
        """(items,) bool; an unreadable ``done`` chunk (cut by a crash) counts as not done."""
        arr = self.group["done"]
        try:
            return np.asarray(arr[:], dtype=bool)
        except Exception:
            out = np.zeros(self.items, bool)
            for i in range(self.items):
                try:
                    out[i] = bool(arr[i])
                except Exception:
                    out[i] = False
            return out

    def write_item(self, i: int, arrays: Mapping[str, np.ndarray]) -> None:
        """Write item ``i``'s fields, then its checksum, then mark it done (in that order)."""
        names = list(self.fields)
        for name in names:
            f = self.fields[name]
            a = np.asarray(arrays[name], dtype=f.dtype)
            if a.shape != f.shape:
                raise ValueError(
                    f"field {name} of item {i} has shape {a.shape}, expected {f.shape}"
                )
            self.group[name][i] = a
        self.group["checksum"][i] = item_checksum(
            {n: np.asarray(arrays[n], dtype=self.fields[n].dtype) for n in names}, names
        )
        self.group["done"][i] = 1

    # -- reading ------------------------------------------------------------------------------

    def __getitem__(self, name: str) -> zarr.Array:
        return self.group[name]

    def load(self, name: str) -> np.ndarray:
        """The whole field as a NumPy array (all items)."""
        return np.asarray(self.group[name][:])


def _new_array(group: zarr.Group, name: str, shape: tuple[int, ...], dtype: str) -> None:
    """A zero-filled array chunked one item (first axis) per chunk. Zarr 3 spells it
    ``create_array``; Zarr 2 (the newest on Python 3.10) ``zeros``."""
    chunks = (1, *shape[1:])
    if hasattr(group, "create_array"):
        group.create_array(name, shape=shape, chunks=chunks, dtype=dtype, fill_value=0)
    else:  # pragma: no cover - Zarr 2
        group.zeros(name, shape=shape, chunks=chunks, dtype=dtype)


def open_dataset(path: str | Path) -> DatasetStore:
    """Open an existing store read-only.

    Raises:
        DatasetError: naming what is wrong (missing, not a store, not a softsense dataset).
    """
    path = str(path)
    if not Path(path).exists() and "://" not in path:
        raise DatasetError(f"{path}: no such dataset (generate it with `softsense data generate`)")
    try:
        g = zarr.open_group(path, mode="r")
    except Exception as e:
        raise DatasetError(f"{path}: not a readable Zarr store ({e})") from None
    return DatasetStore(g, path)
