"""The viewer interface, the null viewer, the polyscope viewer's grab logic and `metacut view`.

The core never imports polyscope (checked in a fresh interpreter); screenshots are rendered in
a subprocess (polyscope is a process-wide singleton) and skipped, with the reason, where no
offscreen backend (EGL, a display or Xvfb) can be had.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest
from scipy.spatial import cKDTree

from metacut import cli
from metacut.errors import SimulationError
from metacut.io.surface_mesh import CAPSULE, CUT_FACE
from metacut.model.control import ToolKind
from metacut.viewer import (
    ViewerBase,
    ViewerError,
    ViewerNull,
    ViewerPolyscope,
    ViewerRequest,
    play,
)
from metacut.viewer.surface_texture import (
    MATERIAL_COLORS,
    atlas_corner_uvs,
    face_materials,
    material_images,
    texture_atlas,
)
from metacut.viewer.sweep_view import SWEEP_MAPPING_SPHERES, bind_to_spheres, swept_triangles
from metacut.viewer.viewer_polyscope import (
    BLADE_DEPTH_FRACTION,
    SCALPEL_NAME,
    SURFACE_NAME,
    SWEEPS_NAME,
    TOOLS_NAME,
    blade_rotation,
    import_polyscope,
    ray_plane_intersection,
)
from tests.viewer.cut_box import CAPSULE_RGB, CUT_RGB, CutBoxSim, box_organ, solid_image

REPO = Path(__file__).resolve().parents[2]
SMALL_SPHERES = 100


def run_python(code: str, *, env: dict[str, str] | None = None) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        cwd=REPO,
        env=env,
        timeout=600,
    )


def run_metacut(*args: str, env: dict[str, str] | None = None, cwd: Path = REPO) -> Any:
    return subprocess.run(
        [sys.executable, "-m", "metacut", *args],
        capture_output=True,
        text=True,
        cwd=cwd,
        env={**os.environ, "PYTHONPATH": str(REPO)} if env is None else env,
        timeout=600,
    )


# -- imports --------------------------------------------------------------------------------


def test_core_and_viewer_modules_do_not_import_polyscope():
    code = (
        "import sys, metacut, metacut.simulation, metacut.cli, metacut.viewer, "
        "metacut.viewer.viewer_polyscope; "
        "print(sorted(m for m in sys.modules if m.split('.')[0] == 'polyscope'))"
    )
    result = run_python(code)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "[]"


def test_missing_polyscope_is_a_clear_error(monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "polyscope", None)  # import polyscope -> ImportError
    with pytest.raises(ViewerError, match=r"pip install 'metacut\[viewer\]'"):
        import_polyscope()
    assert cli.main(["view", "--screenshot", "out.png"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("metacut: error: the viewer needs polyscope")


# -- the play loop ----------------------------------------------------------------------------


class FakeSim:
    """Just enough of a Simulation for the loop: frame, time, step, reset."""

    def __init__(self, *, fail_at: int | None = None) -> None:
        self.frame = 0
        self.time = 0.0
        self.resets = 0
        self.fail_at = fail_at
        self.log: list[str] = []

    def step(self) -> None:
        if self.fail_at is not None and self.frame + 1 == self.fail_at:
            raise SimulationError(f"frame {self.fail_at}: exploded")
        self.frame += 1
        self.time += 0.01
        self.log.append("step")

    def reset(self) -> None:
        self.frame = 0
        self.time = 0.0
        self.resets += 1
        self.log.append("reset")


class ScriptedViewer(ViewerBase):
    """Answers requests from a script, then closes; records the calls."""

    def __init__(self, script: list[ViewerRequest], *, handle_errors: bool = False) -> None:
        self.script = list(script)
        self.handle_errors = handle_errors
        self.calls: list[str] = []
        self.errors: list[SimulationError] = []

    def begin(self, sim: Any) -> None:
        self.calls.append("begin")

    def update(self, sim: Any) -> None:
        self.calls.append(f"update {sim.frame}")

    def end(self) -> None:
        self.calls.append("end")

    def is_running(self) -> bool:
        return bool(self.script)

    def requests(self) -> ViewerRequest:
        return self.script.pop(0)

    def reset_done(self, sim: Any) -> None:
        self.calls.append("reset_done")

    def step_failed(self, sim: Any, error: SimulationError) -> bool:
        self.errors.append(error)
        return self.handle_errors


def test_play_steps_pauses_and_resets_as_the_viewer_asks():
    step, pause, reset = ViewerRequest.STEP, ViewerRequest.NONE, ViewerRequest.RESET
    viewer = ScriptedViewer([step, step, pause, reset | step, step])
    sim = FakeSim()
    driven: list[int] = []
    steps = play(sim, viewer, driver=lambda s: driven.append(s.frame))
    assert steps == 4
    assert sim.log == ["step", "step", "reset", "step", "step"]
    assert driven == [0, 1, 0, 1]  # the driver runs before every step, at the frame to come
    assert viewer.calls == [
        "begin",
        "update 0",
        "update 1",
        "update 2",
        "update 2",  # paused: shown again, not stepped
        "reset_done",
        "update 1",
        "update 2",
        "end",
    ]


def test_play_stops_after_frames_and_ends_the_viewer_on_an_error():
    viewer = ViewerNull(check=False)
    assert play(FakeSim(), viewer, frames=5) == 5
    assert viewer.frames_shown == 6 and viewer.began and viewer.ended
    assert np.allclose(np.diff(viewer.times), 0.01)

    failing = ScriptedViewer([ViewerRequest.STEP] * 5)
    with pytest.raises(SimulationError, match="frame 3: exploded"):
        play(FakeSim(fail_at=3), failing)
    assert failing.calls[-1] == "end"

    handled = ScriptedViewer([ViewerRequest.STEP] * 4, handle_errors=True)
    sim = FakeSim(fail_at=3)
    assert play(sim, handled) == 2  # the failed step is shown, the run goes on
    assert len(handled.errors) == 2 and sim.frame == 2

    with pytest.raises(ValueError, match="frames must be >= 0 or None, got -1"):
        play(FakeSim(), ViewerNull(), frames=-1)


# -- the null viewer on a real simulation ---------------------------------------------------------


@pytest.fixture(scope="module")
def small_organ():
    import metacut

    return metacut.default_organ(spheres=SMALL_SPHERES)


@pytest.fixture(scope="module")
def small_organ_file(small_organ, tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("organ") / "small.organ"
    small_organ.save(path)
    return path


def test_null_viewer_runs_a_simulation(small_organ):
    from metacut.simulation import Simulation

    sim = Simulation(small_organ)
    grasper = sim.add_grasper(jaw_radius=0.01)
    viewer = ViewerNull()
    assert play(sim, viewer, frames=3) == 3
    assert viewer.began and viewer.ended and viewer.frames_shown == 4
    assert np.allclose(viewer.times, np.arange(4) * sim.frame_dt)
    scene = viewer.scene
    assert scene is not None
    surface = small_organ.surface
    assert scene.surface_vertices.shape == surface.vertices.shape
    assert np.array_equal(scene.surface_faces, surface.faces)
    assert scene.sphere_centers.shape == (small_organ.sphere_count, 3)
    assert scene.sphere_radii.shape == (small_organ.sphere_count,)
    assert scene.link_pairs.max() < scene.point_positions.shape[0]
    (tool,) = scene.instruments
    assert np.allclose(tool.position, grasper.position) and tool.radius == 0.01
    assert not tool.closed
    # gravity moved the free organ: the viewer saw the skinned surface of the last frame
    assert not np.allclose(scene.surface_vertices, surface.vertices)


def test_null_viewer_refuses_non_finite_values():
    sim = SimpleNamespace(
        frame=7,
        time=0.1,
        tools=[],
        control=SimpleNamespace(table_height=None),
        surface_vertices=lambda: np.array([[0.0, np.nan, 0.0]]),
        surface_faces=lambda: np.zeros((0, 3), dtype=np.int64),
        sphere_centers=lambda: np.zeros((1, 3)),
        sphere_radii=lambda: np.ones(1),
        point_positions=lambda: np.zeros((1, 3)),
        link_pairs=lambda: np.zeros((0, 2), dtype=np.int64),
    )
    with pytest.raises(ViewerError, match="frame 7: surface_vertices holds non-finite values"):
        ViewerNull().update(sim)


# -- the grab logic of the polyscope viewer (polyscope and imgui stood in for) -------------------


def test_ray_plane_intersection():
    hit = ray_plane_intersection(
        np.array([0.0, 0.0, 1.0]), np.array([0.0, 0.6, -0.8]), np.zeros(3), np.array([0, 0, 1.0])
    )
    assert np.allclose(hit, [0.0, 0.75, 0.0])  # t = 1.25
    parallel = ray_plane_intersection(
        np.zeros(3), np.array([1.0, 0, 0]), np.ones(3), np.array([0, 0, 1.0])
    )
    assert parallel is None
    behind = ray_plane_intersection(
        np.zeros(3), np.array([0, 0, 1.0]), -np.ones(3), np.array([0, 0, 1.0])
    )
    assert behind is None


class FakeGrasper:
    def __init__(self) -> None:
        self.position = np.array([0.0, 0.1, 0.0])
        self.is_closed = False

    def move_to(self, position: Any) -> None:
        self.position = np.asarray(position, dtype=np.float64)

    def close(self) -> int:
        self.is_closed = True
        return 1

    def open(self) -> None:
        self.is_closed = False


class FakeMouse:
    """imgui's mouse queries: one button, pressed, held or released this frame."""

    ImGuiMouseButton_Left = 0

    def __init__(self) -> None:
        self.state = "up"

    def IsMouseClicked(self, button: int) -> bool:  # noqa: N802 (imgui's name)
        return self.state == "clicked"

    def IsMouseDown(self, button: int) -> bool:  # noqa: N802
        return self.state in ("clicked", "down")

    def IsMouseReleased(self, button: int) -> bool:  # noqa: N802
        return self.state == "released"


