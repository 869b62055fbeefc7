"""The paper's classifier: FCQ mRMR → standardisation → PCA at a variance threshold → KNN (Euclidean, k).

:class:`TerrainClassifier` is the scikit-learn estimator (keyword hyperparameters, fitted ``model_``).
:class:`TerrainModel` is what a fit produces and what model files hold: plain arrays plus the facts needed to
apply it safely (feature names, window, rate, classes, versions). Prediction always goes through
``TerrainModel``, so a model saved and loaded predicts exactly as the estimator that trained it.
:func:`train` is the whole offline phase from labelled recordings.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any, TypeVar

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
from proprioterrain.classifiers import (
    CLASSIFIERS,
    EnsembleHead,
    Head,
    fit_gbt,
    fit_svm,
    fit_temperature,
    softmax,
)
from proprioterrain.errors import InputError, ModelError
from proprioterrain.features import (
    FeatureSpec,
    Windows,
    families_spec,
    heading_free_spec,
    resolve_window,
    window_features,
)
from proprioterrain.gait import GaitFeaturizer, GaitWindowing, gait_window_features, speed_spec
from proprioterrain.paper import PAPER
from proprioterrain.selection import FCQSelector
from proprioterrain.signals import Recording
from proprioterrain.stats import WindowStats, fit_front, tree_reduce

__all__ = [
    "PAPER",
    "RATE_TOLERANCE",
    "Mapper",
    "Reducer",
    "TerrainClassifier",
    "TerrainModel",
    "candidate_spec",
    "common_rate",
    "condense_model",
    "extend",
    "fit_head",
    "fit_projection",
    "inner_split",
    "mapped_reducer",
    "merge_named",
    "n_components_for",
    "part_stats",
    "train",
    "train_partitioned",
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
    classifier: str = "knn"
    head: Head | None = None
    temperature: float = 1.0

    def __post_init__(self) -> None:
        if self.classifier not in CLASSIFIERS:
            raise ModelError(f"unknown classifier {self.classifier!r} (use {', '.join(CLASSIFIERS)})")
        if (self.classifier == "knn") != (self.head is None):
            raise ModelError(f"a {self.classifier} model needs {'no' if self.classifier == 'knn' else 'a'} head")
        object.__setattr__(self, "_tree", cKDTree(self.train_points))
        object.__setattr__(self, "_log", log_mask(self.features) if self.params.get("log_energy") else None)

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
    def gait(self) -> GaitWindowing | None:
        """The gait-window configuration (``params["gait"]``), None for the paper's fixed-N windows."""
        params = self.params.get("gait")
        return None if params is None else GaitWindowing.from_params(params)

    @property
    def signals(self) -> list[str]:
        """The raw signals the model reads: all an online buffer has to keep (gait windows: also the contact
        of the reference foot, and the body velocity for per-metre energies)."""
        gait = self.gait
        if gait is None:
            return self.spec.signals
        return list(GaitFeaturizer(self.spec, gait, self.rate_hz).signals)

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
    def prepare(self, X: ArrayLike) -> NDArray[np.float64]:
        """Selected-feature rows as the scaler sees them: energy-like columns as log10(x + 1e-12) if asked for."""
        Xa = np.asarray(X, dtype=np.float64)
        mask: NDArray[np.bool_] | None = self._log  # type: ignore[attr-defined]
        return Xa if mask is None else log_columns(Xa, mask)

    def standardise(self, X: ArrayLike) -> NDArray[np.float64]:
        """Selected-feature rows → standardised rows (what the SVM and the trees read)."""
        return np.asarray((self.prepare(X) - self.scale_mean) / self.scale_std)

    def project(self, X: ArrayLike) -> NDArray[np.float64]:
        """Selected-feature rows (n × len(features)) → PCA coordinates (n × n_components)."""
        Xa = self.prepare(X)
        return np.asarray(((Xa - self.scale_mean) / self.scale_std - self.pca_mean) @ self.components.T)

    def scores(self, Z: NDArray[np.float64]) -> NDArray[np.float64]:
        """The head's class scores of standardised rows (SVM one-vs-rest values, LightGBM margins)."""
        if self.head is None:
            raise ModelError("a KNN model has vote fractions, not scores")
        return self.head.scores(Z)

    def proba_from_standardised(self, Z: NDArray[np.float64]) -> NDArray[np.float64]:
        """Calibrated probabilities of a head model: softmax of its scores over the fitted temperature."""
        return softmax(self.scores(Z), self.temperature)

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
        """KNN: vote fractions of the ``n_neighbors`` nearest training windows for each row of selected features;
        SVM/GBT: the head's calibrated probabilities."""
        if self.head is not None:
            return self.proba_from_standardised(self.standardise(X))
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
        gait = self.gait
        if gait is not None:
            if stride is not None:
                raise InputError("a gait-window model has one window per touchdown: no stride to choose")
            return gait_window_features(recs, self.spec, gait, self.rate_hz)
        return window_features(recs, self.spec, self.window, stride)

    def novelty(self, dist: NDArray[np.float64]) -> NDArray[np.float64]:
        """Mean neighbour distance relative to the training set's 99th percentile: above 1 is unusual."""
        return vote.novelty(dist, self.novelty_threshold)


