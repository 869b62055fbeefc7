"""The paper's pipeline: estimator contract, training from recordings, model files that refuse bad use."""

from __future__ import annotations

import json
import zipfile
from pathlib import Path

import numpy as np
import pytest
from sklearn.decomposition import PCA
from sklearn.neighbors import KNeighborsClassifier
from sklearn.pipeline import make_pipeline
from sklearn.preprocessing import StandardScaler

from proprioterrain.errors import ModelError
from proprioterrain.io import load_model, save_model
from proprioterrain.model import TerrainClassifier, TerrainModel, n_components_for, train
from proprioterrain.signals import Recording

from conftest import synthetic_recording


def test_n_components_rule_matches_sklearn() -> None:
    rng = np.random.default_rng(1)
    X = rng.normal(size=(200, 8)) @ rng.normal(size=(8, 8))
    full = PCA(svd_solver="full").fit(X)
    for v in (0.3, 0.5, 0.65, 0.9, 0.99):
        assert n_components_for(full.explained_variance_ratio_, v) == PCA(v, svd_solver="full").fit(X).n_components_


def test_matches_an_sklearn_pipeline_on_the_selected_features() -> None:
    rng = np.random.default_rng(2)
    y = np.repeat(["a", "b", "c"], 100)
    X = rng.normal(size=(300, 10)) + (y[:, None] == "b") * np.linspace(0, 2, 10) - (y[:, None] == "c") * 1.5
    est = TerrainClassifier(n_features=5, variance=0.8, n_neighbors=5).fit(X, y)
    sel = est.selected_
    ref = make_pipeline(StandardScaler(), PCA(0.8, svd_solver="full"), KNeighborsClassifier(5)).fit(X[:, sel], y)
    Xt = rng.normal(size=(200, 10)) * 1.5
    np.testing.assert_array_equal(est.predict(Xt), ref.predict(Xt[:, sel]))
    np.testing.assert_allclose(est.predict_proba(Xt), ref.predict_proba(Xt[:, sel]))


@pytest.fixture
def trained(training_set: list[Recording]) -> TerrainModel:
    return train(training_set, window=9, n_features=6, variance=0.9, n_neighbors=5)


def test_train_records_what_it_needs(trained: TerrainModel, training_set: list[Recording]) -> None:
    assert trained.window == 9 and trained.rate_hz == pytest.approx(16.7)
    assert trained.classes == ("concrete", "grass", "rocks")
    assert len(trained.features) == 6
    assert not any(s.startswith("cmd.") for s in trained.signals)
    assert set(trained.signals) <= set(training_set[0].names)


def test_accurate_on_unseen_synthetic_runs(trained: TerrainModel) -> None:
    test = synthetic_recording(["concrete", "grass", "rocks"], seed=99)
    win = trained.windows(test).training()
    pred, _ = trained.predict_windows(win)
    assert np.mean(pred == win.labels) > 0.9


def test_save_load_round_trip_predicts_identically(trained: TerrainModel, tmp_path: Path) -> None:
    test = synthetic_recording(["rocks", "grass", "concrete"], seed=7)
    path = save_model(trained, tmp_path / "m.npz")
    loaded = load_model(path)
    a, pa = trained.predict_windows(trained.windows(test, stride=1))
    b, pb = loaded.predict_windows(loaded.windows(test, stride=1))
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(pa, pb)
    assert loaded.features == trained.features and loaded.window == trained.window


def _rewrite(path: Path, edit: str) -> None:
    with zipfile.ZipFile(path) as z:
        members = {n: z.read(n) for n in z.namelist()}
    if edit == "manifest":
        arr = np.load(path)["manifest"]
        manifest = json.loads(str(arr))
        manifest["window"] = 20
        import io

        buf = io.BytesIO()
        np.save(buf, np.array(json.dumps(manifest, sort_keys=True)))
        members["manifest.npy"] = buf.getvalue()
    elif edit == "array":
        import io

        pts = np.load(path)["train_points"]
        pts[0, 0] += 1.0
        buf = io.BytesIO()
        np.save(buf, pts)
        members["train_points.npy"] = buf.getvalue()
    with zipfile.ZipFile(path, "w") as z:
        for n, data in members.items():
            z.writestr(n, data)


@pytest.mark.parametrize("damage", ["truncated", "manifest", "array", "garbage", "pickle"])
def test_damaged_model_is_refused(trained: TerrainModel, tmp_path: Path, damage: str) -> None:
    path = save_model(trained, tmp_path / "m.npz")
    if damage == "truncated":
        path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    elif damage == "garbage":
        path.write_bytes(b"not a model at all")
    elif damage == "pickle":
        np.savez(path, manifest=np.array([{"a": 1}], dtype=object))
    else:
        _rewrite(path, damage)
    with pytest.raises(ModelError) as err:
        load_model(path)
    assert str(path) in str(err.value) and "\n" not in str(err.value)


def test_model_refuses_other_signals_or_rate(trained: TerrainModel) -> None:
    rec = synthetic_recording(["grass"], seed=3)
    other = rec.select([n for n in rec.names if n != trained.signals[0]])
    with pytest.raises(ModelError, match="lacks signals the model uses"):
        trained.windows(other)
    fast = synthetic_recording(["grass"], rate=50.0, seed=3)
    with pytest.raises(ModelError, match=r"sampled at 50.00 Hz but the model was trained at 16.70 Hz"):
        trained.windows(fast)


def test_rich_families_train_and_round_trip_through_a_model_file(
    training_set: list[Recording], trained: object, tmp_path: Path
) -> None:
    from proprioterrain.features import FeatureSpec, families_spec
    from proprioterrain.model import TerrainModel, candidate_spec

    assert isinstance(trained, TerrainModel)
    rich = train(training_set, window=9, n_features=12, variance=0.9, n_neighbors=5, families="rich")
    candidates = families_spec(training_set[0].names, "rich")
    assert candidate_spec(training_set, "rich") == candidates
    assert rich.info["candidate_features"] == candidates.names
    assert set(rich.features) <= set(candidates.names)
    assert {n.partition(":")[0] for n in rich.features} - {"energy", "mean"}  # FCQ picked some rich kinds
    assert FeatureSpec.from_names(rich.spec.names) == rich.spec
    # the paper preset is the default, unchanged
    assert train(training_set, window=9, n_features=6, variance=0.9, families="paper").features == trained.features
    loaded = load_model(save_model(rich, tmp_path / "rich.npz"))
    assert loaded.features == rich.features and loaded.spec == rich.spec
    test = synthetic_recording(["rocks", "grass", "concrete"], seed=7)
    a, pa = rich.predict_windows(rich.windows(test, stride=1))
    b, pb = loaded.predict_windows(loaded.windows(test, stride=1))
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(pa, pb)
    win = rich.windows(synthetic_recording(["concrete", "grass", "rocks"], seed=99)).training()
    assert np.mean(rich.predict_windows(win)[0] == win.labels) > 0.9