class FakePolyscope:
    """A camera at z = 1 looking down -z; the organ under the cursor at (0.02, 0, 0)."""

    def __init__(self) -> None:
        self.default_mouse = True
        self.camera = SimpleNamespace(
            get_position=lambda: np.array([0.0, 0.0, 1.0]),
            get_look_dir=lambda: np.array([0.0, 0.0, -1.0]),
        )

    def pick(self, *, screen_coords: Any) -> Any:
        return SimpleNamespace(
            is_hit=True, structure_name=SURFACE_NAME, position=np.array([0.02, 0.0, 0.0])
        )

    def get_view_camera_parameters(self) -> Any:
        return self.camera

    def screen_coords_to_world_ray(self, coords: Any) -> np.ndarray:
        x, y = coords  # a toy projection: 1 px = 1 mm at the plane z = 0
        ray = np.array([x * 1e-3, -y * 1e-3, -1.0])
        return ray / np.linalg.norm(ray)

    def set_do_default_mouse_interaction(self, on: bool) -> None:
        self.default_mouse = on


def test_grab_mode_grasps_drags_in_the_camera_plane_and_releases():
    grasper = FakeGrasper()
    viewer = ViewerPolyscope(grasper=grasper)
    viewer._ps = FakePolyscope()
    mouse = FakeMouse()
    viewer._set_grab_mode(True)
    assert viewer._ps.default_mouse is False  # the mouse drives the grasper, not the camera

    mouse.state = "clicked"
    viewer._mouse(mouse, SimpleNamespace(MousePos=(20.0, 0.0)))
    assert grasper.is_closed and np.allclose(grasper.position, [0.02, 0.0, 0.0])

    mouse.state = "down"
    viewer._mouse(mouse, SimpleNamespace(MousePos=(30.0, -10.0)))
    assert grasper.is_closed and np.allclose(grasper.position, [0.03, 0.01, 0.0])

    mouse.state = "released"
    viewer._mouse(mouse, SimpleNamespace(MousePos=(30.0, -10.0)))
    assert not grasper.is_closed and np.allclose(grasper.position, [0.03, 0.01, 0.0])

    viewer.grip_latched = True  # C: the jaws stay shut after the button is let go
    for state in ("clicked", "released"):
        mouse.state = state
        viewer._mouse(mouse, SimpleNamespace(MousePos=(20.0, 0.0)))
    assert grasper.is_closed
    viewer._set_grab_mode(False)
    assert viewer._ps.default_mouse is True