LOG_KINDS = ("energy", "std", "rms", "ptp", "denergy", *(f"band{i}" for i in range(6)))
"""Kinds spanning decades (energies, spreads): the SVM and tree heads read them as log10(x + 1e-12)."""


def log_mask(features: Sequence[str]) -> NDArray[np.bool_]:
    """Which of ``features`` are of a :data:`LOG_KINDS` kind."""
    return np.array([name.partition(":")[0] in LOG_KINDS for name in features], dtype=bool)


def log_columns(X: NDArray[np.float64], mask: NDArray[np.bool_]) -> NDArray[np.float64]:
    """``X`` with the ``mask`` columns as log10(max(x, 0) + 1e-12) (a copy)."""
    out = np.array(X, dtype=np.float64)
    out[..., mask] = np.log10(np.maximum(out[..., mask], 0.0) + 1e-12)
    return out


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
    log_energy: bool = False,
) -> TerrainModel:
    """Scale → PCA at ``variance`` → KNN index, on already-selected feature columns (no FCQ here).

    Shared by :class:`TerrainClassifier` and :func:`extend`, which adds windows to a model without re-selecting.
    With ``log_energy`` the energy-like columns are scaled as log10(x + 1e-12) (see :data:`LOG_KINDS`).
    """
    X_in = log_columns(X_selected, log_mask(features)) if log_energy else X_selected
    if scale:
        scaler = StandardScaler().fit(X_in)
        mu, sd = scaler.mean_, scaler.scale_
    else:
        mu, sd = np.zeros(X_in.shape[1]), np.ones(X_in.shape[1])
    pca = PCA(svd_solver="full").fit((X_in - mu) / sd)
    return _projected_model(
        X_selected,
        X_in,
        y_idx,
        features=features,
        classes=classes,
        scale_mean=np.asarray(mu, dtype=np.float64),
        scale_std=np.asarray(sd, dtype=np.float64),
        pca_mean=np.asarray(pca.mean_, dtype=np.float64),
        components=np.asarray(pca.components_, dtype=np.float64),
        explained_variance_ratio=np.asarray(pca.explained_variance_ratio_, dtype=np.float64),
        params={
            "n_features": int(n_features if n_features is not None else len(features)),
            "variance": float(variance),
            "n_neighbors": int(n_neighbors),
            "scale": bool(scale),
            **({"log_energy": True} if log_energy else {}),
        },
    )


def _projected_model(
    X_selected: NDArray[np.float64],
    X_in: NDArray[np.float64],
    y_idx: NDArray[np.intp],
    *,
    features: tuple[str, ...],
    classes: tuple[str, ...],
    scale_mean: NDArray[np.float64],
    scale_std: NDArray[np.float64],
    pca_mean: NDArray[np.float64],
    components: NDArray[np.float64],
    explained_variance_ratio: NDArray[np.float64],
    params: dict[str, Any],
) -> TerrainModel:
    """The model of a fitted scaler and full PCA (from rows or from summed statistics): the components cut at
    ``params["variance"]``, the training windows (``X_in``: their scaler input) projected into the neighbour index."""
    c = n_components_for(explained_variance_ratio, float(params["variance"]))
    kept = np.ascontiguousarray(components[:c], dtype=np.float64)
    points = ((X_in - scale_mean) / scale_std - pca_mean) @ kept.T
    k = min(int(params["n_neighbors"]), points.shape[0])
    return TerrainModel(
        features=features,
        classes=classes,
        scale_mean=scale_mean,
        scale_std=scale_std,
        pca_mean=pca_mean,
        components=kept,
        explained_variance_ratio=explained_variance_ratio,
        train_features=np.ascontiguousarray(X_selected, dtype=np.float64),
        train_points=np.ascontiguousarray(points, dtype=np.float64),
        train_labels=np.asarray(y_idx, dtype=np.intp),
        n_neighbors=k,
        novelty_threshold=_novelty_threshold(points, k),
        params=params,
        info={"n_train_windows": int(X_selected.shape[0])},
    )


