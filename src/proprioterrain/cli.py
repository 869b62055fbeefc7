"""The ``proprioterrain`` command line.

Each sub-command is a ``_add_<name>(subparsers)`` that declares its options (listed in :data:`COMMANDS`) and a
``_run_<name>(args)`` that does the work. Every user-facing failure is a
:class:`~proprioterrain.errors.ProprioterrainError`, printed as one line on stderr with exit status 2; nothing
prints a traceback.
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from rich.console import Console

from proprioterrain.errors import ProprioterrainError
from proprioterrain.paper import PAPER

if TYPE_CHECKING:
    from proprioterrain.cluster import Executor
    from proprioterrain.demo import Simulate
    from proprioterrain.signals import Recording

__all__ = ["main"]

console = Console(stderr=True)
# results tables stay readable when piped or logged (rich would otherwise wrap them at 80 columns)
out = Console(width=None if sys.stdout.isatty() else 120)

Runner = Callable[[argparse.Namespace], int | None]


def _positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be a positive integer, got {text}")
    return value


def _fraction(text: str) -> float:
    value = float(text)
    if not 0.0 < value <= 1.0:
        raise argparse.ArgumentTypeError(f"must be in (0, 1], got {text}")
    return value


def _probability(text: str) -> float:
    value = float(text)
    if not 0.0 <= value <= 1.0:
        raise argparse.ArgumentTypeError(f"must be in [0, 1], got {text}")
    return value


def _positive_float(text: str) -> float:
    value = float(text)
    if not (math.isfinite(value) and value > 0.0):
        raise argparse.ArgumentTypeError(f"must be a positive number, got {text}")
    return value


def _nonnegative_float(text: str) -> float:
    value = float(text)
    if not (math.isfinite(value) and value >= 0.0):
        raise argparse.ArgumentTypeError(f"must be a number >= 0, got {text}")
    return value


def _cluster_options(p: argparse.ArgumentParser, *, workers: bool = True, cache: bool = True) -> None:
    """Where the per-file tasks run (proprioterrain.cluster) and the feature store (proprioterrain.feature_store)."""
    g = p.add_argument_group("fleet (Dask; see docs/fleet.md)")
    g.add_argument(
        "--scheduler", metavar="ADDRESS", help="run one task per file on this dask scheduler (tcp://host:8786)"
    )
    if workers:
        g.add_argument(
            "--workers", type=_positive_int, help="run one task per file on a local Dask cluster of N processes"
        )
    if cache:
        g.add_argument(
            "--cache", metavar="DIR", type=Path, help="feature store: compute each recording's features once"
        )


def _on_cluster(args: argparse.Namespace) -> bool:
    return any(getattr(args, k, None) is not None for k in ("scheduler", "workers", "cache"))


def _report_failure(failure: object) -> None:
    console.print(f"[bold red]failed:[/] {failure}", highlight=False, soft_wrap=True)


# ---------------------------------------------------------------------------------------------------- commands
# (one _add_/_run_ pair each; a new one also goes into COMMANDS)


def _add_simulate(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "simulate",
        help="simulate Spot walking in MuJoCo and record what its ROS 1 driver would publish (SIMULATED data)",
        description="Terrain-labelled proprioceptive recordings of a simulated Spot (not a real robot). FILE "
        "ending .parquet is a recording; .bag a ROS 1 bag and .mcap a ROS 2 MCAP of the driver's topics. "
        "Deterministic for a seed.",
    )
    p.add_argument(
        "--terrain", help="concrete, grass or rocks (default concrete; --course operator: a patchwork of all three)"
    )
    p.add_argument(
        "--course",
        choices=("straight", "mixed", "operator"),
        default="straight",
        help="straight: ahead on --terrain (default); mixed: concrete → grass → rocks; operator: speed and turns",
    )
    p.add_argument("--speed", type=float, default=1.0, help="commanded forward speed, m/s (default 1.0)")
    p.add_argument("--duration", type=float, default=60.0, help="recorded seconds (default 60)")
    p.add_argument("--seed", type=int, default=0, help="seed of everything random (default 0)")
    p.add_argument("--seeds", help="several runs, e.g. 0-9 or 1,4,7 (FILE must then contain {seed})")
    p.add_argument("--out", required=True, help="output FILE (.parquet, .bag or .mcap); may contain {seed}")
    p.add_argument("--workers", type=_positive_int, default=2, help="parallel processes for --seeds (default 2)")
    p.add_argument("--no-noise", action="store_true", help="perfect sensors (noise and biases off)")
    p.add_argument("--jitter", type=float, default=0.0, help="acquisition-time jitter σ in s (default 0)")
    p.add_argument("--drop", type=float, default=0.0, help="probability of a dropped sample (default 0)")
    p.add_argument("--json", type=Path, help="write a JSON summary of the runs (speed, falls, rock contact)")
    p.add_argument("--variety", choices=("wide", "narrow"), default="wide", help="narrow: the first sim's terrains")
    p.add_argument(
        "--family", type=float, metavar="F", help="wide: pin every terrain's family position (0 mild … 1 hard)"
    )
    p.set_defaults(run=_run_simulate)


def _seed_list(text: str) -> list[int]:
    from proprioterrain.errors import InputError

    seeds: list[int] = []
    try:
        for part in text.split(","):
            lo, _, hi = part.strip().partition("-")
            seeds.extend(range(int(lo), int(hi or lo) + 1))
    except ValueError:
        raise InputError(f"--seeds {text!r}: use ranges and lists like 0-9 or 1,4,7") from None
    if not seeds or min(seeds) < 0:
        raise InputError(f"--seeds {text!r}: needs one or more non-negative seeds")
    return sorted(set(seeds))


def _run_simulate(args: argparse.Namespace) -> int:
    from rich.table import Table

    from proprioterrain.errors import InputError
    from proprioterrain.io import write_json, write_recording
    from proprioterrain.sim import SimJob, SimOptions, simulate_many

    seeds = _seed_list(args.seeds) if args.seeds else [args.seed]
    if len(seeds) > 1 and "{seed}" not in args.out:
        raise InputError(f"{args.out}: several seeds need {{seed}} in --out (e.g. runs/rocks_{{seed}}.parquet)")
    paths = [Path(args.out.replace("{seed}", str(s))) for s in seeds]
    for path in paths:
        if path.suffix not in (".parquet", ".bag", ".mcap"):
            raise InputError(f"{path}: unknown output format {path.suffix!r} (use .parquet, .bag or .mcap)")
    if args.course == "straight":
        what, terrain = args.terrain or "concrete", None
    elif args.course == "mixed":
        if args.terrain:
            raise InputError("--course mixed walks concrete → grass → rocks; drop --terrain")
        what, terrain = "mixed", None
    else:
        what, terrain = "operator", args.terrain
    if args.family is not None and not 0.0 <= args.family <= 1.0:
        raise InputError(
            f"--family must be in [0, 1] (0 the mild end of each terrain family, 1 the hard), got {args.family}"
        )
    opt = SimOptions(
        noise=not args.no_noise, jitter=args.jitter, drop=args.drop, terrain=terrain, variety=args.variety,
        family=args.family,
    )  # fmt: skip
    jobs = [SimJob(what, args.speed, args.duration, s, opt) for s in seeds]
    recs = simulate_many(jobs, workers=args.workers, progress=True, description=f"simulating {what}")

    table = Table(title="simulated runs (MuJoCo Spot, not a real robot)")
    for col in ("file", "samples", "mean speed m/s", "falls", "rock contact"):
        table.add_column(col)
    summary = []
    for rec, path, seed in zip(recs, paths, seeds, strict=True):
        if path.suffix == ".parquet":
            write_recording(rec, path)
        else:
            from proprioterrain.spot.bags import write_spot_bag

            write_spot_bag(rec, path)
        extra = rec.meta.extra
        for fall in extra["falls"]:
            cut = "the second before it and the recovery are cut"
            console.print(f"[yellow]seed {seed}: fell at {fall['time']:.2f} s ({fall['reason']}); {cut}[/]")
        frac = extra["rock_contact_fraction"]
        rock = "—" if frac is None else f"{frac:.0%}"
        speed = f"{extra['mean_forward_speed']:.3f}"
        table.add_row(str(path), str(len(rec)), speed, str(len(extra["falls"])), rock)
        keys = ("course", "mean_forward_speed", "falls", "rock_contact_fraction")
        summary.append({"file": str(path), "seed": seed, "samples": len(rec), **{k: extra[k] for k in keys}})
    out.print(table)
    if args.json:
        write_json({"what": what, "speed": args.speed, "duration": args.duration, "runs": summary}, args.json)
    return 0


def _add_ingest(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "ingest",
        help="turn Spot driver bags (ROS 1/ROS 2/MCAP) and SDK .bddf logs into labelled recordings",
        description="One Parquet recording per input. The measured rate, every gap longer than two periods and "
        "the signal groups a source lacks are reported.",
    )
    p.add_argument("paths", nargs="+", help="bags (.bag .mcap .db3, ROS 2 bag folders), .bddf logs, or folders")
    lab = p.add_mutually_exclusive_group()
    lab.add_argument("--terrain", metavar="NAME", help="one terrain label for every sample of every input")
    lab.add_argument(
        "--labels",
        metavar="FILE",
        type=Path,
        help="CSV or YAML intervals (start, end, terrain; optional clock: relative|absolute)",
    )
    p.add_argument("--speed", metavar="M_S", type=float, help="the run's commanded forward speed (meta.speed)")
    for stream in ("joints", "feet", "odometry", "twist"):
        p.add_argument(f"--topic-{stream}", metavar="TOPIC", help=f"use this topic for the {stream} stream")
    p.add_argument("--joint-prefix", metavar="PREFIX", help="required joint-name prefix, e.g. 'spot/' (ROS 2)")
    p.add_argument(
        "--strict",
        action="store_true",
        help="refuse recordings a killed recorder left unindexed or torn instead of recovering their complete messages",
    )
    p.add_argument("--out", required=True, type=Path, help="output folder")
    _cluster_options(p, cache=False)
    p.set_defaults(run=_run_ingest)


def _run_ingest_fleet(args: argparse.Namespace, topics: dict[str, str]) -> int:
    from proprioterrain.cluster import executor
    from proprioterrain.errors import InputError
    from proprioterrain.fleet import ingest_fleet

    if args.labels is not None:
        raise InputError("--labels places intervals across all inputs at once; ingest in process, or use --terrain")

    def report(src: Path, target: Path, line: str) -> None:
        out.print(f"{src} → {target}: {line}", highlight=False, soft_wrap=True)

    with executor(args.scheduler, args.workers) as ex:
        outcome = ingest_fleet(
            args.paths,
            args.out,
            ex,
            terrain=args.terrain,
            speed=args.speed,
            topics=topics,
            joint_prefix=args.joint_prefix,
            strict=args.strict,
            report=report,
            on_failure=_report_failure,
        )
    outcome.raise_failures("inputs")
    return 0


def _run_ingest(args: argparse.Namespace) -> int:
    from proprioterrain.spot.ingest import describe, ingest

    topics = {s: t for s in ("joints", "feet", "odometry", "twist") if (t := getattr(args, f"topic_{s}"))}
    if _on_cluster(args):
        return _run_ingest_fleet(args, topics)

    def report(src: Path, rec: Any, target: Path) -> None:
        out.print(f"{src} → {target}: {describe(rec)}", highlight=False, soft_wrap=True)

    ingest(
        args.paths,
        args.out,
        terrain=args.terrain,
        labels=args.labels,
        speed=args.speed,
        topics=topics,
        joint_prefix=args.joint_prefix,
        progress=True,
        report=report,
        strict=args.strict,
    )
    return 0


def _read_all(paths: Sequence[str]) -> list[Any]:
    from proprioterrain.io import expand_paths, read_recording
    from proprioterrain.progress import track

    files = expand_paths(paths)
    return [read_recording(f) for f in track(files, "reading recordings", enabled=len(files) > 3)]


def _add_train(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("train", help="train the paper's classifier on labelled recordings")
    p.add_argument("recordings", nargs="+", help="recording files (.parquet/.csv) or folders of them")
    p.add_argument("--model", required=True, type=Path, help="model file to write (.npz)")
    # a window is N samples ("9") or a duration in seconds ("0.5s"), validated by the features module
    p.add_argument(
        "--window", default=str(PAPER["window"]), help=f"window N in samples ({PAPER['window']}) or seconds (0.5s)"
    )
    p.add_argument(
        "--features",
        type=_positive_int,
        default=PAPER["n_features"],
        help=f"number of FCQ mRMR features ({PAPER['n_features']})",
    )
    p.add_argument(
        "--variance",
        type=_fraction,
        default=PAPER["variance"],
        help=f"PCA cumulative explained variance ({PAPER['variance']})",
    )
    p.add_argument(
        "--neighbors",
        type=_positive_int,
        default=PAPER["n_neighbors"],
        help=f"k of the KNN vote ({PAPER['n_neighbors']})",
    )
    p.add_argument("--no-scale", action="store_true", help="do not standardise features before PCA")
    p.add_argument(
        "--families",
        default="paper",
        help="candidate features: a preset (paper: energy + penetration mean; rich: every kind) "
        "or a comma list of kinds, e.g. energy,std,skew (paper)",
    )
    p.add_argument(
        "--gait",
        metavar="CYCLES[:PER[:FOOT]]",
        help="gait-cycle windows instead of N samples: CYCLES cycles of FOOT (fl), energy-like kinds per "
        "cycle, sample or metre (cycle), e.g. 2:metre",
    )
    p.add_argument(
        "--speed-features", action="store_true", help="add the measured body speed (and with --gait the cadence)"
    )
    p.add_argument(
        "--heading-free",
        action="store_true",
        help="leave out the candidates that depend on the heading (odometry-frame pose and twist, horizontal axes "
        "of the feet's terrain vectors), so that turns do not look like rough ground",
    )
    _add_classifier_options(p)
    p.add_argument(
        "--smoothing",
        default="none",
        help="temporal smoothing the model file records for replay and the ROS nodes: none, majority:M, "
        "ema:ALPHA or bayes[:PER_METRE[:METRES[:FLOOR]]] (none)",
    )
    p.add_argument(
        "--condense",
        type=_positive_int,
        metavar="M",
        help="keep at most M per-class k-means prototypes as the neighbour index (model size and latency stop "
        "growing with the data; such a model cannot be extended)",
    )
    p.add_argument("--json", type=Path, help="write a JSON summary of the trained model")
    _cluster_options(p)
    p.set_defaults(run=_run_train)


def _gait_option(text: str | None) -> Any:
    """``--gait CYCLES[:PER[:FOOT]]`` → a :class:`~proprioterrain.gait.GaitWindowing` (None when not given)."""
    from proprioterrain.errors import InputError
    from proprioterrain.gait import GaitWindowing

    if text is None:
        return None
    parts = text.split(":")
    try:
        cycles = int(parts[0])
    except ValueError:
        raise InputError(f"--gait {text!r}: use CYCLES[:PER[:FOOT]], e.g. 2:metre:fl") from None
    if len(parts) > 3:
        raise InputError(f"--gait {text!r}: use CYCLES[:PER[:FOOT]], e.g. 2:metre:fl")
    per = parts[1] if len(parts) > 1 else "cycle"
    foot = parts[2] if len(parts) > 2 else "fl"
    return GaitWindowing(foot=foot, cycles=cycles, energy_per=per)


def _add_classifier_options(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--classifier",
        choices=["knn", "svm", "gbt", "ens"],
        default="knn",
        help="the head after FCQ → standardise: the paper's KNN, an RBF-SVM, LightGBM trees or ens, the average "
        "of the SVM's and the trees' calibrated probabilities (knn)",
    )
    p.add_argument("--C", type=float, default=10.0, dest="svm_C", help="SVM regularisation C (10)")
    p.add_argument("--gamma", type=float, default=0.25, help="SVM RBF γ in units of 1/K (0.25)")
    p.add_argument("--learning-rate", type=float, default=0.1, help="LightGBM learning rate (0.1)")
    p.add_argument("--leaves", type=_positive_int, default=15, help="LightGBM leaves per tree (15)")
    p.add_argument(
        "--rounds", type=_positive_int, default=600, help="LightGBM rounds at most (600; early-stopped inside)"
    )


def _classifier_params(args: argparse.Namespace) -> dict[str, Any]:
    params: dict[str, Any] = {}
    if args.classifier in ("svm", "ens"):
        params.update(C=args.svm_C, gamma=args.gamma)
    if args.classifier in ("gbt", "ens"):
        params.update(learning_rate=args.learning_rate, num_leaves=args.leaves, n_rounds=args.rounds)
    return params


def _model_summary(model: object) -> dict[str, Any]:
    from proprioterrain.model import TerrainModel

    assert isinstance(model, TerrainModel)
    return {
        "window": model.window,
        "window_seconds": model.window_seconds,
        "rate_hz": model.rate_hz,
        "classes": list(model.classes),
        "features": list(model.features),
        "signals": model.signals,
        "n_components": model.n_components,
        "params": dict(model.params),
        "classifier": model.classifier,
        "temperature": model.temperature,
        "n_train_windows": model.info.get("n_train_windows"),
        "n_prototypes": model.info.get("n_prototypes"),
    }


def _run_train(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from proprioterrain.errors import InputError
    from proprioterrain.io import save_model, write_json
    from proprioterrain.model import train
    from proprioterrain.smoothing import parse_smoothing

    smoothing = _smoothing_spec(parse_smoothing(args.smoothing))  # validated before the long training
    gait = _gait_option(args.gait)
    fit: dict[str, Any] = {
        "n_features": args.features,
        "variance": args.variance,
        "n_neighbors": args.neighbors,
        "scale": not args.no_scale,
        "classifier": args.classifier,
        "classifier_params": _classifier_params(args),
        "condense": args.condense,
    }
    if _on_cluster(args):
        if gait is not None or args.speed_features or args.heading_free:
            raise InputError(
                "--gait, --speed-features and --heading-free train in process only: drop --scheduler/--workers/--cache"
            )
        model = _train_fleet(args, fit)
    else:
        model = train(
            _read_all(args.recordings),
            window=args.window,
            families=args.families,
            gait=gait,
            speed_features=args.speed_features,
            heading_free=args.heading_free,
            **fit,
        )
    if smoothing != "none":
        model = replace(model, params={**model.params, "smoothing": smoothing})
    save_model(model, args.model)
    summary = _model_summary(model)
    out.print(
        f"trained on {summary['n_train_windows']} windows of {model.info.get('n_recordings')} recording(s): "
        f"{len(model.classes)} terrains {', '.join(model.classes)}; "
        + (
            f"window {model.window} samples ({model.window_seconds:.2f} s at {model.rate_hz:.2f} Hz); "
            if model.gait is None
            else f"gait windows {model.params['gait']} at {model.rate_hz:.2f} Hz; "
        )
        + f"{len(model.features)} features from "
        f"{len(model.signals)} signals → "
        + (
            f"{model.n_components} principal components; k = {model.n_neighbors}"
            + (f" over {summary['n_prototypes']} prototypes" if summary["n_prototypes"] else "")
            if model.head is None
            else f"{model.classifier} (calibration temperature {model.temperature:.3f})"
        ),
        highlight=False,
    )
    out.print(f"model written to {args.model}", highlight=False)
    if args.json:
        write_json(summary, args.json)
    return 0


def _train_fleet(args: argparse.Namespace, fit: dict[str, Any]) -> Any:
    from proprioterrain.cluster import executor
    from proprioterrain.fleet import train_fleet

    def cached(counts: dict[str, int]) -> None:
        out.print(
            f"feature store {args.cache}: {counts['hit']} reused, {counts['computed']} computed, "
            f"{counts['recomputed']} corrupt and recomputed",
            highlight=False,
        )

    with executor(args.scheduler, args.workers) as ex:
        return train_fleet(
            args.recordings, ex, window=args.window, families=args.families, cache=args.cache, on_cache=cached, **fit
        )


def _add_extend(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "extend", help="add labelled recordings (e.g. a new terrain) to a model without re-selecting features"
    )
    p.add_argument("recordings", nargs="+", help="recording files or folders to add")
    p.add_argument("--model", required=True, type=Path, help="the trained model")
    p.add_argument("--out", required=True, type=Path, help="the extended model to write")
    p.set_defaults(run=_run_extend)


def _run_extend(args: argparse.Namespace) -> int:
    from proprioterrain.errors import ModelError
    from proprioterrain.io import load_model, save_model
    from proprioterrain.model import extend

    model = load_model(args.model)
    if model.params.get("condense") is not None:
        raise ModelError(f"{args.model}: a condensed model (train --condense) cannot be extended; retrain it")
    new = extend(model, _read_all(args.recordings))
    save_model(new, args.out)
    added = ", ".join(f"{k} +{v}" for k, v in new.info["extended_with"].items())
    out.print(f"{args.out}: {len(new.classes)} terrains ({', '.join(new.classes)}); windows added: {added}")
    return 0


def _add_demo(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="the paper's experiments on the MuJoCo Spot simulator (SIMULATED results)")
    p.add_argument("--out", type=Path, default=Path("report"), help="report folder (default: report)")
    p.add_argument("--workers", type=_positive_int, default=2, help="simulation processes (default: 2)")
    p.add_argument("--json", type=Path, help="also write the results JSON here")
    p.add_argument("--seed", type=int, default=0, help="draw every run from this seed (default 0: the standard runs)")
    p.set_defaults(run=_run_demo)


def _run_demo(args: argparse.Namespace) -> int:
    from rich.table import Table

    from proprioterrain.demo import DemoPlan, run_demo
    from proprioterrain.io import write_json

    def pct(v: float | None) -> str:
        return "—" if v is None else f"{v:.0%}"

    res = run_demo(
        args.out, plan=DemoPlan(workers=args.workers, seed=args.seed), log=lambda m: console.print(m, highlight=False)
    )
    paper, rich = res["paper"], res.get("rich", {})
    table = Table(title="SIMULATED results (MuJoCo Spot, not a real robot) beside the paper's real-Spot figures")
    table.add_column("experiment")
    table.add_column("simulated, paper pipeline", justify="right", style="bold")
    table.add_column("simulated, rich pipeline", justify="right", style="bold")
    table.add_column("paper (real Spot)", justify="right")

    def row(name: str, key: str, published: str) -> None:
        table.add_row(name, pct(res[key]), pct(rich[key]) if key in rich else "—", published)

    row("validation accuracy (paper: held-out training seed; rich: tune split)", "validation_accuracy",
        pct(paper["validation_accuracy"]))  # fmt: skip
    row("offline test at 1.0 m/s (training speed)", "accuracy_1.0", pct(paper["accuracy_1.0"]))
    row("offline test at 0.5 m/s", "accuracy_0.5", pct(paper["accuracy_0.5"]))
    row("mixed terrain at 1 m/s (S = 1)", "mixed_accuracy", pct(paper["mixed_accuracy"]))

    def lag(v: float | None) -> str:
        return "—" if v is None else f"{v:.2f} s"

    table.add_row("mean transition lag (mixed course)", lag(res["mixed_lag_s"]),
                  lag(rich["mixed_lag_s"]) if "mixed_lag_s" in rich else "—", '"noticeable"')  # fmt: skip
    row("operator run: speed changes and turns (S = 1)", "operator_accuracy", "87 % (online)")

    def guarded(r: dict[str, Any]) -> str:
        if "operator_accuracy_with_unknown" not in r:
            return "—"
        return f"{pct(r['operator_accuracy_with_unknown'])}, {pct(r['operator_unknown_fraction'])} unknown"

    table.add_row("beyond: operator run with the novelty check", guarded(res), guarded(rich), "")
    if "accuracy_1.5" in res:
        row("offline test at 1.5 m/s (fast)", "accuracy_1.5", '"performed poorly" (online)')
    for speed in (0.5, 1.0, 1.5):
        if f"multispeed_accuracy_{speed}" in res:
            table.add_row(
                f"beyond: trained at 0.5 + 1.0 m/s, test at {speed} m/s",
                pct(res[f"multispeed_accuracy_{speed}"]),
                "—",
                "",
            )
    out.print(table)
    s = res["settings"]
    out.print(
        f"paper settings: N = {s['window']} samples at {s['rate_hz']:.1f} Hz, {s['n_features']} FCQ features, "
        f"{s['variance']:.0%} variance → {s['n_components']} components, k = {s['n_neighbors']}; "
        f"falls cut from the data: {res['falls_cut']}; {res['seconds']['total']:.0f} s in all",
        highlight=False,
    )
    if rich:
        r = rich["settings"]
        out.print(
            f"rich pipeline: N = {r['window']}, {r['n_features']} of {r['candidates']} candidate features, "
            f"{r['classifier']} head (chosen on the training runs' validation split)",
            highlight=False,
        )
    out.print(f"figures and results.json in {args.out}/", highlight=False)
    if args.json:
        write_json(res, args.json)
    return 0


def _add_evaluate(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("evaluate", help="score a model on labelled recordings")
    p.add_argument("recordings", nargs="+", help="recording files or folders")
    p.add_argument("--model", required=True, type=Path)
    p.add_argument("--stride", type=_positive_int, help="window stride in samples (default: the window, S = N)")
    p.add_argument("--report", type=Path, help="folder for the confusion-matrix PNG and metrics.json")
    p.add_argument("--json", type=Path, help="write the metrics as JSON")
    _cluster_options(p)
    p.set_defaults(run=_run_evaluate)


def _run_evaluate(args: argparse.Namespace) -> int:
    import numpy as np
    from rich.table import Table

    from proprioterrain.evaluation import classification_metrics, expected_calibration_error
    from proprioterrain.io import load_model, write_json
    from proprioterrain.plots import plot_confusion, plot_reliability

    model = load_model(args.model)
    if _on_cluster(args):
        from proprioterrain.cluster import executor
        from proprioterrain.fleet import evaluate_windows

        with executor(args.scheduler, args.workers) as ex:
            infos, win = evaluate_windows(args.recordings, model, ex, stride=args.stride, cache=args.cache)
        sources = [i.source for i in infos]
    else:
        recs = _read_all(args.recordings)
        win = model.windows(recs, stride=args.stride).labelled()
        sources = [r.meta.source for r in recs]
    if len(win) == 0:
        from proprioterrain.errors import InputError

        raise InputError("no labelled windows in the recordings to evaluate on")
    pred, proba = model.predict_windows(win)
    metrics = classification_metrics(win.labels, pred, labels=model.classes)
    # calibration is measured on the windows of terrains the model knows
    known = np.isin(win.labels, model.classes)
    y_idx = np.searchsorted(np.asarray(model.classes), win.labels[known])
    metrics["ece"] = expected_calibration_error(proba[known], y_idx) if known.any() else float("nan")
    metrics["classifier"] = model.classifier
    metrics["model"] = str(args.model)
    metrics["recordings"] = sources
    table = Table(title=f"accuracy {metrics['accuracy']:.3f} on {metrics['n']} windows, ECE {metrics['ece']:.3f}")
    for col in ("terrain", "precision", "recall", "F1", "windows"):
        table.add_column(col, justify="right" if col != "terrain" else "left")
    for lab, m in metrics["per_class"].items():
        table.add_row(lab, f"{m['precision']:.3f}", f"{m['recall']:.3f}", f"{m['f1']:.3f}", str(m["support"]))
    out.print(table)
    if args.report:
        png = plot_confusion(metrics, args.report / "confusion.png", title="proprioterrain evaluate")
        rel = plot_reliability(proba[known], y_idx, args.report / "reliability.png", title=model.classifier)
        write_json(metrics, args.report / "metrics.json")
        out.print(f"report written to {args.report} ({png.name}, {rel.name}, metrics.json)", highlight=False)
    if args.json:
        write_json(metrics, args.json)
    return 0


def _add_predict(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("predict", help="classify every window of a recording")
    p.add_argument("recording", help="recording file (.parquet/.csv)")
    p.add_argument("--model", required=True, type=Path)
    p.add_argument("--stride", type=_positive_int, help="window stride in samples (default: the window)")
    p.add_argument("--out", required=True, type=Path, help="CSV of time, label and vote fractions per window")
    p.set_defaults(run=_run_predict)


def _run_predict(args: argparse.Namespace) -> int:
    import numpy as np

    from proprioterrain.io import atomic_path, load_model, read_recording

    model = load_model(args.model)
    rec = read_recording(args.recording)
    win = model.windows(rec, stride=args.stride)
    labels, proba = model.predict_windows(win)
    header = ["time", "label", *[f"p_{c}" for c in model.classes]]
    with atomic_path(args.out) as tmp, tmp.open("w") as fh:
        fh.write(",".join(header) + "\n")
        for t, lab, row in zip(win.time, labels, proba, strict=True):
            fh.write(f"{t:.6f},{lab}," + ",".join(f"{v:.4f}" for v in row) + "\n")
    counts = {c: int(np.sum(labels == c)) for c in model.classes}
    out.print(f"{len(win)} windows → {args.out}: " + ", ".join(f"{c} {n}" for c, n in counts.items()))
    return 0


def _add_tune(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("tune", help="search window, features, variance and k on a validation split; train the best")
    p.add_argument("recordings", nargs="+", help="labelled recording files or folders")
    p.add_argument("--model", required=True, type=Path, help="model file to write at the best configuration")
    p.add_argument("--json", type=Path, help="write best configuration, counts and timing as JSON")
    p.add_argument("--report", type=Path, help="folder for the table of every configuration (CSV) and PNG plots")
    p.add_argument("--windows", help="window N: samples 3:30 (default), list 5,9,15, or seconds 0.2s:1.8s")
    p.add_argument("--features", help="feature counts K: 1:all (default), 5:40:5, 22")
    p.add_argument("--variances", help="variance thresholds: 0.50:0.99:0.01 (default)")
    p.add_argument("--neighbors", help="k of the KNN vote: 1:15:2 (default)")
    p.add_argument(
        "--split",
        choices=["grouped", "random"],
        default="grouped",
        help="validation split: whole time blocks (grouped, default) or random windows (the paper's, leaky)",
    )
    p.add_argument("--block", type=float, default=5.0, help="seconds per time block of the grouped split (5)")
    p.add_argument("--validation", type=_fraction, default=0.2, help="validation share of the data (0.2)")
    p.add_argument("--seed", type=int, default=0, help="seed of the split (0)")
    p.add_argument("--workers", type=_positive_int, help="processes (default: one per core)")
    p.add_argument("--no-scale", action="store_true", help="do not standardise features before PCA")
    p.add_argument(
        "--classifier",
        default="knn",
        help="knn (the grid above, default) or the classifiers to search, comma-separated among knn,svm,gbt,ens: "
        "KNN's K, variance and k, FCQ K 60/125/250 with SVM C 1/3 × γ 0.125/0.25/0.5, LightGBM lr 0.1, 5/15 leaves, "
        "≤ 600 rounds early-stopped, and ens (the best SVM × trees pair averaged), at each window",
    )
    p.add_argument("--families", default=None, help="candidate features (paper for knn, rich for svm/gbt)")
    p.add_argument(
        "--presets",
        help="search these presets or family sets too, comma-separated (e.g. paper,rich); with --classifier knn "
        "alone too, the search above replaces the KNN grid",
    )
    p.add_argument(
        "--by-speed",
        metavar="EDGES",
        help="also learn a speed → N table: the best window per band of measured body speed, bands cut at these "
        "m/s (e.g. 0.4,0.8); the model records it (its fixed N classifies); the KNN grid only",
    )
    _cluster_options(p, workers=False, cache=False)
    p.set_defaults(run=_run_tune)


def _run_tune_heads(args: argparse.Namespace, classifiers: list[str], presets: list[str]) -> int:
    from proprioterrain import tuning
    from proprioterrain.io import save_model, write_json
    from proprioterrain.model import candidate_spec, common_rate, train

    recs = _read_all(args.recordings)
    specs = {p: candidate_spec(recs, p) for p in presets}
    spec = candidate_spec(recs, presets)
    rate = common_rate(recs)
    windows = [int(w) for w in tuning.parse_knob(args.windows or "9", "windows", rate_hz=rate)]
    out.print(
        f"searching {', '.join(classifiers)} × presets {', '.join(presets)} at windows {windows} "
        f"over {len(spec.names)} candidates",
        highlight=False,
    )
    found = tuning.tune_heads(
        recs,
        windows,
        spec=spec,
        classifiers=classifiers,
        split=args.split,
        block_seconds=args.block,
        validation=args.validation,
        seed=args.seed,
        presets=specs,
    )
    best = found.best()
    out.print(f"best on the {args.split} split: {best}", highlight=False, soft_wrap=True)
    if best["classifier"] == "knn":
        chosen: dict[str, Any] = {"variance": best["variance"], "n_neighbors": best["neighbors"]}
    else:
        hyper = {k: v for k, v in best.items() if k in tuning.HYPER_KEYS}
        chosen = {"variance": 0.99, "classifier": best["classifier"], "classifier_params": hyper}
    model = train(recs, window=best["window"], n_features=best["n_features"], spec=specs[best["preset"]], **chosen)
    save_model(model, args.model)
    out.print(f"{model.classifier} model written to {args.model}", highlight=False)
    if args.json:
        write_json({"best": best, "configurations": found.rows, "model": _model_summary(model)}, args.json)
    return 0


def _run_tune(args: argparse.Namespace) -> int:
    import dataclasses

    import pyarrow as pa
    import pyarrow.csv as pacsv

    from proprioterrain import tuning
    from proprioterrain.errors import InputError
    from proprioterrain.io import atomic_path, save_model, write_json
    from proprioterrain.model import candidate_spec, common_rate, train
    from proprioterrain.plots import knob_figures, save_figure
    from proprioterrain.progress import progress_bar

    classifiers = [c.strip() for c in args.classifier.split(",") if c.strip()]
    bad = [c for c in classifiers if c not in ("knn", "svm", "gbt", "ens")]
    if bad or not classifiers:
        raise InputError(f"--classifier: {bad[0] if bad else ''!r} is not knn, svm, gbt or ens")
    speed_edges = None if args.by_speed is None else tuning.parse_speed_edges(args.by_speed)
    if classifiers != ["knn"] or args.presets:
        if speed_edges is not None:
            raise InputError("--by-speed searches the KNN grid only: drop --classifier/--presets")
        default = "paper" if classifiers == ["knn"] else "rich"
        presets = [
            p.strip() for p in (args.presets or args.families or default).split(";" if not args.presets else ",")
        ]
        return _run_tune_heads(args, classifiers, [p for p in presets if p])
    recs = _read_all(args.recordings)
    spec = candidate_spec(recs, args.families or "paper")
    rate = common_rate(recs)
    grid = tuning.Grid.parse(
        rate_hz=rate,
        n_candidates=len(spec.names),
        windows=args.windows,
        features=args.features,
        variances=args.variances,
        neighbors=args.neighbors,
    )
    split = {"block_seconds": args.block, "validation": args.validation, "seed": args.seed, "scale": not args.no_scale}
    out.print(
        f"tuning {grid.size:,} configurations ({grid.describe()}) at {rate:.2f} Hz", highlight=False, soft_wrap=True
    )
    bar = progress_bar()
    task: list[Any] = []

    def step(done: int, total: int) -> None:
        if not task:  # started on the first report, after the worker processes are forked
            bar.start()
            task.append(bar.add_task("windows × feature counts", total=total))
        bar.update(task[0], completed=done)

    from proprioterrain.cluster import executor

    try:
        with executor(args.scheduler) as ex:
            workers = ex.n_workers if ex.distributed and args.workers is None else args.workers
            mapper = ex.map if ex.distributed else None
            result = tuning.tune(
                recs,
                grid,
                spec=spec,
                split=args.split,
                workers=workers,
                progress=step,
                mapper=mapper,
                speed_edges=speed_edges,
                **split,
            )
    finally:
        bar.stop()
    best = result.best()
    out.print(
        f"scored {grid.size:,} configurations in {result.seconds:.1f} s with {result.workers} process(es); best on "
        f"the {args.split} split: window {best['window']} samples ({best['window_seconds']:.2f} s), "
        f"{best['features']} features, variance {best['variance']:.2f} ({best['components']} components), "
        f"k = {best['neighbors']}: validation accuracy {best['accuracy']:.4f}",
        highlight=False,
        soft_wrap=True,
    )
    at_best: dict[str, float | None] = {}
    notes: dict[str, str] = {}
    for kind in tuning.SPLITS:
        try:
            at_best[kind] = tuning.split_accuracy(recs, best, split=kind, spec=spec, **split)
        except InputError as err:
            at_best[kind], notes[kind] = None, str(err)
    shown = {k: f"{v:.4f}" if v is not None else f"n/a ({notes[k]})" for k, v in at_best.items()}
    out.print(
        f"same configuration, same data: grouped time blocks of {args.block:g} s {shown['grouped']} vs "
        f"random windows (the paper's, leaky) {shown['random']}",
        highlight=False,
        soft_wrap=True,
    )
    if result.speed is not None:
        for row in result.speed.report():
            got = (
                "no validation window"
                if row["window"] is None
                else (
                    f"N = {row['window']} ({row['window'] / rate:.2f} s): accuracy {row['accuracy']:.4f} on "
                    f"{row['validation_windows']} validation windows"
                )
            )
            out.print(f"speed {row['band_m_s']} m/s: {got}", highlight=False, soft_wrap=True)
    model = train(
        recs,
        window=best["window"],
        n_features=best["features"],
        variance=best["variance"],
        n_neighbors=best["neighbors"],
        scale=not args.no_scale,
        spec=spec,
    )
    if result.speed is not None:
        model = dataclasses.replace(model, params={**model.params, "speed_table": result.speed.to_params()})
    save_model(model, args.model)
    out.print(
        f"model trained on {model.info.get('n_train_windows')} windows written to {args.model}",
        highlight=False,
        soft_wrap=True,
    )
    if args.report:
        with atomic_path(args.report / "configurations.csv") as tmp:
            pacsv.write_csv(pa.table(result.table()), tmp)
        for name, fig in knob_figures(result).items():
            save_figure(fig, args.report / name)
        out.print(
            f"report written to {args.report} (configurations.csv and PNG plots)", highlight=False, soft_wrap=True
        )
    if args.json:
        g = result.grid
        write_json(
            {
                "best": best,
                "configurations": grid.size,
                "seconds": result.seconds,
                "workers": result.workers,
                "split": {"kind": args.split, **split},
                "accuracy_at_best": at_best,
                "grid": {
                    "windows": list(g.windows),
                    "features": list(g.features),
                    "variances": list(g.variances),
                    "neighbors": list(g.neighbors),
                },
                "rate_hz": rate,
                "candidates": len(spec.names),
                "usable_features": list(result.usable),
                "windows": [
                    {"window": n, "fit": f, "validation": v}
                    for n, f, v in zip(g.windows, result.n_fit, result.n_val, strict=True)
                ],
                "model": str(args.model),
                "report": str(args.report) if args.report else None,
                "notes": notes,
                "by_speed": None if result.speed is None else result.speed.report(),
            },
            args.json,
        )
    return 0


def _add_benchmark(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("benchmark", help="reproduce a published benchmark protocol, or the simulated speed benchmark")
    p.add_argument(
        "dataset",
        choices=["borealtc", "speeds"],
        help="borealtc (needs --data), or speeds: paper vs robust pipeline trained at 1.0 m/s (SIMULATED)",
    )
    p.add_argument("--data", type=Path, help="the data set's folder (borealtc)")
    p.add_argument("--seeds", default="7-8", help="speeds: simulation seeds, e.g. 7-8 or 3,5 (default 7-8)")
    p.add_argument(
        "--workers",
        type=_positive_int,
        help="borealtc: run one task per fold on a local Dask cluster of N processes; speeds: simulation processes "
        "(default 2)",
    )
    p.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="run one task per fold (borealtc; --data must be visible to the workers) or per simulated run (speeds) "
        "on this dask scheduler (tcp://host:8786; see docs/fleet.md)",
    )
    p.add_argument("--train-seconds", type=float, default=12.0, help="speeds: s per training run (default 12)")
    p.add_argument("--test-seconds", type=float, default=30.0, help="speeds: s per test run (default 30)")
    p.add_argument("--course-seconds", type=float, default=60.0, help="speeds: s of mixed/operator run (default 60)")
    p.add_argument("--folds", type=_positive_int, default=5)
    p.add_argument(
        "--protocol",
        choices=["published", "runs", "speed"],
        default="published",
        help="split by 5 s partitions as published, keep whole runs together (a run not seen), or leave one "
        "wheel-speed tercile of runs out, paper vs robust pipeline (published)",
    )
    p.add_argument(
        "--classifier",
        default="knn,svm,gbt,ens",
        help="classifiers the rich pipeline searches (with the paper and rich presets), comma-separated among "
        "knn,svm,gbt,ens (knn,svm,gbt,ens)",
    )
    p.add_argument(
        "--pipelines",
        help="only these pipelines, comma-separated (paper, paper-unscaled, validated, tuned, rich-knn, rich; all)",
    )
    p.add_argument("--json", type=Path, help="write the results as JSON")
    p.add_argument(
        "--export", type=Path, help="also write each run as a labelled recording (.parquet) here, for train/tune"
    )
    p.set_defaults(run=_run_benchmark)


def _run_benchmark(args: argparse.Namespace) -> int:
    from rich.table import Table

    from proprioterrain.borealtc import load_borealtc, run_benchmark
    from proprioterrain.errors import InputError
    from proprioterrain.io import write_json
    from proprioterrain.progress import progress_bar

    if args.dataset == "speeds":
        return _run_speed_benchmark(args)
    if args.data is None:
        raise InputError("benchmark borealtc needs --data FOLDER")
    data = load_borealtc(args.data)
    for line in data.skipped:
        console.print(f"[yellow]skipped[/] {line}", highlight=False)
    out.print(f"BorealTC: {len(data.runs)} complete runs, terrains {', '.join(data.terrains)}", highlight=False)
    if args.export:
        from proprioterrain.io import write_recording

        for run in data.runs:
            write_recording(run.recording, args.export / f"{run.terrain}_{run.run}.parquet")
        out.print(f"exported {len(data.runs)} labelled recordings to {args.export}", highlight=False)
    if args.protocol == "speed":
        if args.scheduler is not None or args.workers is not None:
            raise InputError("benchmark borealtc --protocol speed runs in process only (no --scheduler/--workers)")
        return _boreal_speed(data, args)
    classifiers = [c.strip() for c in args.classifier.split(",") if c.strip()]
    bad = [c for c in classifiers if c not in ("knn", "svm", "gbt", "ens")]
    if bad:
        raise InputError(f"unknown classifier {bad[0]!r} (use knn, svm, gbt, ens)")
    options: dict[str, Any] = {
        "folds": args.folds,
        "protocol": args.protocol,
        "classifiers": classifiers,
        "pipelines": None if not args.pipelines else [p.strip() for p in args.pipelines.split(",") if p.strip()],
    }
    if args.scheduler is not None or args.workers is not None:
        from proprioterrain.cluster import executor

        with executor(args.scheduler, args.workers) as ex:  # the executor's bar counts the folds
            result = run_benchmark(
                data,
                executor=ex,
                root=args.data.resolve(),
                progress=lambda m: console.print(m, highlight=False),
                on_failure=_report_failure,
                **options,
            )
    else:
        with progress_bar() as bar:
            task = bar.add_task("folds × pipelines", total=None)

            def step(msg: str) -> None:
                bar.console.print(msg, highlight=False)
                bar.advance(task)

            result = run_benchmark(data, progress=step, **options)
    split = "stratified 5-fold" if args.protocol == "published" else "whole runs, stratified group 5-fold"
    table = Table(title=f"BorealTC, {args.protocol} protocol (5 s partitions, {split}, 1.7 s windows)")
    table.add_column("pipeline")
    for f in range(args.folds):
        table.add_column(f"fold {f + 1}", justify="right")
    table.add_column("mean", justify="right", style="bold")
    table.add_column("macro-F1", justify="right")
    table.add_column("ECE", justify="right")
    table.add_column("µs/window", justify="right")
    table.add_column("F1 per class", justify="left")
    for res in result["pipelines"]:
        f1 = " ".join(f"{t} {v:.3f}" for t, v in res["f1"].items())
        table.add_row(
            res["name"],
            *[f"{x['accuracy']:.4f}" for x in res["folds"]],
            f"{res['accuracy']:.4f}",
            f"{res['macro_f1']:.4f}",
            f"{res['ece']:.3f}" if "ece" in res else "",
            f"{res['us_per_window']:.0f}" if "us_per_window" in res else "",
            f1,
        )
    if args.protocol == "published":
        for name, acc in result["published"].items():
            table.add_row(f"{name} (published)", *[""] * args.folds, f"{acc:.4f}", "", "", "", "")
    out.print(table)
    if args.json:
        write_json(result, args.json)
    return 0


def _boreal_speed(data: Any, args: argparse.Namespace) -> int:
    from rich.table import Table

    from proprioterrain.borealtc import run_speed_protocol
    from proprioterrain.io import write_json
    from proprioterrain.progress import progress_bar

    with progress_bar() as bar:
        task = bar.add_task("held-out speed terciles", total=3)

        def step(msg: str) -> None:
            bar.console.print(msg, highlight=False)
            bar.advance(task)

        res = run_speed_protocol(data, progress=step)
    table = Table(title="BorealTC, leave one wheel-speed tercile of runs out (train on the other two): accuracy")
    table.add_column("held-out tercile")
    table.add_column("speed, m/s", justify="right")
    table.add_column("paper", justify="right")
    table.add_column("robust", justify="right", style="bold")
    table.add_column("robust candidate (chosen by validation)")
    names = ("slow", "middle", "fast")
    for f in res["folds"]:
        lo, hi = f["speed_range_m_s"]
        table.add_row(names[f["held_out_tercile"]], f"{lo:.2f}–{hi:.2f}", f"{f['paper']['accuracy']:.4f}",
                      f"{f['robust']['accuracy']:.4f}", f["robust_variant"])  # fmt: skip
    table.add_row("mean", "", f"{res['paper']:.4f}", f"{res['robust']:.4f}", "")
    out.print(table)
    if args.json:
        write_json(res, args.json)
    return 0


def simulate_on(ex: Executor) -> Simulate:
    """A :data:`proprioterrain.demo.Simulate` running one task per simulated run on ``ex`` (a cluster
    :class:`~proprioterrain.cluster.Executor`): failures reported in one line each, then all raised."""
    from proprioterrain.demo import simulate_one

    def run(jobs: Sequence[dict[str, Any]], _workers: int) -> list[Recording]:
        outcome = ex.run(
            simulate_one,
            list(jobs),
            names=[f"{j['terrain']} {j['speed']} m/s seed {j['seed']}" for j in jobs],
            description="simulating Spot",
            on_failure=_report_failure,
        )
        outcome.raise_failures("simulated runs")
        return outcome.done()

    return run


def _run_speed_benchmark(args: argparse.Namespace) -> int:
    from rich.table import Table

    from proprioterrain.errors import InputError
    from proprioterrain.io import write_json
    from proprioterrain.speed_benchmark import KEYS, SpeedPlan, run_speed_benchmark

    seconds = (args.train_seconds, args.test_seconds, args.course_seconds)
    if min(seconds) < 5.0:
        raise InputError("benchmark speeds: every run needs at least 5 s (--train/--test/--course-seconds)")
    plan = SpeedPlan(tuple(_seed_list(args.seeds)), *seconds, workers=2 if args.workers is None else args.workers)

    def log(message: str) -> None:
        console.print(message, highlight=False)

    if args.scheduler is None:
        res = run_speed_benchmark(plan, log=log)
    else:
        from proprioterrain.cluster import executor

        if args.workers is not None:
            raise InputError("give --scheduler (a running cluster) or --workers (simulation processes), not both")
        with executor(args.scheduler) as ex:
            res = run_speed_benchmark(plan, simulate=simulate_on(ex), log=log)
    table = Table(title=f"SIMULATED speed benchmark, trained at 1.0 m/s only (seeds {args.seeds}): accuracy")
    table.add_column("pipeline")
    for key in KEYS:
        table.add_column(f"{key} m/s" if key[0].isdigit() else key, justify="right")
    table.add_column("operator patchwork", justify="right")
    rows = (("paper (N = 9)", "paper"), ("robust", "robust"), ("robust + Bayes filter", "robust_filtered"),
            ("beyond: robust trained at 0.5 + 1.0 m/s", "multispeed"))  # fmt: skip
    for title, name in rows:
        table.add_row(title, *[f"{res[name][k]:.1%}" for k in KEYS], f"{res['operator_patchwork'][name]:.1%}")
    out.print(table)
    lag, flips = res["lag_s"], res["flips_per_min"]
    chosen = "; ".join(f"seed {s}: {r['chosen']}" for s, r in res["seeds"].items())
    out.print(
        f"filtered robust: median transition lag {'—' if lag is None else f'{lag:.2f} s'} (mixed course), "
        f"{'—' if flips is None else f'{flips:.2f}'} flips per minute on uniform terrain; "
        f"robust pipeline chosen by validation: {chosen}",
        highlight=False,
    )
    if args.json:
        write_json(res, args.json)
    return 0


def _add_replay(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("replay", help="stream a recording or a bag through the online (S = 1) classifier")
    p.add_argument(
        "source", metavar="RECORDING_OR_BAG", help="recording (.parquet/.csv), bag (.bag/.mcap/.db3/folder) or .bddf"
    )
    p.add_argument("--model", required=True, type=Path, help="trained model file")
    p.add_argument("--realtime", action="store_true", help="pace the samples at their recorded rate")
    p.add_argument("--out", type=Path, help="folder for timeline.csv and timeline.png")
    p.add_argument("--json", type=Path, help="write accuracy, mean and per-transition lags as JSON")
    p.add_argument("--labels", type=Path, help="intervals file (start,end,terrain) labelling the source")
    p.add_argument(
        "--smoothing",
        default="model",
        help="temporal smoothing: none, majority:M, ema:ALPHA, bayes[:PER_METRE[:METRES[:FLOOR]]] (the Bayes "
        "filter per metre walked) or model: the one the model file records, else none (model)",
    )
    p.add_argument(
        "--unknown-threshold", type=float, default=1.0, help="novelty above which the label is unknown (1; inf: never)"
    )
    view = p.add_argument_group("live view and recordings (Foxglove; layout: foxglove/proprioterrain-layout.json)")
    view.add_argument("--mcap", type=Path, help="write the driver topics and every terrain output as one ROS 2 MCAP")
    view.add_argument("--live", action="store_true", help="serve the same channels to the Foxglove app (WebSocket)")
    view.add_argument("--host", default="127.0.0.1", help="address the live view binds (127.0.0.1)")
    view.add_argument("--port", type=int, default=8765, help="live view port (8765; 0: a free one)")
    view.add_argument("--speed", type=float, default=1.0, help="live pace, times the recorded rate (1; 0: no pause)")
    view.add_argument("--wait-client", type=float, help="seconds to wait for a live client (default: until one)")
    view.add_argument("--linger", type=float, default=1.0, help="seconds the live view stays up after the end (1)")
    _map_options(p)
    _mobility_options(p)
    p.set_defaults(run=_run_replay)


def _replay_views(
    args: argparse.Namespace, rec: Any, timeline: Any, result: dict[str, Any], decisions: Any, grids: Any
) -> None:
    """``--mcap`` and ``--live``: the replay's channels (see proprioterrain.spot.channels) to a file or the app."""
    from proprioterrain.spot.channels import ReplayOutputs, message_stream, write_mcap

    stream = message_stream(ReplayOutputs(rec, timeline, decisions, grids), source=args.source)
    if args.mcap:
        result["mcap"] = {"path": str(write_mcap(stream, args.mcap)), "messages": stream.counts()}
        out.print(
            f"MCAP written to {args.mcap} ({len(stream.messages)} messages on {len(stream.channels)} topics)",
            highlight=False,
        )
    if args.live:
        from proprioterrain.spot.live import serve

        sent = serve(
            stream, host=args.host, port=args.port, speed=args.speed, wait_for_client=args.wait_client,
            linger=args.linger, say=lambda line: out.print(line, highlight=False),
        )  # fmt: skip
        result["live"] = {"messages_sent": sent}
        out.print(f"live view: {sent} messages sent", highlight=False)


