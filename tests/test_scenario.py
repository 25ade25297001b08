"""Scenario files: parsing, every refusal (file, line, key pinned), the key locator, keyframes."""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import textwrap
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

import metacut.scenario_run as scenario_run
from metacut.cli import main
from metacut.errors import MetacutError, ScenarioError, SimulationError
from metacut.io.surface_mesh import SurfaceMesh, load_surface_mesh
from metacut.model.material import Material
from metacut.scenario import (
    MATERIAL_FIELDS,
    InstrumentKind,
    InstrumentSpec,
    Keyframe,
    dotted_key,
    load_scenario,
    parse_scenario,
    toml_key_lines,
)
from metacut.scenario_run import run_scenario, scenario_driver, scenario_simulation
from tests.conftest import make_box

VALID = """\
# A complete scenario: every section.
name = "valid"
organ = "default"
duration = "0.5 s"
gravity = [0, -9.81, 0]

[material]
youngs_modulus = "4 kPa"
poisson_ratio = 0.45
density = 1060

[solver]
frame_dt = 0.01
substeps = 3
iterations = 2
volume_preservation = false

[[pins]]
lower = ["-10 cm", 0.03, -0.1]
upper = [0.1, 0.1, 0.1]
compliance = 1e-4

[[pins]]
center = [0.09, -0.01, 0.0]
radius = "15 mm"

[[loads]]
name = "push"
center = [0.0, 0.0, 0.09]
radius = 0.01
keyframes = [{ time = 0.0, force = [0, 0, 0] }, { time = 0.2, force = [0, "10 mN", 0] }]

[table]
height = -0.05
friction = 0.3

[[instruments]]
kind = "grasper"
name = "left"
jaw_radius = "1 cm"

[[instruments.keyframes]]
time = 0
position = [0.0, 0.0, 0.0]

[[instruments.keyframes]]
time = 0.2
position = [0.0, -0.02, 0.0]
action = "close"

[[instruments.keyframes]]
time = 0.4
position = [0.02, -0.02, 0.0]
closed = false

[[instruments]]
kind = "probe"
radius = 0.004
length = "8 cm"
keyframes = [
    { time = 0.0, position = [0.0, 0.1, 0.0] },
    { time = 0.3, position = [0.0, 0.05, 0.0], rotation = [[1, 0, 0], [0, 1, 0], [0, 0, 1]] },
]
"""


def write(tmp_path: Path, text: str, name: str = "scene.toml") -> Path:
    path = tmp_path / name
    path.write_text(textwrap.dedent(text))
    return path


def error_of(tmp_path: Path, text: str) -> str:
    path = write(tmp_path, text)
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    return str(info.value).replace(str(path), "FILE")


def test_a_complete_scenario_loads_in_si_units(tmp_path):
    scenario = load_scenario(write(tmp_path, VALID))
    assert scenario.name == "valid"
    assert scenario.organ_path is None
    assert scenario.frames == 50 and math.isclose(scenario.duration, 0.5)
    assert scenario.material.youngs_modulus == 4000.0
    assert scenario.material.density == 1060.0
    assert scenario.solver.substeps == 3 and scenario.solver.volume_preservation is False
    assert scenario.pins[0].region.lower == (-0.1, 0.03, -0.1)
    assert scenario.pins[0].region.center is None
    assert scenario.pins[0].compliance == 1e-4
    spot = scenario.pins[1].region
    assert spot.center == (0.09, -0.01, 0.0) and spot.radius == pytest.approx(0.015)
    (load,) = scenario.loads
    assert load.name == "push" and load.region.radius == 0.01
    assert [frame.force for frame in load.keyframes] == [(0.0, 0.0, 0.0), (0.0, 0.01, 0.0)]
    assert load.force_at(0.1) == pytest.approx([0.0, 0.005, 0.0])
    assert load.force_at(1.0) == pytest.approx([0.0, 0.01, 0.0])
    assert scenario.table is not None and scenario.table.friction == 0.3
    grasper, probe = scenario.instruments
    assert grasper.name == "left" and grasper.kind is InstrumentKind.GRASPER
    assert grasper.jaw_radius == 0.01 and grasper.radius is None
    assert [frame.closed for frame in grasper.keyframes] == [None, True, False]
    assert probe.name == "probe1" and probe.kind is InstrumentKind.PROBE
    assert probe.length == pytest.approx(0.08) and probe.keyframes[1].rotation is not None
    echo = scenario.to_dict()
    assert echo["organ"] == "default" and echo["frames"] == 50
    assert echo["instruments"][0]["kind"] == "grasper"


def test_defaults_organ_path_and_frames(tmp_path):
    organ = tmp_path / "organs" / "liver.organ"
    organ.parent.mkdir()
    organ.write_bytes(b"")  # existence is checked at load; the content when the run starts
    scenario = load_scenario(write(tmp_path, 'organ = "organs/liver.organ"\nframes = 7\n'))
    assert scenario.organ_path == organ
    assert scenario.frames == 7
    assert scenario.material.youngs_modulus == 5e3 and scenario.material.density is None
    assert scenario.solver.frame_dt == pytest.approx(1 / 60)
    assert scenario.gravity == (0.0, -9.81, 0.0)
    assert scenario.pins == () and scenario.table is None and scenario.instruments == ()
    assert scenario.with_frames(3).frames == 3
    # duration / frame_dt rounded up: 0.105 s at 0.01 s is 11 frames, 0.1 s exactly 10
    text = 'organ = "default"\nduration = %s\n[solver]\nframe_dt = 0.01\n'
    assert parse_scenario(text % "0.105").frames == 11
    assert parse_scenario(text % "0.1").frames == 10