def inner_split(y_idx: NDArray[np.intp], groups: ArrayLike | None = None, seed: int = 21) -> NDArray[np.bool_] | None:
    """Fit-side mask of a stratified 80/20 split of the training rows, by whole ``groups`` when every class has
    at least two (else by rows: adjacent windows are near-duplicates, so a temperature learnt there is somewhat
    overconfident); None when a class is too small to hold any row out (then nothing is calibrated)."""
    from sklearn.model_selection import StratifiedGroupKFold, StratifiedShuffleSplit

    counts = np.bincount(y_idx)
    fit_idx: NDArray[np.intp] | None = None
    if groups is not None:
        g = np.asarray(groups)
        per_class = min(np.unique(g[y_idx == c]).size for c in range(counts.size))
        if per_class >= 2:
            split = StratifiedGroupKFold(n_splits=min(5, max(2, np.unique(g).size)), shuffle=True, random_state=seed)
            try:
                fit_idx, _ = next(split.split(np.zeros(y_idx.size), y_idx, g))
            except ValueError:
                fit_idx = None
            if fit_idx is not None and np.unique(y_idx[fit_idx]).size < counts.size:
                fit_idx = None
    if fit_idx is None:
        if counts.min() < 5:
            return None
        sss = StratifiedShuffleSplit(n_splits=1, test_size=0.2, random_state=seed)
        fit_idx, _ = next(sss.split(np.zeros(y_idx.size), y_idx))
    mask = np.zeros(y_idx.size, dtype=bool)
    mask[fit_idx] = True
    if np.unique(y_idx[mask]).size < counts.size or mask.all():
        return None
    return mask


