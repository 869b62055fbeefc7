"""The paper's classifier: FCQ mRMR → standardisation → PCA at a variance threshold → KNN (Euclidean, k).

:class:`TerrainClassifier` is the scikit-learn estimator (keyword hyperparameters, fitted ``model_``).
:class:`TerrainModel` is what a fit produces and what model files hold: plain arrays plus the facts needed to
apply it safely (feature names, window, rate, classes, versions). Prediction always goes through
``TerrainModel``, so a model saved and loaded predicts exactly as the estimator that trained it.
:func:`train` is the whole offline phase from labelled recordings.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import sklearn
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import cKDTree
from sklearn.base import BaseEstimator, ClassifierMixin
from sklearn.decomposition import PCA
from sklearn.preprocessing import StandardScaler
from sklearn.utils.multiclass import check_classification_targets
from sklearn.utils.validation import check_is_fitted, validate_data

from proprioterrain import vote
from proprioterrain.errors import InputError, ModelError
from proprioterrain.features import FeatureSpec, Windows, families_spec, resolve_window, window_features
from proprioterrain.paper import PAPER
from proprioterrain.selection import FCQSelector
from proprioterrain.signals import Recording

__all__ = [
    "PAPER",
    "RATE_TOLERANCE",
    "TerrainClassifier",
    "TerrainModel",
    "candidate_spec",
    "common_rate",
    "extend",
    "fit_projection",
    "n_components_for",
    "train",
]

RATE_TOLERANCE = 0.05
NOVELTY_QUANTILE = 0.99


def n_components_for(explained_variance_ratio: NDArray[np.float64], variance: float) -> int:
    """How many components to keep: the fewest whose cumulative ratio exceeds ``variance`` (sklearn's rule)."""
    ratio = np.asarray(explained_variance_ratio)
    if variance >= 1.0:
        return int(ratio.size)
    return min(int(np.searchsorted(np.cumsum(ratio), variance, side="right")) + 1, int(ratio.size))


def _package_version() -> str:
    from proprioterrain import __version__

    return __version__


@dataclass(frozen=True, eq=False)
class TerrainModel:
    """A fitted pipeline as arrays: select → scale → project → nearest neighbours.

    ``features`` are the selected feature names in mRMR order; ``train_features`` the training windows' values of
    those features (kept so a model can be extended with new data, see :func:`extend`), ``train_points`` their
    projection and ``train_labels`` their class indices into ``classes``. ``window`` (samples) and ``rate_hz`` are 0/NaN
    for a bare estimator fit on a feature matrix. ``params`` holds the hyperparameters as asked for;
    ``n_neighbors`` is the k the model votes with: the asked-for ``params["n_neighbors"]`` clamped to the number of
    training windows (:func:`extend` refits from the asked-for k, so a model that grows gets it back).
    """

    features: tuple[str, ...]
    classes: tuple[str, ...]
    scale_mean: NDArray[np.float64]
    scale_std: NDArray[np.float64]
    pca_mean: NDArray[np.float64]
    components: NDArray[np.float64]
    explained_variance_ratio: NDArray[np.float64]
    train_features: NDArray[np.float64]
    train_points: NDArray[np.float64]
    train_labels: NDArray[np.intp]
    n_neighbors: int
    novelty_threshold: float
    params: Mapping[str, Any]
    window: int = 0
    rate_hz: float = math.nan
    info: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        object.__setattr__(self, "_tree", cKDTree(self.train_points))

    @property
    def tree(self) -> cKDTree:
        """The k-d tree over ``train_points``: every neighbour search of this model, batch or streaming, uses it."""
        tree: cKDTree = self._tree  # type: ignore[attr-defined]
        return tree

    # ------------------------------------------------------------------ what it needs
    @property
    def spec(self) -> FeatureSpec:
        return FeatureSpec.from_names(self.features)

    @property
    def signals(self) -> list[str]:
        """The raw signals the model reads: all an online buffer has to keep."""
        return self.spec.signals

    @property
    def n_components(self) -> int:
        return int(self.components.shape[0])

    @property
    def window_seconds(self) -> float:
        return self.window / self.rate_hz if self.rate_hz else math.nan

    def check_recording(self, rec: Recording, *, name: str = "recording") -> None:
        """Refuse a recording that lacks the model's signals or was sampled at another rate."""
        missing = [s for s in self.signals if s not in rec.names]
        if missing:
            more = f" (+{len(missing) - 3} more)" if len(missing) > 3 else ""
            raise ModelError(f"{name}: lacks signals the model uses: {', '.join(missing[:3])}{more}")
        self.check_rate(rec.measured_rate, name=name)

    def check_rate(self, rate_hz: float, *, name: str = "recording") -> None:
        if math.isnan(self.rate_hz) or math.isnan(rate_hz):
            return
        if abs(rate_hz - self.rate_hz) > RATE_TOLERANCE * self.rate_hz:
            raise ModelError(
                f"{name}: sampled at {rate_hz:.2f} Hz but the model was trained at {self.rate_hz:.2f} Hz "
                f"(window {self.window} samples); resample or retrain"
            )

    # ------------------------------------------------------------------ prediction
    def project(self, X: ArrayLike) -> NDArray[np.float64]:
        """Selected-feature rows (n × len(features)) → PCA coordinates (n × n_components)."""
        Xa = np.asarray(X, dtype=np.float64)
        return np.asarray(((Xa - self.scale_mean) / self.scale_std - self.pca_mean) @ self.components.T)

    def kneighbors(self, Z: ArrayLike, k: int | None = None) -> tuple[NDArray[np.float64], NDArray[np.intp]]:
        """Euclidean distances and indices of the ``k`` nearest training windows, nearest first."""
        k = self.n_neighbors if k is None else k
        dist, idx = self.tree.query(np.atleast_2d(np.asarray(Z, dtype=np.float64)), k=k)
        dist = np.asarray(dist, dtype=np.float64).reshape(-1, k)
        idx = np.asarray(idx, dtype=np.intp).reshape(-1, k)
        return dist, idx

    def vote_fractions(self, idx: NDArray[np.intp]) -> NDArray[np.float64]:
        """Share of the neighbours voting for each class (rows sum to 1)."""
        return vote.vote_fractions(self.train_labels[idx], len(self.classes))

    def predict_proba(self, X: ArrayLike) -> NDArray[np.float64]:
        """Vote fractions of the ``n_neighbors`` nearest training windows for each row of selected features."""
        _, idx = self.kneighbors(self.project(X))
        return self.vote_fractions(idx)

    def predict_index(self, X: ArrayLike) -> NDArray[np.intp]:
        """Majority class index (ties → the class listed first, as scikit-learn's KNN)."""
        return vote.majority(self.predict_proba(X))

    def predict(self, X: ArrayLike) -> NDArray[np.str_]:
        return np.asarray(self.classes)[self.predict_index(X)]

    def predict_windows(self, windows: Windows) -> tuple[NDArray[np.str_], NDArray[np.float64]]:
        """Labels and vote fractions for feature windows (any column order; the model picks its own)."""
        X = windows.columns(self.features)
        proba = self.predict_proba(X)
        return np.asarray(self.classes)[vote.majority(proba)], proba

    def windows(self, recordings: Recording | Sequence[Recording], stride: int | None = None) -> Windows:
        """The model's feature windows of ``recordings`` (stride defaults to the window, as in training)."""
        recs = [recordings] if isinstance(recordings, Recording) else list(recordings)
        for i, rec in enumerate(recs):
            self.check_recording(rec, name=rec.meta.source or f"recording {i}")
        return window_features(recs, self.spec, self.window, stride)

    def novelty(self, dist: NDArray[np.float64]) -> NDArray[np.float64]:
        """Mean neighbour distance relative to the training set's 99th percentile: above 1 is unusual."""
        return vote.novelty(dist, self.novelty_threshold)


def _novelty_threshold(points: NDArray[np.float64], k: int) -> float:
    """The 99th percentile over training windows of the mean distance to their k nearest *other* windows."""
    n = points.shape[0]
    if n < 2:
        return 1.0
    kk = min(k + 1, n)
    dist, _ = cKDTree(points).query(points, k=kk)
    dist = np.asarray(dist).reshape(n, kk)[:, 1:]
    value = float(np.quantile(dist.mean(axis=1), NOVELTY_QUANTILE))
    return value if value > 0 else 1.0


def fit_projection(
    X_selected: NDArray[np.float64],
    y_idx: NDArray[np.intp],
    *,
    features: tuple[str, ...],
    classes: tuple[str, ...],
    variance: float,
    n_neighbors: int,
    scale: bool = True,
    n_features: int | None = None,
) -> TerrainModel:
    """Scale → PCA at ``variance`` → KNN index, on already-selected feature columns (no FCQ here).

    Shared by :class:`TerrainClassifier` and :func:`extend`, which adds windows to a model without re-selecting.
    """
    if scale:
        scaler = StandardScaler().fit(X_selected)
        mu, sd = scaler.mean_, scaler.scale_
    else:
        mu, sd = np.zeros(X_selected.shape[1]), np.ones(X_selected.shape[1])
    Z = (X_selected - mu) / sd
    pca = PCA(svd_solver="full").fit(Z)
    c = n_components_for(pca.explained_variance_ratio_, variance)
    components = pca.components_[:c]
    points = (Z - pca.mean_) @ components.T
    k = min(n_neighbors, points.shape[0])
    return TerrainModel(
        features=features,
        classes=classes,
        scale_mean=np.asarray(mu, dtype=np.float64),
        scale_std=np.asarray(sd, dtype=np.float64),
        pca_mean=np.asarray(pca.mean_, dtype=np.float64),
        components=np.asarray(components, dtype=np.float64),
        explained_variance_ratio=np.asarray(pca.explained_variance_ratio_, dtype=np.float64),
        train_features=np.ascontiguousarray(X_selected, dtype=np.float64),
        train_points=np.ascontiguousarray(points, dtype=np.float64),
        train_labels=np.asarray(y_idx, dtype=np.intp),
        n_neighbors=k,
        novelty_threshold=_novelty_threshold(points, k),
        params={
            "n_features": int(n_features if n_features is not None else len(features)),
            "variance": float(variance),
            "n_neighbors": int(n_neighbors),
            "scale": bool(scale),
        },
        info={"n_train_windows": int(X_selected.shape[0])},
    )


class TerrainClassifier(ClassifierMixin, BaseEstimator):
    """FCQ mRMR → StandardScaler → PCA(variance) → KNN(k), on a feature matrix.

    Parameters
    ----------
    n_features : int
        How many features FCQ mRMR keeps (the paper: 22).
    variance : float
        Cumulative explained-variance threshold choosing the number of principal components (the paper: 0.65).
    n_neighbors : int
        k of the KNN vote (the paper: 5).
    scale : bool
        Standardise the selected features before PCA. On by default: on real data PCA without it is dominated by
        the largest-unit signals (BorealTC: 0.87 with, 0.49–0.68 without).
    """

    def __init__(
        self,
        *,
        n_features: int = PAPER["n_features"],
        variance: float = PAPER["variance"],
        n_neighbors: int = PAPER["n_neighbors"],
        scale: bool = True,
    ):
        self.n_features = n_features
        self.variance = variance
        self.n_neighbors = n_neighbors
        self.scale = scale

    def fit(self, X: ArrayLike, y: ArrayLike) -> TerrainClassifier:
        X_, y_ = validate_data(self, X, y)
        X, y = np.asarray(X_, dtype=np.float64), np.asarray(y_)
        check_classification_targets(y)
        if not 0.0 < float(self.variance) <= 1.0:
            raise ValueError(f"variance must be in (0, 1], got {self.variance}")
        if int(self.n_neighbors) < 1 or int(self.n_features) < 1:
            raise ValueError("n_neighbors and n_features must be positive")
        self.classes_, y_idx = np.unique(y, return_inverse=True)
        names = getattr(self, "feature_names_in_", None)
        names = [str(n) for n in names] if names is not None else [f"x{i}" for i in range(X.shape[1])]
        selector = FCQSelector(n_features=int(self.n_features)).fit(X, y_idx)
        sel = np.asarray(selector.ranking_, dtype=np.intp)
        if sel.size == 0:  # nothing relevant: keep every column rather than fail
            sel = np.arange(X.shape[1])
        self.selected_ = sel
        self.model_ = fit_projection(
            X[:, sel],
            y_idx,
            features=tuple(names[i] for i in sel),
            classes=tuple(str(c_) for c_ in self.classes_),
            variance=float(self.variance),
            n_neighbors=int(self.n_neighbors),
            scale=bool(self.scale),
            n_features=int(self.n_features),
        )
        self.model_ = replace(self.model_, info={**self.model_.info, "n_candidates": int(X.shape[1])})
        self.n_components_ = self.model_.n_components
        return self

    def _selected(self, X: ArrayLike) -> NDArray[np.float64]:
        check_is_fitted(self, "model_")
        Xv = validate_data(self, X, reset=False)
        return np.asarray(Xv[:, self.selected_], dtype=np.float64)

    def predict_proba(self, X: ArrayLike) -> NDArray[np.float64]:
        X_sel = self._selected(X)
        return self.model_.predict_proba(X_sel)

    def predict(self, X: ArrayLike) -> NDArray[Any]:
        X_sel = self._selected(X)
        return np.asarray(self.classes_[self.model_.predict_index(X_sel)])

    def project(self, X: ArrayLike) -> NDArray[np.float64]:
        """PCA coordinates of ``X`` (for plots of the training clusters)."""
        X_sel = self._selected(X)
        return self.model_.project(X_sel)


def common_rate(recordings: Sequence[Recording]) -> float:
    """The sampling rate the recordings share (median; each must be within 5 % of it)."""
    rates = np.array([r.measured_rate for r in recordings])
    rate = float(np.median(rates))
    off = np.flatnonzero(np.abs(rates - rate) > RATE_TOLERANCE * rate)
    if off.size:
        bad = recordings[int(off[0])]
        raise InputError(
            f"{bad.meta.source or 'recording'}: sampled at {rates[off[0]]:.2f} Hz, the others at {rate:.2f} Hz"
        )
    return rate


def candidate_spec(recordings: Sequence[Recording], families: str | Sequence[str] = "paper") -> FeatureSpec:
    """The candidate features of a preset (the paper's by default) or kinds over the signals every recording has."""
    if not recordings:
        raise InputError("no recordings given")
    common = [n for n in recordings[0].names if all(n in r.names for r in recordings[1:])]
    spec = families_spec(common, families)
    if not spec.names:
        raise InputError("the recordings share no feature signals")
    return spec


def train(
    recordings: Sequence[Recording],
    *,
    window: int | str = PAPER["window"],
    n_features: int = PAPER["n_features"],
    variance: float = PAPER["variance"],
    n_neighbors: int = PAPER["n_neighbors"],
    scale: bool = True,
    spec: FeatureSpec | None = None,
    families: str | Sequence[str] = "paper",
) -> TerrainModel:
    """The offline phase: labelled recordings → S = N windows → fitted :class:`TerrainModel`.

    Every recording must share the candidate signals and the sampling rate (within 5 %); windows straddling a
    terrain change or holding unlabelled samples are left out of training. The candidates are ``spec`` if
    given, else the ``families`` preset (``"paper"``, ``"rich"``) or kinds over the shared signals.
    """
    if not recordings:
        raise InputError("no recordings to train on")
    rate = common_rate(recordings)
    spec = spec or candidate_spec(recordings, families)
    n = resolve_window(window, rate)
    win = window_features(recordings, spec, n).training()
    classes = np.unique(win.labels)
    if classes.size < 2:
        raise InputError(f"need labelled windows of at least two terrains, found {classes.tolist() or 'none'}")
    k_features = min(n_features, len(spec.names))  # "22 features, or all candidates if fewer"
    est = TerrainClassifier(n_features=k_features, variance=variance, n_neighbors=n_neighbors, scale=scale)
    est.fit(win.X, win.labels)
    fitted = est.model_
    names = [spec.names[i] for i in est.selected_]
    info = {
        **fitted.info,
        "n_recordings": len(recordings),
        "terrains": {str(c): int(np.sum(win.labels == c)) for c in classes},
        "candidate_features": list(spec.names),
        "package_version": _package_version(),
        "sklearn_version": sklearn.__version__,
        "numpy_version": np.__version__,
    }
    return replace(fitted, features=tuple(names), window=n, rate_hz=rate, info=info)


def extend(model: TerrainModel, recordings: Sequence[Recording]) -> TerrainModel:
    """Add labelled recordings — more data, or a new terrain — to a trained model without re-running FCQ.

    The selected features stay; standardisation, PCA and the neighbour index are refitted on old and new
    windows together, at the model's own variance threshold and k. Cheap enough to run in the field.
    """
    if not recordings:
        raise InputError("no recordings to add")
    win = model.windows(recordings).training()
    if len(win) == 0:
        raise InputError("the new recordings hold no labelled windows")
    old = np.asarray(model.classes)[model.train_labels]
    labels = np.concatenate([old, win.labels])
    classes, y_idx = np.unique(labels, return_inverse=True)
    X = np.vstack([model.train_features, win.columns(model.features)])
    fitted = fit_projection(
        X,
        y_idx,
        features=model.features,
        classes=tuple(str(c) for c in classes),
        variance=float(model.params["variance"]),
        n_neighbors=int(model.params["n_neighbors"]),
        scale=bool(model.params["scale"]),
        n_features=int(model.params["n_features"]),
    )
    added = {str(c): int(np.sum(win.labels == c)) for c in np.unique(win.labels)}
    info = {**model.info, "n_train_windows": int(X.shape[0]), "extended_with": added}
    return replace(fitted, window=model.window, rate_hz=model.rate_hz, info=info)
