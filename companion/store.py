"""The companion's on-disk vehicle state: the mission store that survives a restart (issue 8).

ArduPilot keeps its mission in EEPROM and PX4 in dataman; this is the companion's equivalent. One
JSON file, ``<state dir>/vehicle-state.json``, holds what the vehicle was told and where it is in
the mission:

- ``format`` ``"mpflight-vehicle-state"`` and ``version`` 1 (anything else is a foreign file);
- ``mission``: the accepted items (``MissionItem`` fields; NaN positions as ``null``);
- ``home``: ``{"lat_deg", "lon_deg", "alt_amsl_m"}`` or ``null``;
- ``current``: the current item (index into the items), ``jumps_left``: the DO_JUMP repeat
  counters as they stand at the current item (``{"<item index>": repeats left, -1 forever}``);
- ``armed``, ``mode`` (a ``companion.link.vehicle.Mode`` name), ``completed`` (mission done);
- ``clean_exit``: true when the companion stopped on purpose (SIGTERM/SIGINT/--duration);
- ``sim_time_us``: the simulation time of the write (for people reading the file; not used);
- ``params``: the GCS parameters that differ from their defaults, ``{"NAME": value}``, as
  ArduPilot keeps its parameters in EEPROM (optional: files written before it have none).

:func:`save` writes atomically (a temporary file in the same directory, then ``os.replace``),
so a reader (or a companion killed mid-write) sees the old file or the new one, never a mix. It
does not ``fsync``: the file survives the companion's death (the page cache is the kernel's),
not an OS crash or power cut, which SITL does not need; an ``fsync`` on a busy disk can take a
good part of a second, inside the lockstep loop. :func:`load` checks every key and raises :class:`StoreError` naming the file
and the key; it never returns a half-read state.
"""
from __future__ import annotations

import contextlib
import json
import math
import os
import tempfile
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

from companion.mission import DO_JUMP, MissionItem

FORMAT = "mpflight-vehicle-state"
VERSION = 1
FILE_NAME = "vehicle-state.json"
#: ``companion.link.vehicle.Mode`` names (kept here so this module imports no link code)
MODES = ("MANUAL", "CIRCLE", "AUTO", "RTL", "LOITER", "GUIDED")
_ITEM_INTS = ("seq", "command", "frame", "current", "autocontinue")
_ITEM_FLOATS = ("param1", "param2", "param3", "param4", "x", "y", "z")


class StoreError(ValueError):
    """A store file that cannot be used; the message names the file and the key."""

    def __init__(self, path: str | Path, key: str, what: str) -> None:
        self.path, self.key = str(path), key
        super().__init__(f"{self.path}: {key}: {what}" if key else f"{self.path}: {what}")


@dataclass(frozen=True)
class VehicleState:
    """What the store holds (see the module docstring). Home is (lat deg, lon deg, m AMSL)."""
    items: tuple[MissionItem, ...] = ()
    home: tuple[float, float, float] | None = None
    current: int = 0
    jumps_left: dict[int, int] = field(default_factory=dict)
    armed: bool = False
    mode: str = "LOITER"
    completed: bool = False
    clean_exit: bool = False
    sim_time_us: int = 0
    params: dict[str, float] = field(default_factory=dict)

    def resumes_flight(self) -> bool:
        """True when a restart should fly on: armed in AUTO and not stopped on purpose."""
        return self.armed and self.mode == "AUTO" and bool(self.items) and not self.clean_exit


def store_path(state_dir: str | Path) -> Path:
    return Path(state_dir) / FILE_NAME