# -- metacut view ----------------------------------------------------------------------------------


def test_view_refuses_bad_options_before_building(capsys):
    cases = [
        (["view", "--size", "big"], "--size must be WIDTHxHEIGHT"),
        (["view", "--frames", "-1"], "--frames must be a whole number >= 0, got -1"),
        (["view", "a.organ", "--scenario", "s.toml"], "give the organ either as ORGAN"),
        (["view", "--screenshot", "out.jpg"], "--screenshot writes a PNG"),
        (["view", "--opacity", "0"], "--opacity must be in 0.1..1, got 0.0"),
    ]
    for argv, message in cases:
        assert cli.main(argv) == 2
        err = capsys.readouterr().err
        assert err.startswith("metacut: error: ") and message in err, err


def _no_display_env(tmp_path: Path) -> dict[str, str]:
    """No DISPLAY, no EGL vendor (glvnd finds no driver), no Xvfb on PATH."""
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    env["__EGL_VENDOR_LIBRARY_FILENAMES"] = str(tmp_path / "no_such_vendor.json")
    env["PATH"] = str(tmp_path)
    env["PYTHONPATH"] = str(REPO)
    return env


def test_live_view_without_display_says_so(tmp_path):
    pytest.importorskip("polyscope")
    result = run_metacut("view", "--frames", "1", env=_no_display_env(tmp_path))
    assert result.returncode == 2, result.stderr
    assert result.stderr.startswith("metacut: error: no display for the live viewer")
    assert "--screenshot" in result.stderr and "Traceback" not in result.stderr


def test_screenshot_without_any_backend_says_so(tmp_path):
    pytest.importorskip("polyscope")
    result = run_metacut(
        "view", "--screenshot", str(tmp_path / "x.png"), env=_no_display_env(tmp_path)
    )
    if result.returncode == 0:
        pytest.skip("EGL still initialised without a glvnd vendor file (a non-glvnd libEGL)")
    assert result.returncode == 2, result.stderr
    err = result.stderr
    assert err.startswith("metacut: error: no display and no EGL/Xvfb"), err
    assert "apt-get install libegl1 libegl-mesa0 libgl1-mesa-dri" in err
    assert "Xvfb: not installed" in err and "run with DISPLAY set" in err
    assert "Traceback" not in err and "Exception ignored" not in err
    assert not (tmp_path / "x.png").exists()