def fit_head(
    front: TerrainModel,
    X_selected: NDArray[np.float64],
    y_idx: NDArray[np.intp],
    *,
    classifier: str,
    hyper: Mapping[str, Any],
    groups: ArrayLike | None = None,
) -> TerrainModel:
    """Put an SVM, LightGBM or ensemble head on a fitted front; its temperature (and the trees' rounds) come from
    an inner split of the training rows (:func:`inner_split`), then the head is refitted on every row. The
    ensemble calibrates each of its two heads there (and their average once more)."""
    Z = front.standardise(X_selected)
    k = len(front.classes)
    gamma = float(hyper.get("gamma", 0.25)) / Z.shape[1]
    C = float(hyper.get("C", 10.0))
    lr, leaves, rounds = float(hyper.get("learning_rate", 0.1)), int(hyper.get("num_leaves", 15)), 0
    max_rounds = int(hyper.get("n_rounds", 600))
    calibrate = bool(hyper.get("calibrate", True))
    if classifier not in ("svm", "gbt", "ens"):
        raise InputError(f"unknown classifier {classifier!r} (use {', '.join(CLASSIFIERS)})")
    temperature = 1.0
    fit_m = inner_split(y_idx, groups)
    temps = {"svm": 1.0, "gbt": 1.0}
    held: dict[str, NDArray[np.float64]] = {}  # each inner head's scores of the held-out rows
    if fit_m is not None:
        if classifier in ("svm", "ens") and calibrate:
            held["svm"] = fit_svm(Z[fit_m], y_idx[fit_m], C=C, gamma=gamma).scores(Z[~fit_m])
        if classifier in ("gbt", "ens"):
            inner_gbt, rounds = fit_gbt(
                Z[fit_m], y_idx[fit_m], n_classes=k, learning_rate=lr, num_leaves=leaves, n_rounds=max_rounds,
                validation=(Z[~fit_m], y_idx[~fit_m]),
            )  # fmt: skip
            held["gbt"] = inner_gbt.scores(Z[~fit_m])
        if calibrate:
            temps.update({name: fit_temperature(v, y_idx[~fit_m]) for name, v in held.items()})
    else:
        rounds = max_rounds
    svm = fit_svm(Z, y_idx, C=C, gamma=gamma) if classifier in ("svm", "ens") else None
    gbt = (
        fit_gbt(Z, y_idx, n_classes=k, learning_rate=lr, num_leaves=leaves, n_rounds=rounds)[0]
        if classifier in ("gbt", "ens")
        else None
    )
    head: Head
    if classifier == "ens":
        assert svm is not None and gbt is not None
        head = EnsembleHead(svm, gbt, temps["svm"], temps["gbt"])
        if fit_m is not None and calibrate and "svm" in held:
            p = softmax(held["svm"], temps["svm"]) + softmax(held["gbt"], temps["gbt"])
            temperature = fit_temperature(np.log(np.maximum(0.5 * p, 1e-300)), y_idx[~fit_m])
    else:
        chosen = svm if svm is not None else gbt
        assert chosen is not None
        head, temperature = chosen, temps[classifier]
    params: dict[str, Any] = {**front.params, "classifier": classifier}
    if classifier in ("svm", "ens"):
        params.update(C=C, gamma=float(hyper.get("gamma", 0.25)))
    if classifier in ("gbt", "ens"):
        params.update(learning_rate=lr, num_leaves=leaves, n_rounds=max_rounds, rounds_used=rounds)
    return replace(front, classifier=classifier, head=head, temperature=temperature, params=params)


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
    classifier : {"knn", "svm", "gbt", "ens"}
        The head after the front: the paper's KNN vote, an RBF-SVM, LightGBM trees or ``ens``, the average of the
        SVM's and the trees' calibrated probabilities (all read the standardised selected features; the PCA and
        its neighbour index stay for the novelty / "unknown" rule).
    log_energy : bool or None
        Scale energy-like columns as log10(x + 1e-12); None = on for svm/gbt, off for knn (the paper's).
    C, gamma : float
        SVM regularisation and RBF γ in units of 1/K (K selected features; 1 is scikit-learn's ``"scale"``).
    learning_rate, num_leaves, n_rounds : float, int, int
        LightGBM's; the rounds actually kept are early-stopped on an inner split of the training rows.
    calibrate : bool
        Fit the softmax temperature of the SVM/GBT scores on an inner split (``fit(groups=...)`` splits by group).
    """

    def __init__(
        self,
        *,
        n_features: int = PAPER["n_features"],
        variance: float = PAPER["variance"],
        n_neighbors: int = PAPER["n_neighbors"],
        scale: bool = True,
        classifier: str = "knn",
        log_energy: bool | None = None,
        C: float = 10.0,
        gamma: float = 0.25,
        learning_rate: float = 0.1,
        num_leaves: int = 15,
        n_rounds: int = 600,
        calibrate: bool = True,
    ):
        self.n_features = n_features
        self.variance = variance
        self.n_neighbors = n_neighbors
        self.scale = scale
        self.classifier = classifier
        self.log_energy = log_energy
        self.C = C
        self.gamma = gamma
        self.learning_rate = learning_rate
        self.num_leaves = num_leaves
        self.n_rounds = n_rounds
        self.calibrate = calibrate

    def hyper(self) -> dict[str, Any]:
        """The head's hyperparameters, as :func:`fit_head` reads them."""
        return {
            "C": self.C,
            "gamma": self.gamma,
            "learning_rate": self.learning_rate,
            "num_leaves": self.num_leaves,
            "n_rounds": self.n_rounds,
            "calibrate": self.calibrate,
        }

    def fit(
        self,
        X: ArrayLike,
        y: ArrayLike,
        groups: ArrayLike | None = None,
        feature_names: Sequence[str] | None = None,
    ) -> TerrainClassifier:
        """Fit on feature rows; ``feature_names`` (``<kind>:<signal>``, else a DataFrame's columns) tell which
        columns are energy-like for ``log_energy``, ``groups`` keep groups whole in the calibration split."""
        X_, y_ = validate_data(self, X, y)
        X, y = np.asarray(X_, dtype=np.float64), np.asarray(y_)
        check_classification_targets(y)
        if not 0.0 < float(self.variance) <= 1.0:
            raise ValueError(f"variance must be in (0, 1], got {self.variance}")
        if int(self.n_neighbors) < 1 or int(self.n_features) < 1:
            raise ValueError("n_neighbors and n_features must be positive")
        if self.classifier not in CLASSIFIERS:
            raise ValueError(f"classifier must be one of {CLASSIFIERS}, got {self.classifier!r}")
        self.classes_, y_idx = np.unique(y, return_inverse=True)
        names = getattr(self, "feature_names_in_", None) if feature_names is None else feature_names
        names = [str(n) for n in names] if names is not None else [f"x{i}" for i in range(X.shape[1])]
        if len(names) != X.shape[1]:
            raise ValueError(f"{len(names)} feature names for {X.shape[1]} columns")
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
            log_energy=self.classifier != "knn" if self.log_energy is None else bool(self.log_energy),
        )
        if self.classifier != "knn":
            self.model_ = fit_head(
                self.model_, X[:, sel], y_idx, classifier=self.classifier, hyper=self.hyper(), groups=groups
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
    return shared_rate([r.measured_rate for r in recordings], [r.meta.source for r in recordings])


def shared_rate(rates: Sequence[float], sources: Sequence[str | None]) -> float:
    """:func:`common_rate` from each recording's measured rate and source (when only those travel back)."""
    values = np.array(rates, dtype=float)
    rate = float(np.median(values))
    off = np.flatnonzero(np.abs(values - rate) > RATE_TOLERANCE * rate)
    if off.size:
        bad = sources[int(off[0])]
        raise InputError(f"{bad or 'recording'}: sampled at {values[off[0]]:.2f} Hz, the others at {rate:.2f} Hz")
    return rate


def candidate_spec(recordings: Sequence[Recording], families: str | Sequence[str] = "paper") -> FeatureSpec:
    """The candidate features of a preset (the paper's by default) or kinds over the signals every recording has."""
    return shared_spec([r.names for r in recordings], families)


def shared_spec(names: Sequence[Sequence[str]], families: str | Sequence[str] = "paper") -> FeatureSpec:
    """:func:`candidate_spec` from each recording's signal names."""
    if not names:
        raise InputError("no recordings given")
    common = [n for n in names[0] if all(n in other for other in names[1:])]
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
    classifier: str = "knn",
    classifier_params: Mapping[str, Any] | None = None,
    condense: int | None = None,
    seed: int = 0,
    gait: GaitWindowing | None = None,
    speed_features: bool = False,
    heading_free: bool = False,
) -> TerrainModel:
    """The offline phase: labelled recordings → S = N windows → fitted :class:`TerrainModel`.

    Every recording must share the candidate signals and the sampling rate (within 5 %); windows straddling a
    terrain change or holding unlabelled samples are left out of training. The candidates are ``spec`` if
    given, else the ``families`` preset (``"paper"``, ``"rich"``) or kinds over the shared signals.
    ``classifier`` picks the head (:class:`TerrainClassifier`), ``classifier_params`` its hyperparameters; an
    SVM/GBT head is calibrated on an inner split that holds out whole recordings when each terrain has several.
    ``condense`` caps the neighbour index at that many k-means prototypes (:func:`condense_model`, ``seed``).
    ``gait`` replaces the fixed N-sample windows by gait-cycle windows (:mod:`proprioterrain.gait`; ``window``
    is then unused, the model's window is ``gait.max_samples``); ``speed_features`` adds the measured body speed
    (and, with ``gait``, the cadence) to the candidates; ``heading_free`` drops the candidates whose signals
    depend on the heading (:func:`~proprioterrain.features.heading_free_spec`: turns then do not look like rough
    ground).
    """
    if not recordings:
        raise InputError("no recordings to train on")
    rate = common_rate(recordings)
    spec = spec or candidate_spec(recordings, families)
    if heading_free:
        spec = heading_free_spec(spec)
    if speed_features:
        spec = speed_spec(spec, gait)
    if gait is None:
        n = resolve_window(window, rate)
        win = window_features(recordings, spec, n).training()
    else:
        n = gait.max_samples
        win = gait_window_features(recordings, spec, gait, rate).training()
    classes = np.unique(win.labels)
    if classes.size < 2:
        raise InputError(f"need labelled windows of at least two terrains, found {classes.tolist() or 'none'}")
    k_features = min(n_features, len(spec.names))  # "22 features, or all candidates if fewer"
    est = TerrainClassifier(
        n_features=k_features,
        variance=variance,
        n_neighbors=n_neighbors,
        scale=scale,
        classifier=classifier,
        **dict(classifier_params or {}),
    )
    est.fit(win.X, win.labels, groups=win.groups if classifier != "knn" else None, feature_names=spec.names)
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
    params = {**fitted.params, **({"gait": gait.to_params()} if gait is not None else {})}
    model = replace(fitted, features=tuple(names), window=n, rate_hz=rate, info=info, params=params)
    return condense_model(model, condense, seed=seed) if condense is not None else model


def extend(model: TerrainModel, recordings: Sequence[Recording]) -> TerrainModel:
    """Add labelled recordings — more data, or a new terrain — to a trained model without re-running FCQ.

    The selected features stay; standardisation, PCA and the neighbour index are refitted on old and new
    windows together, at the model's own variance threshold and k. Cheap enough to run in the field.
    """
    if not recordings:
        raise InputError("no recordings to add")
    if model.params.get("condense") is not None:
        raise ModelError("a condensed model keeps prototypes, not its training windows: retrain it to add data")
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
        log_energy=bool(model.params.get("log_energy", False)),
    )
    if model.classifier != "knn":
        fitted = fit_head(fitted, X, y_idx, classifier=model.classifier, hyper=model.params)
    added = {str(c): int(np.sum(win.labels == c)) for c in np.unique(win.labels)}
    info = {**model.info, "n_train_windows": int(X.shape[0]), "extended_with": added}
    # a filter, gait windows and the speed table stay
    kept = {k: model.params[k] for k in ("smoothing", "gait", "speed_table") if k in model.params}
    return replace(fitted, window=model.window, rate_hz=model.rate_hz, info=info, params={**fitted.params, **kept})