def _num(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def to_json(state: VehicleState) -> dict[str, Any]:
    """The JSON document of ``state`` (NaN as null, counters keyed by item index strings)."""
    items = []
    for it in state.items:
        d = asdict(it)
        items.append({k: (_num(v) if k in _ITEM_FLOATS else int(v)) for k, v in d.items()})
    home = None if state.home is None else dict(zip(("lat_deg", "lon_deg", "alt_amsl_m"),
                                                    map(float, state.home)))
    return {"format": FORMAT, "version": VERSION, "mission": items, "home": home,
            "current": int(state.current),
            "jumps_left": {str(k): int(v) for k, v in sorted(state.jumps_left.items())},
            "armed": bool(state.armed), "mode": state.mode, "completed": bool(state.completed),
            "clean_exit": bool(state.clean_exit), "sim_time_us": int(state.sim_time_us),
            "params": {k: float(v) for k, v in sorted(state.params.items())}}


def save(path: str | Path, state: VehicleState) -> None:
    """Write ``state`` to ``path`` atomically (temp file + ``os.replace``; no fsync)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    text = json.dumps(to_json(state), indent=1, allow_nan=False) + "\n"
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def load(path: str | Path) -> VehicleState | None:
    """The state in ``path``; None when the file does not exist. Raises :class:`StoreError`
    naming the file and the key for a damaged or foreign file (the mission is also checked with
    the flight stack's ``validate_mission``)."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        return None
    except OSError as exc:
        raise StoreError(path, "", f"cannot read: {exc.strerror or exc}") from None
    return parse(raw, path)


def parse(raw: bytes, path: str | Path) -> VehicleState:
    """The state in the bytes ``raw`` of a store file (``path`` names it in errors); raises
    :class:`StoreError` (see :func:`load`)."""
    path = Path(path)
    try:
        doc = json.loads(raw.decode("utf-8"), parse_constant=_no_constant)
    except UnicodeDecodeError as exc:
        raise StoreError(path, "", f"not UTF-8 text (byte {exc.start})") from None
    except json.JSONDecodeError as exc:
        raise StoreError(path, "", f"not JSON: {exc.msg} at line {exc.lineno} column "
                                   f"{exc.colno}") from None
    except ValueError as exc:
        raise StoreError(path, "", str(exc)) from None
    return _parse(path, doc)


def _no_constant(name: str) -> None:
    raise ValueError(f"not JSON: {name} is not a JSON number")


def _parse(path: Path, doc: Any) -> VehicleState:
    if not isinstance(doc, dict):
        raise StoreError(path, "", f"expected a JSON object, got {type(doc).__name__}")
    if doc.get("format") != FORMAT:
        raise StoreError(path, "format", f"expected {FORMAT!r}, got {doc.get('format')!r}: "
                                         f"not a vehicle state file")
    if doc.get("version") != VERSION:
        raise StoreError(path, "version", f"expected {VERSION}, got {doc.get('version')!r}")
    items = tuple(_item(path, f"mission[{i}]", d) for i, d in enumerate(_get(path, doc, "mission", list)))
    home = _home(path, doc.get("home", None))
    current = _get(path, doc, "current", int)
    if items and not 0 <= current < len(items):
        raise StoreError(path, "current", f"{current} is not an item index (0..{len(items) - 1})")
    jumps = _jumps(path, _get(path, doc, "jumps_left", dict), items)
    mode = _get(path, doc, "mode", str)
    if mode not in MODES:
        raise StoreError(path, "mode", f"unknown mode {mode!r} (known: {', '.join(MODES)})")
    state = VehicleState(items, home, current, jumps, _get(path, doc, "armed", bool), mode,
                         _get(path, doc, "completed", bool), _get(path, doc, "clean_exit", bool),
                         _get(path, doc, "sim_time_us", int), _params(path, doc.get("params", {})))
    _check_mission(path, items)
    return state


def _get(path: Path, doc: dict, key: str, kind: type, where: str = "") -> Any:
    name = f"{where}.{key}" if where else key
    if key not in doc:
        raise StoreError(path, name, "missing")
    value = doc[key]
    ok = isinstance(value, kind) and not (kind is int and isinstance(value, bool))
    if not ok:
        raise StoreError(path, name, f"expected {kind.__name__}, got {json.dumps(value)[:40]}")
    return value


def _item(path: Path, where: str, d: Any) -> MissionItem:
    if not isinstance(d, dict):
        raise StoreError(path, where, f"expected an object, got {json.dumps(d)[:40]}")
    unknown = set(d) - set(_ITEM_INTS) - set(_ITEM_FLOATS)
    if unknown:
        raise StoreError(path, f"{where}.{sorted(unknown)[0]}", "unknown key")
    values: dict[str, Any] = {k: _get(path, d, k, int, where) for k in _ITEM_INTS}
    for k in _ITEM_FLOATS:
        if k not in d:
            raise StoreError(path, f"{where}.{k}", "missing")
        v = d[k]
        if v is None:
            values[k] = math.nan
        elif isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v):
            values[k] = float(v)
        else:
            raise StoreError(path, f"{where}.{k}", f"expected a number or null, got "
                                                   f"{json.dumps(v)[:40]}")
    return MissionItem(**values)


def _home(path: Path, d: Any) -> tuple[float, float, float] | None:
    if d is None:
        return None
    if not isinstance(d, dict):
        raise StoreError(path, "home", f"expected an object or null, got {json.dumps(d)[:40]}")
    out = []
    for key, lo, hi in (("lat_deg", -90, 90), ("lon_deg", -180, 180), ("alt_amsl_m", -500, 10000)):
        v = d.get(key)
        if not (isinstance(v, (int, float)) and not isinstance(v, bool) and lo <= v <= hi):
            raise StoreError(path, f"home.{key}", f"expected a number in [{lo}, {hi}], got "
                                                  f"{json.dumps(v)[:40]}")
        out.append(float(v))
    return tuple(out)


def _params(path: Path, d: Any) -> dict[str, float]:
    """The stored parameter values (names are checked against the registry on restore)."""
    if not isinstance(d, dict):
        raise StoreError(path, "params", f"expected an object, got {json.dumps(d)[:40]}")
    for name, v in d.items():
        if not (isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)):
            raise StoreError(path, f"params.{name}", f"expected a number, got "
                                                    f"{json.dumps(v)[:40]}")
    return {name: float(v) for name, v in d.items()}