@pytest.fixture(scope="module")
def offscreen_backend() -> str:
    """The offscreen backend this machine has, or skip saying why there is none."""
    pytest.importorskip("polyscope")
    code = (
        "from metacut.viewer.viewer_polyscope import init_backend\n"
        "print(init_backend(offscreen=True, window_size=(64, 64)))"
    )
    result = run_python(code, env={**os.environ, "PYTHONPATH": str(REPO)})
    if result.returncode != 0:
        reason = (result.stderr.strip().splitlines() or ["?"])[-1]
        pytest.skip(f"no offscreen rendering here: {reason}")
    return result.stdout.strip().splitlines()[-1]


def assert_organ_picture(path: Path, size: tuple[int, int]) -> None:
    """A PNG of ``size`` (width, height) in which the reddish organ takes some room."""
    from PIL import Image

    image = np.asarray(Image.open(path).convert("RGB")).astype(int)
    assert image.shape == (size[1], size[0], 3)
    red, green, blue = image[..., 0], image[..., 1], image[..., 2]
    tissue = (red > green + 40) & (red > blue + 40)  # the liver texture is reddish pink
    assert tissue.mean() > 0.05, f"only {tissue.mean():.1%} organ-coloured pixels"
    background = (image == image[0, 0]).all(axis=-1)
    assert background.mean() < 0.9


