"""Recordings: validation, Parquet/CSV round trips and one-line errors for bad files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from proprioterrain.cli import main
from proprioterrain.errors import InputError
from proprioterrain.io import read_recording, read_recordings, write_recording
from proprioterrain.signals import Recording, RecordingError, RecordingMeta

from conftest import synthetic_recording


@pytest.mark.parametrize("suffix", [".parquet", ".csv"])
def test_round_trip(tmp_path: Path, suffix: str) -> None:
    rec = synthetic_recording(["concrete", "grass"], seconds_each=3)
    rec = rec.with_labels(np.where(np.arange(len(rec)) < 5, "", rec.labels))  # some unlabelled samples
    path = write_recording(rec, tmp_path / f"run{suffix}")
    back = read_recording(path)
    assert back.names == rec.names
    np.testing.assert_array_equal(back.time, rec.time)
    np.testing.assert_array_equal(back.values, rec.values)
    assert back.labels is not None and back.labels.tolist() == rec.labels.tolist()
    assert back.meta.rate_hz == rec.meta.rate_hz and back.meta.speed == 1.0
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []  # no temp files left


def test_folder_expansion(tmp_path: Path) -> None:
    for i in range(3):
        write_recording(synthetic_recording(seconds_each=2, seed=i), tmp_path / "sub" / f"r{i}.parquet")
    recs = read_recordings([tmp_path])
    assert [r.meta.source for r in recs] == ["synthetic-0", "synthetic-1", "synthetic-2"]


@pytest.mark.parametrize(
    ("time", "message"),
    [([0.0, 0.1, 0.1], "duplicate time at sample 2"), ([0.0, 0.2, 0.1], "non-monotonic time at sample 2")],
)
def test_time_must_increase(time: list[float], message: str) -> None:
    with pytest.raises(RecordingError, match=message):
        Recording.from_arrays(time, {"a": [1.0, 2.0, 3.0]})


def test_nan_is_refused_with_position() -> None:
    with pytest.raises(RecordingError, match=r"signal 'a' is nan at sample 1 \(t=0.100 s\)"):
        Recording.from_arrays([0.0, 0.1], {"a": [1.0, np.nan]})


def test_empty_is_refused() -> None:
    with pytest.raises(RecordingError, match="empty"):
        Recording.from_arrays([], {"a": []})


def test_gaps_and_segments() -> None:
    rec = Recording.from_arrays([0, 0.1, 0.2, 0.6, 0.7], {"a": [1, 2, 3, 4, 5]}, meta=RecordingMeta(rate_hz=10))
    assert rec.gaps().tolist() == [3]
    assert list(rec.segments()) == [(0, 3), (3, 5)]


def _write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


BAD_CSV = {
    "non_monotonic.csv": ("time,a\n0,1\n0.2,2\n0.1,3\n", "non-monotonic time"),
    "duplicate.csv": ("time,a\n0,1\n0.1,2\n0.1,3\n", "duplicate time"),
    "text_column.csv": ("time,a\n0,x\n0.1,y\n", "column 'a' is not numeric"),
    "no_time.csv": ("t,a\n0,1\n", "no 'time' column"),
    "nan.csv": ("time,a\n0,1\n0.1,nan\n", "NaN/inf are not accepted"),
    "inf.csv": ("time,a\n0,1\n0.1,inf\n", "is inf at sample 1"),
    "missing_value.csv": ("time,a\n0,1\n0.1,\n", "column 'a' has 1 empty values"),
    "header_only.csv": ("time,a\n", "empty"),
    "empty.csv": ("", "file is empty"),
}


@pytest.mark.parametrize("name", sorted(BAD_CSV))
def test_bad_recording_files_give_one_line(tmp_path: Path, name: str, capsys: pytest.CaptureFixture[str]) -> None:
    text, message = BAD_CSV[name]
    path = _write(tmp_path / name, text)
    with pytest.raises(InputError, match=message):
        read_recording(path)
    model = tmp_path / "m.npz"
    code = main(["train", str(path), "--model", str(model)])
    err = capsys.readouterr().err
    assert code == 2
    assert str(path) in err and message.split()[0] in err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert not model.exists()


def test_corrupt_parquet(tmp_path: Path) -> None:
    path = write_recording(synthetic_recording(seconds_each=2), tmp_path / "r.parquet")
    path.write_bytes(path.read_bytes()[:100])
    with pytest.raises(InputError, match="unreadable"):
        read_recording(path)