def test_material_keys_are_the_fields_of_material_with_units():
    assert set(MATERIAL_FIELDS) == {field.name for field in dataclasses.fields(Material)}
    text = (
        MINIMAL + '[material]\ndamping = "2 1/s"\nlink_damping = "5 ms"\ndensity = "1.06 g/cm^3"\n'
    )
    material = parse_scenario(text).material
    assert (material.damping, material.link_damping) == (2.0, 0.005)
    assert material.density == pytest.approx(1060.0)
    assert material.youngs_modulus == Material().youngs_modulus


MINIMAL = 'organ = "default"\nframes = 5\n'
GRASPER = """\
organ = "default"
frames = 5
[[instruments]]
kind = "grasper"
jaw_radius = 0.01
[[instruments.keyframes]]
time = 0.0
position = [0, 0, 0]
"""
SCALPEL = """\
organ = "default"
frames = 5
[[instruments]]
kind = "scalpel"
length = 0.03
[[instruments.keyframes]]
time = 0.0
position = [0, 0, 0]
"""

PROBE = """\
organ = "default"
frames = 5
[[instruments]]
kind = "probe"
radius = 0.005
length = 0.1
[[instruments.keyframes]]
time = 0.0
position = [0, 0, 0]
"""

ERRORS = [
    pytest.param(
        'organ = "default"\nduraton = 2\n',
        "scenario FILE, line 2, duraton: unknown key 'duraton'; did you mean 'duration'?",
        id="unknown-top-key",
    ),
    pytest.param(
        MINIMAL + "[material]\nyoung_modulus = 5e3\n",
        "scenario FILE, line 4, material.young_modulus: unknown key 'young_modulus'; "
        "did you mean 'youngs_modulus'?",
        id="unknown-material-key",
    ),
    pytest.param(
        MINIMAL + "[material]\nzzz = 1\n",
        "scenario FILE, line 4, material.zzz: unknown key 'zzz'; use one of: youngs_modulus, "
        "poisson_ratio, density, damping, link_damping",
        id="unknown-key-no-near-match",
    ),
    pytest.param(
        MINIMAL + "[solver]\nframe_dt = 0.01\ngravity = [0, -9.81, 0]\n",
        "scenario FILE, line 5, solver.gravity: unknown key 'gravity'; gravity is a top-level "
        "key: move it above the first [section] header",
        id="top-level-key-under-a-section",
    ),
    pytest.param(
        MINIMAL + "[material]\nyoungs_modulus = true\n",
        "scenario FILE, line 4, material.youngs_modulus: expected a number (Pa), or a string "
        'with a unit such as "2 kPa", got the boolean true; write e.g. youngs_modulus = 1.0',
        id="wrong-type-bool",
    ),
    pytest.param(
        MINIMAL + '[material]\npoisson_ratio = "0.45"\n',
        'scenario FILE, line 4, material.poisson_ratio: expected a number, got the string "0.45"; '
        "write the number without quotes (this value has no unit)",
        id="string-for-dimensionless",
    ),
    pytest.param(
        MINIMAL + '[solver]\nframe_dt = "0.01"\n',
        "scenario FILE, line 4, solver.frame_dt: expected a number (s) or a number with a unit, "
        'got the string "0.01"; write a number in s without quotes, or e.g. "2 ms" (units: s, ms)',
        id="string-without-unit",
    ),
    pytest.param(
        GRASPER.replace("jaw_radius = 0.01", 'jaw_radius = "1 cn"'),
        "scenario FILE, line 5, instruments[0].jaw_radius: unknown unit 'cn' for a value in m; "
        "did you mean 'cm'? use one of: m, cm, mm",
        id="bad-unit",
    ),
    pytest.param(
        MINIMAL + '[material]\nyoungs_modulus = "5 kpa"\n',
        "scenario FILE, line 4, material.youngs_modulus: unknown unit 'kpa' for a value in Pa; "
        "did you mean 'kPa'? use one of: Pa, kPa, MPa",
        id="unit-case",
    ),
    pytest.param(
        MINIMAL + "[material]\npoisson_ratio = 0.5\n",
        "scenario FILE, line 4, material.poisson_ratio: must be < 0.5, got 0.5; change the value",
        id="poisson-too-high",
    ),
    pytest.param(
        MINIMAL + "[material]\npoisson_ratio = 0.1\n",
        "scenario FILE, line 4, material.poisson_ratio: must be >= 0.25, got 0.1; change the value",
        id="poisson-too-low",
    ),
    pytest.param(
        MINIMAL + "[material]\nyoungs_modulus = -5\n",
        "scenario FILE, line 4, material.youngs_modulus: must be > 0 Pa, got -5 Pa; change the "
        "value",
        id="negative-modulus",
    ),
    pytest.param(
        MINIMAL + "[solver]\nsubsteps = 2.5\n",
        "scenario FILE, line 4, solver.substeps: expected a whole number, got the number 2.5; "
        "write e.g. substeps = 1",
        id="float-for-integer",
    ),
    pytest.param(
        MINIMAL + '[solver]\nvolume_preservation = "yes"\n',
        "scenario FILE, line 4, solver.volume_preservation: expected true or false, got the string "
        '"yes"; write volume_preservation = true or volume_preservation = false (no quotes)',
        id="string-for-bool",
    ),
    pytest.param(
        'organ = "missing.organ"\nframes = 5\n',
        "scenario FILE, line 1, organ: organ file DIR/missing.organ does not exist; give a path "
        'relative to the scenario file, or "default" for the built-in organ (build one with '
        "`metacut build MESH -o NAME.organ`)",
        id="missing-organ-file",
    ),
    pytest.param(
        "frames = 5\n",
        'scenario FILE, organ: missing; add organ = "default" (the built-in liver) or '
        'organ = "liver.organ"',
        id="missing-organ-key",
    ),
    pytest.param(
        'organ = "default"\n',
        "scenario FILE, duration: missing; add duration = 2.0 (s) or frames = 120",
        id="missing-duration",
    ),
    pytest.param(
        'organ = "default"\nduration = 1.0\nframes = 60\n',
        "scenario FILE, line 3, frames: given together with duration; keep either duration or "
        "frames",
        id="duration-and-frames",
    ),
    pytest.param(
        MINIMAL + "frames = 0\n",
        "scenario FILE, line 3, column 11: TOML syntax error: Cannot overwrite a value (a key "
        "given twice?); fix the syntax",
        id="duplicate-key-is-a-syntax-error",
    ),
    pytest.param(
        'organ = "default"\nframes = 0\n',
        "scenario FILE, line 2, frames: must be >= 1, got 0; change the value",
        id="zero-frames",
    ),
    pytest.param(
        MINIMAL + "gravity = [0, -9.81]\n",
        "scenario FILE, line 3, gravity: expected an array of 3 numbers (m/s^2), got an array "
        "of 2 items; write e.g. gravity = [0.0, 0.0, 0.0]",
        id="short-vector",
    ),
    pytest.param(
        MINIMAL + 'gravity = [0, "-9.81 m/s2", 0]\n',
        "scenario FILE, line 3, gravity[1]: unknown unit 'm/s2' for a value in m/s^2; did you "
        "mean 'm/s^2'? use one of: m/s^2",
        id="vector-component-unit",
    ),
    pytest.param(
        MINIMAL + "[pins]\nlower = [0, 0, 0]\nupper = [1, 1, 1]\n",
        "scenario FILE, line 3, pins: expected an array of tables, got a table; write one "
        "[[pins]] section per entry",
        id="pins-not-an-array",
    ),
    pytest.param(
        MINIMAL + "[[pins]]\nlower = [0, 0, 0]\nupper = [1, 0, 1]\n",
        "scenario FILE, line 5, pins[0].upper: every component must exceed lower's (lower "
        "[0.0, 0.0, 0.0], upper [1.0, 0.0, 1.0]); give the box's lowest corner as lower and its "
        "highest as upper",
        id="empty-pin-box",
    ),
    pytest.param(
        MINIMAL + "[[pins]]\nlower = [0, 0, 0]\n",
        "scenario FILE, line 3, pins[0].upper: missing; add upper = [0.02, 0.05, 0.02] (m)",
        id="pin-missing-upper",
    ),
    pytest.param(
        MINIMAL + "[[pins]]\nlower = [0, 0, 0]\nupper = [1, 1, 1]\nradius = 0.01\n",
        "scenario FILE, line 6, pins[0].radius: given together with lower; give either lower "
        "and upper (a box) or center and radius (a surface spot)",
        id="pin-box-and-spot",
    ),
    pytest.param(
        MINIMAL + "[[pins]]\ncenter = [0, 0, 0]\n",
        "scenario FILE, line 3, pins[0].radius: missing; add radius = 0.005 (m)",
        id="spot-missing-radius",
    ),
    pytest.param(
        MINIMAL + "[[pins]]\ncenter = [0, 0, 0]\nradius = -0.01\n",
        "scenario FILE, line 5, pins[0].radius: must be > 0 m, got -0.01 m; change the value",
        id="spot-negative-radius",
    ),
    pytest.param(
        MINIMAL + "[[loads]]\ncenter = [0, 0, 0]\nradius = 0.01\n",
        "scenario FILE, line 3, loads[0].keyframes: missing; add [[loads.keyframes]] tables "
        "with time and force (N)",
        id="load-without-keyframes",
    ),
    pytest.param(
        MINIMAL + "[[loads]]\ncenter = [0, 0, 0]\nradius = 0.01\n"
        "keyframes = [{ time = 0.5, force = [0, 1, 0] }, { time = 0.5, force = [0, 2, 0] }]\n",
        "scenario FILE, line 6, loads[0].keyframes[1].time: keyframes out of time order: 0.5 s "
        "comes after 0.5 s (keyframes[0]); list keyframes in strictly increasing time",
        id="load-keyframes-out-of-order",
    ),
    pytest.param(
        MINIMAL + "[[loads]]\nlower = [0, 0, 0]\nupper = [1, 1, 1]\n"
        'keyframes = [{ time = 0, force = [0, "1 kN", 0] }]\n',
        "scenario FILE, line 6, loads[0].keyframes[0].force[1]: unknown unit 'kN' for a value in "
        "N; did you mean 'N'? use one of: N, mN",
        id="load-force-unit",
    ),
    pytest.param(
        MINIMAL + "[[loads]]\nlower = [0, 0, 0]\nupper = [1, 1, 1]\n"
        "keyframes = [{ time = 0, force = [0, nan, 0] }]\n",
        "scenario FILE, line 6, loads[0].keyframes[0].force[1]: must be finite, got nan; write a "
        "finite number",
        id="load-force-nan",
    ),
    pytest.param(
        MINIMAL + "[[pins]]\nlower = [0, 0, 0]\nupper = [1, 1, 1]\ncompliance = -1\n",
        "scenario FILE, line 6, pins[0].compliance: must be >= 0 m/N, got -1 m/N; change the value",
        id="negative-compliance",
    ),
    pytest.param(
        MINIMAL + "[table]\nfriction = 0.5\n",
        "scenario FILE, line 3, table.height: missing; add height = -0.05 (m)",
        id="table-missing-height",
    ),
    pytest.param(
        GRASPER.replace('kind = "grasper"', 'kind = "graspr"'),
        "scenario FILE, line 4, instruments[0].kind: unknown instrument kind 'graspr'; did you "
        "mean 'grasper'?",
        id="unknown-kind",
    ),
    pytest.param(
        GRASPER.replace("jaw_radius = 0.01", "radius = 0.01"),
        "scenario FILE, line 5, instruments[0].radius: radius is a probe key; a grasper takes "
        "jaw_radius; remove radius",
        id="probe-size-on-a-grasper",
    ),
    pytest.param(
        PROBE.replace("radius = 0.005\n", ""),
        "scenario FILE, line 3, instruments[0].radius: missing; add radius = 0.005 (m)",
        id="probe-missing-radius",
    ),
    pytest.param(
        GRASPER.replace("jaw_radius = 0.01", "jaw_radius = 0"),
        "scenario FILE, line 5, instruments[0].jaw_radius: must be > 0 m, got 0 m; change the "
        "value",
        id="zero-jaw-radius",
    ),
    pytest.param(
        GRASPER.split("[[instruments.keyframes]]")[0],
        "scenario FILE, line 3, instruments[0].keyframes: missing; add [[instruments.keyframes]] "
        "tables with time and position",
        id="no-keyframes",
    ),
    pytest.param(
        GRASPER.split("[[instruments.keyframes]]")[0] + "keyframes = []\n",
        "scenario FILE, line 6, instruments[0].keyframes: is empty; give at least one keyframe "
        "with time and position",
        id="empty-keyframes",
    ),
    pytest.param(
        GRASPER + "[[instruments.keyframes]]\ntime = 1.0\nposition = [0, 0, 0]\n"
        "[[instruments.keyframes]]\ntime = 0.5\nposition = [0, 0, 0]\n",
        "scenario FILE, line 13, instruments[0].keyframes[2].time: keyframes out of time order: "
        "0.5 s comes after 1 s (keyframes[1]); list keyframes in strictly increasing time",
        id="keyframes-out-of-order",
    ),
    pytest.param(
        GRASPER + "[[instruments.keyframes]]\ntime = 0.0\nposition = [0, 0, 0]\n",
        "scenario FILE, line 10, instruments[0].keyframes[1].time: keyframes out of time order: "
        "0 s comes after 0 s (keyframes[0]); list keyframes in strictly increasing time",
        id="keyframes-same-time",
    ),
    pytest.param(
        GRASPER.replace("time = 0.0", "time = -1"),
        "scenario FILE, line 7, instruments[0].keyframes[0].time: must be >= 0 s, got -1 s; "
        "change the value",
        id="negative-time",
    ),
    pytest.param(
        GRASPER.replace("time = 0.0", "time = nan"),
        "scenario FILE, line 7, instruments[0].keyframes[0].time: must be finite, got nan; "
        "write a finite number",
        id="nan-time",
    ),
    pytest.param(
        GRASPER.replace("time = 0.0\n", ""),
        "scenario FILE, line 6, instruments[0].keyframes[0].time: missing; add time = 0.5 (s)",
        id="keyframe-missing-time",
    ),
    pytest.param(
        GRASPER + 'action = "clsoe"\n',
        "scenario FILE, line 9, instruments[0].keyframes[0].action: unknown action 'clsoe' for a "
        "grasper; did you mean 'close'?",
        id="unknown-action",
    ),
    pytest.param(
        GRASPER + 'action = "close"\nclosed = true\n',
        "scenario FILE, line 10, instruments[0].keyframes[0].closed: given together with action; "
        'keep either action = "close"/"open" or closed = true/false',
        id="action-and-closed",
    ),
    pytest.param(
        PROBE + 'action = "close"\n',
        "scenario FILE, line 10, instruments[0].keyframes[0].action: a probe has no jaws or "
        "blade; remove action (graspers and scalpels only)",
        id="probe-action",
    ),
    pytest.param(
        SCALPEL + 'action = "close"\n',
        "scenario FILE, line 9, instruments[0].keyframes[0].action: unknown action 'close' for a "
        "scalpel; use one of: press, lift",
        id="scalpel-grasper-action",
    ),
    pytest.param(
        SCALPEL.replace("length = 0.03\n", "jaw_radius = 0.01\n"),
        "scenario FILE, line 5, instruments[0].jaw_radius: jaw_radius is a grasper key; a scalpel "
        "takes length; remove jaw_radius",
        id="scalpel-jaw-radius",
    ),
    pytest.param(
        GRASPER + "rotation = [[1, 0, 0], [0, 1, 0], [0, 0, -1]]\n",
        "scenario FILE, line 9, instruments[0].keyframes[0].rotation: is not a rotation matrix "
        "(orthonormal rows, determinant +1): max |R^T R - I| = 0, det = -1; give an orthonormal "
        "right-handed matrix or leave rotation out",
        id="reflection-matrix",
    ),
    pytest.param(
        GRASPER + "rotation = [[1, 0, 0], [0, 1, 0]]\n",
        "scenario FILE, line 9, instruments[0].keyframes[0].rotation: expected a 3x3 rotation "
        "matrix (3 rows of 3 numbers), got an array of 2 items; write rotation = [[1, 0, 0], "
        "[0, 1, 0], [0, 0, 1]] or leave it out",
        id="rotation-shape",
    ),
    pytest.param(
        GRASPER
        + GRASPER[GRASPER.index("[[instruments]]") :].replace(
            'kind = "grasper"', 'kind = "grasper"\nname = "grasper0"'
        ),
        "scenario FILE, line 11, instruments[1].name: name 'grasper0' is already used by another "
        "instrument; give each instrument its own name",
        id="duplicate-name",
    ),
    pytest.param(
        GRASPER.replace('kind = "grasper"', 'kind = "grasper"\nname = "left jaw"'),
        "scenario FILE, line 5, instruments[0].name: name 'left jaw' is not usable in metrics "
        "column names; start with a letter and use only letters, digits and '_'",
        id="bad-name",
    ),
    pytest.param(
        MINIMAL + "instruments = [{ kind = 'probe', radius = 0.01, length = 0.1, keyframes = [\n"
        "    { time = 0, position = [0, 0, 0] },\n"
        "    { time = 1, position = [0, 0] },\n"
        "] }]\n",
        "scenario FILE, line 5, instruments[0].keyframes[1].position: expected an array of 3 "
        "numbers (m), got an array of 2 items; write e.g. position = [0.0, 0.0, 0.0]",
        id="inline-tables",
    ),
    pytest.param(
        MINIMAL + "[material\nyoungs_modulus = 5e3\n",
        "scenario FILE, line 3, column 10: TOML syntax error: Expected ']' at the end of a table "
        "declaration; fix the syntax (key = value, strings in quotes, [table] and [[array]] "
        "headers on their own lines)",
        id="toml-syntax",
    ),
    pytest.param(
        MINIMAL + 'name = "unterminated\n',
        "scenario FILE, line 3, column 21: TOML syntax error: Illegal character '\\n'",
        id="toml-unterminated-string",
    ),
    pytest.param(
        MINIMAL + "gravity = [0, -9.81,\n",
        "scenario FILE, line 3 (end of file): TOML syntax error: Invalid value where the file ends "
        "(an unclosed [, { or string?); fix the syntax",
        id="toml-end-of-file",
    ),
]


