"""Terrain profiles (validation, shipped defaults, the cautious profile) and the hysteresis of the hint decisions.

The decision sequences are hand-built with quarter-second steps (exact in binary) and their expected decisions
reasoned out in each test from the rule: a run of one label at probability ≥ p for ≥ t s, at most one decision
per interval, the first needing no interval.
"""

from __future__ import annotations

import json
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import pytest

from proprioterrain.cli import main
from proprioterrain.errors import InputError
from proprioterrain.io import load_profiles, save_model, write_recording
from proprioterrain.mobility import (
    UNKNOWN,
    Decision,
    HintDecider,
    Profiles,
    TerrainProfile,
    decide,
    default_profiles,
    label_probability,
    model_profiles,
    parse_profiles,
)
from proprioterrain.model import train
from proprioterrain.replay import decisions, read_source, replay
from proprioterrain.streaming import StreamingClassifier

from conftest import synthetic_recording


def entry(cost: float = 0.5, mu: float = 0.6, mode: Any = "auto", speed: float = 1.0) -> dict[str, Any]:
    return {"cost": cost, "ground_mu_hint": mu, "grated_surfaces_mode": mode, "speed_limit": speed}


def profiles(**terrains: dict[str, Any]) -> Profiles:
    return Profiles.from_mapping({"terrains": terrains}, "test.yaml")


HAND = profiles(
    concrete=entry(0.2, 0.8, "off", 1.6),
    grass=entry(0.4, 0.5, "auto", 1.0),
    rocks=entry(0.7, 0.3, "on", 0.4),
    unknown=entry(1.0, 0.5, "auto", 0.8),
)


# ---------------------------------------------------------------------------------------------------- profiles
def test_shipped_profiles_keep_the_former_default_costs_and_the_sdk_ranges() -> None:
    shipped = default_profiles()
    # the streaming classifier's costs before profiles existed
    assert {k: shipped.costs()[k] for k in ("concrete", "grass", "rocks", UNKNOWN)} == {
        "concrete": 0.2,
        "grass": 0.4,
        "rocks": 0.7,
        UNKNOWN: 1.0,
    }
    for p in shipped.terrains.values():
        assert 0.2 <= p.ground_mu_hint <= 0.8 and 0 < p.speed_limit <= 1.6
        assert p.grated_surfaces_mode in ("off", "on", "auto")
    shipped.require(["ASPHALT", "FLOORING", "ICE", "SANDY_LOAM", "SNOW"])  # BorealTC's classes are covered
    assert load_profiles(None) is shipped


def test_profile_values_and_sdk_codes() -> None:
    rocks = HAND.terrains["rocks"]
    assert rocks == TerrainProfile("rocks", cost=0.7, ground_mu_hint=0.3, grated_surfaces_mode="on", speed_limit=0.4)
    # spot_msgs/TerrainParams: GRATED_SURFACES_MODE_OFF=1, ON=2, AUTO=3
    assert [HAND.terrains[t].grated_surfaces_code for t in ("concrete", "rocks", "grass")] == [1, 2, 3]


def test_cautious_profile_takes_the_lowest_speed_and_friction_hint_of_the_set() -> None:
    # rocks has the lowest hint (0.3) and speed (0.4); cost and grated mode stay unknown's (1.0, auto)
    assert HAND.cautious == TerrainProfile(UNKNOWN, 1.0, 0.3, "auto", 0.4)
    assert HAND.profile(UNKNOWN) == HAND.cautious and HAND.profile("sand") == HAND.cautious
    assert HAND.profile("grass") == HAND.terrains["grass"]
    # over the model's terrains only: without rocks, the lowest hint is grass's 0.5, the lowest speed unknown's 0.8
    assert HAND.select(["concrete", "grass"]).cautious == TerrainProfile(UNKNOWN, 1.0, 0.5, "auto", 0.8)


def test_profile_set_lacking_a_model_terrain_is_refused_naming_the_file() -> None:
    with pytest.raises(InputError, match=r"^test\.yaml: no profile for the model's terrain\(s\) 'sand', 'mud'$"):
        HAND.select(["concrete", "sand", "mud"])


