"""Durable, resumable dataset stores on Zarr: one item (a simulation) per chunk.

Layout of a store (a Zarr v3 group, a folder on disk or any fsspec URL Zarr accepts):

- one array per field, first axis = item, chunked one item per chunk, so an item is written
  (and rewritten) without touching any other item;
- ``done`` (items,) uint8 and ``checksum`` (items,) uint32, also one chunk per item;
- group attributes: ``schema`` (kind and version), ``items``, ``settings`` (everything the
  generator was run with), ``fields`` (name -> shape/dtype) and ``meta`` (robot, candidates,
  ...). All five are required.

Crash safety:

- creation writes the group, then the arrays, then all the attributes in ONE write of the
  group's ``zarr.json`` (atomic on a local disk: Zarr writes a temporary file and renames it).
  A store without the complete attribute set is therefore an unfinished creation: reopening it
  with the same settings finishes it (`DatasetStore.create_or_resume`), and `verify` flags it;
- an item's data chunks are written first and its ``done`` flag last, and every reader that
  builds on an item (`DatasetStore.recheck`) checks its checksum, so an item is either complete
  (``done == 1`` and its checksum matches) or it is regenerated on resume;
- an array whose metadata is missing or unreadable is re-created on resume (its items are then
  regenerated, since they no longer match their checksums).

A run killed at any moment -- even inside a chunk write -- therefore resumes to exactly the store
an uninterrupted run gives: the generator is deterministic per item (per-item seeds).
"""

from __future__ import annotations

import json
import re
import zlib
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import zarr

from ..text import one_line

SCHEMA_VERSION = 1
#: Group attributes every finished store holds.
REQUIRED_ATTRIBUTES = ("schema", "items", "settings", "fields", "meta")
#: What to tell a user whose store can be repaired by the generator.
REPAIR_HINT = "rerun `softsense data generate` with the arguments that made it to repair it"
#: Temporary files Zarr's local store writes before renaming them into place; one left behind
#: means a process was killed inside a write.
_PARTIAL = re.compile(r"\.[0-9a-f]{32}\.partial$")


class DatasetError(ValueError):
    """A store is missing, corrupted, truncated, or was made with other settings."""


@dataclass(frozen=True)
class Field:
    """One per-item array: ``shape`` excludes the item axis."""

    shape: tuple[int, ...]
    dtype: str

    def as_json(self) -> dict:
        return {"shape": list(self.shape), "dtype": self.dtype}


#: The bookkeeping arrays next to the fields: the done flag and the checksum of every item.
BOOKKEEPING = {"done": Field((), "uint8"), "checksum": Field((), "uint32")}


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


def _attributes(kind: str, items: int, fields: Mapping[str, Field], settings, meta) -> dict:
    """The complete group attributes of a store, in the order they are written."""
    return {
        "schema": {"kind": kind, "version": SCHEMA_VERSION},
        "items": items,
        "settings": json.loads(_canonical(settings)),
        "fields": {k: f.as_json() for k, f in fields.items()},
        "meta": json.loads(_canonical(meta or {})),
    }


def _conflicts(path: str, want: dict, have: dict) -> str | None:
    """Why the stored attributes ``have`` (possibly incomplete) belong to another dataset than
    ``want``, or None. ``meta`` is derived from the settings and not compared."""
    diff, detail = [], []
    schema = have.get("schema")
    if "schema" in have and (
        not isinstance(schema, dict) or schema.get("kind") != want["schema"]["kind"]
    ):
        diff.append("kind")
    if "items" in have and have["items"] != want["items"]:
        diff.append("items")
    if "settings" in have and _canonical(have["settings"]) != _canonical(want["settings"]):
        diff.append("settings")
        detail = settings_differences(want["settings"], have["settings"])
    if "fields" in have and _canonical(have["fields"]) != _canonical(want["fields"]):
        diff.append("fields")
    if not diff:
        return None
    return (
        f"{path} already holds a dataset made with different {', '.join(diff)}"
        + (f" ({'; '.join(detail)})" if detail else "")
        + "; it was not changed. Delete it or choose another --out to start anew."
    )