@pytest.mark.parametrize(("text", "message"), ERRORS)
def test_every_bad_field_is_refused_with_file_line_and_key(tmp_path, text, message):
    error = error_of(tmp_path, text).replace(str(tmp_path), "DIR")
    assert message in error
    assert error.startswith("scenario FILE")


def test_scenario_errors_are_metacut_errors(tmp_path):
    assert issubclass(ScenarioError, MetacutError)
    with pytest.raises(ScenarioError, match=r"scenario .*nothing\.toml: no such file; check"):
        load_scenario(tmp_path / "nothing.toml")
    (tmp_path / "liver.obj").write_text("")
    with pytest.raises(ScenarioError, match=r"liver\.obj is not an \.organ file; build"):
        parse_scenario('organ = "liver.obj"\nframes = 1\n', base_dir=tmp_path)


def test_dotted_key_quotes_keys_that_are_not_bare():
    assert (
        dotted_key(("instruments", 0, "keyframes", 1, "time")) == "instruments[0].keyframes[1].time"
    )
    assert dotted_key(("a b", 2)) == '"a b"[2]'
    assert dotted_key(()) == ""


def test_key_locator_skips_comments_strings_and_multiline_values():
    text = textwrap.dedent(
        """\
        # [not] a = header
        title = "a # not a comment ] ["   # comment = [x]
        path."quoted key".leaf = 'lit'
        notes = \"\"\"
        [fake]
        k = 1
        \"\"\"
        matrix = [
          [1, 2],  # row = 0
          [3, 4],
        ]

        [[run]]
        x = 1
        [run.sub]
        y = { a = 1, b = [5, 6] }
        [[run]]
        x = 2
        [[run.steps]]
        t = 0
        [[run.steps]]
        t = 1
        when = 1979-05-27 07:32:00Z
        """
    )
    lines = toml_key_lines(text)
    assert lines[("title",)] == 2
    assert lines[("path", "quoted key", "leaf")] == 3
    assert lines[("notes",)] == 4
    assert ("fake",) not in lines and ("k",) not in lines
    assert lines[("matrix", 0, 1)] == 9
    assert lines[("matrix", 1)] == 10
    assert ("row",) not in lines
    assert lines[("run", 0)] == 13 and lines[("run", 0, "x")] == 14
    assert lines[("run", 0, "sub", "y", "b", 1)] == 16
    assert lines[("run", 1, "x")] == 18
    assert lines[("run", 1, "steps", 1, "t")] == 22
    assert lines[("run", 1, "steps", 1, "when")] == 23
    assert ("run", 0, "steps") not in lines


