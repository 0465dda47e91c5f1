"""``--home-item`` (ArduPilot's mission numbering towards the GCS) from ``mpflight sitl`` through
the companion's options to its GCS link, and into a replay of the run (issue 8, item 5)."""
from __future__ import annotations

import argparse

from companion.cli import _metadata, build
from companion.cli import add_arguments as companion_arguments
from companion.flight.mission_files import load_mission
from companion.replay import build_core
from mpflight.fly import DEFAULT_MISSION, companion_args
from sim_bridge.scenario import Scenario
from mpflight.sitl import add_arguments as sitl_arguments
from tests.gcs_fake import FakeGcs

HOME = "52.0722,-0.6161,100.0"


def _companion(*extra: str):
    parser = argparse.ArgumentParser()
    companion_arguments(parser)
    args = parser.parse_args(["--home", HOME, "--controller", "pid", "--estimator", "none",
                              "--no-log", *extra])
    core, _ = build(args)
    return core, args


def _downloaded(core) -> list:
    return FakeGcs(core.link).download()


def test_sitl_passes_home_item_to_the_companion():
    for extra, expected in (([], False), (["--home-item"], True)):
        parser = argparse.ArgumentParser()
        sitl_arguments(parser)
        args = parser.parse_args(extra)
        mission = load_mission(DEFAULT_MISSION)
        out = companion_args(args, Scenario(), DEFAULT_MISSION, mission,
                             DEFAULT_MISSION.with_suffix(".mcap"), args.gcs_target, hold=False)
        assert ("--home-item" in out) is expected


def test_companion_home_item_serves_home_as_item_0_and_is_replayed():
    plain, _ = _companion()
    assert _downloaded(plain) == []                       # MAVLink numbering: nothing to fly
    core, args = _companion("--home-item")
    (home,) = _downloaded(core)                           # ArduPilot numbering: home is item 0
    assert home.seq == 0 and home.command == 16 and home.frame == 0
    assert (home.x, home.y, home.z) == (520722000, -6161000, 100.0)
    # the run's metadata records it, and a replay builds the same numbering
    run = _metadata(args)
    assert run["home_item"] == "True"
    (replayed,) = _downloaded(build_core(run, "none", {}, None))
    assert (replayed.seq, replayed.x, replayed.y) == (0, 520722000, -6161000)
