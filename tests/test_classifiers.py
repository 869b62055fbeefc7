"""The SVM and LightGBM heads: libsvm's decisions in NumPy, temperature calibration, ECE, safe model files."""

from __future__ import annotations

import pickle
import zipfile
from pathlib import Path

import numpy as np
import pytest
from sklearn.svm import SVC

from proprioterrain.classifiers import (
    EnsembleHead,
    GBTHead,
    fit_gbt,
    fit_svm,
    fit_temperature,
    head_from_arrays,
    ovr_scores,
    softmax,
)
from proprioterrain.errors import ModelError
from proprioterrain.evaluation import calibration_curve, expected_calibration_error
from proprioterrain.io import load_model, save_model
from proprioterrain.model import TerrainClassifier, TerrainModel, log_mask, train

from conftest import TERRAIN_STYLE, synthetic_recording


def blobs(n_classes: int, n: int = 120, d: int = 6, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Overlapping Gaussian classes (so the SVM has many support vectors of every class)."""
    rng = np.random.default_rng(seed)
    y = np.arange(n) % n_classes
    X = rng.normal(0, 1, (n, d)) + 1.2 * np.eye(n_classes, d)[y]
    return X, y


@pytest.mark.parametrize("n_classes", [2, 3, 5])
def test_numpy_svm_equals_libsvm_decision_values(n_classes: int) -> None:
    X, y = blobs(n_classes)
    Xt = np.random.default_rng(1).normal(0, 1.5, (40, X.shape[1]))
    head = fit_svm(X, y, C=3.0, gamma=0.2)
    svc = SVC(C=3.0, gamma=0.2, kernel="rbf", decision_function_shape="ovo").fit(X, y)
    ours = head.decision(Xt)
    theirs = svc.decision_function(Xt).reshape(len(Xt), -1)
    if n_classes == 2:  # scikit-learn reports the binary decision positive for class 1, libsvm for class 0
        theirs = -theirs
    np.testing.assert_allclose(ours, theirs, rtol=0, atol=1e-12)
    if n_classes > 2:
        # labels: argmax of the one-vs-rest scores, scikit-learn's break_ties=True rule (not the bare vote count)
        ovr = SVC(C=3.0, gamma=0.2, kernel="rbf", decision_function_shape="ovr", break_ties=True).fit(X, y)
        np.testing.assert_allclose(head.scores(Xt), ovr.decision_function(Xt), rtol=0, atol=1e-12)
        np.testing.assert_array_equal(head.scores(Xt).argmax(axis=1), ovr.predict(Xt))
    else:
        np.testing.assert_array_equal(head.scores(Xt).argmax(axis=1), svc.predict(Xt))


def test_ovr_scores_by_hand() -> None:
    """Pairs (0,1) (0,2) (1,2) with decisions 1, −2, 0.5 vote for 0, 2 and 1; the confidence sums are 1 − 2 = −1
    (class 0), −1 + 0.5 = −0.5 (class 1) and 2 − 0.5 = 1.5 (class 2), each squashed as c / (3(|c| + 1))."""
    got = ovr_scores(np.array([[1.0, -2.0, 0.5]]), 3)
    np.testing.assert_allclose(got[0], [1 - 1 / 6, 1 - 1 / 9, 1 + 0.2])


def test_temperature_recovers_the_generating_one() -> None:
    """Labels drawn from softmax(s / 2.5): the NLL-optimal temperature is 2.5 up to sampling noise."""
    rng = np.random.default_rng(5)
    scores = rng.normal(0, 4, (20000, 4))
    p = softmax(scores, 2.5)
    y = (rng.random(len(p))[:, None] > np.cumsum(p, axis=1)).sum(axis=1)
    assert fit_temperature(scores, y) == pytest.approx(2.5, rel=0.05)


def test_ece_by_hand() -> None:
    # bins of width 1/15: confidences 0.9, 0.9 (one right) in (13/15, 14/15], bin 13; 0.62 (right) in
    # (9/15, 10/15], bin 9: ECE = |0.5 − 0.9|·2/3 + |1 − 0.62|·1/3
    proba = np.array([[0.9, 0.1], [0.1, 0.9], [0.62, 0.38]])
    y = np.array([0, 0, 0])
    assert expected_calibration_error(proba, y) == pytest.approx(0.4 * 2 / 3 + 0.38 / 3)
    conf, acc, count = calibration_curve(proba, y)
    assert count[13] == 2 and count[9] == 1 and count.sum() == 3
    assert acc[13] == 0.5 and conf[9] == pytest.approx(0.62)
    assert expected_calibration_error(np.eye(3), np.arange(3)) == 0.0


def test_gbt_text_header_must_match_the_model() -> None:
    X, y = blobs(3, n=90)
    head, rounds = fit_gbt(X, y, n_classes=3, learning_rate=0.1, num_leaves=7, n_rounds=20)
    assert rounds == 20 and head.scores(X).shape == (90, 3)
    with pytest.raises(ModelError, match="LightGBM model text says 3 classes"):
        GBTHead(head.text, 4, X.shape[1])
    with pytest.raises(ModelError, match="features"):
        GBTHead(head.text.replace("max_feature_idx=5", "max_feature_idx=9"), 3, X.shape[1])


def test_gbt_one_row_scores_equal_lightgbm_predict() -> None:
    """The one-row fast path (streaming) gives LightGBM's own raw scores, bit for bit, and checks its input."""
    import lightgbm as lgb

    X, y = blobs(4, n=120)
    head, _ = fit_gbt(X, y, n_classes=4, learning_rate=0.1, num_leaves=7, n_rounds=30)
    booster = lgb.Booster(model_str=head.text)
    want = booster.predict(X, raw_score=True, num_threads=1)
    for i in range(0, 120, 7):
        assert np.array_equal(head.scores(X[i]), want[i : i + 1])
    assert np.array_equal(head.scores(X), want)
    with pytest.raises(ModelError, match="features"):
        head.scores(X[0, :-1])


# ---------------------------------------------------------------------------------------------------- models
@pytest.fixture(scope="module")
def recordings() -> list:
    return [synthetic_recording([t], seed=s) for s, t in enumerate(TERRAIN_STYLE)] + [
        synthetic_recording([t], seed=10 + s) for s, t in enumerate(TERRAIN_STYLE)
    ]


@pytest.fixture(scope="module", params=["svm", "gbt", "ens"])
def head_model(request: pytest.FixtureRequest, recordings: list) -> TerrainModel:
    return train(
        recordings,
        window=9,
        n_features=12,
        variance=0.9,
        families="rich",
        classifier=request.param,
        classifier_params={"n_rounds": 60},
    )


def test_head_model_records_classifier_and_calibration(head_model: TerrainModel, recordings: list) -> None:
    assert head_model.head is not None and head_model.params["classifier"] == head_model.classifier
    assert head_model.params["log_energy"] is True and log_mask(head_model.features).any()
    assert 0.01 < head_model.temperature < 100 and head_model.temperature != 1.0  # fitted on held-out recordings
    win = head_model.windows(recordings).training()
    labels, proba = head_model.predict_windows(win)
    np.testing.assert_allclose(proba.sum(axis=1), 1.0)
    assert np.mean(labels == win.labels) > 0.9


def test_save_load_predicts_identically(head_model: TerrainModel, recordings: list, tmp_path: Path) -> None:
    path = save_model(head_model, tmp_path / "m.npz")
    loaded = load_model(path)
    assert loaded.classifier == head_model.classifier and loaded.temperature == head_model.temperature
    assert dict(loaded.params) == dict(head_model.params)
    win = head_model.windows(recordings, stride=3)
    a, pa = head_model.predict_windows(win)
    b, pb = loaded.predict_windows(win)
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(pa, pb)


def _rewrite(src: Path, dst: Path, edit: dict) -> None:
    with np.load(src, allow_pickle=False) as npz:
        data = {k: npz[k] for k in npz.files}
    data.update(edit)
    with dst.open("wb") as fh:
        np.savez(fh, **data)


def test_tampered_truncated_and_pickled_files_are_refused(head_model: TerrainModel, tmp_path: Path) -> None:
    path = save_model(head_model, tmp_path / "m.npz")
    with np.load(path, allow_pickle=False) as npz:
        names = [n for n in npz.files if n.startswith("head.")]
        first = npz[names[0]].copy()
    assert names
    flipped = first.copy()
    flipped.flat[0] = flipped.flat[0] + 1
    _rewrite(path, tmp_path / "tampered.npz", {names[0]: flipped})
    truncated = tmp_path / "truncated.npz"
    truncated.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    pickled = tmp_path / "pickled.npz"
    pickled.write_bytes(pickle.dumps(head_model.params))
    objects = tmp_path / "objects.npz"
    _rewrite(path, objects, {names[0]: np.array([{"x": 1}], dtype=object)})
    for bad, why in [
        (tmp_path / "tampered.npz", "checksum mismatch"),
        (truncated, "not a readable model file"),
        (pickled, "not a readable model file"),
        (objects, "not a readable model file"),
    ]:
        with pytest.raises(ModelError, match=why) as err:
            load_model(bad)
        assert "\n" not in str(err.value) and str(bad) in str(err.value)
    assert zipfile.is_zipfile(path)


def test_estimator_heads_fit_on_a_matrix() -> None:
    X, y = blobs(3, n=150, d=8)
    for classifier in ("svm", "gbt", "ens"):
        est = TerrainClassifier(n_features=6, variance=0.9, classifier=classifier, n_rounds=30).fit(X, y)
        assert est.model_.classifier == classifier and len(est.model_.features) == 6
        assert np.mean(est.predict(X) == y) > 0.7
        np.testing.assert_allclose(est.predict_proba(X).sum(axis=1), 1.0)


def test_extend_keeps_the_head_and_its_hyperparameters(head_model: TerrainModel) -> None:
    from proprioterrain.model import extend

    new = [synthetic_recording(["concrete"], seed=30), synthetic_recording(["grass"], seed=31)]
    grown = extend(head_model, new)
    assert grown.classifier == head_model.classifier and grown.features == head_model.features
    assert {k: v for k, v in grown.params.items() if k != "rounds_used"} == {
        k: v for k, v in head_model.params.items() if k != "rounds_used"
    }
    assert grown.info["n_train_windows"] > head_model.info["n_train_windows"]
    win = grown.windows(new).training()
    labels, _ = grown.predict_windows(win)
    assert np.mean(labels == win.labels) > 0.9


def test_inner_split_keeps_groups_whole_or_falls_back_to_rows() -> None:
    from proprioterrain.model import inner_split

    y = np.repeat([0, 1, 2], 40)
    groups = np.repeat(np.arange(12), 10)  # four groups per class
    mask = inner_split(y, groups)
    assert mask is not None and 0 < (~mask).sum() < mask.sum()
    for g in np.unique(groups):
        assert len(set(mask[groups == g].tolist())) == 1  # a group is wholly on one side
    assert set(y[mask].tolist()) == {0, 1, 2}
    one_each = np.repeat([0, 1, 2], 40)  # one group per class: rows split instead, still stratified
    rows = inner_split(y, one_each)
    assert rows is not None and set(y[~rows].tolist()) == {0, 1, 2}
    assert inner_split(np.array([0, 0, 1, 1])) is None  # too small to hold anything out


def test_ensemble_averages_its_heads_calibrated_probabilities() -> None:
    X, y = blobs(3, n=150, d=8, seed=3)
    est = TerrainClassifier(n_features=6, variance=0.9, classifier="ens", n_rounds=30).fit(X, y)
    head = est.model_.head
    assert isinstance(head, EnsembleHead)
    Z = est.model_.standardise(X[:, est.selected_])
    # each head at its own temperature, averaged, then the ensemble's own temperature on the log of that
    average = 0.5 * (
        softmax(head.svm.scores(Z), head.svm_temperature) + softmax(head.gbt.scores(Z), head.gbt_temperature)
    )
    expected = average ** (1 / est.model_.temperature)
    expected /= expected.sum(axis=1, keepdims=True)
    np.testing.assert_allclose(est.predict_proba(X), expected, rtol=0, atol=1e-12)
    assert head.svm_temperature != 1.0 and head.gbt_temperature != 1.0  # both calibrated on the inner split
    assert est.model_.params["C"] == 10.0 and est.model_.params["rounds_used"] >= 1


def test_ensemble_file_without_its_temperatures_is_refused(tmp_path: Path) -> None:
    X, y = blobs(3, n=120, d=6)
    est = TerrainClassifier(n_features=5, variance=0.9, classifier="ens", n_rounds=20).fit(X, y)
    arrays = est.model_.head.arrays()
    assert {"svm.support_vectors", "gbt.lightgbm_text", "temperatures"} <= set(arrays)
    with pytest.raises(ModelError, match="temperatures"):
        head_from_arrays("ens", {k: v for k, v in arrays.items() if k != "temperatures"}, 3, 5)
    with pytest.raises(ModelError, match="temperatures"):
        head_from_arrays("ens", {**arrays, "temperatures": np.array([1.0, -1.0])}, 3, 5)