def test_model_profiles_a_users_set_must_cover_the_model_the_shipped_one_falls_back_to_unknown() -> None:
    with pytest.raises(InputError, match="no profile for the model's terrain"):
        model_profiles(["concrete", "sand"], HAND)
    shipped = model_profiles(["concrete", "sand"])
    assert sorted(shipped.terrains) == ["concrete", UNKNOWN]
    # sand acts as unknown: the cautious profile over shipped concrete (0.8, 1.6 m/s) and unknown (0.4, 0.5 m/s)
    assert shipped.profile("sand") == TerrainProfile(UNKNOWN, 1.0, 0.4, "auto", 0.5)


@pytest.mark.parametrize(
    ("data", "message"),
    [
        ([1, 2], "expected a mapping with key 'terrains', got list"),
        ({"terrains": {"unknown": entry()}, "hysteresis": 1}, "unknown key 'hysteresis'"),
        ({"terrains": {}}, "'terrains' must be a non-empty mapping"),
        ({"terrains": {"grass": entry()}}, "no profile for 'unknown'"),
        ({"terrains": {"unknown": {**entry(), "mu": 0.5}}}, "terrain 'unknown': unknown key 'mu'"),
        ({"terrains": {"unknown": {"cost": 1.0}}}, "missing ground_mu_hint, grated_surfaces_mode, speed_limit"),
        ({"terrains": {"unknown": entry(cost=1.5)}}, r"cost must be in \[0, 1\], got 1.5"),
        ({"terrains": {"unknown": entry(cost=-0.1)}}, r"cost must be in \[0, 1\]"),
        ({"terrains": {"unknown": entry(mu=0.9)}}, r"ground_mu_hint must be in \[0.2, 0.8\], got 0.9"),
        ({"terrains": {"unknown": entry(mu=0.1)}}, r"ground_mu_hint must be in \[0.2, 0.8\]"),
        ({"terrains": {"unknown": entry(speed=0.0)}}, r"speed_limit must be in \(0, 1.6\], got 0.0"),
        ({"terrains": {"unknown": entry(speed=2.0)}}, r"speed_limit must be in \(0, 1.6\]"),
        ({"terrains": {"unknown": entry(speed="fast")}}, "speed_limit must be a number, got 'fast'"),  # type: ignore[arg-type]
        ({"terrains": {"unknown": entry(cost=True)}}, "cost must be a number, got True"),
        ({"terrains": {"unknown": entry(mode="sometimes")}}, "grated_surfaces_mode must be one of off, on, auto"),
        ({"terrains": {"unknown": 0.5}}, "terrain 'unknown': expected a mapping"),
        ({"terrains": {3: entry(), "unknown": entry()}}, "terrain names must be non-empty strings, got 3"),
    ],
)
def test_bad_profiles_are_one_line_naming_the_source(data: Any, message: str) -> None:
    with pytest.raises(InputError, match=message) as err:
        Profiles.from_mapping(data, "test.yaml")
    assert str(err.value).startswith("test.yaml: ") and "\n" not in str(err.value)


def test_yaml_booleans_on_off_are_the_modes() -> None:
    text = "terrains:\n  unknown: {cost: 1, ground_mu_hint: 0.4, grated_surfaces_mode: %s, speed_limit: 1}"
    assert parse_profiles(text % "on").terrains[UNKNOWN].grated_surfaces_mode == "on"
    assert parse_profiles(text % "off").terrains[UNKNOWN].grated_surfaces_mode == "off"


def test_profile_files_bad_yaml_or_unreadable_are_one_line_naming_the_file(tmp_path: Path) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("terrains: {unknown: [1, 2\n")
    with pytest.raises(InputError, match=r"bad\.yaml: malformed YAML: ") as err:
        load_profiles(bad)
    assert "\n" not in str(err.value)
    with pytest.raises(InputError, match=r"missing\.yaml: cannot read terrain profiles"):
        load_profiles(tmp_path / "missing.yaml")
    good = tmp_path / "good.yaml"
    good.write_text(
        "terrains:\n  unknown: {cost: 0.9, ground_mu_hint: 0.3, grated_surfaces_mode: auto, speed_limit: 0.2}"
    )
    assert load_profiles(good).terrains[UNKNOWN] == TerrainProfile(UNKNOWN, 0.9, 0.3, "auto", 0.2)
    assert load_profiles(good).source == str(good)


# ---------------------------------------------------------------------------------------------------- decisions
def run(decider: HintDecider, samples: Iterable[tuple[float, str, float]]) -> list[tuple[float, str]]:
    out = []
    for t, label, p in samples:
        d = decider.update(t, label, p)
        if d is not None:
            out.append((d.time, d.terrain))
    return out