def test_key_locator_returns_what_it_found_on_invalid_text():
    assert toml_key_lines("a = 1\nb = [1,\n") == {("a",): 1, ("b",): 2, ("b", 0): 2}


def grasper(*frames: Keyframe) -> InstrumentSpec:
    return InstrumentSpec(
        name="g", kind=InstrumentKind.GRASPER, keyframes=tuple(frames), jaw_radius=0.01
    )


def test_positions_interpolate_linearly_and_hold_at_the_ends():
    tool = grasper(
        Keyframe(time=0.5, position=(0.0, 0.0, 0.0)),
        Keyframe(time=1.5, position=(0.02, -0.04, 0.0), closed=True),
        Keyframe(time=2.0, position=(0.02, -0.04, 0.01), closed=False),
    )
    np.testing.assert_allclose(tool.position_at(0.0), [0.0, 0.0, 0.0])
    np.testing.assert_allclose(tool.position_at(1.0), [0.01, -0.02, 0.0])
    np.testing.assert_allclose(tool.position_at(1.75), [0.02, -0.04, 0.005])
    np.testing.assert_allclose(tool.position_at(9.0), [0.02, -0.04, 0.01])
    assert tool.rotation_at(1.0) is None
    # actions fire once their time has passed (frame times carry rounding: 0.1 * 15 = 1.5000..2)
    assert [tool.closed_at(t) for t in (0.0, 1.49, 1.5 - 1e-12, 1.9, 2.0, 3.0)] == [
        False,
        False,
        True,
        True,
        False,
        False,
    ]


