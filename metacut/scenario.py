"""Scenario files: a TOML description of one headless simulation run, checked when loaded.

A scenario names the organ, the material, the solver settings, gravity, how long to run, pins
(boxes or surface spots), loads with keyframed forces, an optional table and instruments driven
by keyframes; ``docs/scenario.md`` lists every
key. Units are SI (m, kg, s, Pa). A dimensioned number may also be written as a string with a
unit (``"2 cm"``, ``"500 ms"``, ``"5 kPa"``, table ``UNITS``); any other string where a number
belongs is refused.

:func:`load_scenario` refuses every bad field with a :class:`~metacut.errors.ScenarioError`
naming the file, the line, the dotted key (``instruments[0].keyframes[1].time``, array indices
from 0) and what to do. tomllib reports no line numbers for values, so :func:`toml_key_lines`
scans the raw text once for the line of every key, table header and array element.
"""

from __future__ import annotations

import bisect
import contextlib
import dataclasses
import difflib
import json
import math
import re
import tomllib
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from enum import StrEnum
from pathlib import Path
from typing import Any

import numpy as np

from metacut.errors import ScenarioError
from metacut.model.material import POISSON_MIN, Material

KeyPath = tuple[str | int, ...]
"""A key inside a TOML document: table keys (str) and array indices (int, from 0)."""

Vector3 = tuple[float, float, float]
Matrix3 = tuple[Vector3, Vector3, Vector3]

DEFAULT_ORGAN = "default"
"""The ``organ`` value that selects the built-in procedural liver (``metacut.default_organ()``)."""

UNITS: dict[str, dict[str, float]] = {
    "m": {"m": 1.0, "cm": 1e-2, "mm": 1e-3},
    "s": {"s": 1.0, "ms": 1e-3},
    "Pa": {"Pa": 1.0, "kPa": 1e3, "MPa": 1e6},
    "kg/m^3": {"kg/m^3": 1.0, "g/cm^3": 1e3},
    "m/s^2": {"m/s^2": 1.0},
    "m/N": {"m/N": 1.0, "mm/N": 1e-3},
    "1/s": {"1/s": 1.0},
    "N": {"N": 1.0, "mN": 1e-3},
}
"""SI unit of a quantity -> the unit names a scenario string may use -> SI units per unit."""

MATERIAL_FIELDS: dict[str, tuple[str | None, dict[str, float]]] = {
    "youngs_modulus": ("Pa", {"above": 0.0}),
    "poisson_ratio": (None, {"minimum": POISSON_MIN, "below": 0.5}),
    "density": ("kg/m^3", {"above": 0.0}),
    "damping": ("1/s", {"minimum": 0.0}),
    "link_damping": ("s", {"minimum": 0.0}),
}
"""``[material]`` keys (the fields of ``metacut.model.material.Material``): SI unit (None:
dimensionless) and bounds (``minimum <= x``, ``above < x``, ``x < below``). Omitted keys take
Material's defaults; ``density`` omitted keeps the organ's own."""

TIME_TOLERANCE = 1e-9
"""s: a keyframe's action fires once the simulated time is at least its time less this."""

_ROTATION_TOLERANCE = 1e-6  # max |R^T R - I| entry and |det R - 1| for a rotation matrix
_BARE_KEY = re.compile(r"[A-Za-z0-9_-]+")
_INSTRUMENT_NAME = re.compile(r"[A-Za-z][A-Za-z0-9_]*")
_QUANTITY = re.compile(r"\s*([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)\s*(.*?)\s*")
_SYNTAX_POSITION = re.compile(r"\s*\((?:at line (\d+), column (\d+)|at end of document)\)$")


class InstrumentKind(StrEnum):
    """The instruments a scenario can drive (``kind = "grasper"``)."""

    GRASPER = "grasper"
    PROBE = "probe"
    SCALPEL = "scalpel"


class GripAction(StrEnum):
    """A keyframe's ``action``: a grasper closes or opens, a scalpel presses or lifts."""

    CLOSE = "close"
    OPEN = "open"
    PRESS = "press"
    LIFT = "lift"


#: The actions each instrument kind takes, engaging first.
KIND_ACTIONS = {
    "grasper": (GripAction.CLOSE, GripAction.OPEN),
    "scalpel": (GripAction.PRESS, GripAction.LIFT),
}


@dataclass(frozen=True)
class SolverSpec:
    """``[solver]``: time stepping.

    Attributes:
        frame_dt: s advanced per frame, > 0.
        substeps: solver substeps per frame, >= 1.
        iterations: constraint iterations per substep, >= 1.
        volume_preservation: keep the organ's volume constant.
    """

    frame_dt: float = 1.0 / 60.0
    substeps: int = 4
    iterations: int = 2
    volume_preservation: bool = True


@dataclass(frozen=True)
class RegionSpec:
    """Where a pin holds or a load acts: a box (``lower``, ``upper``) or a surface spot
    (``center``, ``radius``).

    Attributes:
        lower, upper: (3,) m, the box's lowest and highest corners (every component of upper
            above lower's), or None for a spot.
        center: (3,) m, a point on the surface, and radius: m, > 0; or None for a box.
    """

    lower: Vector3 | None = None
    upper: Vector3 | None = None
    center: Vector3 | None = None
    radius: float | None = None

    def region(self) -> Any:
        """The ``metacut.Box`` or ``metacut.SurfaceSpot``."""
        from metacut.geometry.regions import Box, SurfaceSpot

        if self.center is not None:
            return SurfaceSpot(self.center, self.radius)
        return Box(self.lower, self.upper)