def steady(label: str, start: float, end: float, p: float = 0.9) -> list[tuple[float, str, float]]:
    """Samples every 0.25 s from ``start`` to ``end`` inclusive."""
    n = round((end - start) / 0.25)
    return [(start + 0.25 * i, label, p) for i in range(n + 1)]


def decider(**kw: float) -> HintDecider:
    return HintDecider(HAND, **{"min_probability": 0.7, "min_duration": 1.0, "min_interval": 5.0, **kw})


def test_first_change_is_decided_once_the_run_has_lasted_min_duration() -> None:
    # concrete from t=0: the run lasts 1.0 s at t=1.0; the first decision needs no interval; then nothing more
    assert run(decider(), steady("concrete", 0.0, 3.0)) == [(1.0, "concrete")]


def test_a_stable_change_waits_for_the_interval() -> None:
    # concrete decided at 1.0; grass from 1.25 is stable at 2.25 but the interval ends at 6.0: decided then
    samples = steady("concrete", 0.0, 1.0) + steady("grass", 1.25, 8.0)
    assert run(decider(), samples) == [(1.0, "concrete"), (6.0, "grass")]


def test_flicker_and_low_probability_decide_nothing() -> None:
    # grass and rocks alternate every 0.5 s (no run reaches 1 s); then grass for 3 s at p = 0.6 < 0.7
    samples = steady("concrete", 0.0, 1.0)
    for k in range(8):
        samples += steady("grass" if k % 2 == 0 else "rocks", 10.0 + k * 0.5, 10.25 + k * 0.5)
    samples += steady("grass", 14.0, 17.0, p=0.6)
    assert run(decider(), samples) == [(1.0, "concrete")]


def test_a_dip_in_probability_restarts_the_run() -> None:
    # grass from 10.0, a sample at p=0.5 at 10.5, grass again from 10.75: stable at 11.75, not 11.0
    samples = steady("concrete", 0.0, 1.0) + steady("grass", 10.0, 10.25) + [(10.5, "grass", 0.5)]
    samples += steady("grass", 10.75, 13.0)
    assert run(decider(), samples) == [(1.0, "concrete"), (11.75, "grass")]


def test_a_change_that_reverts_before_the_interval_is_not_acted_on() -> None:
    # grass is stable from 1.25 to 4.0, but reverts to concrete before the interval ends at 6.0: nothing after 1.0
    samples = steady("concrete", 0.0, 1.0) + steady("grass", 1.25, 4.0) + steady("concrete", 4.25, 9.0)
    assert run(decider(), samples) == [(1.0, "concrete")]


def test_switch_to_unknown_uses_the_cautious_profile() -> None:
    d = decider()
    samples = steady("grass", 0.0, 1.0) + steady(UNKNOWN, 7.0, 8.5, p=1.0)
    assert run(d, samples) == [(1.0, "grass"), (8.0, UNKNOWN)]
    d = decider()
    run(d, steady("grass", 0.0, 1.0))
    decisions = [x for x in (d.update(t, lab, p) for t, lab, p in steady(UNKNOWN, 7.0, 8.0, p=1.0)) if x]
    # HAND's lowest hint and speed are rocks' (0.3, 0.4) although rocks never occurred
    assert decisions == [Decision(8.0, UNKNOWN, TerrainProfile(UNKNOWN, 1.0, 0.3, "auto", 0.4))]
    assert decisions[0].as_dict() == {
        "time": 8.0,
        "terrain": UNKNOWN,
        "cost": 1.0,
        "ground_mu_hint": 0.3,
        "grated_surfaces_mode": "auto",
        "speed_limit": 0.4,
    }


def test_zero_interval_and_duration_act_on_every_change() -> None:
    samples = [(0.0, "grass", 0.9), (0.25, "rocks", 0.9), (0.5, "rocks", 0.9), (0.75, "grass", 0.8)]
    assert run(decider(min_interval=0.0, min_duration=0.0), samples) == [
        (0.0, "grass"),
        (0.25, "rocks"),
        (0.75, "grass"),
    ]