def test_rotations_slerp_between_the_keyframes_that_give_one():
    quarter = ((0.0, -1.0, 0.0), (1.0, 0.0, 0.0), (0.0, 0.0, 1.0))  # 90 degrees about z
    identity = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
    tool = grasper(
        Keyframe(time=0.0, position=(0.0, 0.0, 0.0), rotation=identity),
        Keyframe(time=1.0, position=(1.0, 0.0, 0.0)),
        Keyframe(time=2.0, position=(1.0, 0.0, 0.0), rotation=quarter),
    )
    half = math.sqrt(0.5)
    np.testing.assert_allclose(
        tool.rotation_at(1.0), [[half, -half, 0.0], [half, half, 0.0], [0.0, 0.0, 1.0]], atol=1e-12
    )
    np.testing.assert_allclose(tool.rotation_at(-1.0), np.eye(3))
    np.testing.assert_allclose(tool.rotation_at(5.0), np.array(quarter))


@given(
    st.lists(
        st.tuples(
            st.floats(0.0, 10.0, allow_nan=False),
            st.tuples(*[st.floats(-1.0, 1.0, allow_nan=False)] * 3),
        ),
        min_size=1,
        max_size=6,
        unique_by=lambda frame: frame[0],
    )
)
def test_the_path_passes_through_every_keyframe_and_stays_in_their_box(frames):
    frames = sorted(frames)
    tool = grasper(*(Keyframe(time=t, position=p) for t, p in frames))
    positions = np.array([p for _, p in frames])
    for t, p in frames:
        np.testing.assert_allclose(tool.position_at(t), p, atol=1e-12)
    for t in np.linspace(-1.0, 11.0, 25):
        q = tool.position_at(float(t))
        assert (q >= positions.min(axis=0) - 1e-12).all()
        assert (q <= positions.max(axis=0) + 1e-12).all()