def _map_options(p: argparse.ArgumentParser) -> None:
    """The terrain map's outputs and grid (see proprioterrain.terrain_map)."""
    from proprioterrain.spot.ros.common import DEFAULT_MAP_RATE
    from proprioterrain.terrain_map import DEFAULT_EXTENT, DEFAULT_MIN_CONFIDENCE, DEFAULT_RESOLUTION, DEFAULT_SPATIAL

    g = p.add_argument_group("terrain map")
    g.add_argument("--map", type=Path, metavar="PNG", help="write the terrain map (class layer and path) as a PNG")
    g.add_argument("--map-out", type=Path, metavar="NPZ", help="write the map's layers and grid metadata as .npz")
    g.add_argument(
        "--map-resolution",
        type=_positive_float,
        default=DEFAULT_RESOLUTION,
        help=f"cell side in m ({DEFAULT_RESOLUTION})",
    )
    g.add_argument(
        "--map-extent",
        type=_positive_float,
        default=DEFAULT_EXTENT,
        help=f"side of the square map in m ({DEFAULT_EXTENT:g})",
    )
    g.add_argument("--map-frame", default="odom", choices=("odom", "vision"), help="odometry frame of the poses (odom)")
    g.add_argument(
        "--map-rate",
        type=_positive_float,
        default=DEFAULT_MAP_RATE,
        help=f"grids per s in --mcap/--live ({DEFAULT_MAP_RATE:g})",
    )
    g.add_argument(
        "--map-min-confidence",
        type=_probability,
        default=DEFAULT_MIN_CONFIDENCE,
        metavar="P",
        help=f"windows whose top probability is below P are not fused ({DEFAULT_MIN_CONFIDENCE:g})",
    )
    g.add_argument(
        "--map-spatial",
        type=_nonnegative_float,
        default=DEFAULT_SPATIAL,
        metavar="BETA",
        help=f"coupling of the spatial prior between neighbouring cells, 0 = off ({DEFAULT_SPATIAL:g})",
    )


