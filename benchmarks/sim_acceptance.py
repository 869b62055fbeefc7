"""Acceptance sweep of the simulator (issues 6 and 11): upright and speed tracking over many seeds, JSON + markdown.

Required, for 60 s runs of the wide variety (families drawn per seed): upright (no fall) on concrete, grass and
rocks at 0.5 and 1.0 m/s for ≥ 9 of 10 seeds and at 1.5 m/s on concrete; the mean forward speed of every run
within 10 % of the command at 0.5 and 1.0 m/s. The same at 0.5 and 1.0 m/s for every family's extremes
(``SimOptions.family`` pinned at 0 and 1: short dry turf and long wet grass, fine gravel and the largest rocks,
dry broom-finished and wet smooth concrete). Also measured and reported, not required: grass and rocks at
1.5 m/s, the mixed course and the operator course (speed changes and turns on a patchwork), and on rock cells the
fraction of stance contacts touching a rock.

    .venv/bin/python benchmarks/sim_acceptance.py                       # 10 seeds × 60 s, 2 processes
    .venv/bin/python benchmarks/sim_acceptance.py --seeds 2 --duration 10 --json /tmp/acc.json   # smoke
    .venv/bin/python benchmarks/sim_acceptance.py --only grass --json benchmarks/results/sim_acceptance_grass.json

Writes ``--json`` (default benchmarks/results/sim_acceptance.json) and the markdown table beside it (``.md``).
Exit status 0 when every required condition passes, 1 otherwise.
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path
from typing import Any

from proprioterrain.io import atomic_path, write_json
from proprioterrain.sim import SimJob, SimOptions, simulate_many

DEFAULT_JSON = Path(__file__).parent / "results" / "sim_acceptance.json"
#: (terrain or course, m/s, pinned family position or None = drawn per seed)
REQUIRED = [(t, v, None) for t in ("concrete", "grass", "rocks") for v in (0.5, 1.0)] + [("concrete", 1.5, None)]
EXTREMES = [(t, v, f) for t in ("concrete", "grass", "rocks") for f in (0.0, 1.0) for v in (0.5, 1.0)]
EXTRA = [("grass", 1.5, None), ("rocks", 1.5, None), ("mixed", 1.0, None), ("operator", 1.0, None)]
FAMILY_NAMES: dict[str, dict[float | None, str]] = {
    "concrete": {None: "drawn", 0.0: "dry broom-finished", 1.0: "wet smooth"},
    "grass": {None: "drawn", 0.0: "short dry turf", 1.0: "long wet, soft soil"},
    "rocks": {None: "drawn", 0.0: "fine gravel", 1.0: "largest rocks"},
    "mixed": {None: "drawn"},
    "operator": {None: "drawn"},
}
SPEED_TOLERANCE = 0.10
MIN_UPRIGHT = 0.9


def summarise(
    what: str, speed: float, family: float | None, metas: list[dict[str, Any]], required: bool
) -> dict[str, Any]:
    n = len(metas)
    upright = sum(not m["falls"] for m in metas)
    speeds = [m["mean_forward_speed"] for m in metas]
    tracked = None if what == "operator" else sum(abs(s - speed) <= SPEED_TOLERANCE * speed for s in speeds)
    rock = [m["rock_contact_fraction"] for m in metas if m["rock_contact_fraction"] is not None]
    no_rock = [m["rock_windows_without_rock"] for m in metas if m["rock_windows_without_rock"] is not None]
    checks = [upright >= MIN_UPRIGHT * n]
    if speed <= 1.0 and tracked is not None:
        checks.append(tracked == n)
    return {
        "what": what,
        "speed": speed,
        "family": family,
        "required": required,
        "seeds": n,
        "upright": upright,
        "falls": sum(len(m["falls"]) for m in metas),
        "mean_speed": round(statistics.fmean(speeds), 4),
        "min_speed": round(min(speeds), 4),
        "max_speed": round(max(speeds), 4),
        "within_10pct": tracked,
        "rock_contact_fraction": round(statistics.fmean(rock), 3) if rock else None,
        "rock_windows_without_rock": round(statistics.fmean(no_rock), 3) if no_rock else None,
        "passed": all(checks) if required else None,
    }


def markdown(rows: list[dict[str, Any]], duration: float, seeds: int) -> str:
    lines = [
        f"Simulated Spot (MuJoCo), {duration:g} s runs, seeds 0–{seeds - 1}: upright = runs without a fall; speed = "
        "mean forward speed over the run (mean, min–max over seeds); rock contact = share of stance contacts on rock "
        "cells that touch a rock.",
        "",
        "| terrain / course | family | command m/s | upright | mean speed m/s (min–max) | within 10 % | rock contact | "
        "required | result |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        within = "—" if r["within_10pct"] is None else f"{r['within_10pct']}/{r['seeds']}"
        rock = "—" if r["rock_contact_fraction"] is None else f"{r['rock_contact_fraction']:.0%}"
        result = "—" if r["passed"] is None else ("pass" if r["passed"] else "**FAIL**")
        lines.append(
            f"| {r['what']} | {FAMILY_NAMES[r['what']][r['family']]} | {r['speed']:.1f} | {r['upright']}/{r['seeds']} "
            f"| {r['mean_speed']:.3f} "
            f"({r['min_speed']:.3f}–{r['max_speed']:.3f}) | {within} | {rock} | "
            f"{'yes' if r['required'] else 'no'} | {result} |"
        )
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=10, help="seeds 0..N-1 per condition (default 10)")
    parser.add_argument("--duration", type=float, default=60.0, help="seconds per run (default 60)")
    parser.add_argument("--workers", type=int, default=2, help="processes (default 2)")
    parser.add_argument("--required-only", action="store_true", help="skip the informational conditions")
    parser.add_argument("--no-extremes", action="store_true", help="skip the pinned family extremes")
    parser.add_argument("--only", nargs="+", metavar="TERRAIN", help="only these terrains or courses (a re-check)")
    parser.add_argument("--json", type=Path, default=DEFAULT_JSON)
    args = parser.parse_args(argv)
    conditions = [(w, v, f, True) for w, v, f in REQUIRED + ([] if args.no_extremes else EXTREMES)]
    conditions += [] if args.required_only else [(w, v, f, False) for w, v, f in EXTRA]
    if args.only:
        conditions = [c for c in conditions if c[0] in args.only]
        if not conditions:
            parser.error(f"--only {' '.join(args.only)}: no condition left")
    jobs = [
        SimJob(w, v, args.duration, s, SimOptions(family=f)) for w, v, f, _ in conditions for s in range(args.seeds)
    ]
    started = time.perf_counter()
    recs = simulate_many(jobs, workers=args.workers, progress=True, description="acceptance sweep")
    wall = time.perf_counter() - started
    rows = []
    for k, (what, speed, family, required) in enumerate(conditions):
        metas = [dict(r.meta.extra) for r in recs[k * args.seeds : (k + 1) * args.seeds]]
        rows.append(summarise(what, speed, family, metas, required))
    table = markdown(rows, args.duration, args.seeds)
    print(table)
    passed = all(r["passed"] for r in rows if r["required"])
    result = {
        "benchmark": "sim_acceptance",
        "duration_s": args.duration,
        "seeds": args.seeds,
        "only": args.only,
        "workers": args.workers,
        "wall_s": round(wall, 1),
        "simulated_s": args.duration * len(jobs),
        "passed": passed,
        "conditions": rows,
        "falls": {
            f"{j.what}@{j.speed}/family{j.options.family}/seed{j.seed}": r.meta.extra["falls"]
            for j, r in zip(jobs, recs, strict=True)
            if r.meta.extra["falls"]
        },
    }
    write_json(result, args.json)
    with atomic_path(args.json.with_suffix(".md")) as tmp:
        tmp.write_text(table)
    print(f"{len(jobs)} runs, {args.duration * len(jobs):.0f} simulated s in {wall:.0f} s; written {args.json}")
    return 0 if passed else 1


if __name__ == "__main__":
    raise SystemExit(main())