def _jumps(path: Path, d: dict, items: tuple[MissionItem, ...]) -> dict[int, int]:
    out = {}
    for key, v in d.items():
        where = f"jumps_left.{key}"
        if not key.isdigit() or int(key) >= len(items) or items[int(key)].command != DO_JUMP:
            raise StoreError(path, where, "not the index of a DO_JUMP item")
        if not (isinstance(v, int) and not isinstance(v, bool) and v >= -1):
            raise StoreError(path, where, f"expected an integer >= -1, got {json.dumps(v)[:40]}")
        out[int(key)] = v
    return out


def _check_mission(path: Path, items: tuple[MissionItem, ...]) -> None:
    from companion.flight.mission_files import validate_mission
    problems = validate_mission(items) if items else []
    if problems:
        first = problems[0]
        key = first.split(":", 1)[0].replace("item ", "mission[") + "]" if first.startswith("item ") \
            else "mission"
        raise StoreError(path, key, first.split(": ", 1)[-1] +
                         (f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""))


class StateStore:
    """The store file of one companion: :meth:`write` saves a state when it differs from the
    last one saved (the simulation time aside); ``writes`` counts the files written."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.writes = 0
        #: why the file found at start was refused (None: it was not)
        self.refused: str | None = None
        self._last: VehicleState | None = None

    def load(self) -> VehicleState | None:
        """See :func:`load`; the loaded state counts as the last one written."""
        state = load(self.path)
        self._last = state
        return state

    def write(self, state: VehicleState, force: bool = False) -> bool:
        """Save ``state`` unless it equals the last saved (``force``: always). Raises OSError."""
        if not force and self._last is not None and _same(state, self._last):
            return False
        save(self.path, state)
        self._last = state
        self.writes += 1
        return True

    def set_aside(self) -> Path:
        """Rename a refused file to ``<name>.refused`` (kept for a look, out of the way)."""
        bad = self.path.with_name(self.path.name + ".refused")
        os.replace(self.path, bad)
        return bad


def _same(a: VehicleState, b: VehicleState) -> bool:
    """Equal but for the time (NaN positions compare equal, as they are written: null)."""
    a, b = replace(a, sim_time_us=0), replace(b, sim_time_us=0)
    return a == b or to_json(a) == to_json(b)