def _mobility_options(p: argparse.ArgumentParser) -> None:
    """Terrain profiles and the hysteresis of the mobility decisions (see proprioterrain.mobility)."""
    from proprioterrain.mobility import DEFAULT_MIN_DURATION, DEFAULT_MIN_INTERVAL, DEFAULT_MIN_PROBABILITY

    p.add_argument(
        "--profiles",
        type=Path,
        metavar="FILE",
        help="terrain profiles YAML (cost, ground_mu_hint, grated_surfaces_mode, speed_limit per terrain; "
        "default: the shipped profiles)",
    )
    p.add_argument(
        "--min-probability",
        type=float,
        default=DEFAULT_MIN_PROBABILITY,
        metavar="P",
        help=f"a terrain change is acted on once its vote share is ≥ P ... ({DEFAULT_MIN_PROBABILITY:g})",
    )
    p.add_argument(
        "--min-duration",
        type=float,
        default=DEFAULT_MIN_DURATION,
        metavar="S",
        help=f"... for ≥ S seconds ({DEFAULT_MIN_DURATION:g})",
    )
    p.add_argument(
        "--min-interval",
        type=float,
        default=DEFAULT_MIN_INTERVAL,
        metavar="S",
        help=f"at most one mobility decision per S seconds ({DEFAULT_MIN_INTERVAL:g})",
    )