@dataclass(frozen=True)
class PinSpec:
    """One ``[[pins]]`` entry: the material in the region is held in place.

    Attributes:
        region: a box or a surface spot.
        compliance: m/N of the pin as a whole, >= 0; 0 is a hard pin, larger values give way
            by about force x compliance.
    """

    region: RegionSpec
    compliance: float = 0.0


@dataclass(frozen=True)
class LoadKeyframe:
    """One ``[[loads.keyframes]]`` entry: the force (3,) N from ``time`` (s) on."""

    time: float
    force: Vector3


@dataclass(frozen=True)
class LoadSpec:
    """One ``[[loads]]`` entry: a dead load on a region, its force following keyframes
    (linear between them, held before the first and after the last).

    Attributes:
        name: metrics column prefix; letters, digits and '_'.
        region: a box (a body force, by mass) or a surface spot (a traction, by area).
        keyframes: at least one, in increasing time.
    """

    name: str
    region: RegionSpec
    keyframes: tuple[LoadKeyframe, ...]

    def force_at(self, time: float) -> np.ndarray:
        """(3,) float64, N: the force at ``time`` (s)."""
        times = [frame.time for frame in self.keyframes]
        forces = np.array([frame.force for frame in self.keyframes], dtype=np.float64)
        return np.array([np.interp(time, times, forces[:, k]) for k in range(3)])


@dataclass(frozen=True)
class TableSpec:
    """``[table]``: a horizontal plane ``y = height`` the organ rests on.

    Attributes:
        height: m.
        friction: Coulomb coefficient, >= 0.
    """

    height: float
    friction: float = 0.5


@dataclass(frozen=True)
class Keyframe:
    """One ``[[instruments.keyframes]]`` entry.

    Attributes:
        time: s, >= 0, strictly increasing along an instrument's keyframes.
        position: (3,) m, the tool tip.
        rotation: the tool's 3x3 rotation matrix written row by row (as numpy reads nested
            lists); its columns are the tool's axes in world coordinates. None: not given.
        closed: for a grasper, the jaw state from this time on (``action = "close"`` is
            ``closed = true``); for a scalpel, whether the blade is pressed (``action =
            "press"``; ``"lift"`` ends the stroke); None leaves the state as it was.
    """

    time: float
    position: Vector3
    rotation: Matrix3 | None = None
    closed: bool | None = None


@dataclass(frozen=True)
class InstrumentSpec:
    """One ``[[instruments]]`` entry: a grasper, probe or scalpel following its keyframes.

    The position is interpolated linearly between keyframes and held before the first and
    after the last; the rotation is interpolated (slerp) between the keyframes that give one
    and held likewise; the jaws start open and change at each keyframe with a state.

    Attributes:
        name: used in metrics column names; letters, digits and '_'.
        kind: grasper, probe or scalpel.
        keyframes: at least one, in increasing time.
        jaw_radius: m, graspers only: the radius of the region the jaws capture.
        radius: m, probes only: the capsule's radius.
        length: m, probes: the shaft's length from the tip along the tool's +y axis;
            scalpels: the blade's.
        friction: probes only: Coulomb coefficient of the contact, >= 0 (default 0.3).
    """

    name: str
    kind: InstrumentKind
    keyframes: tuple[Keyframe, ...]
    jaw_radius: float | None = None
    radius: float | None = None
    length: float | None = None
    friction: float | None = None

    def position_at(self, time: float) -> np.ndarray:
        """(3,) float64, m: the tip position at ``time`` (s)."""
        times = [frame.time for frame in self.keyframes]
        positions = np.array([frame.position for frame in self.keyframes], dtype=np.float64)
        return np.array([np.interp(time, times, positions[:, k]) for k in range(3)])

    def rotation_at(self, time: float) -> np.ndarray | None:
        """(3, 3) float64 rotation at ``time`` (s), or None where no keyframe gives one."""
        given = [frame for frame in self.keyframes if frame.rotation is not None]
        if not given:
            return None
        if len(given) == 1 or time <= given[0].time:
            return np.array(given[0].rotation, dtype=np.float64)
        if time >= given[-1].time:
            return np.array(given[-1].rotation, dtype=np.float64)
        from scipy.spatial.transform import Rotation, Slerp

        times = [frame.time for frame in given]
        rotations = Rotation.from_matrix([frame.rotation for frame in given])
        return Slerp(times, rotations)([time]).as_matrix()[0]

    def closed_at(self, time: float) -> bool:
        """Whether the jaws are closed at ``time`` (s): the state of the last keyframe with a
        state whose time has passed (within ``TIME_TOLERANCE``); open before any."""
        closed = False
        for frame in self.keyframes:
            if frame.time > time + TIME_TOLERANCE:
                break
            if frame.closed is not None:
                closed = frame.closed
        return closed