def _local(path: str) -> Path | None:
    return None if "://" in path else Path(path)


def _stale_partials(path: str) -> list[Path]:
    """Temporary files a kill inside a Zarr write left in the local store at ``path``."""
    root = _local(path)
    if root is None or not root.is_dir():
        return []
    return [p for p in root.rglob("*") if p.is_file() and _PARTIAL.search(p.name)]


def _new_array(
    group: zarr.Group, name: str, shape: tuple[int, ...], dtype: str, overwrite: bool = False
) -> None:
    """A zero-filled array chunked one item (first axis) per chunk, replacing any node of that
    name if ``overwrite``. Zarr 3 spells it ``create_array``; Zarr 2 (the newest on Python
    3.10) ``zeros``."""
    chunks = (1, *shape[1:])
    if hasattr(group, "create_array"):
        group.create_array(
            name, shape=shape, chunks=chunks, dtype=dtype, fill_value=0, overwrite=overwrite
        )
    else:  # pragma: no cover - Zarr 2
        group.zeros(name, shape=shape, chunks=chunks, dtype=dtype, overwrite=overwrite)


class DatasetStore:
    """Open (or create) a store for ``items`` items of ``fields`` made with ``settings``.

    Use `create_or_resume` to start or continue a generation run, and `open_dataset` to read.

    Raises:
        DatasetError: the group lacks one of `REQUIRED_ATTRIBUTES` (not a softsense dataset, or
            one whose creation was cut off) or holds a malformed one.
    """

    def __init__(self, group: zarr.Group, path: str) -> None:
        self.group = group
        self.path = path
        attrs = dict(group.attrs)
        missing = [k for k in REQUIRED_ATTRIBUTES if k not in attrs]
        if missing:
            raise DatasetError(
                f"{path}: not a softsense dataset, or one whose creation was cut off (missing "
                f"attribute {', '.join(repr(k) for k in missing)}); if `softsense data "
                "generate` made it, rerun it with the same arguments to finish it"
            )
        try:
            self.kind = attrs["schema"]["kind"]
            self.settings = attrs["settings"]
            self.fields = {
                k: Field(tuple(v["shape"]), v["dtype"]) for k, v in attrs["fields"].items()
            }
            self.items = int(attrs["items"])
            self.meta = dict(attrs["meta"])
        except (KeyError, TypeError, ValueError, AttributeError) as e:
            raise DatasetError(
                f"{path}: not a softsense dataset (malformed attribute: {one_line(e)})"
            ) from None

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

        Reopening finishes what a killed run left unfinished: a store without the complete
        attribute set gets it, missing arrays or arrays with unreadable metadata are re-created
        (their items no longer pass `recheck` and are regenerated), and temporary files of a
        write cut off by a kill are removed. A finished, intact store is not written to.

        Raises:
            DatasetError: the path holds something else (another kind, other settings, files
                that are not a softsense store): it is never overwritten; choose another path
                or delete it.
        """
        path = str(path)
        want = _attributes(kind, items, fields, settings, meta)
        local = _local(path)
        if local is not None and local.is_dir():
            stale = _stale_partials(path)
            if stale and len(stale) == sum(1 for p in local.rglob("*") if p.is_file()):
                for p in stale:  # only a cut-off first write: nothing else is there
                    p.unlink()
        try:
            existing = zarr.open_group(path, mode="r")
        except (FileNotFoundError, zarr.errors.GroupNotFoundError):
            existing = None
        except Exception as e:  # unreadable metadata: refuse rather than overwrite
            raise DatasetError(
                f"{path} exists but is not a readable Zarr store ({one_line(e)}); "
                "it was not changed: delete it or choose another --out"
            ) from None
        if existing is None:
            if local is not None and local.exists():
                if not local.is_dir() or any(local.iterdir()):
                    raise DatasetError(f"{path} exists and is not empty; it was not changed")
            return cls._create(path, want)
        have = dict(existing.attrs)
        conflict = _conflicts(path, want, have)
        if conflict:
            raise DatasetError(conflict)
        if any(k not in have for k in REQUIRED_ATTRIBUTES):
            cls._check_unfinished(path, existing, want, have)
            group = zarr.open_group(path, mode="r+")
            group.attrs.put(want)  # one write, complete
        else:
            group = zarr.open_group(path, mode="r+")
        store = cls(group, path)
        store.repair_arrays()
        for p in _stale_partials(path):
            p.unlink(missing_ok=True)
        return store

    @classmethod
    def _create(cls, path: str, attributes: dict) -> DatasetStore:
        """A new store: the group, its arrays, and then all attributes in one write."""
        g = zarr.open_group(path, mode="w")
        items = attributes["items"]
        for name, f in cls._layout(attributes["fields"]).items():
            _new_array(g, name, (items, *f.shape), f.dtype)
        g.attrs.put(attributes)
        return cls(g, path)

    @staticmethod
    def _layout(fields_json: Mapping) -> dict[str, Field]:
        fields = {k: Field(tuple(v["shape"]), v["dtype"]) for k, v in fields_json.items()}
        return {**fields, **BOOKKEEPING}

    @classmethod
    def _check_unfinished(cls, path: str, group: zarr.Group, want: dict, have: dict) -> None:
        """Refuse to finish a group with incomplete attributes unless it is ours: it holds only
        the arrays we create and, if it does not record our settings, no data at all."""
        names = set(cls._layout(want["fields"]))
        unknown = set(have) - set(REQUIRED_ATTRIBUTES)
        try:
            children = {k: group[k] for k in group.keys()}
        except Exception as e:
            raise DatasetError(
                f"{path} holds a Zarr group without complete softsense attributes and an "
                f"unreadable member ({one_line(e)}); it was not changed: delete it or choose "
                "another --out"
            ) from None
        foreign = sorted(set(children) - names)
        has_data = any(
            not isinstance(a, zarr.Array) or a.nchunks_initialized for a in children.values()
        )
        if unknown or foreign or ("settings" not in have and has_data):
            what = (
                f"attributes {sorted(unknown)}"
                if unknown
                else f"members {foreign}"
                if foreign
                else "data but no settings attribute"
            )
            raise DatasetError(
                f"{path} is a Zarr group with {what}, not an unfinished softsense dataset; it "
                "was not changed: delete it or choose another --out"
            )

    # -- arrays ----------------------------------------------------------------------------

    def expected_arrays(self) -> dict[str, Field]:
        """Every array of the store (the fields, ``done`` and ``checksum``) by name."""
        return {**self.fields, **BOOKKEEPING}

    def _node(self, name: str) -> tuple[zarr.Array | None, str | None]:
        """The array ``name`` and None, or None and what is wrong with it."""
        try:
            node = self.group[name]
        except KeyError:
            return None, f"array {name!r} is missing"
        except Exception as e:
            return None, f"array {name!r} has unreadable metadata ({one_line(e)})"
        if not isinstance(node, zarr.Array):
            return None, f"{name!r} is not an array"
        return node, None

    def array(self, name: str) -> zarr.Array:
        """The array ``name``.

        Raises:
            DatasetError: it is missing or its metadata cannot be read (naming store and array).
        """
        node, problem = self._node(name)
        if problem:
            raise DatasetError(f"{self.path}: {problem}; {REPAIR_HINT}")
        return node

    def array_problems(self) -> dict[str, str]:
        """``name -> what is wrong`` for every array that is missing, unreadable, or of another
        shape, dtype or chunking than the schema says; empty when all are right."""
        out = {}
        for name, f in self.expected_arrays().items():
            arr, problem = self._node(name)
            want = (self.items, *f.shape)
            if problem:
                out[name] = problem
            elif tuple(arr.shape) != want or str(arr.dtype) != f.dtype:
                out[name] = (
                    f"array {name!r} is {arr.dtype}{tuple(arr.shape)}, "
                    f"the schema says {f.dtype}{want}"
                )
            elif tuple(arr.chunks) != (1, *f.shape):
                out[name] = f"array {name!r} is chunked {tuple(arr.chunks)}, not one item per chunk"
        return out

    def repair_arrays(self) -> list[str]:
        """Re-create (empty) every array `array_problems` lists; returns their names. The items
        stored in them are lost and fail `recheck`, so the generator regenerates them."""
        problems = self.array_problems()
        for name in problems:
            f = self.expected_arrays()[name]
            _new_array(self.group, name, (self.items, *f.shape), f.dtype, overwrite=True)
        return sorted(problems)

    # -- writing ------------------------------------------------------------------------------

    def done_mask(self) -> np.ndarray:
        """(items,) bool; an unreadable ``done`` chunk (cut by a crash) counts as not done.
        Says nothing about checksums: see `recheck` before building on an item."""
        arr = self.array("done")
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

    def read_item(self, i: int) -> dict[str, np.ndarray]:
        """Item ``i``'s fields (as stored; an unreadable chunk raises)."""
        return {n: np.asarray(self.array(n)[i]) for n in self.fields}

    def item_problem(self, i: int) -> str | None:
        """``"unreadable"`` or ``"checksum mismatch"`` for a stored item ``i``, None if its
        fields match its checksum (whether it is done is `done_mask`'s business)."""
        try:
            item = self.read_item(i)
            stored = int(self.array("checksum")[i])
        except DatasetError:
            raise
        except Exception:
            return "unreadable"
        return None if item_checksum(item, list(self.fields)) == stored else "checksum mismatch"

    def recheck(self, indices: Iterable[int] | None = None) -> tuple[np.ndarray, list[int]]:
        """Check the checksums of the done items among ``indices`` (default: all) and clear
        the done flag of every one that fails, so that it is regenerated and nothing builds on
        it.

        Returns:
            ``(valid, bad)``: an (items,) bool mask, True for a done item of ``indices`` that
            passed, and the indices whose done flag was cleared.
        """
        done = self.done_mask()
        valid = np.zeros(self.items, bool)
        bad = []
        for i in range(self.items) if indices is None else indices:
            if done[i]:
                if self.item_problem(i) is None:
                    valid[i] = True
                else:
                    bad.append(int(i))
        self.clear_done(bad)
        return valid, bad

    def clear_done(self, indices: Iterable[int]) -> None:
        """Mark items not done (they are regenerated on resume)."""
        done = self.array("done")
        for i in indices:
            done[i] = 0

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
            self.array(name)[i] = a
        self.array("checksum")[i] = item_checksum(
            {n: np.asarray(arrays[n], dtype=self.fields[n].dtype) for n in names}, names
        )
        self.array("done")[i] = 1

    # -- reading ------------------------------------------------------------------------------

    def __getitem__(self, name: str) -> zarr.Array:
        return self.array(name)

    def load(self, name: str) -> np.ndarray:
        """The whole field as a NumPy array (all items)."""
        return np.asarray(self.array(name)[:])

    def load_verified(self) -> dict[str, np.ndarray]:
        """Every field as a whole NumPy array (all items), each item checked against its
        checksum on the arrays just read, so a reader (training) reads the store once and
        never uses an item that no longer matches (a flipped byte, a truncated chunk).

        Raises:
            DatasetError: naming the failing items (first five, with what is wrong) and
                sending the user to `generate`, which regenerates them.
        """
        names = list(self.fields)
        try:
            arrays = {n: self.load(n) for n in names}
            sums = self.load("checksum")
        except DatasetError:
            raise
        except Exception:  # an unreadable chunk: find which items, one by one
            bad = [(i, p) for i in range(self.items) if (p := self.item_problem(i)) is not None]
        else:
            bad = [
                (i, "checksum mismatch")
                for i in range(self.items)
                if item_checksum({n: a[i] for n, a in arrays.items()}, names) != int(sums[i])
            ]
        if bad:
            first = ", ".join(f"{i} ({p})" for i, p in bad[:5])
            raise DatasetError(
                f"{self.path}: {len(bad)} items fail their checksum (first: {first}); rerun the "
                "same `softsense data generate` command to regenerate them"
            )
        return arrays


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
        raise DatasetError(f"{path}: not a readable Zarr store ({one_line(e)})") from None
    return DatasetStore(g, path)