def _replay_decisions(args: argparse.Namespace, timeline: Any, profiles: Any) -> list[Any]:
    """The mobility decisions over the replayed predictions, as the nodes would take them."""
    from proprioterrain.mobility import HintDecider, model_profiles
    from proprioterrain.replay import decisions

    decider = HintDecider(
        model_profiles(timeline.classes, profiles),
        min_probability=args.min_probability,
        min_duration=args.min_duration,
        min_interval=args.min_interval,
    )
    return decisions(timeline, decider)


def _fmt(value: float | None, spec: str) -> str:
    return "n/a" if value is None else format(value, spec)


def _smoothing_spec(smoothing: Any) -> str:
    """How a streaming classifier's smoothing is spelt in the JSON outputs ("none" when off)."""
    from proprioterrain.smoothing import BayesFilter, ExponentialSmoothing, MajoritySmoothing

    if isinstance(smoothing, BayesFilter):
        return smoothing.spec
    if isinstance(smoothing, MajoritySmoothing):
        return f"majority:{smoothing.m}"
    if isinstance(smoothing, ExponentialSmoothing):
        return f"ema:{smoothing.alpha:g}"
    return "none"


def _run_replay(args: argparse.Namespace) -> int:
    import math

    from proprioterrain.io import load_profiles, write_json
    from proprioterrain.replay import read_source, replay, summarize, write_outputs
    from proprioterrain.streaming import StreamingClassifier

    profiles = None if args.profiles is None else load_profiles(args.profiles)
    cost_map = None if profiles is None else profiles.costs()
    clf = StreamingClassifier.load(
        args.model, smoothing=args.smoothing, unknown_threshold=args.unknown_threshold, cost_map=cost_map
    )
    if profiles is not None:
        profiles.require(clf.classes)
    rec = read_source(args.source, labels=args.labels)
    timeline = replay(clf, rec, realtime=args.realtime, progress=True)
    summary = summarize(timeline)
    taken = _replay_decisions(args, timeline, profiles)
    summary["decisions"] = [d.as_dict() for d in taken]
    threshold = args.unknown_threshold if math.isfinite(args.unknown_threshold) else None
    result = {
        "source": str(args.source),
        "model": str(args.model),
        "realtime": bool(args.realtime),
        "smoothing": _smoothing_spec(clf.smoothing),
        "unknown_threshold": threshold,
        **summary,
    }
    out.print(
        f"replayed {summary['n_samples']} samples in {summary['elapsed_s']:.2f} s: {summary['n_predictions']} "
        f"predictions, {summary['n_unknown']} unknown, {summary['n_problems']} skipped or reset",
        highlight=False,
    )
    if summary["n_predictions"] == 0:
        out.print(f"no predictions: the stream never filled the {clf.window}-sample window", highlight=False)
    elif summary["accuracy"] is None:
        out.print("no labelled predictions: accuracy and transition lag not computed (see --labels)", highlight=False)
    else:
        lags = summary["transitions"]
        found = sum(x["lag_s"] is not None for x in lags)
        lag = "n/a" if summary["lag_s"] is None else f"{summary['lag_s']:.2f} s"
        out.print(
            f"accuracy {summary['accuracy']:.3f} over {summary['n_scored']} labelled predictions; "
            f"mean transition lag {lag} ({found} of {len(lags)} transitions recognised); "
            f"{_fmt(summary['flips_per_min'], '.2f')} flips per minute",
            highlight=False,
        )
        if summary["raw"] is not None:
            raw = summary["raw"]
            out.print(
                f"raw (unsmoothed): accuracy {_fmt(raw['accuracy'], '.3f')}, mean lag {_fmt(raw['lag_s'], '.2f')} s, "
                f"{_fmt(raw['flips_per_min'], '.2f')} flips per minute",
                highlight=False,
            )
    out.print(
        f"{len(summary['decisions'])} mobility decisions (terrain changes acted on: "
        f"p ≥ {args.min_probability:g} for ≥ {args.min_duration:g} s, at most one per {args.min_interval:g} s)",
        highlight=False,
    )
    if args.out:
        result["outputs"] = write_outputs(timeline, args.out, title=Path(args.source).name)
        out.print(f"timeline written to {args.out} (timeline.csv, timeline.png)", highlight=False)
    views = bool(args.mcap or args.live)
    map_result, grids = _replay_map(args, clf, rec, timeline, views)
    result.update(map_result)
    if views:
        _replay_views(args, rec, timeline, result, taken, grids)
    if args.json:
        write_json(result, args.json)
    return 0