def test_decide_feeds_vote_shares_and_unknown_counts_as_certain() -> None:
    assert label_probability("grass", {"grass": 0.8, "rocks": 0.2}) == 0.8
    assert label_probability(UNKNOWN, {"grass": 0.5, "rocks": 0.5}) == 1.0
    samples = [(0.25 * i, "grass", {"grass": 0.75, "rocks": 0.25}) for i in range(5)]
    samples += [(1.25 + 0.25 * i, "rocks", {"grass": 0.5, "rocks": 0.5}) for i in range(30)]  # 0.5 < 0.7: never
    samples += [(9.0 + 0.25 * i, UNKNOWN, {"grass": 0.5, "rocks": 0.5}) for i in range(5)]
    got = [(d.time, d.terrain) for d in decide(decider(), samples)]
    assert got == [(1.0, "grass"), (10.0, UNKNOWN)]


@pytest.mark.parametrize("bad", [{"min_probability": 1.5}, {"min_duration": -1.0}, {"min_interval": float("nan")}])
def test_bad_decider_settings_are_refused(bad: dict[str, float]) -> None:
    with pytest.raises(InputError, match=next(iter(bad))):
        decider(**bad)


# ---------------------------------------------------------------------------------------------------- replay CLI
@pytest.fixture(scope="module")
def replay_files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("mobility-replay")
    recs = [synthetic_recording([t], seed=s) for s, t in enumerate(("concrete", "grass"))]
    model = save_model(train(recs, window=9, n_features=4, variance=0.9), root / "model.npz")
    mixed = synthetic_recording(["concrete", "grass", "concrete"], seconds_each=12.0, seed=7)
    return {"model": model, "recording": write_recording(mixed, root / "mixed.parquet")}


GOOD = """\
terrains:
  concrete: {cost: 0.1, ground_mu_hint: 0.8, grated_surfaces_mode: auto, speed_limit: 1.5}
  grass: {cost: 0.3, ground_mu_hint: 0.45, grated_surfaces_mode: auto, speed_limit: 0.9}
  unknown: {cost: 1.0, ground_mu_hint: 0.3, grated_surfaces_mode: auto, speed_limit: 0.5}
"""


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("terrains: {concrete: [1, 2\n", "malformed YAML"),
        (GOOD.replace("0.45", "0.95"), "terrain 'grass': ground_mu_hint must be in [0.2, 0.8], got 0.95"),
        (GOOD.replace("speed_limit: 1.5", "speed_limit: 1.5, colour: red"), "unknown key 'colour'"),
        (GOOD.replace("cost: 0.3", "cost: high"), "terrain 'grass': cost must be a number, got 'high'"),
        ("\n".join(line for line in GOOD.splitlines() if "grass" not in line), "no profile for the model's terrain"),
    ],
)
def test_replay_refuses_bad_profile_files_with_one_line(
    replay_files: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str], text: str, message: str
) -> None:
    bad = tmp_path / "profiles.yaml"
    bad.write_text(text)
    args = ["replay", str(replay_files["recording"]), "--model", str(replay_files["model"]), "--profiles", str(bad)]
    assert main(args) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    assert str(bad) in err and message in err, err


def test_replay_costs_and_decisions_come_from_the_profiles(replay_files: dict[str, Path], tmp_path: Path) -> None:
    prof = tmp_path / "profiles.yaml"
    prof.write_text(GOOD)
    js, out = tmp_path / "replay.json", tmp_path / "out"
    args = ["replay", str(replay_files["recording"]), "--model", str(replay_files["model"]), "--profiles", str(prof)]
    args += ["--min-interval", "2", "--json", str(js), "--out", str(out)]
    assert main(args) == 0
    result = json.loads(js.read_text())
    rows = (out / "timeline.csv").read_text().splitlines()[1:]
    costs = {row.split(",")[2]: float(row.split(",")[5]) for row in rows if row.split(",")[2]}
    assert costs["concrete"] == 0.1 and costs["grass"] == 0.3  # the file's costs, not the shipped 0.2 / 0.4
    # the same decisions as the core takes over the replayed predictions
    clf = StreamingClassifier.load(replay_files["model"], cost_map=load_profiles(prof).costs())
    tl = replay(clf, read_source(replay_files["recording"]))
    want = decisions(tl, HintDecider(load_profiles(prof), min_interval=2.0))
    assert result["decisions"] == [d.as_dict() for d in want]
    # concrete → grass → concrete, 12 s each: at least the first terrain and both changes are acted on
    assert [d["terrain"] for d in result["decisions"]][:3] == ["concrete", "grass", "concrete"]
    assert result["decisions"][1]["speed_limit"] == 0.9 and result["decisions"][1]["ground_mu_hint"] == 0.45
