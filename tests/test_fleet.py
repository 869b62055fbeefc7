"""Fleet runs on a real Dask cluster (worker processes on 127.0.0.1) equal the single-process path, byte for byte
where the output is bytes; failed and killed tasks; the feature store's reuse and invalidation."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
import warnings
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from proprioterrain.borealtc import load_borealtc, run_benchmark
from proprioterrain.cli import main, simulate_on
from proprioterrain.cluster import Executor, executor
from proprioterrain.errors import InputError
from proprioterrain.feature_store import CacheWarning, FeatureStore
from proprioterrain.features import window_features
from proprioterrain.fleet import (
    Part,
    fill_cache,
    ingest_fleet,
    part_columns,
    part_windows,
    train_fleet,
    training_windows,
)
from proprioterrain.io import load_model, read_recording, write_recording
from proprioterrain.model import TerrainModel, candidate_spec, merge_named, part_stats, train
from proprioterrain.signals import Recording, RecordingMeta
from proprioterrain.spot.bags import write_spot_bag
from proprioterrain.spot.ingest import ingest
from test_bags import RATE, small_recording
from test_borealtc import _write_run

from conftest import synthetic_recording

TERRAINS = ("concrete", "grass", "rocks")


@pytest.fixture(scope="module")
def cluster() -> Iterator[Executor]:
    with executor(workers=2) as ex:
        yield ex


@pytest.fixture(scope="module")
def recordings(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    """Six labelled recordings on disk: each terrain twice, then one mixed held-out run."""
    root = tmp_path_factory.mktemp("recs")
    paths = []
    for i, terrain in enumerate(TERRAINS * 2):
        rec = synthetic_recording([terrain], seconds_each=12.0, seed=10 + i)
        paths.append(write_recording(rec.with_meta(source=f"run{i}"), root / f"run{i}.parquet"))
    return paths


def _bags(folder: Path, n: int, samples: int) -> list[Path]:
    folder.mkdir(parents=True, exist_ok=True)
    out = []
    for i in range(n):
        rec = small_recording(samples)
        shifted = Recording.from_arrays(rec.time + 100.0 * i, values=rec.values + i, names=rec.names,
                                        meta=RecordingMeta(rate_hz=RATE))  # fmt: skip
        out.append(write_spot_bag(shifted, folder / f"run{i}.bag"))
    return out


def test_ingest_on_the_cluster_writes_the_bytes_of_the_in_process_ingest(tmp_path: Path, cluster: Executor) -> None:
    bags = _bags(tmp_path / "in", 4, 80)
    ingest(bags, tmp_path / "local", terrain="grass")
    outcome = ingest_fleet(bags, tmp_path / "dask", cluster, terrain="grass", progress=False)
    assert outcome.failures == []
    names = sorted(p.name for p in (tmp_path / "local").iterdir())
    assert names == sorted(p.name for p in (tmp_path / "dask").iterdir()) == [f"run{i}.parquet" for i in range(4)]
    for name in names:
        assert (tmp_path / "dask" / name).read_bytes() == (tmp_path / "local" / name).read_bytes()


def test_a_failed_bag_is_named_and_the_others_are_written(
    tmp_path: Path, cluster: Executor, capsys: pytest.CaptureFixture[str]
) -> None:
    bags = _bags(tmp_path / "in", 2, 40)
    (tmp_path / "in" / "broken.bag").write_bytes(b"#ROSBAG V2.0\nnot a bag at all")
    address = cluster.client.scheduler.address
    code = main(["ingest", str(tmp_path / "in"), "--terrain", "rocks", "--out", str(tmp_path / "out"),
                 "--scheduler", address])  # fmt: skip
    err = capsys.readouterr().err
    assert code == 2
    assert "1 of 3 inputs failed" in err and "broken.bag" in err and "Traceback" not in err
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == [p.with_suffix(".parquet").name for p in bags]


def test_features_and_model_on_the_cluster_equal_the_in_process_ones(recordings: list[Path], cluster: Executor) -> None:
    recs = [read_recording(p) for p in recordings]
    spec = candidate_spec(recs[:5], "rich")
    for path, rec in zip(recordings, recs, strict=True):
        remote = cluster.client.submit(part_windows, Part(str(path), spec, 9), pure=False).result()[0]
        local = window_features(rec, spec, 9)
        np.testing.assert_array_equal(remote.X, local.X)
        np.testing.assert_array_equal(remote.labels, local.labels)
        np.testing.assert_array_equal(remote.pure, local.pure)
    fit = {"n_features": 12, "variance": 0.95, "n_neighbors": 5}
    ours = train_fleet([str(p) for p in recordings[:5]], cluster, window=9, families="rich", progress=False, **fit)
    theirs = train(recs[:5], window=9, families="rich", **fit)
    assert ours.features == theirs.features  # the FCQ ranking, in order
    assert ours.classes == theirs.classes
    np.testing.assert_allclose(ours.scale_mean, theirs.scale_mean, rtol=0, atol=1e-9)
    np.testing.assert_allclose(ours.scale_std, theirs.scale_std, rtol=1e-9)
    assert ours.n_components == theirs.n_components
    np.testing.assert_allclose(np.abs(ours.components @ theirs.components.T), np.eye(ours.n_components), atol=1e-9)
    held_out = theirs.windows(recs[5])
    a, pa = ours.predict_windows(held_out)
    b, pb = theirs.predict_windows(held_out)
    assert a.tobytes() == b.tobytes() and pa.tobytes() == pb.tobytes()


def _arrays(model: TerrainModel) -> dict[str, bytes]:
    names = ("scale_mean", "scale_std", "pca_mean", "components", "train_points", "train_features", "train_labels")
    return {name: np.asarray(getattr(model, name)).tobytes() for name in names}


def test_the_model_and_its_statistics_do_not_depend_on_the_workers(
    tmp_path: Path, recordings: list[Path], cluster: Executor
) -> None:
    """Pass 1's tree of merges on the workers, pass 2 computing only the selected columns (or reading them from
    the feature store): 2 workers, 1 and none give the same statistics and model, to the last bit."""
    paths = [str(p) for p in recordings[:5]]
    recs = [read_recording(p) for p in paths]
    spec = candidate_spec(recs, "rich")
    parts = [Part(p, spec, 9) for p in paths]
    fit = {"n_features": 12, "variance": 0.95, "n_neighbors": 5}
    held_out = train(recs, window=9, families="rich", **fit).windows(read_recording(recordings[5]))
    with executor(workers=1) as one:
        places = {"2 workers": cluster, "1 worker": one, "in process": Executor()}
        sums = {k: ex.map_reduce(part_stats(training_windows, spec), merge_named, parts) for k, ex in places.items()}
        models = {
            k: train_fleet(paths, ex, window=9, families="rich", progress=False, **fit) for k, ex in places.items()
        }
        cached = train_fleet(paths, one, window=9, families="rich", cache=tmp_path / "c", progress=False, **fit)
    classes, total = sums["in process"]
    assert classes == list(TERRAINS)
    for names, st in sums.values():
        assert names == classes
        for field in ("counts", "means", "scatter", "minimum", "maximum", "twins"):
            assert getattr(st, field).tobytes() == getattr(total, field).tobytes(), field
    reference = models["in process"]
    labels, proba = reference.predict_windows(held_out)
    for model in (*models.values(), cached):
        assert model.features == reference.features
        assert _arrays(model) == _arrays(reference)
        a, pa = model.predict_windows(held_out)
        assert a.tobytes() == labels.tobytes() and pa.tobytes() == proba.tobytes()
    # pass 2's columns from the store are those of the full computation
    stored = part_columns(Part(paths[0], spec, 9, None, str(tmp_path / "c")), reference.features)
    full = window_features(recs[0], spec, 9)
    assert stored.columns(reference.features).tobytes() == full.columns(reference.features).tobytes()


def test_a_failed_part_of_the_tree_is_named(recordings: list[Path], cluster: Executor) -> None:
    spec = candidate_spec([read_recording(recordings[0])], "paper")
    parts = [Part(str(recordings[0]), spec, 9), Part(str(recordings[0].with_name("gone.parquet")), spec, 9)]
    with pytest.raises(InputError, match=r"gone\.parquet"):
        cluster.map_reduce(part_stats(training_windows, spec), merge_named, parts)


def test_tune_on_the_cluster_scores_every_cell_as_in_process(recordings: list[Path], cluster: Executor) -> None:
    from proprioterrain import tuning

    recs = [read_recording(p) for p in recordings[:5]]
    grid = tuning.Grid((5, 9), (1, 2, 4), (0.6, 0.9), (1, 3))
    ours = tuning.tune(recs, grid, block_seconds=2.0, workers=2, mapper=cluster.map)
    theirs = tuning.tune(recs, grid, block_seconds=2.0, workers=1)
    assert ours.accuracy.tobytes() == theirs.accuracy.tobytes()
    assert ours.components.tobytes() == theirs.components.tobytes()
    assert ours.best() == theirs.best()


def test_evaluate_on_the_cluster_writes_the_in_process_metrics(
    tmp_path: Path, recordings: list[Path], cluster: Executor
) -> None:
    model = tmp_path / "m.npz"
    assert main(["train", *map(str, recordings[:5]), "--model", str(model)]) == 0
    test_set = [str(recordings[5]), str(recordings[0])]
    assert main(["evaluate", *test_set, "--model", str(model), "--json", str(tmp_path / "local.json")]) == 0
    address = cluster.client.scheduler.address
    cmd = ["evaluate", *test_set, "--model", str(model), "--json", str(tmp_path / "dask.json"), "--scheduler", address]
    assert main([*cmd, "--cache", str(tmp_path / "cache")]) == 0
    assert (tmp_path / "dask.json").read_bytes() == (tmp_path / "local.json").read_bytes()
    assert main([*cmd, "--cache", str(tmp_path / "cache")]) == 0  # from the feature store this time
    assert (tmp_path / "dask.json").read_bytes() == (tmp_path / "local.json").read_bytes()
    assert len(list((tmp_path / "cache").rglob("part-0.parquet"))) == 2


def test_train_on_a_real_dask_scheduler_predicts_byte_identically(tmp_path: Path, recordings: list[Path]) -> None:
    dask = Path(sys.executable).with_name("dask")
    sched_file = tmp_path / "scheduler.json"
    env = {**os.environ, "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}
    args = ["--no-dashboard"]
    scheduler = subprocess.Popen(
        [dask, "scheduler", "--host", "127.0.0.1", "--port", "0", "--scheduler-file", sched_file, *args],
        env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    worker = None
    try:
        deadline = time.monotonic() + 30
        while not sched_file.exists() and time.monotonic() < deadline:
            time.sleep(0.1)
        import json

        address = json.loads(sched_file.read_text())["address"]
        assert address.startswith("tcp://127.0.0.1:")
        worker = subprocess.Popen(
            [dask, "worker", address, "--nthreads", "1", "--nworkers", "2", "--host", "127.0.0.1", *args],
            env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        )  # fmt: skip
        train_set = [str(p) for p in recordings[:5]]
        assert main(["train", *train_set, "--model", str(tmp_path / "local.npz")]) == 0
        assert main(["train", *train_set, "--model", str(tmp_path / "dask.npz"), "--scheduler", address]) == 0
        for name in ("local", "dask"):
            code = main(["predict", str(recordings[5]), "--model", str(tmp_path / f"{name}.npz"),
                         "--out", str(tmp_path / f"{name}.csv")])  # fmt: skip
            assert code == 0
        assert (tmp_path / "dask.csv").read_bytes() == (tmp_path / "local.csv").read_bytes()
        assert load_model(tmp_path / "dask.npz").features == load_model(tmp_path / "local.npz").features
    finally:
        for proc in (worker, scheduler):
            if proc is not None:
                proc.terminate()
                proc.wait(timeout=30)


def test_the_feature_store_reuses_and_invalidates(tmp_path: Path, recordings: list[Path]) -> None:
    paths = []
    for p in recordings[:3]:
        paths.append(tmp_path / p.name)
        paths[-1].write_bytes(p.read_bytes())
    spec = candidate_spec([read_recording(p) for p in paths], "paper")
    ex, cache = Executor(), str(tmp_path / "cache")

    def parts(window: int) -> list[Part]:
        return [Part(str(p), spec, window, None, cache) for p in paths]

    assert fill_cache(parts(9), ex, progress=False) == {"hit": 0, "computed": 3, "recomputed": 0}
    entries = {e: e.stat().st_mtime_ns for e in Path(cache).rglob("part-0.parquet")}
    assert len(entries) == 3
    assert fill_cache(parts(9), ex, progress=False) == {"hit": 3, "computed": 0, "recomputed": 0}
    assert {e: e.stat().st_mtime_ns for e in Path(cache).rglob("part-0.parquet")} == entries  # nothing rewritten
    cached = part_windows(parts(9)[0])[0]
    fresh = window_features(read_recording(paths[0]), spec, 9)
    np.testing.assert_array_equal(cached.X, fresh.X)
    np.testing.assert_array_equal(cached.labels, fresh.labels)
    np.testing.assert_array_equal(cached.end, fresh.end)
    # a changed recording, and another N, are computed again
    rec = read_recording(paths[1])
    write_recording(rec.with_labels(np.where(np.arange(len(rec)) < 20, "", rec.labels)), paths[1])
    assert fill_cache(parts(9), ex, progress=False) == {"hit": 2, "computed": 1, "recomputed": 0}
    assert fill_cache(parts(11), ex, progress=False) == {"hit": 0, "computed": 3, "recomputed": 0}
    # a corrupt entry: a warning and the features again, not a crash
    store = FeatureStore(Path(cache))
    config = store.config_key(store.config(spec, 9, 9))
    from proprioterrain.feature_store import content_hash

    entry = store.entry(config, content_hash(paths[2]))
    entry.write_bytes(entry.read_bytes()[: entry.stat().st_size // 2])
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        assert fill_cache(parts(9), ex, progress=False) == {"hit": 2, "computed": 0, "recomputed": 1}
    assert any(issubclass(w.category, CacheWarning) and "corrupt" in str(w.message) for w in caught)
    np.testing.assert_array_equal(part_windows(parts(9)[2])[0].X, window_features(read_recording(paths[2]), spec, 9).X)
    assert not list(Path(cache).rglob("*.tmp"))


def test_train_with_a_cache_prints_what_it_reused(
    tmp_path: Path, recordings: list[Path], capsys: pytest.CaptureFixture[str]
) -> None:
    cmd = ["train", *map(str, recordings[:5]), "--model", str(tmp_path / "m.npz"), "--cache", str(tmp_path / "c")]
    assert main(cmd) == 0
    assert "0 reused, 5 computed" in capsys.readouterr().out
    assert main(cmd) == 0
    assert "5 reused, 0 computed" in capsys.readouterr().out


def test_cluster_options_are_validated(
    tmp_path: Path, recordings: list[Path], capsys: pytest.CaptureFixture[str]
) -> None:
    base = ["train", str(recordings[0]), "--model", str(tmp_path / "m.npz")]
    assert main([*base, "--scheduler", "tcp://127.0.0.1:1", "--workers", "2"]) == 2
    assert "not both" in capsys.readouterr().err
    assert not (tmp_path / "m.npz").exists()
    assert main([*base, "--workers", "2", "--gait", "2"]) == 2  # gait windows train in process only
    assert "in process only" in capsys.readouterr().err
    assert not (tmp_path / "m.npz").exists()


def _without_timings(value: object) -> object:
    if isinstance(value, dict):
        return {k: _without_timings(v) for k, v in value.items() if k != "us_per_window"}
    if isinstance(value, list):
        return [_without_timings(v) for v in value]
    return value


def test_benchmark_on_the_cluster_writes_the_in_process_figures(tmp_path: Path, cluster: Executor) -> None:
    """One task per fold, each loading and windowing the folder on its worker: the same JSON, timings aside."""
    data = tmp_path / "boreal"
    for c, level in (("A", 0.1), ("B", 1.0), ("C", 3.0)):
        for r in range(3):
            _write_run(data / c, f"0{r}", level, seconds=11)
    cmd = ["benchmark", "borealtc", "--data", str(data), "--folds", "3", "--protocol", "runs",
           "--pipelines", "paper,tuned,rich", "--classifier", "knn,svm"]  # fmt: skip
    assert main([*cmd, "--json", str(tmp_path / "local.json")]) == 0
    assert main([*cmd, "--workers", "2", "--json", str(tmp_path / "dask.json")]) == 0
    local = json.loads((tmp_path / "local.json").read_text())
    dask = json.loads((tmp_path / "dask.json").read_text())
    assert [p["name"] for p in dask["pipelines"]] == ["paper", "tuned", "rich"]
    assert all(len(p["folds"]) == 3 and p["us_per_window"] > 0 for p in dask["pipelines"])
    assert _without_timings(dask) == _without_timings(local)
    with pytest.raises(InputError, match="folder"):  # custom methods cannot be named to a worker
        run_benchmark(load_borealtc(data), executor=cluster, methods=[], folds=3)
    # every fold fails on its worker (a folder the workers cannot see): each named, no figures
    with pytest.raises(InputError, match=r"3 of 3 folds failed: fold 1: .*no such folder; fold 2: .*; fold 3: "):
        run_benchmark(load_borealtc(data), executor=cluster, root=tmp_path / "elsewhere", folds=3, pipelines=["paper"])
    assert main([*cmd[:4], "--protocol", "speed", "--workers", "2"]) == 2


def test_simulated_runs_on_the_cluster_equal_the_process_pool_ones(cluster: Executor) -> None:
    """``benchmark speeds --scheduler``'s data source: one task per run, the recordings of the simulator's pool."""
    pytest.importorskip("mujoco", reason="the simulator needs the 'sim' extra (mujoco)")
    from proprioterrain.demo import simulate_with_mujoco

    jobs = [{"terrain": "grass", "speed": 1.0, "duration": 2.0, "seed": 3},
            {"terrain": "rocks", "speed": 0.5, "duration": 2.0, "seed": 4}]  # fmt: skip
    pool = simulate_with_mujoco(jobs, 1)
    tasks = simulate_on(cluster)(jobs, 1)
    assert len(tasks) == 2 and set(tasks[1].labels.tolist()) != set(tasks[0].labels.tolist())
    for a, b in zip(pool, tasks, strict=True):
        np.testing.assert_array_equal(a.time, b.time)
        np.testing.assert_array_equal(a.values, b.values)
        assert a.names == b.names and a.labels.tolist() == b.labels.tolist()
    assert main(["benchmark", "speeds", "--scheduler", "tcp://127.0.0.1:1", "--workers", "2"]) == 2


def test_killing_a_worker_mid_ingest_loses_nothing(tmp_path: Path, cluster: Executor) -> None:
    """Last in the file: the cluster's nanny restarts the killed worker, but a fresh one imports everything again."""
    bags = _bags(tmp_path / "in", 6, 800)
    ingest(bags, tmp_path / "local", terrain="concrete")
    pids = cluster.client.run(os.getpid)
    killed: list[int] = []

    def kill_one(*_: object) -> None:
        if not killed:  # after the first bag is written, while the others are being read or written
            killed.append(next(iter(pids.values())))
            os.kill(killed[0], signal.SIGKILL)

    outcome = ingest_fleet(bags, tmp_path / "dask", cluster, terrain="concrete", report=kill_one, progress=False)
    assert killed
    failed = {Path(f.item).with_suffix(".parquet").name for f in outcome.failures}
    written = sorted(p.name for p in (tmp_path / "dask").iterdir())  # hidden temporaries included
    assert sorted(failed | set(written)) == [f"run{i}.parquet" for i in range(6)]
    assert not failed & set(written)
    for name in written:
        assert (tmp_path / "dask" / name).read_bytes() == (tmp_path / "local" / name).read_bytes()