def _replay_map(
    args: argparse.Namespace, clf: Any, rec: Any, timeline: Any, views: bool
) -> tuple[dict[str, Any], list[Any]]:
    """Build the terrain map when asked for (--map, --map-out), when the recording is labelled (for
    map_cell_accuracy) or for the grids of --mcap/--live (``views``: taken at --map-rate); write and report it.
    Returns the result's entries and the grids (sample index, cost grid, class grid)."""
    from proprioterrain.errors import InputError
    from proprioterrain.replay import MapSnapshots, map_accuracy, map_timeline, write_map_npz, write_map_png
    from proprioterrain.spot.ros.common import map_grids

    wanted = args.map is not None or args.map_out is not None
    if not (wanted or rec.is_labelled or views):
        return {}, []
    needed = [f"body.{args.map_frame}.position.{a}" for a in "xy"]
    if any(name not in rec.names for name in needed):
        if wanted:
            raise InputError(f"{args.source}: the terrain map needs the body position ({', '.join(needed)})")
        return ({"map_cell_accuracy": None} if rec.is_labelled else {}), []
    snapshots = MapSnapshots(timeline.time, args.map_rate) if views else None
    tmap, feet = map_timeline(
        timeline, rec, clf, resolution=args.map_resolution, width=args.map_extent, height=args.map_extent,
        frame=args.map_frame, min_confidence=args.map_min_confidence, spatial=args.map_spatial, snapshots=snapshots,
    )  # fmt: skip
    grids = [] if snapshots is None else [(i, *map_grids(lay, t)) for i, lay, t in snapshots.taken]
    if not (wanted or rec.is_labelled):
        return {}, grids
    layers = tmap.layers()
    acc = map_accuracy(layers, feet, timeline)
    result: dict[str, Any] = {"map_cell_accuracy": acc, "map_cells_visited": int(layers.visited.sum())}
    cells = f"terrain map: {result['map_cells_visited']} cells of {layers.resolution:g} m visited"
    out.print(cells + ("" if acc is None else f", cell accuracy {acc:.3f}"), highlight=False)
    if args.map is not None:
        write_map_png(layers, feet, args.map, title=Path(args.source).name)
        result["map_png"] = str(args.map)
    if args.map_out is not None:
        write_map_npz(layers, args.map_out)
        result["map_npz"] = str(args.map_out)
    return result, grids