P = TypeVar("P")
Mapper = Callable[[Callable[[Any], Any], Sequence[Any]], list[Any]]
"""Runs a function on every item and returns the results in order, like ``list(map(f, items))``: in process by
default, or on a cluster (the Dask adapter passes one)."""
Reducer = Callable[[Callable[[Any], Any], Callable[[Any, Any], Any], Sequence[Any]], Any]
"""``reducer(f, merge, items)``: ``f`` of every item, combined by ``merge`` in the tree of
:func:`~proprioterrain.stats.tree_reduce` (a fixed shape that depends only on ``len(items)``), in process or on a
cluster (where the merges run too)."""


def _local_map(f: Callable[[Any], Any], items: Sequence[Any]) -> list[Any]:
    return [f(item) for item in items]


def mapped_reducer(mapper: Mapper) -> Reducer:
    """A :data:`Reducer` whose ``f`` runs on ``mapper`` and whose merges run here, in the same tree."""

    def reduce(f: Callable[[Any], Any], merge: Callable[[Any, Any], Any], items: Sequence[Any]) -> Any:
        done = mapper(f, items)
        return tree_reduce(lambda i: done[i], merge, range(len(done)))

    return reduce


Named = tuple[list[str], WindowStats]
"""Window statistics with the names of their classes (a part seldom holds every terrain)."""