@dataclass(frozen=True)
class Scenario:
    """A loaded, checked scenario (every value in SI units).

    Attributes:
        source: the scenario file (or the name given to :func:`parse_scenario`).
        organ_path: the ``.organ`` file, or None for the built-in default organ.
        frames: number of frames to run, >= 1 (``duration / frame_dt`` rounded up).
        name, description: free text.
        material: the tissue (``metacut.model.material.Material``; density None keeps the
            organ's own).
        solver: see :class:`SolverSpec`.
        gravity: (3,) m/s^2, y up.
        pins: pinned boxes and spots.
        loads: dead loads with their keyframes.
        table: the table, or None.
        instruments: driven tools, in file order.
        key_lines: the line of each key in the file (:func:`toml_key_lines`), for messages.
    """

    source: str
    organ_path: Path | None
    frames: int
    name: str = ""
    description: str = ""
    material: Material = dataclasses.field(default_factory=Material)
    solver: SolverSpec = SolverSpec()
    gravity: Vector3 = (0.0, -9.81, 0.0)
    pins: tuple[PinSpec, ...] = ()
    loads: tuple[LoadSpec, ...] = ()
    table: TableSpec | None = None
    instruments: tuple[InstrumentSpec, ...] = ()
    key_lines: Mapping[KeyPath, int] = dataclasses.field(
        default_factory=dict, repr=False, compare=False
    )

    @property
    def duration(self) -> float:
        """Simulated time, s: ``frames * solver.frame_dt``."""
        return self.frames * self.solver.frame_dt

    def where(self, key: KeyPath) -> str:
        """``scenario FILE, line N, KEY`` for messages about ``key`` found after loading."""
        return _where(self.source, self.key_lines, key)

    def with_frames(self, frames: int) -> Scenario:
        """This scenario run for ``frames`` frames instead (``metacut run --frames``)."""
        if isinstance(frames, bool) or not isinstance(frames, int) or frames < 1:
            raise ScenarioError(f"frames must be a whole number >= 1, got {frames!r}")
        return dataclasses.replace(self, frames=frames)

    def to_dict(self) -> dict[str, Any]:
        """The scenario as JSON-ready values (``summary.json``'s echo), SI units."""
        echo = dataclasses.asdict(dataclasses.replace(self, key_lines={}))
        del echo["key_lines"]
        echo["organ"] = DEFAULT_ORGAN if self.organ_path is None else str(self.organ_path)
        del echo["organ_path"]
        echo["duration"] = self.duration
        return json.loads(json.dumps(echo))