def _ros_node_options(p: argparse.ArgumentParser, default_ns: str) -> None:
    """Options shared by the ROS 1 and ROS 2 nodes (see proprioterrain.spot.ros.common.NodeConfig)."""
    p.add_argument("--model", required=True, type=Path, help="trained model file, loaded once at start-up")
    p.add_argument("--namespace", help=f"the driver's namespace (default: {default_ns})")
    for name, default in (
        ("joint-states", "joint_states"),
        ("feet", "status/feet"),
        ("twist", "odometry/twist"),
        ("label", "terrain/label"),
        ("probabilities", "terrain/probabilities"),
        ("cost", "terrain/cost"),
        ("reason", "terrain/reason"),
    ):
        p.add_argument(f"--{name}-topic", metavar="TOPIC", help=f"topic (default <namespace>/{default})")
    p.add_argument(
        "--burst-window",
        type=float,
        default=0.01,
        metavar="S",
        help="seconds within which one robot state's joint states, feet and twist arrive (0.01)",
    )
    p.add_argument(
        "--smoothing",
        metavar="SPEC",
        help="temporal smoothing, published beside the raw outputs on <namespace>/terrain/filtered/{label,"
        "probabilities}: none, majority:M, ema:ALPHA or bayes[:PER_METRE[:METRES[:FLOOR]]] (default: the one the "
        "model file records, if any)",
    )
    _mobility_options(p)
    p.add_argument("--mobility-hint-topic", metavar="TOPIC", help="topic (default <namespace>/terrain/mobility_hint)")
    p.add_argument("--speed-limit-topic", metavar="TOPIC", help="nav2_msgs/SpeedLimit topic (default /speed_limit)")


