"""The paper's experiment plan, run end to end on the MuJoCo Spot simulator (``make demo``).

Mirrors Section III of the paper: ~30 s of walking per terrain at 1 m/s for training (from several seeds, with a
validation split held out by seed); 60 s per terrain at 1.0, 0.5 and 1.5 m/s with other seeds for testing
("another day"), as four 15 s runs of four seeds (four terrain-family draws per terrain and speed, so that a speed
effect is not swamped by one draw's luck); and a mixed course concrete → grass → rocks at 1 m/s, classified at
every sample (S = 1) to measure the lag at transitions. Every figure it prints is SIMULATED and says so.

Beside the paper's pipeline the same runs, with the same train/test split, go through the rich one (every feature
family, FCQ K, then an RBF-SVM or LightGBM head): its window, K and head are chosen by ``tune``'s grouped
validation split of the training runs only (:func:`proprioterrain.tuning.tune_heads`), then refitted on all of
them. ``results.json`` keeps the paper pipeline's keys and holds the rich pipeline's under ``"rich"``.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from proprioterrain.evaluation import classification_metrics
from proprioterrain.features import heading_free_spec
from proprioterrain.io import save_model, write_json
from proprioterrain.model import PAPER, TerrainModel, candidate_spec, train
from proprioterrain.plots import cluster_figure, plot_confusion, plot_timeline, save_figure
from proprioterrain.replay import replay, summarize
from proprioterrain.signals import Recording
from proprioterrain.streaming import StreamingClassifier

__all__ = [
    "MAP_MODEL",
    "PAPER_RESULTS",
    "DemoPlan",
    "map_training_jobs",
    "paper_kwargs",
    "plan_jobs",
    "plot_clusters",
    "run_demo",
    "simulate_with_mujoco",
    "train_rich",
]

TERRAINS = ("concrete", "grass", "rocks")
#: the paper's offline figures (real Spot), for side-by-side printing
PAPER_RESULTS = {"accuracy_1.0": 0.97, "accuracy_0.5": 0.94, "mixed_accuracy": 0.86, "validation_accuracy": 0.95}


@dataclass(frozen=True)
class DemoPlan:
    """How much to simulate; the defaults follow the paper's data collection."""

    train_seeds: tuple[int, ...] = (1, 2, 3)
    train_seconds: float = 12.0
    #: test runs per terrain and speed: one per seed (each seed + 10 × speed), ``test_seconds`` each
    test_seeds: tuple[int, ...] = (101, 121, 141, 161)
    test_seconds: float = 15.0
    test_speeds: tuple[float, ...] = (1.0, 0.5, 1.5)
    mixed_seed: int = 201
    mixed_seconds: float = 60.0
    operator_seed: int = 301
    operator_seconds: float = 60.0
    train_speed: float = 1.0
    #: beyond the paper: the same training seeds also walked at these speeds, for a multi-speed model
    extra_train_speeds: tuple[float, ...] = (0.5,)
    workers: int = 2
    #: every run's seed is offset by 1000 × this (0: the standard runs)
    seed: int = 0


Simulate = Callable[[Sequence[dict[str, Any]], int], list[Recording]]


MAP_MODEL: dict[str, Any] = {
    "window": PAPER["window"], "n_features": 125, "variance": 0.99, "classifier": "ens", "families": "rich",
}  # fmt: skip
"""The map model's settings (README, "Terrain map"): the paper's window, FCQ K = 125 of every feature family, then
the ``ens`` head (the calibrated RBF-SVM's and LightGBM's probabilities averaged; chosen over the paper's features
with the same head, the paper's k-NN and the SVM alone on the validation operator runs 11-16,
``benchmarks/study_map_model.py``)."""
MAP_PINNED_FAMILIES = {1: 0.0, 2: 0.5, 3: 1.0}
"""Seed → pinned family position of the pinned operator training runs of the map model."""


