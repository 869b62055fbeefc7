"""The feature store: each recording's window features written once, to a partitioned Parquet dataset, and reused.

Layout under the store's folder (a hive-partitioned dataset, readable as one table by ``pyarrow.dataset``)::

    config=<feature configuration hash>/config.json                  what the hash stands for
    config=<feature configuration hash>/recording=<content hash>/part-0.parquet

The configuration is the candidate features (families over the signals), window N, stride S and the store's and
package's versions; the recording key is the SHA-256 of the file's bytes (and of a CSV's side-car), so an edited
recording or another N gets new features, a renamed or copied one reuses them. Every file is written atomically;
an entry that cannot be read back, or does not match its key, is recomputed with a warning.
"""

from __future__ import annotations

import hashlib
import json
import os
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from proprioterrain.features import FeatureSpec, Windows
from proprioterrain.io import atomic_path, write_json

__all__ = ["STORE_VERSION", "CacheWarning", "FeatureStore", "content_hash"]

STORE_VERSION = 2
_META = b"proprioterrain.features"
_TIME, _TERRAIN, _PURE, _END = "__time", "__terrain", "__pure", "__end"


class CacheWarning(UserWarning):
    """A cache entry was unreadable or did not match its key, and was recomputed."""


def content_hash(path: str | os.PathLike[str]) -> str:
    """SHA-256 of a recording file's bytes (a CSV's metadata side-car included)."""
    h = hashlib.sha256()
    p = Path(path)
    for f in (p, p.with_name(p.name + ".json")) if p.suffix == ".csv" else (p,):
        if f.exists():
            with f.open("rb") as fh:
                while chunk := fh.read(1 << 22):
                    h.update(chunk)
    return h.hexdigest()


def _package_version() -> str:
    from proprioterrain import __version__

    return __version__


@dataclass(frozen=True)
class FeatureStore:
    """Window features per recording and feature configuration, in the folder ``root``."""

    root: Path

    @staticmethod
    def config(spec: FeatureSpec, window: int, stride: int) -> dict[str, Any]:
        return {
            "features": list(spec.names),
            "window": int(window),
            "stride": int(stride),
            "store_version": STORE_VERSION,
            "package_version": _package_version(),
        }

    @staticmethod
    def config_key(config: dict[str, Any]) -> str:
        return hashlib.sha256(json.dumps(config, sort_keys=True).encode()).hexdigest()[:16]

    def entry(self, config_key: str, recording_key: str) -> Path:
        return self.root / f"config={config_key}" / f"recording={recording_key}" / "part-0.parquet"

    def windows(
        self,
        path: str | os.PathLike[str],
        spec: FeatureSpec,
        window: int,
        stride: int,
        compute: Callable[[], Windows],
    ) -> tuple[Windows, str]:
        """The recording's windows from the store, or ``compute()``-d and stored; and what happened: ``"hit"``,
        ``"computed"`` or ``"recomputed"`` (a bad entry, with a :class:`CacheWarning`)."""
        config = self.config(spec, window, stride)
        ckey, rkey = self.config_key(config), content_hash(path)
        target = self.entry(ckey, rkey)
        status = "computed"
        if target.exists():
            try:
                return _read(target, config, rkey), "hit"
            except Exception as err:  # any unreadable or mismatched entry is recomputed, never fatal
                from proprioterrain.errors import first_line

                warnings.warn(f"{target}: corrupt feature cache entry, recomputed ({first_line(err)})", CacheWarning, 2)
                status = "recomputed"
        win = compute()
        described = target.parent.parent / "config.json"
        if not described.exists():
            write_json(config, described)
        _write(win, target, config, rkey, source=str(path))
        return win, status

    def columns(
        self, path: str | os.PathLike[str], spec: FeatureSpec, window: int, stride: int, names: Sequence[str]
    ) -> Windows | None:
        """The recording's windows at only the columns ``names`` (of ``spec``), read from its entry; None when
        the store has no good entry for it (a bad one is left for :meth:`windows` to replace)."""
        config = self.config(spec, window, stride)
        rkey = content_hash(path)
        target = self.entry(self.config_key(config), rkey)
        if not target.exists():
            return None
        try:
            return _read(target, config, rkey, tuple(names))
        except Exception:  # unreadable or mismatched: the caller computes the columns
            return None


def _write(win: Windows, target: Path, config: dict[str, Any], recording_key: str, *, source: str) -> None:
    columns: dict[str, Any] = {name: pa.array(win.X[:, i], type=pa.float64()) for i, name in enumerate(win.names)}
    columns[_TIME] = pa.array(win.time, type=pa.float64())
    columns[_TERRAIN] = pa.array(win.labels.tolist(), type=pa.string())
    columns[_PURE] = pa.array(win.pure, type=pa.bool_())
    columns[_END] = pa.array(win.end, type=pa.int64())
    meta = {"config": config, "recording": recording_key, "source": source, "rows": len(win)}
    table = pa.table(columns).replace_schema_metadata({_META: json.dumps(meta).encode()})
    with atomic_path(target) as tmp:
        pq.write_table(table, tmp)


def _read(target: Path, config: dict[str, Any], recording_key: str, names: tuple[str, ...] | None = None) -> Windows:
    """The entry's windows, at every feature of ``config`` or only at ``names`` (only those columns are read)."""
    stored = tuple(config["features"])
    if names is not None and not set(names) <= set(stored):
        raise ValueError("the entry does not hold those features")
    names = stored if names is None else names
    wanted = [*names, _TIME, _TERRAIN, _PURE, _END]
    table = pq.read_table(target, columns=wanted).select(wanted)
    meta = json.loads((table.schema.metadata or {})[_META])
    if meta["config"] != config or meta["recording"] != recording_key:
        raise ValueError("the entry was written for another recording or configuration")
    if table.num_rows != meta["rows"] or table.column_names != [*names, _TIME, _TERRAIN, _PURE, _END]:
        raise ValueError("unexpected rows or columns")
    X = np.column_stack([table.column(n).to_numpy() for n in names]) if names else np.empty((table.num_rows, 0))
    labels = table.column(_TERRAIN).to_pylist()
    return Windows(
        np.ascontiguousarray(X, dtype=np.float64),
        names,
        table.column(_TIME).to_numpy().astype(np.float64),
        np.array(labels, dtype=np.str_) if labels else np.empty(0, dtype="<U1"),
        table.column(_PURE).to_numpy(zero_copy_only=False).astype(bool),
        np.zeros(table.num_rows, dtype=np.intp),
        table.column(_END).to_numpy().astype(np.intp),
    )