def _ros_node_config(args: argparse.Namespace) -> Any:
    from proprioterrain.spot.ros.common import NodeConfig

    return NodeConfig(
        model=args.model,
        namespace=args.namespace,
        joint_states_topic=args.joint_states_topic,
        feet_topic=args.feet_topic,
        twist_topic=args.twist_topic,
        label_topic=args.label_topic,
        probabilities_topic=args.probabilities_topic,
        cost_topic=args.cost_topic,
        reason_topic=args.reason_topic,
        burst_window=args.burst_window,
        profiles=args.profiles,
        set_terrain_params=getattr(args, "set_terrain_params", False),
        mobility_hint_topic=args.mobility_hint_topic,
        speed_limit_topic=args.speed_limit_topic,
        terrain_params_service=getattr(args, "terrain_params_service", None),
        min_probability=args.min_probability,
        min_duration=args.min_duration,
        min_interval=args.min_interval,
        smoothing=args.smoothing,
    )


def _ros_map_options(p: argparse.ArgumentParser) -> None:
    """The nodes' terrain map (see proprioterrain.spot.ros.common.MapConfig)."""
    # the defaults are MapConfig's (not imported here: the ROS adapter would load the classifier at parser build)
    g = p.add_argument_group("terrain map (nav_msgs/OccupancyGrid of the cost, and of the class)")
    g.add_argument("--no-map", action="store_true", help="do not build or publish the terrain map")
    g.add_argument("--map-resolution", type=_positive_float, help="cell side in m (0.5)")
    g.add_argument("--map-extent", type=_positive_float, help="side of the square map in m (60)")
    g.add_argument("--map-frame", help="frame_id of the grids (default: the odometry's frame)")
    g.add_argument("--map-origin", type=_xy, metavar="X,Y", help="map centre in the frame (default: the start)")
    g.add_argument("--map-rate", type=_positive_float, help="grids published per second (1)")
    g.add_argument(
        "--map-min-confidence",
        type=_probability,
        metavar="P",
        help="windows whose top probability is below P are not fused",
    )
    g.add_argument(
        "--map-spatial",
        type=_nonnegative_float,
        metavar="BETA",
        help="coupling of the spatial prior between neighbouring cells",
    )
    g.add_argument("--odometry-topic", metavar="TOPIC", help="default <namespace>/odometry")
    g.add_argument("--map-cost-topic", metavar="TOPIC", help="default <namespace>/terrain/map/cost")
    g.add_argument("--map-class-topic", metavar="TOPIC", help="default <namespace>/terrain/map/class")