# --- the runner, against a stand-in simulation (the real one: test_example_scenarios_run) ---


class FakeTool:
    def __init__(self, log: list, name: str) -> None:
        self.log, self.name = log, name
        self.position = np.zeros(3)
        self.force = np.array([0.0, 0.0, 0.0])
        self.is_closed = False

    def move_to(self, position, *, rotation=None):
        self.position = np.asarray(position, dtype=np.float64)
        self.log.append(
            (self.name, "move", tuple(np.round(self.position, 12)), rotation is not None)
        )

    def close(self):
        self.log.append((self.name, "close"))
        self.is_closed = True
        self.force = np.array([0.0, 3.0, 4.0])
        return 0 if self.position[1] > 0.5 else 12

    def open(self):
        self.log.append((self.name, "open"))
        self.is_closed = False
        self.force = np.array([0.0, 0.0, 0.0])


class FakeLoad:
    """Logs each force it is given."""

    def __init__(self, log: list, force) -> None:
        self.log, self.force = log, np.asarray(force, dtype=np.float64)
        self.log.append(("load", tuple(self.force)))

    def __setattr__(self, name, value) -> None:
        if name == "force" and hasattr(self, "force"):
            self.log.append(("load", tuple(np.asarray(value, dtype=np.float64))))
        super().__setattr__(name, np.asarray(value, dtype=np.float64) if name == "force" else value)


class FakeSimulation:
    """Moves the surface by the frame number in mm; fails at ``fail_at`` (a frame from 1)."""

    def __init__(self, organ, log: list, *, fail_at: int | None = None) -> None:
        self.organ, self.rest, self.log, self.fail_at = organ, organ.surface.vertices, log, fail_at
        self.tools: list[FakeTool] = []
        self.loads: list[FakeLoad] = []
        self.frame, self.time, self.dt = 0, 0.0, 0.1
        self.timers: dict[str, float] = {}
        self.load_work = 0.0

    def pin(self, *, region, compliance):
        if region.lower[0] > 1.0:
            raise SimulationError("pin box [2.0, 0.0, 0.0]..[3.0, 1.0, 1.0] m holds no point")
        self.log.append(("pin", compliance))

    def add_load(self, *, region, force):
        self.loads.append(FakeLoad(self.log, force))
        return self.loads[-1]

    def set_table(self, height, *, friction):
        self.log.append(("table", height, friction))

    def add_grasper(self, *, jaw_radius, position):
        self.log.append(("add grasper", jaw_radius, tuple(position)))
        self.tools.append(FakeTool(self.log, "g"))
        return self.tools[-1]

    def add_probe(self, *, radius, length, friction, position):
        self.log.append(("add probe", radius, length, friction, tuple(position)))
        self.tools.append(FakeTool(self.log, "p"))
        return self.tools[-1]

    def step(self):
        if self.frame + 1 == self.fail_at:
            raise SimulationError("solver: point 7 position is not finite")
        self.log.append(("step", self.frame))
        self.frame += 1
        self.time = self.frame * self.dt
        self.timers = {"instruments": 0.1, "solver": 1.0, "skinning": 0.2}

    def surface_vertices(self):
        return self.rest + np.array([0.0, -0.001 * self.frame, 0.0])

    def surface_volume(self):
        return 1.0 + 0.01 * self.frame

    def kinetic_energy(self):
        return 0.5 * self.frame


FAKE_SCENARIO = """\
organ = "default"
frames = 4
[solver]
frame_dt = 0.1
[[instruments]]
kind = "grasper"
jaw_radius = 0.01
keyframes = [
    { time = 0.0, position = [0, 0, 0], action = "close" },
    { time = 0.2, position = [0, -0.02, 0], action = "open" },
]
[[instruments]]
kind = "probe"
radius = 0.005
length = 0.1
keyframes = [{ time = 0.1, position = [0, 0.1, 0] }, { time = 0.3, position = [0, 0.05, 0] }]
"""


@pytest.fixture
def fake_run(monkeypatch):
    """Replaces the organ and the Simulation in ``run_scenario``; returns the call log."""
    vertices, faces = make_box()
    surface = SurfaceMesh(
        vertices=vertices * 0.01,
        faces=faces,
        corner_uvs=np.zeros((12, 3, 2)),
        texture=np.full((4, 4, 3), 200, dtype=np.uint8),
        name="box",
    )
    organ = SimpleNamespace(surface=surface, sphere_count=1)
    log: list = []
    state = {"fail_at": None}
    monkeypatch.setattr(scenario_run, "_organ", lambda scenario, *, progress: organ)
    monkeypatch.setattr(
        scenario_run,
        "_simulation",
        lambda scenario, organ: FakeSimulation(organ, log, fail_at=state["fail_at"]),
    )
    return log, state


