"""Recordings on disk: Parquet and CSV tables, written atomically.

On disk a recording is a table: column ``time`` (seconds), optional column ``terrain`` (the label; empty =
unlabelled) and every other column a numeric signal. Metadata lives in the Parquet schema metadata under the
key ``proprioterrain``, or for CSV in a side-car ``<file>.csv.json``.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import tempfile
import zipfile
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.csv as pacsv
import pyarrow.parquet as pq

from proprioterrain.classifiers import head_from_arrays
from proprioterrain.errors import InputError, ModelError, first_line
from proprioterrain.mobility import Profiles, default_profiles, parse_profiles
from proprioterrain.model import TerrainModel
from proprioterrain.signals import Recording, RecordingError, RecordingMeta
from proprioterrain.smoothing import parse_smoothing

__all__ = [
    "RECORDING_SUFFIXES",
    "atomic_path",
    "expand_paths",
    "load_model",
    "load_profiles",
    "read_recording",
    "read_recordings",
    "remove_temporaries",
    "save_model",
    "write_json",
    "write_recording",
]

RECORDING_SUFFIXES = (".parquet", ".csv")
META_KEY = b"proprioterrain"
TIME, TERRAIN = "time", "terrain"


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike[str]) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; rename it onto ``path`` only if the block succeeds.

    An interrupted or failing writer therefore leaves nothing half-written (and any old file intact).
    """
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        os.replace(tmp_path, target)
    finally:
        if tmp_path.exists():
            tmp_path.unlink()


def remove_temporaries(path: str | os.PathLike[str]) -> list[Path]:
    """Delete the temporaries :func:`atomic_path` left beside ``path`` when its writer was killed (not merely
    failed: those clean up); for a caller that knows it is the only writer. Returns what was removed."""
    target = Path(path)
    stale = sorted(target.parent.glob(f".{target.name}.*.tmp")) if target.parent.is_dir() else []
    for tmp in stale:
        tmp.unlink(missing_ok=True)
    return stale


def write_json(data: Any, path: str | os.PathLike[str]) -> None:
    """Write ``data`` as indented JSON, atomically."""
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(data, indent=2, sort_keys=False) + "\n")


def _table(rec: Recording) -> pa.Table:
    columns: dict[str, Any] = {TIME: pa.array(rec.time, type=pa.float64())}
    if rec.labels is not None:
        columns[TERRAIN] = pa.array(rec.labels.tolist(), type=pa.string())
    for i, name in enumerate(rec.names):
        columns[name] = pa.array(rec.values[:, i], type=pa.float64())
    return pa.table(columns)


def write_recording(rec: Recording, path: str | os.PathLike[str]) -> Path:
    """Write ``rec`` to ``.parquet`` or ``.csv`` (a CSV with a side-car ``<file>.csv.json`` of metadata), atomically."""
    target = Path(path)
    table = _table(rec)
    meta = json.dumps(rec.meta.to_dict()).encode()
    if target.suffix == ".parquet":
        table = table.replace_schema_metadata({META_KEY: meta})
        with atomic_path(target) as tmp:
            pq.write_table(table, tmp)
    elif target.suffix == ".csv":
        with atomic_path(target) as tmp:
            pacsv.write_csv(table, tmp)
        with atomic_path(target.with_name(target.name + ".json")) as tmp:
            tmp.write_bytes(meta)
    else:
        raise InputError(f"{target}: unknown recording format {target.suffix!r} (use .parquet or .csv)")
    return target


def _from_table(table: pa.Table, meta: RecordingMeta, path: Path) -> Recording:
    names = table.column_names
    if TIME not in names:
        raise InputError(f"{path}: no 'time' column")
    if table.num_rows == 0:
        raise InputError(f"{path}: recording is empty (no samples)")
    labels = None
    if TERRAIN in names:
        col = table.column(TERRAIN)
        if not (pa.types.is_string(col.type) or pa.types.is_large_string(col.type) or pa.types.is_null(col.type)):
            col = col.cast(pa.string())
        labels = np.array(["" if v is None else v for v in col.to_pylist()], dtype=np.str_)
    signal_names = [n for n in names if n not in (TIME, TERRAIN)]
    cols = []
    for name in signal_names:
        col = table.column(name)
        if not (pa.types.is_integer(col.type) or pa.types.is_floating(col.type) or pa.types.is_boolean(col.type)):
            raise InputError(f"{path}: column {name!r} is not numeric ({col.type})")
        if col.null_count:
            raise InputError(f"{path}: column {name!r} has {col.null_count} empty values")
        cols.append(col.to_numpy(zero_copy_only=False).astype(np.float64))
    tcol = table.column(TIME)
    if not (pa.types.is_integer(tcol.type) or pa.types.is_floating(tcol.type)) or tcol.null_count:
        raise InputError(f"{path}: column 'time' must be numeric seconds without gaps in the column")
    time = tcol.to_numpy(zero_copy_only=False).astype(np.float64)
    values = np.column_stack(cols) if cols else np.empty((time.size, 0))
    try:
        return Recording.from_arrays(time, values=values, names=signal_names, labels=labels, meta=meta)
    except RecordingError as err:
        raise InputError(f"{path}: {err}") from None