def map_training_jobs() -> list[Any]:
    """The map model's training runs (:class:`~proprioterrain.sim.SimJob`): what an operator does, 40 s operator
    runs (speed changes and turns) on each terrain, seeds 1-3 with the family drawn and seeds 1-3 with it pinned at
    the mild end, the middle and the hard end (:data:`MAP_PINNED_FAMILIES`)."""
    from proprioterrain.sim import SimJob, SimOptions

    return [
        *(SimJob("operator", 1.0, 40.0, seed=s, options=SimOptions(terrain=t)) for t in TERRAINS for s in (1, 2, 3)),
        *(
            SimJob("operator", 1.0, 40.0, seed=s, options=SimOptions(terrain=t, family=f))
            for t in TERRAINS
            for s, f in MAP_PINNED_FAMILIES.items()
        ),
    ]


def _sim_job(job: dict[str, Any]) -> Any:
    """A planned run as a :class:`~proprioterrain.sim.SimJob`; a ``course`` key walks that course on ``terrain``
    alone (e.g. an operator run on grass)."""
    from proprioterrain.sim import SimJob, SimOptions

    if "course" in job:
        options = SimOptions(terrain=job["terrain"])
        return SimJob(
            what=job["course"], speed=job["speed"], duration=job["duration"], seed=job["seed"], options=options
        )
    return SimJob(what=job["terrain"], speed=job["speed"], duration=job["duration"], seed=job["seed"])


def simulate_with_mujoco(jobs: Sequence[dict[str, Any]], workers: int) -> list[Recording]:
    """The default data source: each job run by :func:`proprioterrain.sim.simulate_many`."""
    from proprioterrain.sim import simulate_many

    return simulate_many([_sim_job(j) for j in jobs], workers=workers, progress=True, description="simulating Spot")


def simulate_one(job: dict[str, Any]) -> Recording:
    """One planned run in this process, as :func:`simulate_with_mujoco` runs it (a cluster task)."""
    from proprioterrain.sim import simulate

    sim = _sim_job(job)
    return simulate(sim.what, sim.speed, sim.duration, sim.seed, options=sim.options)


def plot_clusters(model: TerrainModel, recordings: Sequence[Recording], path: Path) -> Path:
    """The training windows in the first two principal components, one colour per terrain (SIMULATED)."""
    return save_figure(cluster_figure(model, recordings, note="SIMULATED"), path)


def _validation_accuracy(train_recs: Sequence[Recording], held_out_seed: int) -> float:
    """Paper-settings accuracy on one training seed held out (grouped, so adjacent windows don't leak)."""
    fit = [r for r in train_recs if r.meta.extra.get("seed") != held_out_seed]
    val = [r for r in train_recs if r.meta.extra.get("seed") == held_out_seed]
    model = train(fit, **paper_kwargs())
    win = model.windows(val).training()
    pred, _ = model.predict_windows(win)
    return float(np.mean(pred == win.labels))


def train_rich(train_recs: Sequence[Recording], *, heading_free: bool = False) -> tuple[TerrainModel, dict[str, Any]]:
    """The rich pipeline at the paper's window: K and the head (SVM or LightGBM, with C, γ or the trees' rounds)
    chosen on the tune command's grouped validation split of ``train_recs``, then refitted on all of them.
    ``heading_free`` leaves out the heading-dependent candidates (:func:`~.features.heading_free_spec`)."""
    from proprioterrain import tuning

    spec = candidate_spec(train_recs, "rich")
    if heading_free:
        spec = heading_free_spec(spec)
    best = tuning.tune_heads(train_recs, [PAPER["window"]], spec=spec).best()
    hyper = {k: v for k, v in best.items() if k in tuning.HYPER_KEYS}
    model = train(
        train_recs, window=best["window"], n_features=best["n_features"], variance=0.99, spec=spec,
        classifier=best["classifier"], classifier_params=hyper,
    )  # fmt: skip
    return model, best