def test_runner_drives_the_tools_then_steps_and_writes_every_output(tmp_path, fake_run):
    log, _ = fake_run
    result = run_scenario(parse_scenario(FAKE_SCENARIO), tmp_path / "out", progress=False)
    # placed at the first keyframe; per frame k: actions due at k dt, poses at (k + 1) dt, step
    assert log[:4] == [
        ("add grasper", 0.01, (0.0, 0.0, 0.0)),
        ("g", "move", (0.0, 0.0, 0.0), False),
        ("add probe", 0.005, 0.1, 0.3, (0.0, 0.1, 0.0)),
        ("p", "move", (0.0, 0.1, 0.0), False),
    ]
    assert log[4:8] == [
        ("g", "close"),
        ("g", "move", (0.0, -0.01, 0.0), False),
        ("p", "move", (0.0, 0.1, 0.0), False),
        ("step", 0),
    ]
    assert ("g", "open") in log and log.index(("g", "open")) == log.index(("step", 1)) + 1
    assert log.count(("g", "close")) == 1 and log[-1] == ("step", 3)

    rows = list(csv.DictReader(result.metrics_path.open()))
    assert len(rows) == 4 and result.frames == 4
    assert list(rows[0])[:7] == [
        "frame",
        "time_s",
        "kinetic_energy_J",
        "surface_volume_m3",
        "volume_change_rel",
        "max_displacement_m",
        "load_work_J",
    ]
    assert list(rows[0])[7:] == [
        "grasper0_force_x_N",
        "grasper0_force_y_N",
        "grasper0_force_z_N",
        "grasper0_force_N",
        "grasper0_closed",
        "probe1_force_x_N",
        "probe1_force_y_N",
        "probe1_force_z_N",
        "probe1_force_N",
        "frame_ms",
        "instruments_ms",
        "solver_ms",
        "skinning_ms",
    ]
    assert [row["frame"] for row in rows] == ["1", "2", "3", "4"]
    assert float(rows[1]["max_displacement_m"]) == pytest.approx(0.002)
    assert float(rows[0]["grasper0_force_N"]) == 5.0 and rows[0]["grasper0_closed"] == "1"
    assert rows[2]["grasper0_closed"] == "0"
    summary = json.loads(result.summary_path.read_text())
    assert summary == result.summary
    assert summary["status"] == "completed" and summary["error"] is None
    assert summary["frames"] == summary["frames_requested"] == 4
    assert summary["final_volume_change_rel"] == pytest.approx(0.04)
    assert summary["final_max_displacement_m"] == pytest.approx(0.004)
    assert summary["peak_instrument_force_N"] == {"grasper0": 5.0, "probe1": 0.0}
    assert summary["stage_ms_median"] == {"instruments": 0.1, "solver": 1.0, "skinning": 0.2}
    assert summary["frame_ms_median"] > 0 and summary["frame_ms_p99"] >= summary["frame_ms_median"]
    assert summary["scenario"]["instruments"][1]["radius"] == 0.005
    assert summary["events"] == [
        {"instrument": "grasper0", "time_s": 0.0, "action": "close", "points": 12},
        {"instrument": "grasper0", "time_s": 0.2, "action": "open"},
    ]
    assert summary["warnings"] == []
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == [
        "metrics.csv",
        "summary.json",
        "surface.mtl",
        "surface.obj",
        "surface.png",
    ]
    final = load_surface_mesh(result.surface_paths[0])
    np.testing.assert_allclose(final.vertices.min(axis=0), [0.0, -0.004, 0.0], atol=1e-12)


def test_a_failed_step_still_writes_the_frames_before_it_and_the_error(tmp_path, fake_run):
    _, state = fake_run
    state["fail_at"] = 3
    out = tmp_path / "out"
    (out).mkdir()
    (out / "summary.json").write_text('{"status": "completed"}')  # an earlier run's
    with pytest.raises(SimulationError) as info:
        run_scenario(parse_scenario(FAKE_SCENARIO), out, progress=False)
    assert str(info.value) == (
        "solver: point 7 position is not finite (the 2 frames before it are in "
        f"{out / 'metrics.csv'}, the error in {out / 'summary.json'})"
    )
    assert len(list(csv.DictReader((out / "metrics.csv").open()))) == 2
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "failed"
    assert summary["error"] == "solver: point 7 position is not finite"
    assert summary["frames"] == 2 and summary["frames_requested"] == 4
    assert (out / "surface.obj").is_file()
    assert not [p for p in out.iterdir() if p.name.startswith(".")]  # no part or temp files


def test_a_failure_at_the_first_step_writes_a_header_only_metrics_file(tmp_path, fake_run):
    _, state = fake_run
    state["fail_at"] = 1
    with pytest.raises(SimulationError, match=r"\(the 0 frames before it are in"):
        run_scenario(parse_scenario(FAKE_SCENARIO), tmp_path, progress=False)
    header = (tmp_path / "metrics.csv").read_text().splitlines()
    assert len(header) == 1 and header[0].startswith("frame,time_s,")


def test_pins_table_and_a_grasp_on_nothing(tmp_path, fake_run):
    log, _ = fake_run
    text = FAKE_SCENARIO.replace(
        "[solver]",
        "[[pins]]\nlower = [0, 0, 0]\nupper = [1, 1, 1]\ncompliance = 0.001\n"
        "[table]\nheight = -0.05\n[solver]",
    ).replace(
        '{ time = 0.0, position = [0, 0, 0], action = "close" }',
        '{ time = 0.0, position = [0, 1, 0], action = "close" }',
    )
    result = run_scenario(parse_scenario(text), tmp_path, progress=False)
    assert log[:2] == [("pin", 0.001), ("table", -0.05, 0.5)]
    assert result.summary["warnings"] == [
        "grasper 'grasper0' closed at t = 0 s at [0.0, 1.0, 0.0] m with no material between its "
        "jaws; move that keyframe onto the organ or enlarge jaw_radius"
    ]


def test_a_pin_box_off_the_organ_names_the_scenario_line(tmp_path, fake_run):
    path = write(tmp_path, FAKE_SCENARIO + "[[pins]]\nlower = [2, 0, 0]\nupper = [3, 1, 1]\n")
    with pytest.raises(ScenarioError) as info:
        run_scenario(load_scenario(path), tmp_path / "out", progress=False)
    assert str(info.value) == (
        f"scenario {path}, line 17, pins[0]: pin box [2.0, 0.0, 0.0]..[3.0, 1.0, 1.0] m holds no "
        "point; move or enlarge the region"
    )