def load_scenario(path: str | Path) -> Scenario:
    """Read and check a scenario file.

    Args:
        path: the ``.toml`` file; an organ path inside it is relative to the file's folder.

    Raises:
        ScenarioError: the file is missing or unreadable, not valid TOML, or a field is unknown,
            of the wrong type, out of range, or has a bad unit; the organ file is missing;
            keyframes are out of time order. The message names the file, line and key.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ScenarioError(f"scenario {path}: no such file; check the path") from None
    except (OSError, UnicodeDecodeError) as error:
        raise ScenarioError(
            f"scenario {path}: cannot be read ({error}); give a UTF-8 TOML file"
        ) from None
    return parse_scenario(text, source=str(path), base_dir=path.parent)


def parse_scenario(text: str, *, source: str = "<string>", base_dir: str | Path = ".") -> Scenario:
    """Check scenario TOML text (see :func:`load_scenario`).

    Args:
        text: the TOML document.
        source: the file name used in messages.
        base_dir: folder an organ path is relative to.
    """
    try:
        document = tomllib.loads(text)
    except tomllib.TOMLDecodeError as error:
        raise _syntax_error(source, text, error) from None
    return _ScenarioReader(source, toml_key_lines(text), Path(base_dir)).scenario(document)


def dotted_key(key: KeyPath) -> str:
    """``("instruments", 0, "keyframes", 1, "time")`` -> ``instruments[0].keyframes[1].time``."""
    text = ""
    for part in key:
        if isinstance(part, int):
            text += f"[{part}]"
        else:
            name = part if _BARE_KEY.fullmatch(part) else json.dumps(part)
            text += f".{name}" if text else name
    return text


def toml_key_lines(text: str) -> dict[KeyPath, int]:
    """The line (from 1) where each key, table and array element of a TOML document starts.

    Keys are paths as :data:`KeyPath`: ``[[instruments]]`` sections are elements
    ``("instruments", i)``, and a ``[[instruments.keyframes]]`` inside the latest one is
    ``("instruments", i, "keyframes", j)``; elements of inline arrays count the same way. A
    table's line is its header's; a key's the line of ``key =``. The text is expected to be
    valid TOML (checked by tomllib first); on anything unexpected the keys found so far are
    returned.
    """
    scanner = _KeyLineScanner(text)
    with contextlib.suppress(ValueError, IndexError, tomllib.TOMLDecodeError):
        scanner.document()
    return scanner.lines


class _KeyLineScanner:
    """A structural TOML scanner: skips values, records where keys and elements start."""

    def __init__(self, text: str) -> None:
        self.text = text
        self.pos = 0
        self.newlines = [match.start() for match in re.finditer("\n", text)]
        self.lines: dict[KeyPath, int] = {}
        self.array_lengths: dict[KeyPath, int] = {}  # arrays of tables seen so far

    def line(self) -> int:
        return bisect.bisect_left(self.newlines, self.pos) + 1

    def peek(self) -> str:
        return self.text[self.pos : self.pos + 1]

    def record(self, key: KeyPath, line: int) -> None:
        self.lines.setdefault(key, line)

    def document(self) -> None:
        table: KeyPath = ()
        while True:
            self.skip(newlines=True)
            if self.pos >= len(self.text):
                return
            line = self.line()
            if self.text.startswith("[[", self.pos):
                self.pos += 2
                keys = self.key()
                self.expect("]]")
                array = (*self.resolve(keys[:-1]), keys[-1])
                index = self.array_lengths.get(array, 0)
                self.array_lengths[array] = index + 1
                table = (*array, index)
                self.record(array, line)
                self.record(table, line)
            elif self.peek() == "[":
                self.pos += 1
                table = self.resolve(self.key())
                self.expect("]")
                self.record(table, line)
            else:
                self.assignment(table)

    def resolve(self, keys: Sequence[str]) -> KeyPath:
        """A header's keys as a path: an array of tables stands for its latest element."""
        path: KeyPath = ()
        for key in keys:
            path = (*path, key)
            if path in self.array_lengths:
                path = (*path, self.array_lengths[path] - 1)
        return path

    def assignment(self, table: KeyPath) -> None:
        line = self.line()
        keys = self.key()
        self.expect("=")
        for count in range(1, len(keys) + 1):
            self.record((*table, *keys[:count]), line)
        self.value((*table, *keys))

    def skip(self, *, newlines: bool) -> None:
        """Skip blanks and comments, and line breaks too with ``newlines``."""
        while self.pos < len(self.text):
            char = self.text[self.pos]
            if char in " \t" or (newlines and char in "\r\n"):
                self.pos += 1
            elif char == "#":
                end = self.text.find("\n", self.pos)
                self.pos = len(self.text) if end < 0 else end
            else:
                return

    def expect(self, token: str) -> None:
        self.skip(newlines=False)
        if not self.text.startswith(token, self.pos):
            raise ValueError(f"expected {token!r} at line {self.line()}")
        self.pos += len(token)

    def key(self) -> tuple[str, ...]:
        parts = []
        while True:
            self.skip(newlines=False)
            if self.peek() in ('"', "'"):
                start = self.pos
                self.string()
                parts.append(tomllib.loads("k = " + self.text[start : self.pos])["k"])
            else:
                match = _BARE_KEY.match(self.text, self.pos)
                if match is None:
                    raise ValueError(f"expected a key at line {self.line()}")
                parts.append(match.group())
                self.pos = match.end()
            self.skip(newlines=False)
            if self.peek() != ".":
                return tuple(parts)
            self.pos += 1

    def value(self, key: KeyPath) -> None:
        self.skip(newlines=False)
        char = self.peek()
        if char == "[":
            self.items(key, "]", lambda index: self.element((*key, index)))
        elif char == "{":
            self.items(key, "}", lambda _: self.assignment(key))
        elif char in ('"', "'"):
            self.string()
        else:
            start = self.pos
            while self.pos < len(self.text) and self.text[self.pos] not in ",]}#\r\n":
                self.pos += 1
            if self.pos == start:
                raise ValueError(f"expected a value at line {self.line()}")

    def items(self, key: KeyPath, close: str, item: Any) -> None:
        """An inline array or table: ``item(index)`` reads each entry up to ``close``."""
        self.pos += 1
        index = 0
        while True:
            self.skip(newlines=True)
            if self.pos >= len(self.text):
                raise ValueError(f"unclosed {close!r} for {dotted_key(key)}")
            if self.peek() == close:
                self.pos += 1
                return
            item(index)
            index += 1
            self.skip(newlines=True)
            if self.peek() == ",":
                self.pos += 1

    def element(self, key: KeyPath) -> None:
        self.record(key, self.line())
        self.value(key)

    def string(self) -> None:
        text = self.text
        quote = text[self.pos]
        delimiter = quote * 3 if text.startswith(quote * 3, self.pos) else quote
        index = self.pos + len(delimiter)
        while index < len(text):
            if quote == '"' and text[index] == "\\":
                index += 2
            elif text.startswith(delimiter, index):
                index += len(delimiter)
                extra = 0  # a multi-line string may end with up to two more quotes
                while len(delimiter) == 3 and extra < 2 and text[index : index + 1] == quote:
                    index += 1
                    extra += 1
                self.pos = index
                return
            else:
                index += 1
        raise ValueError(f"unterminated string at line {self.line()}")


def _where(source: str, lines: Mapping[KeyPath, int], key: KeyPath) -> str:
    """``scenario FILE, line N, KEY``: the line of ``key`` or of the nearest enclosing key."""
    line = next((lines[key[:n]] for n in range(len(key), 0, -1) if key[:n] in lines), None)
    where = f"scenario {source}" + (f", line {line}" if line is not None else "")
    return f"{where}, {dotted_key(key)}" if key else where


def _syntax_error(source: str, text: str, error: tomllib.TOMLDecodeError) -> ScenarioError:
    """tomllib's message with the file and line: ``... (at line 3, column 7)`` is moved up."""
    message = str(error)
    match = _SYNTAX_POSITION.search(message)
    defect = message[: match.start()] if match else message
    if match is None:
        where = f"scenario {source}"
    elif match.group(1) is None:
        where = f"scenario {source}, line {max(1, len(text.splitlines()))} (end of file)"
        if not defect.startswith("Cannot"):
            defect += " where the file ends (an unclosed [, { or string?)"
    else:
        where = f"scenario {source}, line {match.group(1)}, column {match.group(2)}"
    if defect.startswith("Cannot overwrite a value"):
        defect += " (a key given twice?)"
    return ScenarioError(
        f"{where}: TOML syntax error: {defect}; fix the syntax (key = value, strings in quotes, "
        "[table] and [[array]] headers on their own lines)"
    )


def _describe(value: Any) -> str:
    """A TOML value as the message shows it: ``the string '2 cm'``, ``a table``."""
    if isinstance(value, bool):
        return f"the boolean {str(value).lower()}"
    if isinstance(value, str):
        return f"the string {json.dumps(value)}"
    if isinstance(value, int | float):
        return f"the number {value!r}"
    if isinstance(value, list):
        return f"an array of {len(value)} item{'s' if len(value) != 1 else ''}"
    if isinstance(value, dict):
        return "a table"
    return f"the date/time {value}"