def _on_classes(names: list[str], stats: WindowStats, union: list[str]) -> WindowStats:
    lookup = {c: i for i, c in enumerate(union)}
    return stats.with_classes([lookup[c] for c in names], len(union))


def merge_named(a: Named, b: Named) -> Named:
    """The statistics of both, on the sorted union of their classes (the merge of pass 1's tree)."""
    union = sorted({*a[0], *b[0]})
    return union, _on_classes(a[0], a[1], union) + _on_classes(b[0], b[1], union)


def part_stats(load: Callable[[Any], Windows], spec: FeatureSpec) -> Callable[[Any], Named]:
    """Pass 1 of one part: its terrains and the window statistics of every candidate."""

    def run(part: Any) -> Named:
        win = load(part)
        if win.names != tuple(spec.names):
            raise InputError(f"{part}: windows do not hold the candidate features of the spec")
        classes, y_idx = np.unique(win.labels, return_inverse=True)
        return [str(c) for c in classes], WindowStats.from_windows(win.X, y_idx, classes.size)

    return run


def _part_selected(
    load: Callable[[Any], Windows],
    load_columns: Callable[[Any, tuple[str, ...]], Windows] | None,
    features: tuple[str, ...],
) -> Callable[[Any], tuple[NDArray[np.float64], NDArray[np.str_]]]:
    """Pass 2 of one part: the selected columns of its windows and their labels (only those columns computed
    or read when ``load_columns`` is given)."""

    def run(part: Any) -> tuple[NDArray[np.float64], NDArray[np.str_]]:
        win = load(part) if load_columns is None else load_columns(part, features)
        return np.ascontiguousarray(win.columns(features)), np.asarray(win.labels)

    return run


