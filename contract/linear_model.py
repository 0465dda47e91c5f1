"""The linear-model file: what ``mpflight linearize`` writes and the companion builds from.

A model linearised about a trim point, with wind as a disturbance input (the thesis's G):

    continuous:  dx/dt = A x + B u + G w,        y = C x + D u
    discrete:    x[k+1] = Ad x[k] + Bd u[k] + Gd w[k]   (zero-order hold on u and w, step dt)

x, u, w, y are *deviations* from the trim values in ``trim`` (same names), in SI units and
radians; body axes x forward, y right, z down; wind components are in body axes unless the
name says otherwise. The file is JSON so a person can read it; ``digest()`` is the hash the
companion uses to key its controller cache.
"""
from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

FORMAT = "mpflight-linear-model"
VERSION = 1

#: the shipped linear model of the Aerosonde (23 m/s, 1000 m), what the companion flies
SHIPPED_MODEL = Path(__file__).resolve().parent / "data" / "aerosonde_23ms_1000m.json"

_MATRICES = ("A", "B", "G", "C", "D", "Ad", "Bd", "Gd")


class LinearModelError(ValueError):
    """A linear-model file that cannot be used; the message names the file and the key."""


@dataclass
class LinearModel:
    states: list[str]
    inputs: list[str]
    disturbances: list[str]
    outputs: list[str]
    A: np.ndarray
    B: np.ndarray
    G: np.ndarray
    C: np.ndarray
    D: np.ndarray
    dt: float
    Ad: np.ndarray
    Bd: np.ndarray
    Gd: np.ndarray
    trim: dict[str, float] = field(default_factory=dict)
    aircraft_hash: str = ""
    meta: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        n, m, q, p = len(self.states), len(self.inputs), len(self.disturbances), len(self.outputs)
        shapes = {"A": (n, n), "B": (n, m), "G": (n, q), "C": (p, n), "D": (p, m),
                  "Ad": (n, n), "Bd": (n, m), "Gd": (n, q)}
        for key, shape in shapes.items():
            arr = np.asarray(getattr(self, key), dtype=float)
            if arr.size == 0 and 0 in shape:
                arr = arr.reshape(shape)
            if arr.shape != shape:
                raise LinearModelError(
                    f"matrix {key} has shape {arr.shape}, expected {shape} "
                    f"from {n} states, {m} inputs, {q} disturbances, {p} outputs")
            if not np.all(np.isfinite(arr)):
                raise LinearModelError(f"matrix {key} has non-finite entries")
            setattr(self, key, arr)
        if not (self.dt > 0):
            raise LinearModelError(f"dt must be positive, got {self.dt}")

    def climb_performance(self) -> dict[str, Any] | None:
        """``meta["climb_performance"]`` (written by ``mpflight linearize``): steady, straight,
        wings-level climb rates (m/s, up positive) at constant true airspeed in calm air at the
        record's ``altitude`` (m AMSL, a float), at throttle 0 (``idle_climb_rate``, negative:
        the idle glide's sink) and 1 (``full_throttle_climb_rate``), over ``airspeed`` (m/s,
        increasing). None when the file has no such record (older files)."""
        rec = self.meta.get("climb_performance")
        if rec is None:
            return None
        keys = ("airspeed", "idle_climb_rate", "full_throttle_climb_rate")
        try:
            out = {k: [float(x) for x in rec[k]] for k in keys}
            altitude = float(rec["altitude"])
        except (KeyError, TypeError, ValueError) as exc:
            raise LinearModelError(f"meta.climb_performance: needs numeric lists {keys} and a "
                                   f"numeric altitude: {exc!r}") from exc
        if not math.isfinite(altitude):
            raise LinearModelError(f"meta.climb_performance: altitude {altitude} is not finite")
        v = out["airspeed"]
        if not v or any(len(out[k]) != len(v) for k in keys) or \
                any(b <= a for a, b in zip(v, v[1:])) or \
                not all(map(math.isfinite, sum(out.values(), []))):
            raise LinearModelError("meta.climb_performance: airspeed must increase and the "
                                   "three lists be finite and of one non-zero length")
        out["altitude"] = altitude
        return out

    def to_dict(self) -> dict:
        d = {"format": FORMAT, "version": VERSION,
             "states": self.states, "inputs": self.inputs,
             "disturbances": self.disturbances, "outputs": self.outputs,
             "dt": self.dt, "trim": self.trim, "aircraft_hash": self.aircraft_hash,
             "meta": self.meta}
        for key in _MATRICES:
            d[key] = getattr(self, key).tolist()
        return d

    def digest(self) -> str:
        """sha256 of the canonical JSON form: the key of any controller built from this model."""
        blob = json.dumps(self.to_dict(), sort_keys=True, separators=(",", ":")).encode()
        return hashlib.sha256(blob).hexdigest()

    def save(self, path: str | Path) -> None:
        Path(path).write_text(json.dumps(self.to_dict(), indent=1, sort_keys=True) + "\n")

    @classmethod
    def load(cls, path: str | Path) -> "LinearModel":
        path = Path(path)
        try:
            d = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise LinearModelError(f"{path}: cannot read linear model: {exc}") from exc
        if d.get("format") != FORMAT:
            raise LinearModelError(f"{path}: key 'format' must be {FORMAT!r}")
        missing = [k for k in ("states", "inputs", "disturbances", "outputs", "dt", *_MATRICES)
                   if k not in d]
        if missing:
            raise LinearModelError(f"{path}: missing key(s) {', '.join(missing)}")
        try:
            return cls(states=list(d["states"]), inputs=list(d["inputs"]),
                       disturbances=list(d["disturbances"]), outputs=list(d["outputs"]),
                       dt=float(d["dt"]), trim=dict(d.get("trim", {})),
                       aircraft_hash=str(d.get("aircraft_hash", "")), meta=dict(d.get("meta", {})),
                       **{k: np.asarray(d[k], dtype=float) for k in _MATRICES})
        except LinearModelError as exc:
            raise LinearModelError(f"{path}: {exc}") from exc
