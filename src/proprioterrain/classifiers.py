"""Classifier heads after the shared FCQ → standardise front: an RBF-SVM and gradient-boosted trees (LightGBM).

A head is fitted with the library that trains it best (scikit-learn's ``SVC``, ``lightgbm.train``) and then
kept as data: the SVM as its support vectors, dual coefficients, intercepts and γ (plain arrays), the trees as
LightGBM's own text model. Prediction never goes back to the training library's estimator object:

- :class:`SVMHead` evaluates libsvm's one-vs-one RBF decision in NumPy (one matrix product for every pair; equal
  to ``SVC.decision_function`` to rounding) — about ten times faster than ``SVC`` on one window;
- :class:`GBTHead` hands the text to ``lightgbm.Booster`` only after the model file's checksum was verified and
  the text's header agrees with the model (a tampered LightGBM text can corrupt the process's memory).

Both give class scores; :func:`softmax` of scores / T, with the temperature T fitted on held-out windows
(:func:`fit_temperature`), are the calibrated probabilities. :class:`EnsembleHead` (``ens``) averages the two
heads' calibrated probabilities on the same features; its scores are the log of that average.

LightGBM was chosen over scikit-learn's ``HistGradientBoostingClassifier``: as accurate, faster to fit, ~100×
faster on one row and it has a stable, documented text format (HGB has none but pickle/skops).
"""

from __future__ import annotations

import ctypes
import functools
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import minimize_scalar

from proprioterrain.errors import ModelError, first_line

__all__ = [
    "CLASSIFIERS",
    "EnsembleHead",
    "GBTHead",
    "SVMHead",
    "fit_gbt",
    "fit_svm",
    "fit_temperature",
    "head_from_arrays",
    "ovr_scores",
    "softmax",
]

CLASSIFIERS = ("knn", "svm", "gbt", "ens")
SEED = 21


def softmax(scores: NDArray[np.float64], temperature: float = 1.0) -> NDArray[np.float64]:
    """Row-wise softmax of ``scores / temperature``."""
    z = np.atleast_2d(scores) / temperature
    z = z - z.max(axis=1, keepdims=True)
    e = np.exp(z)
    return np.asarray(e / e.sum(axis=1, keepdims=True))


def fit_temperature(scores: NDArray[np.float64], y_idx: NDArray[np.intp]) -> float:
    """The T minimising the negative log-likelihood of ``softmax(scores / T)`` on labelled held-out rows."""
    if scores.shape[0] == 0:
        return 1.0
    rows = np.arange(scores.shape[0])

    def nll(log_t: float) -> float:
        z = scores / np.exp(log_t)
        z = z - z.max(axis=1, keepdims=True)
        return float(np.mean(np.log(np.exp(z).sum(axis=1)) - z[rows, y_idx]))

    res = minimize_scalar(nll, bounds=(-5.0, 5.0), method="bounded", options={"xatol": 1e-6})
    return float(np.exp(res.x))


def _pairs(n_classes: int) -> NDArray[np.intp]:
    return np.array([(i, j) for i in range(n_classes) for j in range(i + 1, n_classes)], dtype=np.intp).reshape(-1, 2)