def train_partitioned(
    parts: Sequence[P],
    load: Callable[[P], Windows],
    *,
    load_columns: Callable[[P, tuple[str, ...]], Windows] | None = None,
    mapper: Mapper | None = None,
    reducer: Reducer | None = None,
    window: int,
    rate_hz: float,
    spec: FeatureSpec,
    n_features: int = PAPER["n_features"],
    variance: float = PAPER["variance"],
    n_neighbors: int = PAPER["n_neighbors"],
    scale: bool = True,
    classifier: str = "knn",
    classifier_params: Mapping[str, Any] | None = None,
    condense: int | None = None,
    seed: int = 0,
) -> TerrainModel:
    """:func:`train` from partitions (e.g. one per recording) whose windows are loaded, and may be computed,
    where ``mapper`` runs: FCQ, scaler and PCA are fitted from summed :class:`~proprioterrain.stats.WindowStats`.

    ``load(part)`` returns the training windows (S = N, labelled, straddling windows dropped) of one part over
    ``spec``'s candidates; ``load_columns(part, features)`` (optional) the same windows holding at least those
    columns, computed alone (:class:`~proprioterrain.features.FeaturePlan` gives them the full computation's
    bits). Pass 1 is one task per part, its statistics summed by ``reducer`` in the fixed tree of
    :func:`~proprioterrain.stats.tree_reduce`
    tree (on the cluster, so one total comes back; without a reducer, the parts run on ``mapper`` and the tree
    here); pass 2 maps each part to its selected columns and labels, which the neighbour index (and an SVM/GBT
    head) are fitted on; ``condense`` caps the index at that many prototypes (:func:`condense_model`). With one
    part per recording the model equals :func:`train`'s; its bits do not depend on where or on how many workers
    the tasks ran.
    """
    if not parts:
        raise InputError("no partitions to train on")
    run = mapper or _local_map
    est = TerrainClassifier(
        n_features=min(n_features, len(spec.names)),
        variance=variance,
        n_neighbors=n_neighbors,
        scale=scale,
        classifier=classifier,
        **dict(classifier_params or {}),
    )
    _check_estimator(est)
    reduce = reducer or (tree_reduce if mapper is None else mapped_reducer(mapper))
    classes, total = reduce(part_stats(load, spec), merge_named, list(parts))
    if len(classes) < 2:
        raise InputError(f"need labelled windows of at least two terrains, found {classes or 'none'}")
    ranking, _, _ = total.fcq_ranking(int(est.n_features))
    sel = np.asarray(ranking, dtype=np.intp)
    if sel.size == 0:  # nothing relevant: keep every column rather than fail (as TerrainClassifier)
        sel = np.arange(len(spec.names))
    features = tuple(spec.names[i] for i in sel)
    second = run(_part_selected(load, load_columns, features), list(parts))
    X_sel = np.concatenate([x for x, _ in second]) if second else np.empty((0, sel.size))
    labels = np.concatenate([lab for _, lab in second])
    y_idx = np.asarray(np.searchsorted(np.asarray(classes), labels), dtype=np.intp)
    groups = np.concatenate([np.full(lab.size, i, dtype=np.intp) for i, (_, lab) in enumerate(second)])
    log_energy = classifier != "knn" if est.log_energy is None else bool(est.log_energy)
    if log_energy:  # the scaler reads log10 columns: their moments do not follow from the raw ones
        front_stats = WindowStats.from_windows(log_columns(X_sel, log_mask(features)), y_idx, len(classes))
    else:
        front_stats = total.select(sel)
    fitted = _model_from_front(
        front_stats, X_sel, y_idx, features=features, classes=tuple(classes), est=est, log_energy=log_energy
    )
    if classifier != "knn":
        fitted = fit_head(fitted, X_sel, y_idx, classifier=classifier, hyper=est.hyper(), groups=groups)
    info = {
        **fitted.info,
        "n_candidates": len(spec.names),
        "n_recordings": len(parts),
        "terrains": {c: int(total.counts[i]) for i, c in enumerate(classes)},
        "candidate_features": list(spec.names),
        "package_version": _package_version(),
        "sklearn_version": sklearn.__version__,
        "numpy_version": np.__version__,
    }
    model = replace(fitted, window=window, rate_hz=rate_hz, info=info)
    return condense_model(model, condense, seed=seed) if condense is not None else model


def _check_estimator(est: TerrainClassifier) -> None:
    """The hyperparameter checks :meth:`TerrainClassifier.fit` makes, as one-line input errors."""
    if not 0.0 < float(est.variance) <= 1.0:
        raise InputError(f"variance must be in (0, 1], got {est.variance}")
    if int(est.n_neighbors) < 1 or int(est.n_features) < 1:
        raise InputError("n_neighbors and n_features must be positive")
    if est.classifier not in CLASSIFIERS:
        raise InputError(f"classifier must be one of {CLASSIFIERS}, got {est.classifier!r}")