def test_view_screenshot_renders_the_organ(offscreen_backend, small_organ_file, tmp_path):
    out = tmp_path / "shots" / "organ.png"
    result = run_metacut(
        "view", str(small_organ_file), "--screenshot", str(out), "--frames", "2",
        "--size", "320x240",
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    assert f"wrote {out} (320x240 px, frame 2" in result.stdout
    assert_organ_picture(out, (320, 240))


def test_screenshot_falls_back_to_a_private_xvfb(small_organ_file, tmp_path):
    """Without EGL or a display, an installed Xvfb is started for the render and stopped."""
    pytest.importorskip("polyscope")
    xvfb = shutil.which("Xvfb")
    if xvfb is None:
        pytest.skip("Xvfb is not installed (apt-get install xvfb)")
    env = _no_display_env(tmp_path)
    env["PATH"] = str(Path(xvfb).parent)
    out = tmp_path / "xvfb.png"
    result = run_metacut(
        "view", str(small_organ_file), "--screenshot", str(out), "--frames", "1",
        "--size", "320x240", env=env,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    assert "Traceback" not in result.stderr and "fatal IO error" not in result.stderr
    assert_organ_picture(out, (320, 240))


# -- the scalpel, the cut faces and the swept surfaces -------------------------------------------


class FakeScalpel:
    """A scalpel's pose and its press / lift calls."""

    kind = ToolKind.SCALPEL
    length = 0.02

    def __init__(self, *, refuse: str = "") -> None:
        self.position = np.array([0.05, 0.0, 0.0])
        self.rotation = np.eye(3)
        self.is_pressed = False
        self.refuse = refuse
        self.log: list[str] = []

    def move_to(self, position: Any, rotation: Any = None) -> None:
        self.position = np.asarray(position, dtype=np.float64)
        if rotation is not None:
            self.rotation = np.asarray(rotation, dtype=np.float64)

    def press(self) -> None:
        if self.refuse:
            raise SimulationError(self.refuse)
        self.is_pressed = True
        self.log.append("press")

    def lift(self, wait: bool = True) -> None:
        self.is_pressed = False
        self.log.append(f"lift wait={wait}")


def at(x: float, y: float) -> SimpleNamespace:
    """imgui's io with the cursor at pixel (x, y)."""
    return SimpleNamespace(MousePos=(x, y))


def test_the_mouse_presses_drags_and_lifts_the_scalpel():
    grasper, scalpel = FakeGrasper(), FakeScalpel()
    viewer = ViewerPolyscope(grasper=grasper, scalpel=scalpel)
    viewer._ps = FakePolyscope()
    mouse = FakeMouse()
    assert viewer.mouse_tool == ToolKind.GRASPER
    viewer._set_grab_mode(True)
    mouse.state = "clicked"
    viewer._mouse(mouse, at(20.0, 0.0))
    assert grasper.is_closed

    viewer._next_tool()  # T while the grasper is held lets it go
    assert viewer.mouse_tool == ToolKind.SCALPEL and not grasper.is_closed

    # over the organ (hit at (0.02, 0, 0) on the ray from the eye at z = 1): the blade turns
    # along the ray, its tip half its length beyond the point, and presses
    mouse.state = "clicked"
    viewer._mouse(mouse, at(20.0, 0.0))
    ray = np.array([0.02, 0.0, -1.0]) / np.linalg.norm([0.02, 0.0, -1.0])
    tip = np.array([0.02, 0.0, 0.0]) + BLADE_DEPTH_FRACTION * scalpel.length * ray
    assert scalpel.log == ["press"] and np.allclose(scalpel.position, tip)
    rotation = scalpel.rotation
    assert np.allclose(rotation[:, 1], -ray)
    assert np.allclose(rotation.T @ rotation, np.eye(3)) and np.isclose(np.linalg.det(rotation), 1)

    # dragging moves the tip in the plane through it facing the camera (z = tip z)
    mouse.state = "down"
    viewer._mouse(mouse, at(30.0, -10.0))
    reach = 1.0 - tip[2]  # from the eye at z = 1 down to the plane along the ray's -z
    assert np.allclose(scalpel.position, [0.03 * reach, 0.01 * reach, tip[2]])
    assert scalpel.is_pressed and np.allclose(scalpel.rotation, rotation)

    mouse.state = "released"
    viewer._mouse(mouse, at(30.0, -10.0))
    assert scalpel.log == ["press", "lift wait=False"] and not scalpel.is_pressed

    # a reset while cutting lifts the blade too
    mouse.state = "clicked"
    viewer._mouse(mouse, at(20.0, 0.0))
    viewer.reset_done(None)
    assert scalpel.log[-2:] == ["press", "lift wait=False"] and not viewer._dragging
    viewer._next_tool()
    assert viewer.mouse_tool == ToolKind.GRASPER


def test_a_scalpel_that_cannot_cut_says_why_in_the_panel():
    scalpel = FakeScalpel(refuse="another scalpel stroke is running; lift() that scalpel first")
    viewer = ViewerPolyscope(scalpel=scalpel)
    viewer._ps = FakePolyscope()
    assert viewer.mouse_tool == ToolKind.SCALPEL
    mouse = FakeMouse()
    mouse.state = "clicked"
    viewer._mouse(mouse, at(20.0, 0.0))
    assert viewer.message == (
        "the scalpel cannot cut here: another scalpel stroke is running; lift() that scalpel first"
    )
    assert not viewer._dragging
    with pytest.raises(ViewerError, match="no grasper to drive with the mouse in this view"):
        viewer._select_tool(ToolKind.GRASPER)


def test_blade_rotation_keeps_the_edge_facing_the_same_way():
    turned = blade_rotation(np.array([0.0, 0.0, 2.0]), np.eye(3))  # blade along +z now
    assert np.allclose(turned[:, 1], [0.0, 0.0, 1.0])
    assert np.allclose(turned[:, 2], [1.0, 0.0, 0.0])  # z ran along the axis: x is used
    assert np.allclose(turned.T @ turned, np.eye(3)) and np.isclose(np.linalg.det(turned), 1)
    tilted = blade_rotation(np.array([0.0, 1.0, 0.1]), np.eye(3))
    assert tilted[2, 2] > 0.99  # z stays near the old z


def test_texture_atlas_puts_each_material_in_its_own_box():
    capsule = np.arange(4 * 8 * 3, dtype=np.uint8).reshape(4, 8, 3)
    cut = solid_image(CUT_RGB, (2, 2))
    atlas = texture_atlas(material_images((capsule, cut)))
    assert atlas.image.shape == (4, 10, 3) and atlas.image.dtype == np.float32
    corner_uvs = np.array(
        [
            [[0.1, 0.1], [0.6, 0.9], [0.9, 0.4]],  # capsule
            [[0.2, 0.2], [0.8, 0.2], [0.5, 0.8]],  # cut
            [[1.1, 0.1], [1.6, 0.9], [1.9, 0.4]],  # capsule, one tile over (a tiled texture)
        ]
    )
    materials = np.array([CAPSULE, CUT_FACE, CAPSULE])
    uvs = atlas_corner_uvs(atlas, corner_uvs, materials).reshape(3, 3, 2)

    def texel(image: np.ndarray, uv: np.ndarray) -> np.ndarray:
        """The texel at ``uv`` (v up, row 0 at the top), nearest-neighbour."""
        height, width = image.shape[:2]
        return image[
            min(int((1.0 - uv[1]) * height), height - 1), min(int(uv[0] * width), width - 1)
        ]

    for face, material in enumerate(materials):
        source = capsule if material == CAPSULE else cut
        for corner in range(3):
            expected = texel(source, corner_uvs[face, corner] % 1.0) / 255.0
            assert np.allclose(texel(atlas.image, uvs[face, corner]), expected), (face, corner)

    plain = texture_atlas(material_images((None, None)))  # no textures: the plain colours
    centre = np.full((2, 3, 2), 0.5)
    uvs = atlas_corner_uvs(plain, centre, np.array([CAPSULE, CUT_FACE])).reshape(2, 3, 2)
    for material in (CAPSULE, CUT_FACE):
        colour = texel(plain.image, uvs[material, 0])
        assert np.allclose(colour, MATERIAL_COLORS[material], atol=1 / 255)


def test_face_materials_are_checked_against_the_faces():
    sim = SimpleNamespace(surface_face_materials=lambda: np.array([CAPSULE, 2]))
    with pytest.raises(ViewerError, match=r"must be CAPSULE \(0\) or CUT_FACE \(1\), got 2"):
        face_materials(sim, 2)
    with pytest.raises(ViewerError, match=r"one material per face, shape \(3,\), got \(2,\)"):
        face_materials(sim, 3)


def test_sphere_binding_carries_points_with_a_rigid_motion():
    # Every sphere moved by one rigid motion (Q, t): sum_k w_k (Q c_k + t + Q (p - c_k))
    # = Q p + t, as the weights sum to 1, so the bound points move exactly by it.
    rng = np.random.default_rng(3)
    centres = rng.uniform(-0.05, 0.05, (30, 3))
    points = rng.uniform(-0.04, 0.04, (50, 3))
    binding = bind_to_spheres(points, cKDTree(centres), centres)
    assert binding.spheres.shape == (50, SWEEP_MAPPING_SPHERES)
    assert np.allclose(binding.weights.sum(axis=1), 1.0)
    identity = np.repeat(np.eye(3)[None], 30, axis=0)
    assert np.allclose(binding.positions(centres, identity), points, atol=1e-15)
    angle = 0.7
    q = np.array(
        [[np.cos(angle), 0.0, np.sin(angle)], [0.0, 1.0, 0.0], [-np.sin(angle), 0.0, np.cos(angle)]]
    )
    t = np.array([0.01, -0.02, 0.03])
    moved = binding.positions(centres @ q.T + t, np.repeat(q[None], 30, axis=0))
    assert np.allclose(moved, points @ q.T + t, atol=1e-14)


@pytest.fixture(scope="module")
def mock_polyscope() -> Any:
    """polyscope in this process on its mock backend: structures register and keep their
    buffers (read back below), nothing renders, no display or GPU is needed."""
    ps = pytest.importorskip("polyscope")
    if not ps.is_initialized():
        ps.set_use_prefs_file(False)  # no .polyscope.ini in the working folder
        ps.set_allow_headless_backends(True)
        ps.init("openGL_mock")
    return ps


def buffer_rows(buffer: Any) -> np.ndarray:
    """A polyscope buffer's values as rows."""
    return np.array([buffer.get_value(i).as_tuple() for i in range(buffer.size())])


def test_the_surface_registers_again_after_a_cut_with_the_cut_faces_textured(mock_polyscope):
    ps = mock_polyscope
    sim = CutBoxSim()
    viewer = ViewerPolyscope(offscreen=True, window_size=(64, 64))
    viewer.begin(sim)
    mesh = ps.get_surface_mesh(SURFACE_NAME)
    assert (mesh.n_vertices(), mesh.n_faces()) == (8, 12)
    sim.cut()  # the finish opened the skin: more vertices and faces, the front ones cut faces
    sim.step()
    viewer.update(sim)
    mesh = ps.get_surface_mesh(SURFACE_NAME)
    assert (mesh.n_vertices(), mesh.n_faces()) == (26, 48)
    assert np.allclose(buffer_rows(mesh.get_buffer("vertexPositions")), sim.surface_vertices())

    # each corner's UV reads its material's colour in the uploaded atlas (row 0 at the top)
    texture = mesh.get_quantity_buffer("texture", "colors")
    width, height = texture.get_texture_size()[:2]
    colours = buffer_rows(texture)
    uvs = buffer_rows(mesh.get_quantity_buffer("uv", "coords")).reshape(-1, 3, 2)
    materials = sim.surface_face_materials()
    assert np.count_nonzero(materials == CUT_FACE) == 8  # the front's 2 faces, subdivided
    for face, material in enumerate(materials):
        expected = np.array(CUT_RGB if material == CUT_FACE else CAPSULE_RGB) / 255.0
        for u, v in uvs[face]:
            row, column = int((1.0 - v) * height), int(u * width)
            assert np.allclose(colours[row * width + column], expected, atol=1e-6), face

    # the next frame only moves the vertices
    sim._vertices += [0.0, 0.01, 0.0]
    viewer.update(sim)
    moved = buffer_rows(ps.get_surface_mesh(SURFACE_NAME).get_buffer("vertexPositions"))
    assert np.allclose(moved, sim.surface_vertices())
    viewer.end()


def test_screenshot_shows_the_cut_faces_in_the_cut_texture(offscreen_backend, tmp_path):
    from PIL import Image

    out = tmp_path / "cut.png"
    code = (
        "from tests.viewer.cut_box import CutBoxSim\n"
        "from metacut.viewer.viewer_polyscope import save_screenshot\n"
        "sim = CutBoxSim()\n"
        "sim.cut()\n"
        f"save_screenshot(sim, {str(out)!r}, window_size=(160, 120))\n"
    )
    result = run_python(code, env={**os.environ, "PYTHONPATH": str(REPO)})
    assert result.returncode == 0, result.stderr
    image = np.asarray(Image.open(out).convert("RGB")).astype(int)
    red, green, blue = image[..., 0], image[..., 1], image[..., 2]
    cut = (green > red + 60) & (green > blue + 60)  # the front faces, in the cut texture
    capsule = (red > green + 60) & (red > blue + 60)  # the top and side, in the capsule's
    assert cut.mean() > 0.05, f"only {cut.mean():.1%} cut-coloured pixels"
    assert capsule.mean() > 0.02, f"only {capsule.mean():.1%} capsule-coloured pixels"


BOX_FRONT_Z = 0.01
"""m: z of the front face of the 4 x 2 x 2 cm box organ."""


@pytest.fixture(scope="module")
def small_box_organ() -> Any:
    return box_organ()


class AimedPolyscope:
    """The real polyscope seen through a stand-in camera at z = 1 looking down -z: pixel (x, y)
    is the ray through (x, -y) mm on the box's front face, which picking hits."""

    EYE = np.array([0.0, 0.0, 1.0])

    def __init__(self, ps: Any) -> None:
        self._ps = ps
        self.camera = SimpleNamespace(
            get_position=lambda: self.EYE, get_look_dir=lambda: np.array([0.0, 0.0, -1.0])
        )

    def __getattr__(self, name: str) -> Any:
        return getattr(self._ps, name)

    def get_view_camera_parameters(self) -> Any:
        return self.camera

    def screen_coords_to_world_ray(self, coords: Any) -> np.ndarray:
        x, y = coords
        ray = np.array([x * 1e-3, -y * 1e-3, BOX_FRONT_Z]) - self.EYE
        return ray / np.linalg.norm(ray)

    def pick(self, *, screen_coords: Any) -> Any:
        x, y = screen_coords[0] * 1e-3, -screen_coords[1] * 1e-3
        return SimpleNamespace(
            is_hit=abs(x) <= 0.02 and abs(y) <= 0.01,
            structure_name=SURFACE_NAME,
            position=np.array([x, y, BOX_FRONT_Z]),
        )


class FakeKeys:
    """imgui's key queries: the keys named (G, T, W...) are pressed this frame."""

    def __init__(self, *names: str) -> None:
        self.names = set(names)

    def __getattr__(self, name: str) -> str:
        if not name.startswith("ImGuiKey_"):
            raise AttributeError(name)
        return name.removeprefix("ImGuiKey_")

    def IsKeyPressed(self, key: str) -> bool:  # noqa: N802 (imgui's name)
        return key in self.names


def test_a_mouse_stroke_cuts_the_box_and_the_view_follows(mock_polyscope, small_box_organ):
    from metacut.geometry.regions import Box
    from metacut.simulation import Simulation

    ps = mock_polyscope
    sim = Simulation(small_box_organ, gravity=(0.0, 0.0, 0.0), node_spacing=0.004)
    sim.pin(region=Box([-1.0, -1.0, -1.0], [-0.015, 1.0, 1.0]))
    grasper = sim.add_grasper(jaw_radius=0.005, position=[0.0, 0.03, 0.0])
    scalpel = sim.add_scalpel(length=0.05, position=[0.03, 0.0, 0.03])
    viewer = ViewerPolyscope(offscreen=True, window_size=(64, 64), grasper=grasper, scalpel=scalpel)
    viewer.begin(sim)

    def drawn_blade() -> np.ndarray:
        return buffer_rows(ps.get_curve_network(SCALPEL_NAME).get_buffer("nodePositions"))

    assert np.allclose(drawn_blade(), scalpel.blade())
    assert ps.get_point_cloud(TOOLS_NAME).n_points() == 1  # the grasper's ball; the blade apart
    viewer._ps = AimedPolyscope(ps)
    viewer._keys(FakeKeys("G", "T"))  # grab mode; the mouse drives the scalpel
    assert viewer.grab_mode and viewer.mouse_tool == ToolKind.SCALPEL
    registered: list[int] = []
    register_surface = viewer._register_surface
    viewer._register_surface = lambda scene, s: (
        registered.append(sim.frame),
        register_surface(scene, s),
    )

    mouse = FakeMouse()
    mouse.state = "clicked"
    viewer._mouse(mouse, at(1.0, 0.0))  # on the front face, 1 mm right of the middle
    assert scalpel.is_pressed
    for y in (5.0, 10.0, 15.0, 20.0):  # down and out through the bottom (y = -1 cm)
        mouse.state = "down"
        viewer._mouse(mouse, at(1.0, y))
        sim.step()
        viewer.update(sim)
        assert np.allclose(drawn_blade(), scalpel.blade())
    assert scalpel.position[1] < -0.01
    assert registered == []  # a stroke's frames move the surface, they do not register it
    mouse.state = "released"
    viewer._mouse(mouse, at(1.0, 20.0))
    assert not scalpel.is_pressed and scalpel.strokes == 1
    for _ in range(30):
        sim.step()
        viewer.update(sim)
        if not sim.finishing:
            break
    assert not sim.finishing
    mesh = ps.get_surface_mesh(SURFACE_NAME)
    assert (mesh.n_vertices(), mesh.n_faces()) == (
        sim.surface_vertices().shape[0],
        sim.surface_faces().shape[0],
    )
    assert np.allclose(buffer_rows(mesh.get_buffer("vertexPositions")), sim.surface_vertices())
    assert len(registered) <= 1  # once, when the finish changed the surface's counts

    viewer._keys(FakeKeys("W"))  # the swept surfaces, carried into the world
    swept = swept_triangles(sim)
    sweeps = ps.get_surface_mesh(SWEEPS_NAME)
    assert sweeps.n_faces() == swept.shape[0] > 0
    viewer._keys(FakeKeys("W"))
    assert not ps.has_surface_mesh(SWEEPS_NAME)
    viewer.end()


def test_the_live_panel_runs_with_the_scalpel_and_the_sweeps(offscreen_backend):
    """The live window's panel and keys (real imgui, on the offscreen context a live viewer
    reuses): three frames in grab mode with the scalpel, the swept surfaces shown."""
    code = (
        "from metacut.model.control import ToolKind\n"
        "from metacut.simulation import Simulation\n"
        "from metacut.viewer.viewer import play\n"
        "from metacut.viewer.viewer_polyscope import ViewerPolyscope, init_backend\n"
        "from tests.viewer.cut_box import box_organ\n"
        "init_backend(offscreen=True, window_size=(320, 240))\n"
        "sim = Simulation(box_organ(), gravity=(0.0, 0.0, 0.0))\n"
        "viewer = ViewerPolyscope(\n"
        "    window_size=(320, 240), grasper=sim.add_grasper(), scalpel=sim.add_scalpel(),\n"
        "    show_sweeps=True,\n"
        ")\n"
        "viewer._select_tool(ToolKind.SCALPEL)\n"
        "viewer.grab_mode = True\n"
        "panels = []\n"
        "gui = viewer._gui\n"
        "viewer._gui = lambda: (panels.append(1), gui())\n"
        "print(play(sim, viewer, frames=3), len(panels), repr(viewer.message))\n"
    )
    result = run_python(code, env={**os.environ, "PYTHONPATH": str(REPO)})
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip().splitlines()[-1] == "3 4 ''"  # the panel drew every frame


RENDER_A_THROUGH_CUT = """
import numpy as np
import metacut as mc
from metacut.viewer.viewer_polyscope import save_screenshot

sim = mc.Simulation(mc.default_organ(spheres=150))
rest = sim.model.point_rest_positions
low, high = rest.min(axis=0), rest.max(axis=0)
sim.set_table(low[1] - 0.12)
sim.pin(region=mc.Box((0.02, -1.0, -1.0), (1.0, 1.0, 1.0)))
view = (-1.0, 0.3, 0.35)  # from the left: the held part's cut face once the rest has fallen
save_screenshot(sim, {uncut!r}, window_size=(320, 240), view_direction=view)
scalpel = sim.add_scalpel(length=0.2)
start = np.array([0.0, low[1] - 0.05, low[2] - 0.02])
scalpel.move_to(start)
sim.step()
scalpel.press()
for frame in range(20):
    scalpel.move_to(start + np.array([0.0, 0.0, (high[2] - low[2] + 0.04) * (frame + 1) / 20]))
    sim.step()
scalpel.lift()
scalpel.move_to(start + np.array([0.0, 0.5, 0.0]))
sim.step(40)
assert len(sim.pieces()) == 2
save_screenshot(sim, {cut!r}, window_size=(320, 240), view_direction=view)
"""


def _tissue_and_cut_pixels(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Organ-coloured pixels, and among them those of the cut faces' deep red (green under
    0.55 of red; the capsule's brown has 0.62 or more under the viewer's lighting)."""
    from PIL import Image

    image = np.asarray(Image.open(path).convert("RGB")).astype(float)
    red, green, blue = image[..., 0], image[..., 1], image[..., 2]
    tissue = (red > green + 30) & (red > blue + 30)
    return tissue, tissue & (green < 0.55 * red)


def test_a_rendered_through_cut_shows_its_cut_faces_and_a_new_silhouette(
    offscreen_backend, tmp_path
):
    """The default organ, its right part held, cut through at x = 0: the left part falls onto
    a table 12 cm down. Measured: no cut-coloured pixel before, 2.6 % after; the organ's
    silhouette changes over 25 % of the frame."""
    uncut, cut = tmp_path / "uncut.png", tmp_path / "cut.png"
    code = RENDER_A_THROUGH_CUT.format(uncut=str(uncut), cut=str(cut))
    result = run_python(code, env={**os.environ, "PYTHONPATH": str(REPO)})
    assert result.returncode == 0, result.stderr
    tissue_before, cut_before = _tissue_and_cut_pixels(uncut)
    tissue_after, cut_after = _tissue_and_cut_pixels(cut)
    assert cut_before.mean() < 0.001
    assert cut_after.mean() > 0.01
    assert np.mean(tissue_before != tissue_after) > 0.05