def paper_kwargs() -> dict[str, Any]:
    return {
        "window": PAPER["window"],
        "n_features": PAPER["n_features"],
        "variance": PAPER["variance"],
        "n_neighbors": PAPER["n_neighbors"],
    }


def plan_jobs(plan: DemoPlan) -> list[dict[str, Any]]:
    """The runs of ``plan``: one dict per run (``role``, ``terrain``, ``speed``, ``duration``, ``seed``).

    Roles: ``train``, ``test-<speed>``, ``train-extra``, ``mixed``, ``operator``.
    """
    jobs: list[dict[str, Any]] = []
    for terrain in TERRAINS:
        for seed in plan.train_seeds:
            jobs.append({"role": "train", "terrain": terrain, "speed": plan.train_speed,
                         "duration": plan.train_seconds, "seed": seed})  # fmt: skip
        for speed in plan.test_speeds:
            for seed in plan.test_seeds:
                jobs.append({"role": f"test-{speed}", "terrain": terrain, "speed": speed,
                             "duration": plan.test_seconds, "seed": seed + int(speed * 10)})  # fmt: skip
        for speed in plan.extra_train_speeds:
            for seed in plan.train_seeds:
                jobs.append({"role": "train-extra", "terrain": terrain, "speed": speed,
                             "duration": plan.train_seconds, "seed": seed + 50})  # fmt: skip
    jobs.append({"role": "mixed", "terrain": "mixed", "speed": 1.0, "duration": plan.mixed_seconds,
                 "seed": plan.mixed_seed})  # fmt: skip
    jobs.append({"role": "operator", "terrain": "operator", "speed": 1.0, "duration": plan.operator_seconds,
                 "seed": plan.operator_seed})  # fmt: skip
    for job in jobs:
        job["seed"] += 1000 * plan.seed
    return jobs