def read_recording(path: str | os.PathLike[str]) -> Recording:
    """Read and validate one recording; any problem is an :class:`InputError` naming the file."""
    src = Path(path)
    if not src.is_file():
        raise InputError(f"{src}: no such file")
    if src.stat().st_size == 0:
        raise InputError(f"{src}: file is empty")
    meta = RecordingMeta(source=str(src))
    try:
        if src.suffix == ".parquet":
            table = pq.read_table(src)
            raw = (table.schema.metadata or {}).get(META_KEY)
            if raw:
                meta = RecordingMeta.from_dict(json.loads(raw))
        elif src.suffix == ".csv":
            opts = pacsv.ConvertOptions(
                column_types={TERRAIN: pa.string()}, null_values=[""], strings_can_be_null=False
            )
            table = pacsv.read_csv(src, convert_options=opts)
            side = src.with_name(src.name + ".json")
            if side.is_file():
                meta = RecordingMeta.from_dict(json.loads(side.read_text()))
        else:
            raise InputError(f"{src}: unknown recording format {src.suffix!r} (use .parquet or .csv)")
    except InputError:
        raise
    except (pa.ArrowException, OSError, json.JSONDecodeError, UnicodeDecodeError) as err:
        raise InputError(f"{src}: unreadable ({first_line(err)})") from err
    return _from_table(table, meta, src)


def expand_paths(paths: Iterable[str | os.PathLike[str]], suffixes: tuple[str, ...] = RECORDING_SUFFIXES) -> list[Path]:
    """Files as given, folders expanded (recursively, sorted) to the files with one of ``suffixes``."""
    out: list[Path] = []
    for p in map(Path, paths):
        if p.is_dir():
            found = sorted(f for f in p.rglob("*") if f.is_file() and f.suffix in suffixes)
            if not found:
                raise InputError(f"{p}: folder holds no {' or '.join(suffixes)} files")
            out.extend(found)
        elif p.exists():
            out.append(p)
        else:
            raise InputError(f"{p}: no such file or folder")
    return out


def read_recordings(paths: Iterable[str | os.PathLike[str]]) -> list[Recording]:
    """Read every recording named by ``paths`` (files or folders)."""
    return [read_recording(p) for p in expand_paths(paths)]


# ---------------------------------------------------------------------------------------------------- models
MODEL_FORMAT = "proprioterrain-model"
MODEL_FORMAT_VERSION = 1  # a KNN model; version 2 adds an SVM/GBT head (arrays "head.<name>", LightGBM text bytes)
HEAD_FORMAT_VERSION = 2
_HEAD = "head."
_MODEL_ARRAYS = (
    "scale_mean",
    "scale_std",
    "pca_mean",
    "components",
    "explained_variance_ratio",
    "train_features",
    "train_points",
    "train_labels",
)