@functools.lru_cache(maxsize=16)
def _pair_matrices(n_classes: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Pairs × classes indicators of each pair's first class and of its second class."""
    pairs = _pairs(n_classes)
    first = np.zeros((pairs.shape[0], n_classes))
    second = np.zeros((pairs.shape[0], n_classes))
    rows = np.arange(pairs.shape[0])
    first[rows, pairs[:, 0]] = 1.0
    second[rows, pairs[:, 1]] = 1.0
    first.setflags(write=False)
    second.setflags(write=False)
    return first, second


def ovr_scores(ovo: NDArray[np.float64], n_classes: int) -> NDArray[np.float64]:
    """scikit-learn's one-vs-rest transform of one-vs-one decisions: votes plus a squashed confidence sum.

    Pair (i, j) gives its vote to i when positive, else to j; its decision adds to i's confidence and is taken
    from j's. As matrix products with the pairs' class indicators (this runs on every streamed sample).
    """
    first, second = _pair_matrices(n_classes)
    d = np.atleast_2d(ovo)
    win_i = (d > 0).astype(np.float64)
    votes = win_i @ first + (1.0 - win_i) @ second
    conf = d @ first - d @ second
    return np.asarray(votes + conf / (3.0 * (np.abs(conf) + 1.0)))


@dataclass(frozen=True, eq=False)
class SVMHead:
    """An RBF-SVM as arrays, in libsvm's one-vs-one convention (pair (i, j) positive → class i).

    ``support_vectors`` are grouped by class (``n_support`` each); ``dual_coef`` is (classes − 1) × vectors,
    ``intercept`` one per pair in (0,1), (0,2), … order.
    """

    support_vectors: NDArray[np.float64]
    dual_coef: NDArray[np.float64]
    intercept: NDArray[np.float64]
    n_support: NDArray[np.intp]
    gamma: float
    _weights: NDArray[np.float64] = field(init=False, repr=False)
    _sv_sq: NDArray[np.float64] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        k = self.n_support.size
        pairs = _pairs(k)
        starts = np.concatenate([[0], np.cumsum(self.n_support)])
        # weight of every support vector in every pair's decision: one (vectors × pairs) matrix product
        weights = np.zeros((self.support_vectors.shape[0], pairs.shape[0]))
        for p, (i, j) in enumerate(pairs):
            si, sj = slice(starts[i], starts[i + 1]), slice(starts[j], starts[j + 1])
            weights[si, p] = self.dual_coef[j - 1, si]
            weights[sj, p] = self.dual_coef[i, sj]
        object.__setattr__(self, "_weights", weights)
        object.__setattr__(self, "_sv_sq", np.einsum("ij,ij->i", self.support_vectors, self.support_vectors))

    @property
    def n_classes(self) -> int:
        return int(self.n_support.size)

    def decision(self, Z: NDArray[np.float64]) -> NDArray[np.float64]:
        """libsvm's one-vs-one decision values of standardised rows ``Z`` (rows × pairs)."""
        Z = np.atleast_2d(Z)
        sq = self._sv_sq[None, :] - 2.0 * (Z @ self.support_vectors.T) + np.einsum("ij,ij->i", Z, Z)[:, None]
        kernel = np.exp(-self.gamma * np.maximum(sq, 0.0))
        return np.asarray(kernel @ self._weights + self.intercept)

    def scores(self, Z: NDArray[np.float64]) -> NDArray[np.float64]:
        """One-vs-rest class scores (what the temperature softmax turns into probabilities)."""
        return ovr_scores(self.decision(Z), self.n_classes)

    def arrays(self) -> dict[str, NDArray[Any]]:
        return {
            "support_vectors": self.support_vectors,
            "dual_coef": self.dual_coef,
            "intercept": self.intercept,
            "n_support": self.n_support.astype(np.int64),
            "gamma": np.array(self.gamma),
        }


def fit_svm(Z: NDArray[np.float64], y_idx: NDArray[np.intp], *, C: float, gamma: float) -> SVMHead:
    """Fit scikit-learn's RBF ``SVC`` on standardised rows and keep its arrays (libsvm convention)."""
    from sklearn.svm import SVC

    svc = SVC(C=C, gamma=gamma, kernel="rbf", decision_function_shape="ovo").fit(Z, y_idx)
    dual = np.asarray(svc.dual_coef_, dtype=np.float64)
    icpt = np.asarray(svc.intercept_, dtype=np.float64)
    if svc.classes_.size == 2:  # scikit-learn flips the binary case's signs to make class 1 positive
        dual, icpt = -dual, -icpt
    n_support = np.asarray(svc.n_support_, dtype=np.intp)
    if svc.classes_.size < int(y_idx.max()) + 1:
        raise ModelError("SVM: a class has no training window")
    return SVMHead(np.ascontiguousarray(svc.support_vectors_, dtype=np.float64), dual, icpt, n_support, float(gamma))


_C_FLOAT64, _C_RAW_SCORE = 1, 1  # LightGBM's C API codes (C_API_DTYPE_FLOAT64, C_API_PREDICT_RAW_SCORE)
_PREDICT_PARAMETERS = ctypes.c_char_p(b"num_threads=1")
_HEADER = re.compile(r"^(num_class|num_tree_per_iteration|max_feature_idx)=(-?\d+)$", re.MULTILINE)


@dataclass(frozen=True, eq=False)
class GBTHead:
    """Gradient-boosted trees as LightGBM's text model (multiclass softmax objective; scores are raw margins)."""

    text: str
    n_classes: int
    n_features: int
    _booster: Any = field(init=False, repr=False)

    def __post_init__(self) -> None:
        fields = {k: int(v) for k, v in _HEADER.findall(self.text.split("\nTree=", 1)[0])}
        if fields.get("num_class") != self.n_classes or fields.get("max_feature_idx") != self.n_features - 1:
            raise ModelError(
                f"LightGBM model text says {fields.get('num_class')} classes and "
                f"{fields.get('max_feature_idx', -2) + 1} features, the model {self.n_classes} and {self.n_features}"
            )
        import lightgbm as lgb

        try:
            booster = lgb.Booster(model_str=self.text)
        except lgb.basic.LightGBMError as err:
            raise ModelError(f"LightGBM refused the model text ({first_line(err)})") from None
        object.__setattr__(self, "_booster", booster)

    @property
    def rounds(self) -> int:
        """Boosting rounds the model holds."""
        return int(self._booster.current_iteration())

    def scores(self, Z: NDArray[np.float64], rounds: int | None = None) -> NDArray[np.float64]:
        """Raw margins of every row of ``Z``, from the first ``rounds`` rounds (default: all of them)."""
        Z = np.atleast_2d(Z)
        if Z.shape[0] == 1 and rounds is None:
            return self._one_row(Z[0])[None, :]
        upto = None if rounds is None else max(1, min(int(rounds), self.rounds))
        raw = self._booster.predict(Z, raw_score=True, num_iteration=upto, num_threads=1)
        return np.asarray(raw, dtype=np.float64).reshape(-1, self.n_classes)

    def _one_row(self, z: NDArray[np.float64]) -> NDArray[np.float64]:
        """Raw scores of one row straight through LightGBM's C predictor (``LGBM_BoosterPredictForMat``, what
        ``Booster.predict`` calls): the Python wrapper's per-call checks and copies cost more than 600 rounds of
        trees on one row, and the streaming classifier calls this on every sample."""
        from lightgbm.basic import _LIB, _safe_call

        row = np.ascontiguousarray(z, dtype=np.float64)
        if row.shape != (self.n_features,):
            raise ModelError(f"LightGBM: a row of {row.size} features, the model has {self.n_features}")
        out = np.empty(self.n_classes)
        written = ctypes.c_int64(0)
        _safe_call(
            _LIB.LGBM_BoosterPredictForMat(
                self._booster._handle,
                row.ctypes.data_as(ctypes.c_void_p),
                ctypes.c_int(_C_FLOAT64),
                ctypes.c_int32(1),
                ctypes.c_int32(row.size),
                ctypes.c_int(1),  # row-major
                ctypes.c_int(_C_RAW_SCORE),
                ctypes.c_int(0),  # from the first iteration
                ctypes.c_int(-1),  # to the last
                _PREDICT_PARAMETERS,
                ctypes.byref(written),
                out.ctypes.data_as(ctypes.POINTER(ctypes.c_double)),
            )
        )
        if written.value != self.n_classes:
            raise ModelError(f"LightGBM returned {written.value} scores for {self.n_classes} classes")
        return out

    def arrays(self) -> dict[str, NDArray[Any]]:
        return {"lightgbm_text": np.frombuffer(self.text.encode(), dtype=np.uint8)}


def _gbt_params(n_classes: int, learning_rate: float, num_leaves: int) -> dict[str, Any]:
    return {
        "objective": "multiclass",
        "num_class": n_classes,
        "learning_rate": learning_rate,
        "num_leaves": num_leaves,
        "min_data_in_leaf": 20,
        "feature_fraction": 0.8,
        "bagging_fraction": 0.8,
        "bagging_freq": 1,
        "lambda_l2": 1.0,
        "num_threads": 1,
        "verbose": -1,
        "seed": SEED,
        "deterministic": True,
        "force_row_wise": True,
    }


def fit_gbt(
    Z: NDArray[np.float64],
    y_idx: NDArray[np.intp],
    *,
    n_classes: int,
    learning_rate: float,
    num_leaves: int,
    n_rounds: int,
    validation: tuple[NDArray[np.float64], NDArray[np.intp]] | None = None,
    keep_all: bool = False,
) -> tuple[GBTHead, int]:
    """Train LightGBM (one thread, deterministic); with ``validation``, stop early (50 rounds without gain).

    Returns the head and the best number of rounds; the head holds those rounds, or with ``keep_all`` every round
    trained (so it can also be scored at another count: :meth:`GBTHead.scores`).
    """
    import lightgbm as lgb

    params = _gbt_params(n_classes, learning_rate, num_leaves)
    data = lgb.Dataset(Z, y_idx, params={"verbose": -1})
    if validation is not None and validation[0].shape[0]:
        valid = lgb.Dataset(validation[0], validation[1], reference=data)
        booster = lgb.train(
            params, data, n_rounds, valid_sets=[valid], callbacks=[lgb.early_stopping(50, verbose=False)],
            keep_training_booster=keep_all,  # else LightGBM cuts the booster at its best round
        )  # fmt: skip
        rounds = int(booster.best_iteration or n_rounds)
    else:
        booster = lgb.train(params, data, n_rounds)
        rounds = n_rounds
    text = booster.model_to_string(num_iteration=-1 if keep_all else rounds)
    return GBTHead(text, n_classes, int(Z.shape[1])), rounds


_TINY = 1e-300  # floor of an averaged probability before its log: an ensemble score is never -inf


@dataclass(frozen=True, eq=False)
class EnsembleHead:
    """An SVM and trees on the same standardised features, each with its own calibration temperature; the scores
    are the log of their averaged probabilities, so a softmax at temperature 1 gives that average back."""

    svm: SVMHead
    gbt: GBTHead
    svm_temperature: float
    gbt_temperature: float

    @property
    def n_classes(self) -> int:
        return self.svm.n_classes

    def scores(self, Z: NDArray[np.float64]) -> NDArray[np.float64]:
        p = softmax(self.svm.scores(Z), self.svm_temperature) + softmax(self.gbt.scores(Z), self.gbt_temperature)
        return np.asarray(np.log(np.maximum(0.5 * p, _TINY)))

    def arrays(self) -> dict[str, NDArray[Any]]:
        return {
            **{f"svm.{k}": v for k, v in self.svm.arrays().items()},
            **{f"gbt.{k}": v for k, v in self.gbt.arrays().items()},
            "temperatures": np.array([self.svm_temperature, self.gbt_temperature]),
        }


Head = SVMHead | GBTHead | EnsembleHead


def head_from_arrays(classifier: str, arrays: Mapping[str, NDArray[Any]], n_classes: int, n_features: int) -> Head:
    """Rebuild a head from the arrays a model file holds (its checksum already verified)."""
    if classifier == "ens":
        parts = {p: {k[len(p) + 1 :]: v for k, v in arrays.items() if k.startswith(p + ".")} for p in ("svm", "gbt")}
        svm, gbt = (head_from_arrays(p, parts[p], n_classes, n_features) for p in ("svm", "gbt"))
        temps = np.asarray(arrays.get("temperatures", ()), dtype=np.float64)
        if temps.shape != (2,) or not np.all(np.isfinite(temps) & (temps > 0)):
            raise ModelError("ensemble temperatures are missing or invalid")
        assert isinstance(svm, SVMHead) and isinstance(gbt, GBTHead)
        return EnsembleHead(svm, gbt, float(temps[0]), float(temps[1]))
    if classifier == "svm":
        head = SVMHead(
            np.asarray(arrays["support_vectors"], dtype=np.float64),
            np.asarray(arrays["dual_coef"], dtype=np.float64),
            np.asarray(arrays["intercept"], dtype=np.float64),
            np.asarray(arrays["n_support"], dtype=np.intp),
            float(arrays["gamma"]),
        )
        m = int(head.n_support.sum())
        if (
            head.n_classes != n_classes
            or head.support_vectors.shape != (m, n_features)
            or head.dual_coef.shape != (n_classes - 1, m)
            or head.intercept.shape != (n_classes * (n_classes - 1) // 2,)
        ):
            raise ModelError("SVM arrays are inconsistent with the model")
        return head
    if classifier == "gbt":
        raw = np.asarray(arrays["lightgbm_text"], dtype=np.uint8).tobytes()
        try:
            text = raw.decode()
        except UnicodeDecodeError:
            raise ModelError("LightGBM model text is not UTF-8") from None
        return GBTHead(text, n_classes, n_features)
    raise ModelError(f"unknown classifier {classifier!r} (use {', '.join(CLASSIFIERS)})")
