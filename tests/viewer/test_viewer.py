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
from metacut.viewer.sweep_view import SWEEP_MAPPING_SPHERES, bind_to_spheres
from metacut.viewer.viewer_polyscope import SURFACE_NAME, import_polyscope, ray_plane_intersection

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


# -- the cut faces' texture atlas and the swept surfaces' binding -------------------------------


def test_texture_atlas_puts_each_material_in_its_own_box():
    capsule = np.arange(4 * 8 * 3, dtype=np.uint8).reshape(4, 8, 3)
    cut = np.full((2, 2, 3), (40, 200, 60), dtype=np.uint8)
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
