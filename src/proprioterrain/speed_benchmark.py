"""``proprioterrain benchmark speeds``: the paper's pipeline and the speed-robust one, trained at 1.0 m/s only, tested
at 0.3, 0.5, 1.0 and 1.5 m/s, on the mixed course and on operator runs (SIMULATED, MuJoCo Spot).

The runs are the demo's (:func:`proprioterrain.demo.plan_jobs`), one plan per seed (``DemoPlan.seed``), plus the
paper's online test: an operator run on each terrain (:func:`operator_jobs`). The paper pipeline is the demo's
(N = 9, 22 FCQ features, 65 % PCA, 5-NN). The robust pipeline is the rich one (every feature family; K and the
RBF-SVM or LightGBM head chosen on the tune command's grouped split of the training runs) at the paper's window
over the *heading-free* candidates (:func:`proprioterrain.features.heading_free_spec`); its mean family holds the
speed-aware features (the trunk-frame velocity). :func:`candidates` lists what validation inside the 1.0 m/s
training data chooses among (leave one training seed out, mean accuracy; ties go to the earlier candidate).

The rest is the design's, not validation's, because straight runs at one speed cannot show it; it was measured on
development seeds 20-22 (every speed, mixed and operator runs), never on the benchmark's seeds. Heading-free: the
paper's candidates include the odometry-frame pose, whose energy (the yaw quaternion's above all) separates the
terrains on straight runs through their heading wobble and reads a turn as rocks. No gait-cycle windows
(:mod:`proprioterrain.gait`, still available to ``train --gait``): validation at 1.0 m/s ranked them by noise and
chose them on most seeds, and they lost below the training speed (energy per metre collapsed to 0.34 at 0.3 m/s,
per cycle 0.78-0.82, against 0.91 for the fixed window) and on operator runs. No paper-feature k-NN (the
heading-free fixed window, with or without the speed features: the previous robust pipeline): on seeds 20-22 the
rich pipeline beat it at every speed (0.923 / 0.907 / 0.931 / 0.822 against 0.800 / 0.885 / 0.887 / 0.561 at
0.3 / 0.5 / 1.0 / 1.5 m/s) and on the operator runs (0.922 against 0.840), while leave-one-seed-out validation at
1.0 m/s preferred the k-NN on some seeds.

Per-speed figures are offline window accuracies; mixed and operator runs are classified at every sample by the
streaming classifier (a gait model holds its label between touchdowns). ``robust_filtered`` runs the HMM
forward filter (:func:`proprioterrain.smoothing.forward_filter`) over the robust windows with the metres walked
between them, with the plan's knobs (:data:`ROBUST_FILTER`, chosen by validation: see there). ``lag_s`` is its
median transition lag on the mixed course, ``flips_per_min`` its label changes per minute on the uniform-terrain
test runs (mean over the runs; labels held between windows, :func:`proprioterrain.evaluation.flips_per_minute`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from proprioterrain.demo import TERRAINS, DemoPlan, Simulate, paper_kwargs, plan_jobs, simulate_with_mujoco, train_rich
from proprioterrain.errors import InputError
from proprioterrain.evaluation import flips_per_minute, median_lag, transition_lags
from proprioterrain.features import Windows
from proprioterrain.gait import GaitWindowing
from proprioterrain.model import TerrainModel, train
from proprioterrain.replay import replay
from proprioterrain.signals import UNLABELLED, Recording
from proprioterrain.smoothing import BayesFilter, parse_smoothing
from proprioterrain.streaming import StreamingClassifier, offline_filtered

__all__ = [
    "KEYS",
    "OPERATOR_SEED",
    "ROBUST_FILTER",
    "SPEEDS",
    "Candidate",
    "SpeedPlan",
    "candidates",
    "operator_jobs",
    "run_speed_benchmark",
]

SPEEDS = (0.3, 0.5, 1.0, 1.5)
KEYS = (*(f"{s:.1f}" for s in SPEEDS), "mixed", "operator")
OPERATOR_SEED = 311
ROBUST_FILTER = "bayes:0.2:0.2:0.1"
"""The robust pipeline's Bayes filter (λ per metre, metres per full window, emission floor). Chosen on validation
runs of development seeds 20-21 (never the benchmark's seeds) for the rich robust model
(``benchmarks/study_speed_filter.py``, ``benchmarks/results/speed_filter.json``): each seed's robust model (trained
as here), its 12 uniform test runs (flips) and 6 mixed courses (its own and courses 21-25, 24 settled transitions),
grid λ ∈ {0.01 … 0.4}, M ∈ {0.2 … 2.4}, floor ∈ {0.0005 … 0.1}: the fewest flips per minute among the settings
whose median lag is ≤ 0.5 s, ties to the better mixed accuracy (3.4 flips per minute, 0.48 s, 93.6 %; the knobs
chosen before for the k-NN robust model, ``bayes:0.05:1.2:0.05``, gave this model 1.0, 2.04 s, 84.8 %)."""


@dataclass(frozen=True)
class Candidate:
    """One robust-pipeline configuration: gait windows (None: the fixed window), the speed-aware features, and
    whether the heading-dependent candidates are left out (:func:`proprioterrain.features.heading_free_spec`)."""

    gait: GaitWindowing | None
    speed_features: bool
    heading_free: bool = True
    #: the rich pipeline (every feature family, K and the SVM/LightGBM head chosen on a grouped split, as the
    #: demo's) at the paper's window instead of the paper's energy + mean, 22 features, PCA and 5-NN
    rich: bool = False

    @property
    def name(self) -> str:
        window = "fixed N" if self.gait is None else f"{self.gait.cycles} cycle(s), energy per {self.gait.energy_per}"
        return (
            ("rich, " if self.rich else "")
            + window
            + (" + speed features" if self.speed_features else "")
            + (", heading-free" if self.heading_free else "")
        )

    def train(self, recordings: Sequence[Recording]) -> TerrainModel:
        if self.rich:
            if self.gait is not None or self.speed_features:
                raise InputError("benchmark speeds: the rich candidate takes the fixed window without speed features")
            return train_rich(recordings, heading_free=self.heading_free)[0]
        return train(
            recordings,
            **paper_kwargs(),
            gait=self.gait,
            speed_features=self.speed_features,
            heading_free=self.heading_free,
        )


def candidates() -> list[Candidate]:
    """The configurations validation chooses among, in tie-break order: the rich pipeline, heading-free (its mean
    family holds the speed-aware features). The paper-feature k-NN candidates and the gait windows are left out:
    see the module docstring."""
    return [Candidate(None, False, rich=True)]


@dataclass(frozen=True)
class SpeedPlan:
    """How much to simulate per seed (the demo's plan at the four speeds, shorter test runs)."""

    seeds: tuple[int, ...] = (7, 8)
    train_seconds: float = 12.0
    test_seconds: float = 30.0
    course_seconds: float = 60.0
    workers: int = 2
    #: the robust pipeline's filter, a ``--smoothing`` spelling of a Bayes filter
    smoothing: str = ROBUST_FILTER

    def bayes(self) -> BayesFilter:
        """The plan's filter (refused with one line unless it spells a Bayes filter)."""
        filt = parse_smoothing(self.smoothing)
        if not isinstance(filt, BayesFilter):
            raise InputError(f"benchmark speeds: the robust filter must be a bayes filter, got {self.smoothing!r}")
        return filt

    def demo_plan(self, seed: int) -> DemoPlan:
        return DemoPlan(
            train_seconds=self.train_seconds,
            test_seeds=(101,),
            test_seconds=self.test_seconds,
            test_speeds=SPEEDS,
            mixed_seconds=self.course_seconds,
            operator_seconds=self.course_seconds,
            extra_train_speeds=(0.5,),
            workers=self.workers,
            seed=seed,
        )


def operator_jobs(plan: SpeedPlan, seed: int) -> list[dict[str, Any]]:
    """The paper's online test: an operator walks the robot on each terrain alone (speed changes and turns, one
    run of ``test_seconds`` per terrain), role ``operator-terrain``; seeds 311-313, offset by 1000 × ``seed``."""
    return [
        {"role": "operator-terrain", "terrain": t, "course": "operator", "speed": 1.0, "duration": plan.test_seconds,
         "seed": OPERATOR_SEED + i + 1000 * seed}
        for i, t in enumerate(TERRAINS)
    ]  # fmt: skip


def _validate(candidate: Candidate, train_recs: Sequence[Recording]) -> float:
    """Mean accuracy over the folds that hold one training seed out (labelled pure windows of that seed)."""
    seeds = sorted({int(r.meta.extra["seed"]) for r in train_recs})
    scores = []
    for held in seeds:
        fit = [r for r in train_recs if r.meta.extra["seed"] != held]
        val = [r for r in train_recs if r.meta.extra["seed"] == held]
        model = candidate.train(fit)
        win = model.windows(val).training()
        pred, _ = model.predict_windows(win)
        scores.append(float(np.mean(pred == win.labels)))
    return float(np.mean(scores))


def _hold(n: int, at: NDArray[np.intp], labels: NDArray[np.str_]) -> NDArray[np.str_]:
    """Per-sample labels: ``labels[j]`` from sample ``at[j]`` until the next one ("" before the first)."""
    out = np.full(n, "", dtype=object)
    for j, a in enumerate(at.tolist()):
        out[a : at[j + 1] if j + 1 < at.size else n] = labels[j]
    return out.astype(str)


def _filtered(
    model: TerrainModel, rec: Recording, bayes: BayesFilter
) -> tuple[NDArray[np.str_], Windows, NDArray[np.intp]]:
    """Forward-filtered labels of the windows the streaming classifier with ``bayes`` classifies (a gait model's
    windows, else every stride-1 window), the windows, and the sample at which each is classified."""
    _, post = offline_filtered(model, rec, bayes, unknown_threshold=None)
    gait = model.gait is not None
    win = model.windows(rec) if gait else model.windows(rec, stride=1)
    return np.asarray(model.classes)[post.argmax(axis=1)], win, win.end + int(gait)


def _truth(rec: Recording) -> NDArray[np.str_]:
    return rec.labels if rec.labels is not None else np.full(len(rec), UNLABELLED)


def _streamed(model: TerrainModel, rec: Recording) -> NDArray[np.str_]:
    """The streaming classifier's label at every sample ("" where it gives none)."""
    tl = replay(StreamingClassifier(model, unknown_threshold=None), rec)
    return np.where(tl.predicted, tl.label, "").astype(str)


def _pooled(truths: Sequence[NDArray[np.str_]], labels: Sequence[NDArray[np.str_]]) -> float:
    """Per-sample accuracy over several runs together (labelled samples that have a label)."""
    truth, label = np.concatenate(truths), np.concatenate(labels)
    scored = (truth != UNLABELLED) & (label != "")
    return float(np.mean(truth[scored] == label[scored]))


def _one_seed(
    recs_by_role: dict[str, list[Recording]],
    plan: SpeedPlan,
    log: Callable[[str], None],
    pool: Sequence[Candidate],
) -> dict[str, Any]:
    bayes = plan.bayes()  # refused before any training when it spells no Bayes filter
    train_recs = recs_by_role["train"]
    paper = train(train_recs, **paper_kwargs())
    scored = [(_validate(c, train_recs), -i, c) for i, c in enumerate(pool)]
    best_score, _, best = max(scored, key=lambda t: (t[0], t[1]))
    log(f"robust pipeline by validation: {best.name} ({best_score:.1%} on held-out training seeds)")
    robust = best.train(train_recs)
    multi = best.train(train_recs + recs_by_role["train-extra"])
    out: dict[str, dict[str, float]] = {"paper": {}, "robust": {}, "robust_filtered": {}, "multispeed": {}}
    flips: list[float] = []
    for speed in SPEEDS:
        tests = recs_by_role[f"test-{speed}"]
        key = f"{speed:.1f}"
        for name, model in (("paper", paper), ("robust", robust), ("multispeed", multi)):
            win = model.windows(tests).labelled()
            pred, _ = model.predict_windows(win)
            out[name][key] = float(np.mean(pred == win.labels))
        right, total = 0, 0
        for rec in tests:
            labels, win, at = _filtered(robust, rec, bayes)
            keep = win.labels != UNLABELLED
            right += int(np.sum(labels[keep] == win.labels[keep]))
            total += int(keep.sum())
            truth = _truth(rec)
            fpm = flips_per_minute(rec.time, truth, _hold(len(rec), at, labels))
            flips.extend([] if fpm is None else [fpm])
        out["robust_filtered"][key] = right / max(1, total)
    lag: list[dict[str, Any]] = []
    patchwork: dict[str, float] = {}
    for role, key in (("mixed", "mixed"), ("operator-terrain", "operator"), ("operator", "operator_patchwork")):
        runs = recs_by_role[role]
        truths = [_truth(rec) for rec in runs]
        scores = {name: _pooled(truths, [_streamed(model, rec) for rec in runs])
                  for name, model in (("paper", paper), ("robust", robust), ("multispeed", multi))}  # fmt: skip
        held = []
        for rec in runs:
            labels, _, at = _filtered(robust, rec, bayes)
            held.append(_hold(len(rec), at, labels))
        scores["robust_filtered"] = _pooled(truths, held)
        for name, score in scores.items():
            if key == "operator_patchwork":
                patchwork[name] = score
            else:
                out[name][key] = score
        if role == "mixed":
            rec, labels = runs[0], held[0]
            shown = labels != ""
            lag.extend(transition_lags(rec.time[shown], _truth(rec)[shown], labels[shown]))
    return {
        **out,
        "operator_patchwork": patchwork,
        "lags": lag,
        "flips_per_min": flips,
        "chosen": best.name,
        "validation": {c.name: s for s, _, c in scored},
        "multispeed_note": "trained at 0.5 + 1.0 m/s (reported apart: the acceptance is about one training speed)",
    }


def run_speed_benchmark(
    plan: SpeedPlan = SpeedPlan(),
    simulate: Simulate = simulate_with_mujoco,
    log: Callable[[str], None] = print,
    progress: Callable[[str], None] | None = None,
    pool: Sequence[Candidate] | None = None,
) -> dict[str, Any]:
    """Simulate every seed's runs in one pool, evaluate each seed, and pool the figures (mean over seeds).

    ``pool``: the robust candidates validation chooses among (default :func:`candidates`)."""
    pool = candidates() if pool is None else list(pool)
    jobs: list[dict[str, Any]] = []
    owner: list[int] = []
    for seed in plan.seeds:
        for job in [*plan_jobs(plan.demo_plan(seed)), *operator_jobs(plan, seed)]:
            jobs.append(job)
            owner.append(seed)
    log(f"simulating {len(jobs)} runs, {sum(j['duration'] for j in jobs):.0f} s of walking, seeds {list(plan.seeds)}")
    recs = simulate(jobs, plan.workers)
    per_seed: dict[int, dict[str, Any]] = {}
    for seed in plan.seeds:
        by_role: dict[str, list[Recording]] = {}
        for job, rec, who in zip(jobs, recs, owner, strict=True):
            if who == seed:
                by_role.setdefault(job["role"], []).append(rec)
        per_seed[seed] = _one_seed(by_role, plan, log, pool)
        if progress is not None:
            progress(f"seed {seed}: robust = {per_seed[seed]['chosen']}")
    result: dict[str, Any] = {"simulated": True, "note": "SIMULATED data (MuJoCo Spot): not real-robot accuracy"}
    for name in ("paper", "robust", "robust_filtered", "multispeed"):
        result[name] = {k: float(np.mean([r[name][k] for r in per_seed.values()])) for k in KEYS}
    result["operator_patchwork"] = {
        name: float(np.mean([r["operator_patchwork"][name] for r in per_seed.values()]))
        for name in ("paper", "robust", "robust_filtered", "multispeed")
    }
    result["lag_s"] = median_lag([x for r in per_seed.values() for x in r["lags"]])
    flips = [x for r in per_seed.values() for x in r["flips_per_min"]]
    result["flips_per_min"] = float(np.mean(flips)) if flips else None
    result["seeds"] = {str(s): {k: v for k, v in r.items() if k != "lags"} for s, r in per_seed.items()}
    result["plan"] = {**plan.__dict__, "seeds": list(plan.seeds)}
    return result
