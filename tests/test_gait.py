"""Gait-aware windows: touchdowns from the contact signal, whole-cycle windows, speed-invariant features, model
files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from proprioterrain.errors import InputError
from proprioterrain.features import FeatureSpec, heading_dependent, parse_feature_name
from proprioterrain.gait import GaitWindowing, gait_window_features, touchdowns
from proprioterrain.io import load_model, save_model
from proprioterrain.model import train
from proprioterrain.signals import Recording

from conftest import TERRAIN_STYLE, synthetic_recording, with_gait

RATE = 16.7


def trot(cycle: int, cycles: int, *, start_lost: int = 3) -> np.ndarray:
    """A contact signal: ``start_lost`` samples in the air, then ``cycles`` cycles of ``cycle`` samples, each
    starting with its touchdown and half of it on the ground (1 made, 2 lost)."""
    one = np.where(np.arange(cycle) < cycle // 2, 1.0, 2.0)
    return np.concatenate([np.full(start_lost, 2.0), np.tile(one, cycles)])


def test_touchdowns_of_a_known_cadence() -> None:
    """Cycles of 6 samples after 3 airborne ones: a touchdown at 3, 9, 15 …; standing (all made) has none."""
    contact = trot(6, 10)
    np.testing.assert_array_equal(touchdowns(contact), 3 + 6 * np.arange(10))
    noisy = contact + np.random.default_rng(0).normal(0, 0.1, contact.size)  # a float contact still rounds
    np.testing.assert_array_equal(touchdowns(noisy), 3 + 6 * np.arange(10))
    assert touchdowns(np.ones(50)).size == 0
    assert touchdowns(trot(6, 3, start_lost=0)).tolist() == [6, 12]  # the first sample's predecessor is unknown


def gait_run(cycle: int, cycles: int, amplitude: float, offset: float) -> Recording:
    """One signal ``offset + amplitude·sin`` that goes through one period per gait cycle of ``cycle`` samples."""
    contact = trot(cycle, cycles, start_lost=0)
    k = np.arange(contact.size)
    x = offset + amplitude * np.sin(2 * np.pi * k / cycle)
    return Recording.from_arrays(
        k / RATE,
        {"joint.fl_kn.load": x, "foot.fl.contact": contact, "body.vel_body.linear.x": np.full(k.size, cycle / 10.0),
         "body.vel_body.linear.y": np.zeros(k.size)},
        labels=np.full(k.size, "grass"),
    )  # fmt: skip


@pytest.mark.parametrize("cycle", [6, 12])
def test_gait_window_features_do_not_change_with_cadence(cycle: int) -> None:
    """One cycle of A·sin over L samples has Σ (x − x̄)² = A²L/2 (L ≥ 3), so the energy per sample is A²/2 and
    the mean the offset at any cadence; the energy per cycle is A²L/2 and the cadence 1/L touchdowns per sample."""
    amplitude, offset = 3.0, 20.0
    rec = gait_run(cycle, 8, amplitude, offset)
    spec = FeatureSpec(
        energy=("joint.fl_kn.load",), mean=("joint.fl_kn.load",), other=(("cadence", "foot.fl.contact"),)
    )
    per_sample = gait_window_features(rec, spec, GaitWindowing(energy_per="sample"), RATE)
    assert len(per_sample) == 6  # 8 cycles from sample 0: 7 touchdowns seen → 6 one-cycle windows
    np.testing.assert_allclose(per_sample.X[:, 0], amplitude**2 / 2, rtol=1e-12)
    np.testing.assert_allclose(per_sample.X[:, 1], offset, rtol=1e-12)
    np.testing.assert_allclose(per_sample.X[:, 2], 1 / cycle, rtol=1e-12)
    per_cycle = gait_window_features(rec, spec, GaitWindowing(cycles=2, energy_per="cycle"), RATE)
    assert len(per_cycle) == 5
    np.testing.assert_allclose(per_cycle.X[:, 0], amplitude**2 * cycle / 2, rtol=1e-12)  # 2 cycles' A²L, / 2 cycles
    # per metre: speed cycle/10 m/s over L samples at RATE Hz walks L²/(10·RATE) m
    per_metre = gait_window_features(rec, spec, GaitWindowing(energy_per="metre"), RATE)
    np.testing.assert_allclose(per_metre.X[:, 0], amplitude**2 * cycle / 2 / (cycle**2 / (10 * RATE)), rtol=1e-9)
    # windows end on the sample before the touchdown that completes them, and hold exactly one cycle
    np.testing.assert_array_equal(per_sample.end, cycle * np.arange(2, 8) - 1)


def test_long_windows_are_not_formed() -> None:
    rec = gait_run(12, 5, 1.0, 0.0)
    spec = FeatureSpec(energy=("joint.fl_kn.load",))
    assert len(gait_window_features(rec, spec, GaitWindowing(max_samples=11), RATE)) == 0
    assert len(gait_window_features(rec, spec, GaitWindowing(max_samples=12), RATE)) == 3


def test_bad_windowing_is_one_line() -> None:
    with pytest.raises(InputError, match="foot"):
        GaitWindowing(foot="xx")
    with pytest.raises(InputError, match="energy_per"):
        GaitWindowing(energy_per="second")
    with pytest.raises(InputError, match="cycles"):
        GaitWindowing(cycles=0)


def test_gait_model_file_records_the_windowing(tmp_path: Path) -> None:
    """The windowing is data in the model file; the loaded model makes the same windows and predictions."""
    recs = [with_gait(synthetic_recording([t], seed=s), seed=s) for s, t in enumerate(TERRAIN_STYLE)]
    gait = GaitWindowing(cycles=2, energy_per="metre", max_samples=30)
    model = train(recs, n_features=8, variance=0.9, gait=gait, speed_features=True)
    assert model.gait == gait and model.window == 30
    assert "cadence:foot.fl.contact" in model.info["candidate_features"]
    assert {"foot.fl.contact", "body.vel_body.linear.x"} <= set(model.signals)
    loaded = load_model(save_model(model, tmp_path / "gait.npz"))
    assert loaded.gait == gait
    test = with_gait(synthetic_recording(["grass", "rocks"], seed=9), seed=9)
    a, b = model.windows(test), loaded.windows(test)
    np.testing.assert_array_equal(model.predict_windows(a)[0], loaded.predict_windows(b)[0])
    assert np.mean(model.predict_windows(a)[0] == a.labels) > 0.6
    with pytest.raises(InputError, match="stride"):
        model.windows(test, stride=1)


def test_train_cli_gait_option(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from proprioterrain.cli import main
    from proprioterrain.io import write_recording

    for s, t in enumerate(TERRAIN_STYLE):
        write_recording(with_gait(synthetic_recording([t], seed=s), seed=s), tmp_path / "train" / f"{t}.parquet")
    model = tmp_path / "m.npz"
    args = ["train", str(tmp_path / "train"), "--model", str(model), "--features", "6", "--variance", "0.9"]
    assert main([*args, "--gait", "2:metre:hr", "--speed-features"]) == 0
    assert load_model(model).gait == GaitWindowing(foot="hr", cycles=2, energy_per="metre")
    assert any(heading_dependent(parse_feature_name(f)[1]) for f in load_model(model).info["candidate_features"])
    assert main([*args, "--heading-free"]) == 0
    candidates = [parse_feature_name(f)[1] for f in load_model(model).info["candidate_features"]]
    assert candidates and not any(heading_dependent(s) for s in candidates)
    capsys.readouterr()
    assert main([*args, "--gait", "2:hourly"]) == 2
    err = capsys.readouterr().err.strip()
    assert "energy_per" in err and len(err.splitlines()) == 1