def _xy(text: str) -> tuple[float, float]:
    try:
        x, y = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected X,Y in metres, got {text!r}") from None
    return (x, y)


def _ros_map_config(args: argparse.Namespace) -> Any:
    from proprioterrain.spot.ros.common import MapConfig

    given = {
        "resolution": args.map_resolution,
        "extent": args.map_extent,
        "frame": args.map_frame,
        "origin": args.map_origin,
        "rate": args.map_rate,
        "min_confidence": args.map_min_confidence,
        "spatial": args.map_spatial,
        "odometry_topic": args.odometry_topic,
        "cost_topic": args.map_cost_topic,
        "class_topic": args.map_class_topic,
    }
    return MapConfig(enabled=not args.no_map, **{k: v for k, v in given.items() if v is not None})


def _add_ros2(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("ros2", help="run the ROS 2 terrain node on the spot_ros2 driver's topics")
    _ros_node_options(p, "the root, as spot_ros2 without a spot_name")
    _ros_map_options(p)
    p.add_argument(
        "--ros-args",
        nargs=argparse.REMAINDER,
        default=[],
        help="everything after it goes to ROS 2 (e.g. --ros-args -p namespace:=/spot)",
    )
    p.set_defaults(run=_run_ros2)


def _run_ros2(args: argparse.Namespace) -> int:
    from proprioterrain.spot.ros import ros2_node

    return ros2_node.main(_ros_node_config(args), args.ros_args, map_config=_ros_map_config(args))


def _add_ros1(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("ros1", help="run the ROS 1 terrain node on the spot_ros driver's topics")
    _ros_node_options(p, "/spot; joint_states stays at the root")
    _ros_map_options(p)
    p.add_argument(
        "--set-terrain-params",
        action="store_true",
        help="call the driver's terrain_params service (spot_msgs/SetTerrainParams) on each decided terrain change",
    )
    p.add_argument("--terrain-params-service", metavar="NAME", help="service (default <namespace>/terrain_params)")
    p.set_defaults(run=_run_ros1)


def _run_ros1(args: argparse.Namespace) -> int:
    from proprioterrain.spot.ros import ros1_node

    return ros1_node.main(_ros_node_config(args), map_config=_ros_map_config(args))


# ---------------------------------------------------------------------------------------------------- main
#: every sub-command's ``_add_`` function, in the order ``--help`` lists them
COMMANDS: tuple[Callable[[argparse._SubParsersAction], None], ...] = (
    _add_benchmark,
    _add_demo,
    _add_evaluate,
    _add_extend,
    _add_ingest,
    _add_predict,
    _add_replay,
    _add_ros1,
    _add_ros2,
    _add_simulate,
    _add_train,
    _add_tune,
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="proprioterrain",
        description="Terrain classification for legged robots from proprioception alone.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for add in COMMANDS:
        add(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    runner: Runner = args.run
    try:
        return int(runner(args) or 0)
    except ProprioterrainError as err:
        console.print(f"[bold red]error:[/] {err}", highlight=False, soft_wrap=True)
        return 2
    except KeyboardInterrupt:
        console.print("[bold red]interrupted[/]")
        return 130
    except BrokenPipeError:
        return 1


if __name__ == "__main__":
    sys.exit(main())
