"""FCQSelector: scikit-learn conformance, agreement with mrmr_selection, and hand-checkable cases."""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest
from numpy.typing import NDArray
from scipy.stats import f_oneway
from sklearn.datasets import make_classification
from sklearn.feature_selection import f_classif
from sklearn.neighbors import KNeighborsClassifier
from sklearn.pipeline import make_pipeline

from proprioterrain.errors import InputError
from proprioterrain.selection import FCQSelector, fcq_ranking

REPO = Path(__file__).resolve().parents[1]


# ---------------------------------------------------------------------------------------------------------------
# Oracle: mrmr_selection's mrmr_classif on generated data sets


def _require_mrmr() -> None:
    if importlib.util.find_spec("mrmr") is None:  # find_spec does not import it (it would mute all warnings)
        reason = "mrmr_selection (the test extra) is not installed"
        if os.environ.get("CI") == "true":
            pytest.fail(reason)
        pytest.skip(reason)


def _latent_windows(n: int, p: int, n_classes: int, seed: int) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """Correlated columns from shared class-dependent factors, half squared, with large offsets and scales."""
    rng = np.random.default_rng(seed)
    y = rng.integers(0, n_classes, n)
    latent = rng.normal(scale=0.6, size=(n_classes, 8))[y] + rng.normal(size=(n, 8))
    X = latent @ (rng.normal(size=(8, p)) * (rng.random((8, p)) < 0.3)) + rng.normal(size=(n, p))
    X[:, : p // 2] **= 2
    return X * rng.uniform(0.01, 100.0, p) + rng.normal(scale=1000.0, size=p), y


def _classification(n: int, p: int, informative: int, redundant: int, classes: int, seed: int) -> Any:
    return make_classification(
        n_samples=n,
        n_features=p,
        n_informative=informative,
        n_redundant=redundant,
        n_classes=classes,
        n_clusters_per_class=1,
        random_state=seed,
    )


ORACLE_SETS: dict[str, tuple[Any, int]] = {
    "binary-30": (_classification(500, 30, 5, 5, 2, 0), 10),
    "3class-60": (_classification(2000, 60, 8, 12, 3, 1), 22),
    "5class-40": (_classification(1500, 40, 6, 10, 5, 2), 15),
    "4class-100": (_classification(800, 100, 10, 20, 4, 3), 25),
    "3class-25-all": (_classification(3000, 25, 4, 6, 3, 4), 25),
    "latent-offsets": (_latent_windows(4000, 80, 3, 5), 22),
}

# Runs in its own interpreter: importing mrmr installs a global warnings.filterwarnings("ignore").
_ORACLE_SCRIPT = """
import json, sys
import numpy as np, pandas as pd
import mrmr
out = {}
for name, path, k in json.loads(sys.argv[1]):
    data = np.load(path)
    X = pd.DataFrame(data["X"], columns=[f"f{i}" for i in range(data["X"].shape[1])])
    y = pd.Series(data["y"], index=X.index)
    picks, relevance, redundancy = mrmr.mrmr_classif(X=X, y=y, K=k, n_jobs=1, show_progress=False,
                                                     return_scores=True)
    scores = [float(relevance[picks[0]])]
    for i, pick in enumerate(picks[1:], start=1):
        mean = float(redundancy.loc[pick, picks[:i]].mean())
        scores.append(0.0 if mean == 1.0 else float(relevance[pick]) / mean)
    out[name] = {"ranking": [int(c[1:]) for c in picks], "scores": scores,
                 "relevance": [[int(c[1:]), float(v)] for c, v in relevance.items()]}
print(json.dumps(out))
"""


@pytest.fixture(scope="module")
def mrmr_results(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """mrmr_classif's ranking, per-step scores and relevance for every oracle set (one subprocess)."""
    _require_mrmr()
    folder = tmp_path_factory.mktemp("mrmr")
    jobs = []
    for name, ((X, y), k) in ORACLE_SETS.items():
        path = folder / f"{name}.npz"
        np.savez(path, X=X, y=y)
        jobs.append([name, str(path), k])
    one_thread = {name: "1" for name in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")}
    done = subprocess.run(
        [sys.executable, "-c", _ORACLE_SCRIPT, json.dumps(jobs)],
        capture_output=True,
        text=True,
        check=False,
        env={**os.environ, **one_thread},  # many threads on shared cores make mrmr several times slower
    )
    assert done.returncode == 0, done.stderr
    result: dict[str, Any] = json.loads(done.stdout)
    return result


@pytest.mark.parametrize("name", list(ORACLE_SETS))
def test_ranking_matches_mrmr_classif(name: str, mrmr_results: dict[str, Any]) -> None:
    (X, y), k = ORACLE_SETS[name]
    expected = mrmr_results[name]
    selector = FCQSelector(n_features=k).fit(X, y)
    assert selector.ranking_.tolist() == expected["ranking"]
    np.testing.assert_allclose(selector.scores_, expected["scores"], rtol=1e-9)
    columns, relevance = zip(*expected["relevance"], strict=True)  # mrmr reports the columns with F > 0
    # f_classif's uncentred sums lose digits on large offsets ("latent-offsets": ~5e-9); ours are centred.
    np.testing.assert_allclose(selector.relevance_[list(columns)], relevance, rtol=1e-7)


# ---------------------------------------------------------------------------------------------------------------
# Hand-checkable cases


def _signal(n: int = 600, seed: int = 0) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """Six independent columns whose class signal grows with the column index (0 = pure noise)."""
    rng = np.random.default_rng(seed)
    y = rng.integers(0, 3, n)
    X = rng.normal(size=(n, 6)) + np.outer(y, np.arange(6) * 0.2)
    return X, y


def test_relevance_is_anova_f_and_first_pick_is_its_argmax() -> None:
    X, y = _signal()
    selector = FCQSelector(n_features=3).fit(X, y)
    by_scipy = [f_oneway(*(X[y == c, j] for c in range(3))).statistic for j in range(6)]
    np.testing.assert_allclose(selector.relevance_, by_scipy, rtol=1e-9)
    np.testing.assert_allclose(selector.relevance_, f_classif(X, y)[0], rtol=1e-9)
    assert selector.ranking_[0] == int(np.argmax(by_scipy)) == 5
    assert selector.scores_[0] == pytest.approx(by_scipy[5], rel=1e-9)


def test_relevance_stays_exact_on_large_offsets() -> None:
    (X, y), _ = ORACLE_SETS["latent-offsets"]
    by_scipy = [f_oneway(*(X[y == c, j] for c in range(3))).statistic for j in range(X.shape[1])]
    np.testing.assert_allclose(FCQSelector(n_features=1).fit(X, y).relevance_, by_scipy, rtol=1e-12)


def test_second_pick_trades_relevance_for_redundancy() -> None:
    rng = np.random.default_rng(1)
    a, b = rng.integers(0, 2, (2, 2000))
    y = 2 * a + b  # four classes from two independent factors
    strong = a + rng.normal(scale=0.5, size=y.size)
    near_copy = strong + rng.normal(scale=0.1, size=y.size)  # nearly as relevant, very redundant
    other = b + rng.normal(scale=0.8, size=y.size)  # less relevant, hardly correlated with `strong`
    X = np.column_stack([near_copy, other, strong])
    F = f_classif(X, y)[0]
    assert F[2] > F[0] > F[1]
    selector = FCQSelector(n_features=3).fit(X, y)
    assert selector.ranking_.tolist() == [2, 1, 0]
    r = np.abs(np.corrcoef(X, rowvar=False))
    assert r[1, 2] < 0.001 and r[0, 1] < 0.001 and r[0, 2] > 0.9  # independent factors: the floor applies
    assert selector.scores_[1] == pytest.approx(F[1] / 0.001, rel=1e-9)
    assert selector.scores_[2] == pytest.approx(F[0] / ((r[0, 2] + 0.001) / 2), rel=1e-9)


def test_constant_column_is_never_selected() -> None:
    X, y = _signal()
    X[:, 5] = 3.7  # was the most relevant column
    with pytest.warns(UserWarning, match="only 5 are usable"):
        selector = FCQSelector(n_features=6).fit(X, y)
    assert 5 not in selector.ranking_
    assert sorted(selector.ranking_.tolist()) == [0, 1, 2, 3, 4]
    assert selector.relevance_[5] == 0.0


def test_exact_duplicate_is_never_picked_after_its_twin() -> None:
    X, y = _signal()
    X = np.column_stack([X, X[:, 4], X[:, 5]])  # 6 duplicates 4, 7 duplicates 5 (the best column)
    with pytest.warns(UserWarning, match="only 6 are usable"):
        selector = FCQSelector(n_features=8).fit(X, y)
    assert selector.ranking_[0] == 5
    assert sorted(selector.ranking_.tolist()) == [0, 1, 2, 3, 4, 5]
    assert selector.relevance_[7] == selector.relevance_[5] > 0
    # The duplicates change nothing: same ranking as without them.
    assert selector.ranking_.tolist() == fcq_ranking(X[:, :6], y)[0].tolist()


def test_duplicate_before_its_twin_is_the_one_kept() -> None:
    X, y = _signal()
    X = np.column_stack([X[:, 5], X])  # column 0 == column 6
    ranking, _, _ = fcq_ranking(X, y)
    assert ranking[0] == 0
    assert 6 not in ranking


def test_more_features_than_columns_warns_and_keeps_all() -> None:
    X, y = _signal()
    with pytest.warns(UserWarning, match="asked for 10 features but only 6 are usable"):
        selector = FCQSelector(n_features=10).fit(X, y)
    assert sorted(selector.ranking_.tolist()) == list(range(6))
    assert selector.get_support().all()


def test_full_ranking_without_k_does_not_warn_and_prefixes_are_selections() -> None:
    X, y = _classification(1000, 30, 5, 8, 3, 7)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        full, full_scores, _ = fcq_ranking(X, y)
    assert sorted(full.tolist()) == list(range(30))
    for k in (1, 4, 12):
        selector = FCQSelector(n_features=k).fit(X, y)
        assert selector.ranking_.tolist() == full[:k].tolist()
        np.testing.assert_array_equal(selector.scores_, full_scores[:k])


def test_memory_layout_and_container_do_not_change_the_result() -> None:
    X, y = _classification(1000, 30, 5, 8, 3, 8)
    reference = FCQSelector(n_features=10).fit(X, y)
    for variant in (np.asfortranarray(X), pd.DataFrame(X), X[:, ::-1].copy()[:, ::-1]):
        selector = FCQSelector(n_features=10).fit(variant, y)
        np.testing.assert_array_equal(selector.ranking_, reference.ranking_)
        np.testing.assert_allclose(selector.scores_, reference.scores_, rtol=1e-12)


def test_transform_returns_the_selected_columns_and_names() -> None:
    X, y = _signal()
    frame = pd.DataFrame(X, columns=[f"s{j}" for j in range(6)])
    selector = FCQSelector(n_features=3).fit(frame, y)
    kept = sorted(selector.ranking_.tolist())
    np.testing.assert_array_equal(selector.transform(frame), X[:, kept])
    assert selector.feature_names_in_.tolist() == list(frame.columns)
    assert selector.get_feature_names_out().tolist() == [f"s{j}" for j in kept]
    assert selector.n_features_in_ == 6


def test_works_in_a_pipeline_with_string_labels() -> None:
    X, y = _signal()
    labels = np.array(["grass", "gravel", "snow"])[y]
    pipeline = make_pipeline(FCQSelector(n_features=2), KNeighborsClassifier()).fit(X, labels)
    assert pipeline[0].ranking_.tolist() == FCQSelector(n_features=2).fit(X, y).ranking_.tolist()
    assert set(pipeline.predict(X[:20])) <= set(labels)


@pytest.mark.parametrize("bad", [0, -3, 2.5, True, "22"])
def test_bad_n_features_is_an_input_error(bad: Any) -> None:
    X, y = _signal()
    with pytest.raises(InputError, match="n_features must be a positive integer"):
        FCQSelector(n_features=bad).fit(X, y)


def test_single_class_is_an_input_error() -> None:
    X, _ = _signal()
    with pytest.raises(InputError, match="at least two classes"):
        fcq_ranking(X, np.zeros(len(X)), 2)


def test_benchmark_smoke(tmp_path: Path) -> None:
    _require_mrmr()
    out = tmp_path / "fcq.json"
    cmd = [sys.executable, str(REPO / "benchmarks" / "bench_fcq.py"), "--windows", "400", "--features", "20"]
    cmd += ["--k", "5", "--repeats", "1", "--json", str(out)]
    done = subprocess.run(cmd, capture_output=True, text=True, check=False)
    assert done.returncode == 0, done.stdout + done.stderr
    result = json.loads(out.read_text())
    assert result["data"]["windows"] == 400
    assert result["mrmr"][0]["identical_ranking"] is True
    assert result["mrmr"][0]["speedup"] > 0