def run_demo(
    out: Path,
    simulate: Simulate = simulate_with_mujoco,
    plan: DemoPlan = DemoPlan(),
    log: Callable[[str], None] = print,
) -> dict[str, Any]:
    """Simulate, train at the paper's settings, evaluate, write figures and ``results.json`` into ``out``."""
    started = time.perf_counter()
    out.mkdir(parents=True, exist_ok=True)
    jobs = plan_jobs(plan)
    log(
        f"simulating {len(jobs)} runs, {sum(j['duration'] for j in jobs):.0f} s of walking, on {plan.workers} "
        "process(es) (MuJoCo Spot)"
    )
    recs = simulate(jobs, plan.workers)
    falls = sum(len(r.meta.extra.get("falls", [])) for r in recs)
    by_role: dict[str, list[Recording]] = {}
    for job, rec in zip(jobs, recs, strict=True):
        by_role.setdefault(job["role"], []).append(rec)
    sim_seconds = time.perf_counter() - started

    train_recs = by_role["train"]
    val_acc = float(np.mean([_validation_accuracy(train_recs, s + 1000 * plan.seed) for s in plan.train_seeds]))
    model = train(train_recs, **paper_kwargs())
    save_model(model, out / "model.npz")
    plot_clusters(model, train_recs, out / "pca_clusters.png")

    results: dict[str, Any] = {
        "simulated": True,
        "note": "SIMULATED data (MuJoCo Spot, hand-written trot): not real-robot accuracy",
        "settings": {**paper_kwargs(), "rate_hz": model.rate_hz, "n_components": model.n_components},
        "plan": plan.__dict__ | {"train_seeds": list(plan.train_seeds), "test_seeds": list(plan.test_seeds)},
        "validation_accuracy": val_acc,
        "falls_cut": falls,
        "paper": PAPER_RESULTS,
    }
    multi = train(train_recs + by_role.get("train-extra", []), **paper_kwargs()) if plan.extra_train_speeds else None
    rich_started = time.perf_counter()
    rich_model, chosen = train_rich(train_recs)
    rich: dict[str, Any] = {
        "pipeline": "rich families → FCQ K → RBF-SVM or LightGBM, chosen on a grouped validation split of the "
        "training runs",
        "settings": {
            "window": rich_model.window,
            "n_features": len(rich_model.features),
            "classifier": rich_model.classifier,
            "candidates": rich_model.info.get("n_candidates"),
            **{k: v for k, v in chosen.items() if k in ("C", "gamma", "learning_rate", "num_leaves", "n_rounds")},
        },
        "validation_accuracy": float(chosen["validation_accuracy"]),
    }
    for speed in plan.test_speeds:
        rwin = rich_model.windows(by_role[f"test-{speed}"]).labelled()
        rpred, _ = rich_model.predict_windows(rwin)
        rmetrics = classification_metrics(rwin.labels, rpred, labels=rich_model.classes)
        rich[f"accuracy_{speed}"] = rmetrics["accuracy"]
        rich[f"metrics_{speed}"] = rmetrics
    rich_seconds = time.perf_counter() - rich_started
    for speed in plan.test_speeds:
        win = model.windows(by_role[f"test-{speed}"]).labelled()
        pred, _ = model.predict_windows(win)
        metrics = classification_metrics(win.labels, pred, labels=model.classes)
        plot_confusion(metrics, out / f"confusion_{speed:.1f}ms.png", title=f"SIMULATED offline test at {speed} m/s")
        results[f"accuracy_{speed}"] = metrics["accuracy"]
        results[f"metrics_{speed}"] = metrics
        if multi is not None:
            mwin = multi.windows(by_role[f"test-{speed}"]).labelled()
            mpred, _ = multi.predict_windows(mwin)
            results[f"multispeed_accuracy_{speed}"] = float(np.mean(mpred == mwin.labels))

    # the online phase: every sample through the circular-buffer classifier (S = 1), as onboard
    paper_online = StreamingClassifier(model, unknown_threshold=None)
    for role, title in (("mixed", "mixed course at 1 m/s"), ("operator", "operator run (speed changes and turns)")):
        tl = replay(paper_online, by_role[role][0])
        summary = summarize(tl)
        results[f"{role}_accuracy"] = summary["accuracy"]
        results[f"{role}_lag_s"] = summary["lag_s"]
        results[f"{role}_transitions"] = summary["transitions"]
        shown = tl.predicted
        plot_timeline(tl.time[shown], tl.truth[shown], tl.label[shown], out / f"{role}_timeline.png",
                      labels=model.classes, title=f"SIMULATED {title}, S = 1")  # fmt: skip
    # beyond the paper: the same run with the novelty check on ("unknown" far from every training window)
    guarded = summarize(replay(StreamingClassifier(model), by_role["operator"][0]))
    results["operator_unknown_fraction"] = guarded["n_unknown"] / max(1, guarded["n_predictions"])
    results["operator_accuracy_with_unknown"] = guarded["accuracy"]
    # the rich pipeline on the same online runs, every sample
    rich_started = time.perf_counter()
    rich_online = StreamingClassifier(rich_model, unknown_threshold=None)
    for role in ("mixed", "operator"):
        summary = summarize(replay(rich_online, by_role[role][0]))
        rich[f"{role}_accuracy"] = summary["accuracy"]
        rich[f"{role}_lag_s"] = summary["lag_s"]
    guarded = summarize(replay(StreamingClassifier(rich_model), by_role["operator"][0]))
    rich["operator_unknown_fraction"] = guarded["n_unknown"] / max(1, guarded["n_predictions"])
    rich["operator_accuracy_with_unknown"] = guarded["accuracy"]
    rich_seconds += time.perf_counter() - rich_started
    results["rich"] = rich
    save_model(rich_model, out / "model_rich.npz")
    results["seconds"] = {"simulation": sim_seconds, "rich": rich_seconds, "total": time.perf_counter() - started}
    write_json(results, out / "results.json")
    return results