def _suggestion(word: str, choices: Sequence[str]) -> str:
    """``did you mean 'x'?`` for the nearest choice, else the list of choices."""
    near = difflib.get_close_matches(word, choices, n=1, cutoff=0.6)
    if near:
        return f"did you mean {near[0]!r}?"
    return "use one of: " + ", ".join(choices)


def _format_number(value: float, unit: str | None) -> str:
    return f"{value:g} {unit}" if unit else f"{value:g}"


_TOP_KEYS = (
    "name",
    "description",
    "organ",
    "duration",
    "frames",
    "gravity",
    "material",
    "solver",
    "pins",
    "loads",
    "table",
    "instruments",
)
_SOLVER_KEYS = ("frame_dt", "substeps", "iterations", "volume_preservation")
_REGION_KEYS = ("lower", "upper", "center", "radius")
_PIN_KEYS = (*_REGION_KEYS, "compliance")
_LOAD_KEYS = ("name", *_REGION_KEYS, "keyframes")
_LOAD_KEYFRAME_KEYS = ("time", "force")
_TABLE_KEYS = ("height", "friction")
_SIZE_KEYS = {
    InstrumentKind.GRASPER: ("jaw_radius",),
    InstrumentKind.PROBE: ("radius", "length"),
    InstrumentKind.SCALPEL: ("length",),
}
_PROBE_FRICTION = 0.3  # Simulation.add_probe's default
_INSTRUMENT_KEYS = ("name", "kind", "jaw_radius", "radius", "length", "friction", "keyframes")
_KEYFRAME_KEYS = ("time", "position", "rotation", "action", "closed")
_EXAMPLES = {
    "organ": 'organ = "default" (the built-in liver) or organ = "liver.organ"',
    "duration": "duration = 2.0 (s) or frames = 120",
    "lower": "lower = [-0.02, 0.03, -0.02] (m)",
    "upper": "upper = [0.02, 0.05, 0.02] (m)",
    "center": "center = [0.09, -0.01, 0.0] (m, on the surface)",
    "force": "force = [0.0, 0.01, 0.0] (N)",
    "height": "height = -0.05 (m)",
    "kind": 'kind = "grasper", "probe" or "scalpel"',
    "jaw_radius": "jaw_radius = 0.01 (m)",
    "radius": "radius = 0.005 (m)",
    "length": "length = 0.1 (m)",
    "keyframes": "[[instruments.keyframes]] tables with time and position",
    "time": "time = 0.5 (s)",
    "position": "position = [0.0, 0.05, 0.0] (m)",
}