def _digest(manifest_text: str, arrays: dict[str, np.ndarray]) -> str:
    h = hashlib.sha256(manifest_text.encode())
    for name in sorted(arrays):
        a = np.ascontiguousarray(arrays[name])
        h.update(f"{name}|{a.dtype.str}|{a.shape}".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def save_model(model: TerrainModel, path: str | os.PathLike[str]) -> Path:
    """Write ``model`` as a data-only ``.npz``: arrays plus a JSON manifest and a SHA-256 over both.

    Loading never unpickles; any edit to the arrays or manifest makes the digest check fail.
    """
    target = Path(path)
    arrays = {name: np.asarray(getattr(model, name)) for name in _MODEL_ARRAYS}
    arrays["train_labels"] = arrays["train_labels"].astype(np.int64)
    if model.head is not None:
        arrays.update({_HEAD + name: np.asarray(a) for name, a in model.head.arrays().items()})
    manifest = {
        "format": MODEL_FORMAT,
        "format_version": MODEL_FORMAT_VERSION if model.head is None else HEAD_FORMAT_VERSION,
        "features": list(model.features),
        "signals": model.signals,
        "classes": list(model.classes),
        "window": model.window,
        "window_seconds": model.window_seconds,
        "rate_hz": model.rate_hz,
        "n_neighbors": model.n_neighbors,
        "n_components": model.n_components,
        "novelty_threshold": model.novelty_threshold,
        "params": dict(model.params),
        "info": dict(model.info),
    }
    if model.head is not None:
        manifest.update(classifier=model.classifier, temperature=model.temperature)
    text = json.dumps(manifest, sort_keys=True, allow_nan=True)
    digest = _digest(text, arrays)
    with atomic_path(target) as tmp, tmp.open("wb") as fh:
        payload: dict[str, Any] = {"manifest": np.array(text), "digest": np.array(digest), **arrays}
        np.savez(fh, **payload)
    return target


def load_model(path: str | os.PathLike[str]) -> TerrainModel:
    """Read a model file, refusing anything corrupt, truncated, tampered with or of another format."""
    src = Path(path)
    if not src.is_file():
        raise ModelError(f"{src}: no such model file")
    try:
        with np.load(src, allow_pickle=False) as npz:
            data = {name: npz[name] for name in npz.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, KeyError) as err:
        raise ModelError(f"{src}: not a readable model file ({first_line(err)})") from err
    if "manifest" not in data or "digest" not in data:
        raise ModelError(f"{src}: not a proprioterrain model (no manifest)")
    text = str(data.pop("manifest"))
    digest = str(data.pop("digest"))
    head_arrays = {name[len(_HEAD) :]: data.pop(name) for name in list(data) if name.startswith(_HEAD)}
    if set(data) != set(_MODEL_ARRAYS):
        raise ModelError(f"{src}: model arrays are {sorted(data)}, expected {sorted(_MODEL_ARRAYS)}")
    # the digest covers every array, head included: nothing reaches LightGBM before it is checked
    if _digest(text, {**data, **{_HEAD + k: v for k, v in head_arrays.items()}}) != digest:
        raise ModelError(f"{src}: checksum mismatch: the model file was modified or damaged")
    try:
        manifest = json.loads(text)
        if manifest.get("format") != MODEL_FORMAT:
            raise ModelError(f"{src}: not a proprioterrain model")
        version = manifest.get("format_version")
        if version not in (MODEL_FORMAT_VERSION, HEAD_FORMAT_VERSION):
            raise ModelError(f"{src}: model format version {version} is not supported")
        classifier = str(manifest.get("classifier", "knn")) if version == HEAD_FORMAT_VERSION else "knn"
        if (classifier == "knn") != (not head_arrays):
            raise ModelError(f"{src}: a {classifier} model with {'no' if not head_arrays else 'a'} classifier head")
        head = (
            None
            if classifier == "knn"
            else head_from_arrays(classifier, head_arrays, len(manifest["classes"]), len(manifest["features"]))
        )
        model = TerrainModel(
            features=tuple(manifest["features"]),
            classes=tuple(manifest["classes"]),
            scale_mean=data["scale_mean"].astype(np.float64),
            scale_std=data["scale_std"].astype(np.float64),
            pca_mean=data["pca_mean"].astype(np.float64),
            components=data["components"].astype(np.float64),
            explained_variance_ratio=data["explained_variance_ratio"].astype(np.float64),
            train_features=data["train_features"].astype(np.float64),
            train_points=data["train_points"].astype(np.float64),
            train_labels=data["train_labels"].astype(np.intp),
            n_neighbors=int(manifest["n_neighbors"]),
            novelty_threshold=float(manifest["novelty_threshold"]),
            params=dict(manifest["params"]),
            window=int(manifest["window"]),
            rate_hz=float(manifest["rate_hz"]),
            info=dict(manifest["info"]),
            classifier=classifier,
            head=head,
            temperature=float(manifest.get("temperature", 1.0)),
        )
    except ModelError as err:
        if str(err).startswith(str(src)):
            raise
        raise ModelError(f"{src}: {err}") from None
    except (KeyError, TypeError, ValueError, json.JSONDecodeError) as err:
        raise ModelError(f"{src}: malformed model manifest ({type(err).__name__}: {err})") from None
    recorded = model.params.get("smoothing")
    if recorded is not None:
        try:
            parse_smoothing(str(recorded))
        except InputError as err:
            raise ModelError(f"{src}: the recorded smoothing is not usable ({err})") from None
    k, f = len(model.features), model.components.shape
    if (
        model.scale_mean.shape != (k,)
        or model.scale_std.shape != (k,)
        or f[1:] != (k,)
        or model.train_points.shape[1:] != (f[0],)
        or model.train_features.shape != (model.train_points.shape[0], k)
        or model.train_labels.shape != (model.train_points.shape[0],)
        or model.train_labels.min(initial=0) < 0
        or model.train_labels.max(initial=0) >= len(model.classes)
    ):
        raise ModelError(f"{src}: model arrays are inconsistent with its manifest")
    return model


def load_profiles(path: str | os.PathLike[str] | None = None) -> Profiles:
    """Terrain profiles from a YAML file (:func:`proprioterrain.mobility.parse_profiles`); None: the shipped ones.

    An unreadable or invalid file is one :class:`InputError` line naming it.
    """
    if path is None:
        return default_profiles()
    src = Path(path)
    try:
        text = src.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as err:
        raise InputError(f"{src}: cannot read terrain profiles: {first_line(err)}") from None
    return parse_profiles(text, str(src))
