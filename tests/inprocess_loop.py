"""The bridge's frame loop and a companion ``Core`` in one process, datagrams handed over in memory.

For tests and ``benchmarks/full_loop.py``: the bridge side is the real ``sim_bridge`` (JSBSim,
seeded sensors, ``FrameEncoder``), started as ``mpflight fly`` starts it for the default mission;
each frame's datagram is parsed and fed to ``core.handle`` and the HIL_ACTUATOR_CONTROLS it
answers is applied before the next physics step. ``timer`` (optional) is called with a part name
and CPU seconds after each part ("companion" is split further: "companion before the answer",
its share up to the frame's answer, the rest is done after it, as by the companion process).
"""
from __future__ import annotations

import time
from pathlib import Path
from typing import Callable

ROOT = Path(__file__).resolve().parent.parent
DEFAULT_MISSION = ROOT / "missions" / "default.waypoints"


def bridge_for(mission, seed: int = 1, wind_speed: float = 0.0, wind_from: float = 270.0):
    """(scenario, fdm, encoder, link) of the bridge started over ``mission``'s home."""
    from mpflight.pair import start_state
    from sim_bridge.bridge import start_vehicle
    from sim_bridge.frames import FrameEncoder
    from sim_bridge.mavlink_io import MavlinkLink
    from sim_bridge.scenario import Scenario

    class MemoryLink(MavlinkLink):
        datagram = b""

        def flush(self) -> None:
            self.datagram = b"".join(self._queued)
            self.counters.tx_messages += len(self._queued)
            self._queued.clear()

    sc = Scenario().with_overrides(start=start_state(mission, 23.0), seed=seed,
                                   wind_speed_mps=wind_speed, wind_from_deg=wind_from)
    fdm, _ = start_vehicle(sc)
    link = MemoryLink(("127.0.0.1", 0), None)
    return sc, fdm, FrameEncoder(sc, link), link


def run_frames(core, fdm, encoder, link, frames: int, *, first: int = 0,
               inject: Callable[[int], list] | None = None,
               timer: Callable[[str, float], None] | None = None,
               after_answer: Callable[[], None] | None = None) -> list[tuple[str, bytes]]:
    """Run ``frames`` frames; returns everything ``core`` sent. ``inject(k)`` may return extra
    (raw, msg) bridge messages to hand to the core before frame k's datagram;
    ``after_answer()`` runs once the core has answered a frame's datagram (as the companion
    process drains its deferred log after sending)."""
    from companion.link.endpoint import Parser

    tick = timer or (lambda name, s: None)
    to_core = Parser()
    sent: list[tuple[str, bytes]] = []
    for k in range(first, first + frames):
        c0 = time.process_time()
        state = fdm.state()
        c1 = time.process_time()
        encoder.send_frame(k, state)
        c2 = time.process_time()
        answers = []
        for raw, msg in (inject(k) if inject else []):
            answers += core.handle(raw, msg, "bridge")
        early = core.early_answer(link.datagram)       # as the companion process does
        c_answer = time.process_time()
        answered_early = early is not None
        if answered_early:
            answers.append(("bridge", early))
        for received in to_core.parse(link.datagram):
            for a in core.answer(received.raw, received.msg, "bridge"):
                if a[1] is early:
                    early = None        # sent already (once, as the companion process does)
                else:
                    answers.append(a)
            if not answered_early:
                c_answer = time.process_time()            # (HIL_SENSOR is last)
            answers += core.complete()
        if after_answer is not None:
            after_answer()
        c3 = time.process_time()
        controls = [list(m.controls[:4]) for peer, frame in answers if peer == "bridge"
                    for m in link.decode(frame)]      # as the bridge's receive decodes them
        c4 = time.process_time()
        for c in controls:
            fdm.set_controls(c)
        sent += answers
        fdm.step()
        c5 = time.process_time()
        tick("physics", (c1 - c0) + (c5 - c4))   # JSBSim: state read, controls set, step
        tick("bridge", c2 - c1)
        tick("companion", c3 - c2)
        tick("companion before the answer", c_answer - c2)
        tick("answer parse", c4 - c3)
    return sent


def started_core(mission, controller=None, wind=None, log=None, hold: bool = False):
    """A Core with ``mission`` loaded, armed and started (as the GCS client would)."""
    from companion.controllers import PidController
    from companion.core import Core, CoreConfig
    from companion.link.vehicle import Home

    home = Home(mission.home_lat, mission.home_lon, mission.home_alt)
    core = Core(controller or PidController(), CoreConfig(home=home, hold_until_start=hold),
                wind=wind, log=log)
    core.nav.load_mission(list(mission.items))
    core.nav.arm(True, False)
    core.nav.start_mission(0, len(mission.items) - 1)
    return core