class _ScenarioReader:
    """Checks a parsed TOML document field by field; every refusal names file, line and key."""

    def __init__(self, source: str, lines: Mapping[KeyPath, int], base_dir: Path) -> None:
        self.source = source
        self.lines = lines
        self.base_dir = base_dir

    # --- messages -------------------------------------------------------------------------

    def error(self, key: KeyPath, defect: str, action: str) -> ScenarioError:
        """``scenario FILE, line N, KEY: DEFECT; ACTION`` (the nearest recorded line)."""
        return ScenarioError(f"{_where(self.source, self.lines, key)}: {defect}; {action}")

    def missing(self, key: KeyPath) -> ScenarioError:
        example = _EXAMPLES.get(str(key[-1]), f"{key[-1]} = ...")
        return self.error(key, "missing", f"add {example}")

    # --- typed values ---------------------------------------------------------------------

    def table(
        self, key: KeyPath, value: Any, allowed: Sequence[str], *, required: Sequence[str] = ()
    ) -> dict[str, Any]:
        if not isinstance(value, dict):
            header = f"[{dotted_key(key)}]" if not isinstance(key[-1], int) else "[[...]]"
            raise self.error(
                key, f"expected a table, got {_describe(value)}", f"write a {header} section"
            )
        for name in value:
            if name in allowed:
                continue
            if key and name in _TOP_KEYS:  # written below a [section] header by mistake
                action = f"{name} is a top-level key: move it above the first [section] header"
            else:
                action = _suggestion(name, allowed)
            raise self.error((*key, name), f"unknown key {name!r}", action)
        for name in required:
            if name not in value:
                raise self.missing((*key, name))
        return value

    def tables(self, key: KeyPath, value: Any) -> list[dict[str, Any]]:
        """An array of tables (``[[key]]`` sections or an inline array of ``{...}``)."""
        if not isinstance(value, list) or not all(isinstance(item, dict) for item in value):
            raise self.error(
                key,
                f"expected an array of tables, got {_describe(value)}",
                f"write one [[{dotted_key(key)}]] section per entry",
            )
        return value

    def number(
        self,
        key: KeyPath,
        value: Any,
        unit: str | None,
        *,
        minimum: float | None = None,
        above: float | None = None,
        below: float | None = None,
    ) -> float:
        """A finite float in SI ``unit`` (None: dimensionless) with optional bounds:
        ``minimum <= x``, ``above < x``, ``x < below``."""
        unit_text = f" ({unit})" if unit else ""
        if isinstance(value, bool) or not isinstance(value, int | float | str):
            hint = f', or a string with a unit such as "{_unit_example(unit)}"' if unit else ""
            raise self.error(
                key,
                f"expected a number{unit_text}{hint}, got {_describe(value)}",
                f"write e.g. {key[-1]} = 1.0" if isinstance(key[-1], str) else "write a number",
            )
        number = self.quantity(key, value, unit) if isinstance(value, str) else float(value)
        if not math.isfinite(number):
            raise self.error(key, f"must be finite, got {value!r}", "write a finite number")
        for bound, holds, relation in (
            (minimum, lambda b: number >= b, ">="),
            (above, lambda b: number > b, ">"),
            (below, lambda b: number < b, "<"),
        ):
            if bound is not None and not holds(bound):
                raise self.error(
                    key,
                    f"must be {relation} {_format_number(bound, unit)}, got "
                    f"{_format_number(number, unit)}",
                    "change the value",
                )
        return number

    def quantity(self, key: KeyPath, text: str, unit: str | None) -> float:
        """``"2 cm"`` -> 0.02 for a length; refuses strings for dimensionless values."""
        if unit is None:
            raise self.error(
                key,
                f"expected a number, got {_describe(text)}",
                "write the number without quotes (this value has no unit)",
            )
        units = UNITS[unit]
        match = _QUANTITY.fullmatch(text)
        if match is None or not match.group(2):
            raise self.error(
                key,
                f"expected a number ({unit}) or a number with a unit, got {_describe(text)}",
                f'write a number in {unit} without quotes, or e.g. "{_unit_example(unit)}" '
                f"(units: {', '.join(units)})",
            )
        name = match.group(2)
        if name not in units:
            near = difflib.get_close_matches(name, list(units), n=1, cutoff=0.5)
            hint = f"did you mean {near[0]!r}? " if near else ""
            raise self.error(
                key,
                f"unknown unit {name!r} for a value in {unit}",
                f"{hint}use one of: {', '.join(units)}",
            )
        return float(match.group(1)) * units[name]

    def vector(self, key: KeyPath, value: Any, unit: str | None) -> Vector3:
        if not isinstance(value, list) or len(value) != 3:
            raise self.error(
                key,
                f"expected an array of 3 numbers ({unit}), got {_describe(value)}",
                f"write e.g. {key[-1]} = [0.0, 0.0, 0.0]",
            )
        x, y, z = (self.number((*key, k), item, unit) for k, item in enumerate(value))
        return (x, y, z)

    def integer(self, key: KeyPath, value: Any, *, minimum: int) -> int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.error(
                key,
                f"expected a whole number, got {_describe(value)}",
                f"write e.g. {key[-1]} = {max(minimum, 1)}",
            )
        if value < minimum:
            raise self.error(key, f"must be >= {minimum}, got {value}", "change the value")
        return value

    def boolean(self, key: KeyPath, value: Any) -> bool:
        if not isinstance(value, bool):
            raise self.error(
                key,
                f"expected true or false, got {_describe(value)}",
                f"write {key[-1]} = true or {key[-1]} = false (no quotes)",
            )
        return value

    def string(self, key: KeyPath, value: Any) -> str:
        if not isinstance(value, str):
            raise self.error(
                key, f"expected a string, got {_describe(value)}", "put the text in quotes"
            )
        return value

    def rotation(self, key: KeyPath, value: Any) -> Matrix3:
        if not isinstance(value, list) or len(value) != 3:
            raise self.error(
                key,
                f"expected a 3x3 rotation matrix (3 rows of 3 numbers), got {_describe(value)}",
                "write rotation = [[1, 0, 0], [0, 1, 0], [0, 0, 1]] or leave it out",
            )
        rows = tuple(self.vector((*key, k), row, None) for k, row in enumerate(value))
        matrix = np.array(rows)
        orthogonality = float(np.abs(matrix.T @ matrix - np.eye(3)).max())
        determinant = float(np.linalg.det(matrix))
        if orthogonality > _ROTATION_TOLERANCE or abs(determinant - 1.0) > _ROTATION_TOLERANCE:
            raise self.error(
                key,
                "is not a rotation matrix (orthonormal rows, determinant +1): "
                f"max |R^T R - I| = {orthogonality:.3g}, det = {determinant:.6g}",
                "give an orthonormal right-handed matrix or leave rotation out",
            )
        return rows  # type: ignore[return-value]

    # --- sections -------------------------------------------------------------------------

    def scenario(self, document: dict[str, Any]) -> Scenario:
        top = self.table((), document, _TOP_KEYS, required=("organ",))
        solver = self.solver(top.get("solver", {}))
        if "duration" in top and "frames" in top:
            raise self.error(
                ("frames",), "given together with duration", "keep either duration or frames"
            )
        if "frames" in top:
            frames = self.integer(("frames",), top["frames"], minimum=1)
        elif "duration" in top:
            duration = self.number(("duration",), top["duration"], "s", above=0.0)
            frames = max(1, math.ceil(duration / solver.frame_dt - 1e-9))
        else:
            raise self.missing(("duration",))
        instruments = self.instruments(top.get("instruments", []))
        return Scenario(
            source=self.source,
            organ_path=self.organ(top["organ"]),
            frames=frames,
            name=self.string(("name",), top.get("name", "")),
            description=self.string(("description",), top.get("description", "")),
            material=self.material(top.get("material", {})),
            solver=solver,
            gravity=self.vector(("gravity",), top.get("gravity", [0.0, -9.81, 0.0]), "m/s^2"),
            pins=tuple(
                self.pin(("pins", i), pin)
                for i, pin in enumerate(self.tables(("pins",), top.get("pins", [])))
            ),
            loads=self.loads(top.get("loads", [])),
            table=None if "table" not in top else self.table_spec(top["table"]),
            instruments=instruments,
            key_lines=dict(self.lines),
        )

    def organ(self, value: Any) -> Path | None:
        text = self.string(("organ",), value)
        if text == DEFAULT_ORGAN:
            return None
        path = self.base_dir / text
        if not path.is_file():
            raise self.error(
                ("organ",),
                f"organ file {path} does not exist" + (" (a folder)" if path.is_dir() else ""),
                'give a path relative to the scenario file, or "default" for the built-in '
                "organ (build one with `metacut build MESH -o NAME.organ`)",
            )
        if path.suffix != ".organ":
            raise self.error(
                ("organ",),
                f"{path} is not an .organ file",
                "build an organ model from a mesh with `metacut build MESH -o NAME.organ`",
            )
        return path

    def material(self, value: Any) -> Material:
        """``[material]``: every field of Material, unit and bounds from MATERIAL_FIELDS."""
        key = ("material",)
        section = self.table(key, value, tuple(MATERIAL_FIELDS))
        default = Material()
        values = {}
        for name, (unit, bounds) in MATERIAL_FIELDS.items():
            given = section.get(name, getattr(default, name))
            values[name] = (
                None if given is None else self.number((*key, name), given, unit, **bounds)
            )
        return Material(**values)

    def solver(self, value: Any) -> SolverSpec:
        key = ("solver",)
        section = self.table(key, value, _SOLVER_KEYS)
        default = SolverSpec()
        return SolverSpec(
            frame_dt=self.number(
                (*key, "frame_dt"), section.get("frame_dt", default.frame_dt), "s", above=0.0
            ),
            substeps=self.integer(
                (*key, "substeps"), section.get("substeps", default.substeps), minimum=1
            ),
            iterations=self.integer(
                (*key, "iterations"), section.get("iterations", default.iterations), minimum=1
            ),
            volume_preservation=self.boolean(
                (*key, "volume_preservation"),
                section.get("volume_preservation", default.volume_preservation),
            ),
        )

    def region(self, key: KeyPath, section: dict[str, Any]) -> RegionSpec:
        """A box (``lower``, ``upper``) or a surface spot (``center``, ``radius``), not both."""
        box = [name for name in ("lower", "upper") if name in section]
        spot = [name for name in ("center", "radius") if name in section]
        if box and spot:
            raise self.error(
                (*key, spot[0]),
                f"given together with {box[0]}",
                "give either lower and upper (a box) or center and radius (a surface spot)",
            )
        if spot:
            for name in ("center", "radius"):
                if name not in section:
                    raise self.missing((*key, name))
            return RegionSpec(
                center=self.vector((*key, "center"), section["center"], "m"),
                radius=self.number((*key, "radius"), section["radius"], "m", above=0.0),
            )
        for name in ("lower", "upper"):
            if name not in section:
                raise self.missing((*key, name))
        lower = self.vector((*key, "lower"), section["lower"], "m")
        upper = self.vector((*key, "upper"), section["upper"], "m")
        if not all(high > low for low, high in zip(lower, upper, strict=True)):
            raise self.error(
                (*key, "upper"),
                f"every component must exceed lower's (lower {list(lower)}, upper {list(upper)})",
                "give the box's lowest corner as lower and its highest as upper",
            )
        return RegionSpec(lower=lower, upper=upper)

    def pin(self, key: KeyPath, value: dict[str, Any]) -> PinSpec:
        section = self.table(key, value, _PIN_KEYS)
        compliance = self.number(
            (*key, "compliance"), section.get("compliance", 0.0), "m/N", minimum=0.0
        )
        return PinSpec(region=self.region(key, section), compliance=compliance)

    def loads(self, value: Any) -> tuple[LoadSpec, ...]:
        loads: list[LoadSpec] = []
        for index, entry in enumerate(self.tables(("loads",), value)):
            key: KeyPath = ("loads", index)
            section = self.table(key, entry, _LOAD_KEYS)
            if "keyframes" not in section:
                raise self.error(
                    (*key, "keyframes"),
                    "missing",
                    "add [[loads.keyframes]] tables with time and force (N)",
                )
            name = self.column_name(
                key, section, f"load{index}", [load.name for load in loads], "load"
            )
            keyframes = self.keyframe_series(
                (*key, "keyframes"), section["keyframes"], self.load_keyframe, "force"
            )
            loads.append(LoadSpec(name=name, region=self.region(key, section), keyframes=keyframes))
        return tuple(loads)

    def load_keyframe(self, key: KeyPath, value: dict[str, Any]) -> LoadKeyframe:
        section = self.table(key, value, _LOAD_KEYFRAME_KEYS, required=("time", "force"))
        return LoadKeyframe(
            time=self.number((*key, "time"), section["time"], "s", minimum=0.0),
            force=self.vector((*key, "force"), section["force"], "N"),
        )

    def column_name(
        self,
        key: KeyPath,
        section: dict[str, Any],
        default: str,
        taken: Sequence[str],
        what: str,
    ) -> str:
        """An instrument's or load's ``name``: usable in metrics columns and not yet taken."""
        name = self.string((*key, "name"), section.get("name", default))
        if not _INSTRUMENT_NAME.fullmatch(name):
            raise self.error(
                (*key, "name"),
                f"name {name!r} is not usable in metrics column names",
                "start with a letter and use only letters, digits and '_'",
            )
        if name in taken:
            raise self.error(
                (*key, "name"),
                f"name {name!r} is already used by another {what}",
                f"give each {what} its own name",
            )
        return name

    def keyframe_series(
        self, key: KeyPath, value: Any, read: Callable[[KeyPath, dict[str, Any]], Any], what: str
    ) -> tuple[Any, ...]:
        """Keyframes read one by one with ``read``, at least one, in strictly increasing time."""
        entries = self.tables(key, value)
        if not entries:
            raise self.error(key, "is empty", f"give at least one keyframe with time and {what}")
        frames: list[Any] = []
        for index, entry in enumerate(entries):
            frame = read((*key, index), entry)
            if frames and frame.time <= frames[-1].time:
                raise self.error(
                    (*key, index, "time"),
                    f"keyframes out of time order: {frame.time:g} s comes after "
                    f"{frames[-1].time:g} s (keyframes[{index - 1}])",
                    "list keyframes in strictly increasing time",
                )
            frames.append(frame)
        return tuple(frames)

    def table_spec(self, value: Any) -> TableSpec:
        key = ("table",)
        section = self.table(key, value, _TABLE_KEYS, required=("height",))
        return TableSpec(
            height=self.number((*key, "height"), section["height"], "m"),
            friction=self.number(
                (*key, "friction"),
                section.get("friction", TableSpec(0.0).friction),
                None,
                minimum=0.0,
            ),
        )

    def instruments(self, value: Any) -> tuple[InstrumentSpec, ...]:
        instruments: list[InstrumentSpec] = []
        for index, entry in enumerate(self.tables(("instruments",), value)):
            taken = [other.name for other in instruments]
            instruments.append(self.instrument(("instruments", index), entry, taken))
        return tuple(instruments)

    def instrument(
        self, key: KeyPath, value: dict[str, Any], taken: Sequence[str]
    ) -> InstrumentSpec:
        section = self.table(key, value, _INSTRUMENT_KEYS, required=("kind",))
        kind_text = self.string((*key, "kind"), section["kind"])
        if kind_text not in tuple(InstrumentKind):
            raise self.error(
                (*key, "kind"),
                f"unknown instrument kind {kind_text!r}",
                _suggestion(kind_text, [kind.value for kind in InstrumentKind]),
            )
        kind = InstrumentKind(kind_text)
        for other_kind, names in _SIZE_KEYS.items():
            for name in names:
                if other_kind is not kind and name in section and name not in _SIZE_KEYS[kind]:
                    wanted = " and ".join(_SIZE_KEYS[kind])
                    raise self.error(
                        (*key, name),
                        f"{name} is a {other_kind.value} key; a {kind.value} takes {wanted}",
                        f"remove {name}",
                    )
        for name in (*_SIZE_KEYS[kind], "keyframes"):
            if name not in section:
                raise self.missing((*key, name))
        sizes = {
            name: self.number((*key, name), section[name], "m", above=0.0)
            for name in _SIZE_KEYS[kind]
        }
        if kind is InstrumentKind.PROBE:
            friction = section.get("friction", _PROBE_FRICTION)
            sizes["friction"] = self.number((*key, "friction"), friction, None, minimum=0.0)
        elif "friction" in section:
            raise self.error(
                (*key, "friction"),
                f"friction is a probe key; a {kind.value} has no contact friction",
                "remove friction",
            )
        name = self.column_name(key, section, f"{kind.value}{key[-1]}", taken, "instrument")
        keyframes = self.keyframe_series(
            (*key, "keyframes"),
            section["keyframes"],
            lambda frame_key, entry: self.keyframe(frame_key, entry, kind),
            "position",
        )
        return InstrumentSpec(name=name, kind=kind, keyframes=keyframes, **sizes)

    def keyframe(self, key: KeyPath, value: dict[str, Any], kind: InstrumentKind) -> Keyframe:
        section = self.table(key, value, _KEYFRAME_KEYS, required=("time", "position"))
        if kind is InstrumentKind.PROBE:
            for name in ("action", "closed"):
                if name in section:
                    raise self.error(
                        (*key, name),
                        "a probe has no jaws or blade",
                        f"remove {name} (graspers and scalpels only)",
                    )
        engage, release = KIND_ACTIONS.get(kind.value, (GripAction.CLOSE, GripAction.OPEN))
        if "action" in section and "closed" in section:
            raise self.error(
                (*key, "closed"),
                "given together with action",
                f'keep either action = "{engage}"/"{release}" or closed = true/false',
            )
        closed = None
        if "closed" in section:
            closed = self.boolean((*key, "closed"), section["closed"])
        elif "action" in section:
            action = self.string((*key, "action"), section["action"])
            if action not in (engage.value, release.value):
                raise self.error(
                    (*key, "action"),
                    f"unknown action {action!r} for a {kind.value}",
                    _suggestion(action, [engage.value, release.value]),
                )
            closed = GripAction(action) is engage
        return Keyframe(
            time=self.number((*key, "time"), section["time"], "s", minimum=0.0),
            position=self.vector((*key, "position"), section["position"], "m"),
            rotation=None
            if "rotation" not in section
            else self.rotation((*key, "rotation"), section["rotation"]),
            closed=closed,
        )


def _unit_example(unit: str | None) -> str:
    """``"2 cm"`` for metres: the second unit name of the quantity, or the SI one."""
    names = list(UNITS.get(unit or "", {unit: 1.0}))
    return f"2 {names[1] if len(names) > 1 else names[0]}"