def test_loads_take_their_keyframed_force_at_each_frames_middle(tmp_path, fake_run):
    log, _ = fake_run
    text = FAKE_SCENARIO + (
        "[[loads]]\nname = 'lift'\ncenter = [0, 0, 0]\nradius = 0.01\nkeyframes = [\n"
        "  { time = 0.0, force = [0, 0, 0] }, { time = 0.2, force = [0, 0.02, 0] },\n]\n"
    )
    result = run_scenario(parse_scenario(text), tmp_path, progress=False)
    forces = [entry[1][1] for entry in log if entry[0] == "load"]
    # Set up at its force at 0 s, then the force at 0.05, 0.15, 0.25 (held) and 0.35 s.
    assert forces == pytest.approx([0.0, 0.005, 0.015, 0.02])
    rows = list(csv.DictReader(result.metrics_path.open()))
    assert [float(row["lift_force_y_N"]) for row in rows] == pytest.approx(
        [0.005, 0.015, 0.02, 0.02]
    )
    assert "load_work_J" in rows[0] and result.summary["final_load_work_J"] == 0.0


def test_the_driver_follows_sim_frame_so_a_reset_replays_the_scenario(fake_run):
    log, _ = fake_run
    scenario = parse_scenario(FAKE_SCENARIO)
    sim = scenario_simulation(scenario)
    driver = scenario_driver(scenario, sim)
    for _ in range(3):
        driver(sim)
        sim.step()
    assert driver.closed == [False, False]  # closed at 0 s, opened at 0.2 s
    sim.frame = 0  # as Simulation.reset() leaves it
    log.clear()
    driver(sim)
    assert log[:2] == [("g", "close"), ("g", "move", (0.0, -0.01, 0.0), False)]
    assert driver.closed == [True, False]
    assert [event["action"] for event in driver.events] == ["close", "open", "close"]
    with pytest.raises(SimulationError, match="the scenario has 2 instruments and 0 loads but"):
        scenario_driver(scenario, SimpleNamespace(tools=sim.tools[:1], loads=[]))


# --- the command line ---------------------------------------------------------------------


def test_cli_run_prints_a_summary_and_a_failed_step_exits_2(tmp_path, fake_run, capsys):
    _, state = fake_run
    path = write(tmp_path, FAKE_SCENARIO)
    assert main(["run", str(path), "--out", str(tmp_path / "a"), "--frames", "2"]) == 0
    out = capsys.readouterr().out
    assert f"scenario {path}: 2 frames, 0.2 s simulated in" in out
    assert "final volume change +2.000%, max displacement 0.002 m" in out
    assert f"wrote {tmp_path / 'a' / 'metrics.csv'}, {tmp_path / 'a' / 'summary.json'}" in out
    assert json.loads((tmp_path / "a" / "summary.json").read_text())["frames"] == 2

    state["fail_at"] = 2
    assert main(["run", str(path), "--out", str(tmp_path / "b"), "--quiet"]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    assert captured.err.startswith(
        "metacut: error: solver: point 7 position is not finite (the 1 frames before it are in "
    )
    assert json.loads((tmp_path / "b" / "summary.json").read_text())["status"] == "failed"


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (
            ["run", "missing.toml", "--out", "o"],
            "metacut: error: scenario missing.toml: no such file",
        ),
        (
            ["run", "bad.toml", "--out", "o"],
            "scenario bad.toml, line 2, frams: unknown key 'frams'",
        ),
        (
            ["run", "good.toml", "--out", "o", "--frames", "0"],
            "--frames must be a whole number >= 1",
        ),
    ],
)
def test_cli_run_user_errors_exit_2_without_a_traceback(
    argv, message, tmp_path, monkeypatch, capsys
):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "bad.toml").write_text('organ = "default"\nframs = 5\n')
    (tmp_path / "good.toml").write_text(MINIMAL)
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err
    assert not (tmp_path / "o").exists()


EXAMPLES = Path(__file__).resolve().parents[1] / "examples" / "scenarios"


@pytest.mark.parametrize(
    "name", ["hanging_liver_grasp", "table_probe", "ligament_push", "cut_through"]
)
def test_example_scenarios_run_headless(name, tmp_path):
    """Each example, with the real Simulation and the default organ, for 5 frames."""
    scenario = load_scenario(EXAMPLES / f"{name}.toml")
    assert scenario.organ_path is None and scenario.frames >= 120  # seconds of simulated time
    out = tmp_path / name
    assert (
        main(["run", str(EXAMPLES / f"{name}.toml"), "--out", str(out), "--frames", "5", "--quiet"])
        == 0
    )
    rows = list(csv.DictReader((out / "metrics.csv").open()))
    assert [int(row["frame"]) for row in rows] == [1, 2, 3, 4, 5]
    assert all(math.isfinite(float(value)) for row in rows for value in row.values())
    assert {"solver_ms", "skinning_ms", "instruments_ms", "frame_ms"} <= set(rows[0])
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "completed" and summary["frames"] == 5
    assert summary["scenario"]["name"] == name and summary["warnings"] == []
    # moving, and not exploding: the solver's accuracy is tested in tests/sim, not here
    assert 0.0 < summary["final_max_displacement_m"] < summary["organ"]["bbox_diagonal_m"]
    assert abs(summary["final_volume_change_rel"]) < 0.5
    assert summary["frame_ms_p99"] >= summary["frame_ms_median"] > 0.0
    surface = load_surface_mesh(out / "surface.obj")
    assert surface.vertex_count == summary["organ"]["surface_vertices"]
    assert surface.corner_uvs is not None and surface.texture is not None
    assert sorted(p.name for p in out.iterdir()) == [
        "metrics.csv",
        "summary.json",
        "surface.mtl",
        "surface.obj",
        "surface.png",
    ]