def _model_from_front(
    stats: WindowStats,
    X_selected: NDArray[np.float64],
    y_idx: NDArray[np.intp],
    *,
    features: tuple[str, ...],
    classes: tuple[str, ...],
    est: TerrainClassifier,
    log_energy: bool,
) -> TerrainModel:
    """:func:`fit_projection`'s model, with the scaler and PCA from ``stats`` instead of the rows."""
    front = fit_front(stats, scale=bool(est.scale))
    return _projected_model(
        X_selected,
        log_columns(X_selected, log_mask(features)) if log_energy else X_selected,
        y_idx,
        features=features,
        classes=classes,
        scale_mean=front.scale_mean,
        scale_std=front.scale_std,
        pca_mean=front.pca_mean,
        components=front.components,
        explained_variance_ratio=front.explained_variance_ratio,
        params={
            "n_features": int(est.n_features),
            "variance": float(est.variance),
            "n_neighbors": int(est.n_neighbors),
            "scale": bool(est.scale),
            **({"log_energy": True} if log_energy else {}),
        },
    )


def condense_model(model: TerrainModel, size: int, *, seed: int = 0) -> TerrainModel:
    """``model`` with its neighbour index cut to at most ``size`` prototypes: per-class k-means in PCA space.

    Each class gets prototypes in proportion to its windows (at least one; a class with no more windows than its
    share keeps them all); a prototype is the mean of its cluster's windows (``train_points``) and of their
    selected features (``train_features``), labelled by its class. The novelty threshold is the 99th percentile
    over the training windows of their mean distance to the k nearest prototypes, what a new sample is then
    judged by. A condensed model cannot be :func:`extend`-ed (its windows are gone); retrain it.
    """
    from sklearn.cluster import MiniBatchKMeans

    if isinstance(size, bool) or int(size) < 1:
        raise InputError(f"condense must be a positive integer, got {size!r}")
    labels, points, feats = model.train_labels, model.train_points, model.train_features
    counts = np.bincount(labels, minlength=len(model.classes))
    quota = _proportional(counts, int(size))
    out_points, out_feats, out_labels = [], [], []
    for c in np.flatnonzero(counts).tolist():
        rows = np.flatnonzero(labels == c)
        if quota[c] >= rows.size:
            keep = [points[rows]], [feats[rows]]
        else:
            km = MiniBatchKMeans(
                n_clusters=int(quota[c]), random_state=seed, n_init=3, batch_size=min(rows.size, 4096)
            ).fit(points[rows])
            member = np.asarray(km.labels_, dtype=np.intp)
            sizes = np.bincount(member, minlength=int(quota[c])).astype(np.float64)
            used = sizes > 0
            centre_p = np.zeros((int(quota[c]), points.shape[1]))
            centre_f = np.zeros((int(quota[c]), feats.shape[1]))
            np.add.at(centre_p, member, points[rows])
            np.add.at(centre_f, member, feats[rows])
            keep = [centre_p[used] / sizes[used, None]], [centre_f[used] / sizes[used, None]]
        out_points += keep[0]
        out_feats += keep[1]
        out_labels.append(np.full(keep[0][0].shape[0], c, dtype=np.intp))
    protos = np.ascontiguousarray(np.vstack(out_points))
    k = min(int(model.params["n_neighbors"]), protos.shape[0])
    dist, _ = cKDTree(protos).query(points, k=k)
    mean_dist = np.asarray(dist, dtype=np.float64).reshape(points.shape[0], k).mean(axis=1)
    threshold = float(np.quantile(mean_dist, NOVELTY_QUANTILE))
    return replace(
        model,
        train_points=protos,
        train_features=np.ascontiguousarray(np.vstack(out_feats)),
        train_labels=np.concatenate(out_labels),
        n_neighbors=k,
        novelty_threshold=threshold if threshold > 0 else 1.0,
        params={**model.params, "condense": int(size)},
        info={**model.info, "n_prototypes": int(protos.shape[0]), "condense_seed": int(seed)},
    )


def _proportional(counts: NDArray[np.intp], size: int) -> NDArray[np.intp]:
    """Split ``size`` over classes in proportion to ``counts`` (largest remainders; >= 1 and <= count each)."""
    present = counts > 0
    raw = counts / counts.sum() * size
    quota = np.floor(raw).astype(np.intp)
    for i in np.argsort(-(raw - quota), kind="stable")[: size - int(quota.sum())]:
        quota[i] += 1
    quota = np.where(present, np.maximum(quota, 1), 0)
    return np.minimum(quota, counts).astype(np.intp)
