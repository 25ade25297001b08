"""A polyscope window on a running simulation: textured surface, spheres, links, instruments.

polyscope is imported inside the functions that need it, never when this module is imported,
so ``import metacut.viewer`` works without it (``pip install 'metacut[viewer]'`` brings it).

Backends. The live window needs a display (``DISPLAY`` or ``WAYLAND_DISPLAY``). An offscreen
render (:func:`save_screenshot`, ``metacut view --screenshot``) tries, in order: EGL without any
window (``libEGL`` with a Mesa or vendor EGL driver: on Debian/Ubuntu
``apt-get install libegl1 libegl-mesa0 libgl1-mesa-dri``), a window on the display if there is
one, and a window on a private Xvfb server started for the render if ``Xvfb`` is installed
(``apt-get install xvfb``). When none works it raises :class:`ViewerError` saying so.

Controls of the live window (also in its panel): Space play/pause, N one step, R reset, O
surface, S spheres, L links, W swept surfaces, G grab mode, T the instrument the mouse drives
(grasper or scalpel); a slider sets the surface's opacity. In grab mode the left mouse button
drives that instrument and the mouse no longer turns the camera. The grasper: pressing the button
over the organ moves it to the point under the cursor and closes the jaws, dragging moves it in
the plane through it facing the camera, releasing opens the jaws (C latches them closed). The
scalpel: pressing over the organ turns the blade along the ray under the cursor with its tip
sunk ``BLADE_DEPTH_FRACTION`` of its length below the point clicked, and presses it (a stroke
starts); dragging moves the blade in the plane through its tip facing the camera, cutting;
releasing lifts it, and the cut finishes over the coming frames (``Scalpel.lift(wait=False)``).
Outside grab mode the mouse turns, pans and zooms the camera as usual in polyscope.

What a cut shows. The surface is the simulation's (``sim.surface_faces()``): once a stroke's
finish opens the skin and adds the cut faces, the viewer registers the surface again (its counts
changed) with both materials textured through one atlas (:mod:`metacut.viewer.surface_texture`),
so the opening shows the cut texture. W shows the swept surfaces themselves, the scalpel's
ribbons, carried from rest coordinates into the deformed organ by the nearest spheres
(:mod:`metacut.viewer.sweep_view`); inside an opaque organ they show only through a cut or with
the surface see-through (lower its opacity) or hidden (O).
"""

from __future__ import annotations

import atexit
import contextlib
import ctypes
import os
import select
import shutil
import subprocess
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from metacut.errors import SimulationError
from metacut.model.control import ToolKind
from metacut.viewer.surface_texture import (
    MATERIAL_COLORS,
    TextureAtlas,
    atlas_corner_uvs,
    face_materials,
    material_images,
    texture_atlas,
)
from metacut.viewer.sweep_view import SweepView
from metacut.viewer.viewer import (
    InstrumentView,
    SceneArrays,
    ViewerBase,
    ViewerError,
    ViewerRequest,
    scene_of,
)

DEFAULT_WINDOW_SIZE = (1280, 720)
"""Pixels (width, height) of the window and of screenshots."""

SURFACE_NAME = "organ"
SPHERES_NAME = "spheres"
LINKS_NAME = "links"
TOOLS_NAME = "instruments"
SHAFTS_NAME = "probe shafts"
SCALPEL_NAME = "scalpel"
SWEEPS_NAME = "swept surfaces"

TOOL_NAMES = {ToolKind.GRASPER: "grasper", ToolKind.PROBE: "probe", ToolKind.SCALPEL: "scalpel"}

SPHERE_COLOR = (0.95, 0.78, 0.30)
LINK_COLOR = (0.20, 0.25, 0.35)
OPEN_COLOR = (0.20, 0.75, 0.35)
CLOSED_COLOR = (0.90, 0.20, 0.20)
BLADE_COLOR = (0.60, 0.63, 0.68)
SWEEP_COLOR = (0.25, 0.45, 0.85)

BLADE_RADIUS = 0.0008
"""m: radius of the tube drawn along a scalpel's blade."""

BLADE_DEPTH_FRACTION = 0.5
"""Fraction of the blade's length that a mouse press on the organ sinks below the point
clicked (the rest of the blade stands out toward the camera)."""

MIN_SURFACE_OPACITY = 0.1
"""Lowest surface opacity the panel's slider offers (below 1 costs depth-peeling passes)."""

HOME_DIRECTION = (0.3, 0.4, 1.0)
"""From the organ's centre toward the home view's camera: the front, a little above and right."""

TRANSPARENCY_PASSES = 4
"""Depth-peeling passes while the surface is see-through (polyscope's "pretty" mode)."""

LINK_RADIUS_FRACTION = 0.06
"""Drawn link radius as a fraction of the smallest sphere radius."""

XVFB_START_TIMEOUT_S = 10.0

INSTALL_HINT = (
    "install Mesa's EGL driver (Debian/Ubuntu: apt-get install libegl1 libegl-mesa0 "
    "libgl1-mesa-dri) or Xvfb (apt-get install xvfb), or run with DISPLAY set"
)

_xvfb: subprocess.Popen[bytes] | None = None


def import_polyscope() -> Any:
    """The polyscope module, or ViewerError saying how to install it."""
    try:
        import polyscope
    except ImportError as error:
        raise ViewerError(
            f"the viewer needs polyscope ({error}): pip install 'metacut[viewer]' "
            "(or pip install polyscope)"
        ) from None
    return polyscope


def has_display() -> bool:
    """Whether a window system is named in the environment (DISPLAY or WAYLAND_DISPLAY)."""
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def init_backend(*, offscreen: bool, window_size: tuple[int, int] = DEFAULT_WINDOW_SIZE) -> str:
    """Start polyscope on a backend that works here; returns what it started on.

    Idempotent: once polyscope runs, later calls only resize the window (if the size differs).

    Args:
        offscreen: render without showing a window (EGL, else a display, else Xvfb); False
            needs a display for a live window.
        window_size: (width, height) pixels of the window or the offscreen frame.

    Raises:
        ViewerError: polyscope is missing, or no backend can start (the message says which
            were tried, why they failed and what to install).
    """
    _check_window_size(window_size)
    ps = import_polyscope()
    if ps.is_initialized():
        _set_window_size(ps, window_size)
        return str(ps.get_render_engine_backend_name())
    ps.set_use_prefs_file(False)
    ps.set_program_name("metacut")
    ps.set_allow_headless_backends(True)
    ps.set_window_size(*window_size)  # before init: the window is made at this size
    failures: list[str] = []
    if offscreen:
        if _try_init(ps, "openGL3_egl", failures):
            return "EGL (offscreen)"
        if has_display() and _try_init(ps, "openGL3_glfw", failures):
            return f"window on display {os.environ.get('DISPLAY', '')}"
        display = _start_xvfb(window_size, failures)
        if display is not None and _try_init(ps, "openGL3_glfw", failures):
            return f"Xvfb display {display}"
        _settle(ps)
        raise ViewerError(
            "no display and no EGL/Xvfb: cannot render offscreen ("
            + "; ".join(failures)
            + f"); {INSTALL_HINT}"
        )
    if not has_display():
        _settle(ps)
        raise ViewerError(
            "no display for the live viewer (DISPLAY is not set): run it on a desktop or with "
            "DISPLAY set (ssh -X), or render one frame offscreen with --screenshot out.png"
        )
    if not _try_init(ps, "openGL3_glfw", failures):
        _settle(ps)
        raise ViewerError(
            f"cannot open a window on display {os.environ.get('DISPLAY', '')!r} ("
            + "; ".join(failures)
            + "); check DISPLAY and the OpenGL drivers, or use --screenshot out.png"
        )
    return f"window on display {os.environ.get('DISPLAY', '')}"


def _set_window_size(ps: Any, window_size: tuple[int, int]) -> None:
    """Resize only when the size differs: GLFW on X11 can wait forever for the resize event
    of a request that changes nothing (seen under Xvfb, which has no window manager)."""
    if tuple(ps.get_window_size()) != tuple(window_size):
        ps.set_window_size(*window_size)


def _check_window_size(window_size: tuple[int, int]) -> None:
    if (
        len(window_size) != 2
        or not all(isinstance(n, int) and not isinstance(n, bool) for n in window_size)
        or min(window_size) < 16
        or max(window_size) > 16384
    ):
        raise ViewerError(
            f"window_size must be (width, height) whole pixels in 16..16384, got {window_size!r}"
        )


def _try_init(ps: Any, backend: str, failures: list[str]) -> bool:
    """Try one polyscope backend, its console chatter captured; note why it failed."""
    with _captured_output() as captured:
        try:
            ps.init(backend)
        except RuntimeError as error:
            failure = error
        else:
            return True
    reason = _last_error_line(str(failure)) or _last_error_line(captured.text) or "failed"
    failures.append(f"{_BACKEND_NAMES.get(backend, backend)}: {reason}")
    return False


_BACKEND_NAMES = {"openGL3_egl": "EGL", "openGL3_glfw": "GLFW window"}


def _last_error_line(text: str) -> str:
    lines = [line for line in text.splitlines() if "ERROR" in line or "error" in line]
    if not lines:
        return ""
    line = lines[-1]
    for marker in ("[EXCEPTION]", "ERROR:", "[ERROR]"):
        line = line.split(marker)[-1]
    return line.replace("[polyscope]", "").strip()


def _settle(ps: Any) -> None:
    """After every real backend failed: start the mock one, so that polyscope's exit handler
    (which shuts polyscope down) does not print a trace when the process ends."""
    with _captured_output(), contextlib.suppress(RuntimeError):
        ps.init("openGL_mock")


class _Captured:
    text = ""


@contextlib.contextmanager
def _captured_output() -> Iterator[_Captured]:
    """Send what C and C++ code writes to stdout/stderr to a temporary file meanwhile."""
    captured = _Captured()
    try:
        saved = (os.dup(1), os.dup(2))
    except OSError:
        yield captured
        return
    with tempfile.TemporaryFile() as sink:
        _flush_all()
        os.dup2(sink.fileno(), 1)
        os.dup2(sink.fileno(), 2)
        try:
            yield captured
        finally:
            _flush_all()
            os.dup2(saved[0], 1)
            os.dup2(saved[1], 2)
            os.close(saved[0])
            os.close(saved[1])
            sink.seek(0)
            captured.text = sink.read().decode(errors="replace")


def _flush_all() -> None:
    import sys

    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):
            stream.flush()
    with contextlib.suppress(Exception):
        ctypes.CDLL(None).fflush(None)


def _start_xvfb(window_size: tuple[int, int], failures: list[str]) -> str | None:
    """Start a private Xvfb server and point DISPLAY at it; None (and a note) if not possible."""
    global _xvfb
    executable = shutil.which("Xvfb")
    if executable is None:
        failures.append("no DISPLAY set" if not has_display() else "the display did not work")
        failures.append("Xvfb: not installed")
        return None
    read_end, write_end = os.pipe()
    width, height = window_size
    try:
        process = subprocess.Popen(
            [
                executable,
                "-displayfd",
                str(write_end),
                "-screen",
                "0",
                f"{max(width, 640)}x{max(height, 480)}x24",
                "-nolisten",
                "tcp",
            ],
            pass_fds=(write_end,),
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
    except OSError as error:
        os.close(read_end)
        os.close(write_end)
        failures.append(f"Xvfb: cannot start ({error})")
        return None
    os.close(write_end)
    number = b""
    with os.fdopen(read_end, "rb") as pipe:
        while not number.endswith(b"\n"):
            ready, _, _ = select.select([pipe], [], [], XVFB_START_TIMEOUT_S)
            chunk = os.read(pipe.fileno(), 16) if ready else b""
            if not chunk:
                break
            number += chunk
    if not number.strip().isdigit():
        process.kill()
        process.wait()
        failures.append(f"Xvfb: did not start within {XVFB_START_TIMEOUT_S:g} s")
        return None
    _xvfb = process
    atexit.register(_stop_xvfb)
    display = f":{int(number)}"
    os.environ["DISPLAY"] = display
    return display


def _stop_xvfb() -> None:
    """At exit: close polyscope's window first (GLFW dies on a vanished X server), then Xvfb."""
    global _xvfb
    if _xvfb is not None:
        ps = import_polyscope()
        if ps.is_initialized():
            with _captured_output(), contextlib.suppress(RuntimeError):
                ps.shutdown()
        _xvfb.terminate()
        with contextlib.suppress(subprocess.TimeoutExpired):
            _xvfb.wait(timeout=5)
        _xvfb = None


class ViewerPolyscope(ViewerBase):
    """The organ in a polyscope window (or offscreen), updated every frame.

    Shows the skinned surface with its two materials (the capsule's texture and the cut faces'
    texture, side by side in one atlas; plain colours without them; opaque or see-through),
    the spheres at their radii and the links between material points (each toggled), the
    swept surfaces (toggled), the instruments (a grasper as a ball of its jaw radius, green
    open and red closed; a probe as a capsule; a scalpel as its blade, grey lifted and red
    pressed) and the table as polyscope's ground plane. Live, its panel has Play/Pause, Step
    and Reset, the toggles, the frame, time and stage timers, and the mouse's instrument
    (module docstring).

    Each structure is registered again only when its own counts change (the surface after a
    stroke's finish opens the skin and adds cut faces, the body when a stroke starts or ends);
    otherwise a frame only moves vertices and nodes.
    """

    def __init__(
        self,
        *,
        offscreen: bool = False,
        window_size: tuple[int, int] = DEFAULT_WINDOW_SIZE,
        show_surface: bool = True,
        show_spheres: bool = False,
        show_links: bool = False,
        show_sweeps: bool = False,
        surface_opacity: float = 1.0,
        paused: bool = False,
        grasper: Any | None = None,
        scalpel: Any | None = None,
        view_direction: tuple[float, float, float] | None = None,
    ) -> None:
        """Args:
        offscreen: render without a window (for :meth:`screenshot`); no GUI, always playing.
        window_size: (width, height) pixels.
        show_surface, show_spheres, show_links, show_sweeps: start with the surface /
            spheres / links / swept surfaces shown (hide the surface, or lower its opacity, to
            see what lies inside it).
        surface_opacity: in [MIN_SURFACE_OPACITY, 1]; below 1 the surface is see-through
            (depth-peeled transparency: cheap on a GPU, slow in software rendering).
        paused: start paused (live only).
        grasper, scalpel: the instruments of ``sim.tools`` the mouse may drive (T switches
            between them); None for both disables grab mode (a scenario drives the tools).
        view_direction: (3,) from the organ's centre toward the camera of the home view (its
            length does not matter); None: from the front, a little above and to the right.
        """
        _check_window_size(window_size)
        if not MIN_SURFACE_OPACITY <= surface_opacity <= 1.0:
            raise ViewerError(
                f"surface_opacity must be in [{MIN_SURFACE_OPACITY}, 1], got {surface_opacity!r}"
            )
        self.offscreen = offscreen
        self.window_size = window_size
        self.show_surface = show_surface
        self.show_spheres = show_spheres
        self.show_links = show_links
        self.show_sweeps = show_sweeps
        self.playing = not paused
        self.grasper = grasper
        self.scalpel = scalpel
        self.mouse_tool: ToolKind | None = next(iter(self._mouse_tools()), None)
        self.backend = ""
        self.grab_mode = False
        self.grip_latched = False
        self.message = ""
        self._ps: Any = None
        self._sim: Any = None
        self._scene: SceneArrays | None = None
        self._surface_faces: np.ndarray | None = None
        self._surface_vertex_count = -1
        self._body_counts: tuple[int, ...] = ()
        self._tool_kinds: tuple[ToolKind, ...] | None = None
        self._atlas_sources: tuple[np.ndarray | None, ...] = ()
        self._atlas: TextureAtlas | None = None
        self._sweeps = SweepView()
        self._step_once = False
        self._reset = False
        self._dragging = False
        self._drag_point: np.ndarray | None = None
        self._drag_normal: np.ndarray | None = None
        self.surface_opacity = float(surface_opacity)
        direction = np.array(HOME_DIRECTION if view_direction is None else view_direction, float)
        if direction.shape != (3,) or not np.isfinite(direction).all() or not direction.any():
            raise ViewerError(
                f"view_direction must be 3 finite numbers, not all 0, got {view_direction!r}"
            )
        self.view_direction = direction / np.linalg.norm(direction)

    # ViewerBase

    def begin(self, sim: Any) -> None:
        """Start polyscope (ViewerError if it cannot), register the organ and set the camera."""
        self.backend = init_backend(offscreen=self.offscreen, window_size=self.window_size)
        self._ps = import_polyscope()
        ps = self._ps
        ps.remove_all_structures()
        ps.set_up_dir("y_up")
        ps.set_front_dir("z_front")
        ps.set_transparency_render_passes(TRANSPARENCY_PASSES)
        ps.set_background_color((1.0, 1.0, 1.0))
        self._sim = sim
        self._surface_faces = None
        self._body_counts = ()
        self._tool_kinds = None
        self._sweeps = SweepView()
        scene = scene_of(sim)
        self._show(scene, sim)
        self._apply_visibility()
        self._set_table(scene.table_height)
        self._home_view()
        if not self.offscreen:
            ps.set_user_callback(self._gui)

    def update(self, sim: Any) -> None:
        """Draw ``sim``'s current frame; live, render it and handle the user's input."""
        self._sim = sim
        self._show(scene_of(sim), sim)
        if not self.offscreen:
            self._ps.frame_tick()

    def end(self) -> None:
        """Drop the callback and the structures (polyscope itself stays up for reuse)."""
        if self._ps is not None and self._ps.is_initialized():
            self._ps.clear_user_callback()
            self._ps.set_do_default_mouse_interaction(True)
            self._ps.remove_all_structures()
        self._sim = None

    def is_running(self) -> bool:
        """False once the window's close button was pressed."""
        if self.offscreen or self._ps is None:
            return True
        return not self._ps.window_requests_close()

    def requests(self) -> ViewerRequest:
        request = ViewerRequest.NONE
        if self._reset:
            request |= ViewerRequest.RESET
            self._reset = False
        if self.offscreen or self.playing or self._step_once:
            request |= ViewerRequest.STEP
            self._step_once = False
        return request

    def reset_done(self, sim: Any) -> None:
        """Let go of the mouse's instrument (a pressed scalpel lifts), unlatch the grip."""
        if self._dragging:
            self._release()
        self.grip_latched = False
        self.message = ""

    def step_failed(self, sim: Any, error: SimulationError) -> bool:
        """Live: pause and show the error in the panel (Reset starts over). Offscreen: raise."""
        if self.offscreen:
            return False
        self.playing = False
        self.message = f"step failed: {error}"
        return True

    # screenshots

    def screenshot(self, path: str | os.PathLike[str]) -> Path:
        """Render the current frame to a PNG (or whatever the suffix names) and return its path."""
        if self._ps is None:
            raise ViewerError("screenshot() needs begin(sim) first")
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        self._ps.screenshot(str(path), transparent_bg=False)
        if not path.is_file():
            raise ViewerError(f"{path}: polyscope wrote no image there; check the folder")
        return path

    # scene

    def _show(self, scene: SceneArrays, sim: Any) -> None:
        """Register each structure whose counts changed, move the others to this frame."""
        self._scene = scene
        if self._surface_changed(scene):
            self._register_surface(scene, sim)
        else:
            self._ps.get_surface_mesh(SURFACE_NAME).update_vertex_positions(scene.surface_vertices)
        counts = (
            scene.sphere_centers.shape[0],
            scene.point_positions.shape[0],
            scene.link_pairs.shape[0],
        )
        if counts != self._body_counts:
            self._body_counts = counts
            self._register_body(scene)
        else:
            self._sync_body(scene)
        kinds = tuple(tool.kind for tool in scene.instruments)
        if kinds != self._tool_kinds:
            self._tool_kinds = kinds
            self._register_instruments(scene)
        else:
            self._sync_instruments(scene)
        self._show_sweeps(sim)

    def _surface_changed(self, scene: SceneArrays) -> bool:
        """Whether the surface's topology differs from the registered one (the same faces
        array, as a simulation hands out until a stroke's finish replaces it, is unchanged)."""
        registered = self._surface_faces
        faces = scene.surface_faces
        if registered is None or scene.surface_vertices.shape[0] != self._surface_vertex_count:
            return True
        if faces is registered:
            return False
        return faces.shape != registered.shape or not np.array_equal(faces, registered)

    def _register_surface(self, scene: SceneArrays, sim: Any) -> None:
        """Register the surface with its materials: textured through one atlas of the capsule
        and cut images when the surface has corner UVs, else a plain colour per material."""
        self._surface_faces = scene.surface_faces
        self._surface_vertex_count = scene.surface_vertices.shape[0]
        face_count = scene.surface_faces.shape[0]
        mesh = self._ps.register_surface_mesh(
            SURFACE_NAME, scene.surface_vertices, scene.surface_faces, smooth_shade=True
        )
        mesh.set_back_face_policy("custom")
        mesh.set_back_face_color((0.55, 0.20, 0.20))
        materials = face_materials(sim, face_count)
        corner_uvs = sim.surface_corner_uvs()
        if corner_uvs is not None and corner_uvs.shape == (face_count, 3, 2):
            atlas = self._surface_atlas(sim)
            uvs = atlas_corner_uvs(atlas, corner_uvs, materials)
            mesh.add_parameterization_quantity("uv", uvs, defined_on="corners", enabled=False)
            mesh.add_color_quantity(
                "texture",
                atlas.image,
                defined_on="texture",
                param_name="uv",
                image_origin="upper_left",
                enabled=True,
            )
        else:
            mesh.add_color_quantity(
                "material", MATERIAL_COLORS[materials], defined_on="faces", enabled=True
            )
        mesh.set_enabled(self.show_surface)
        mesh.set_transparency(self.surface_opacity)

    def _surface_atlas(self, sim: Any) -> TextureAtlas:
        """The atlas of ``sim``'s capsule and cut images, kept while they are the same arrays
        (a stroke's finish keeps the images, so re-registering the surface reuses it)."""
        sources = tuple(sim.surface_textures())
        if self._atlas is None or not all(
            new is old for new, old in zip(sources, self._atlas_sources, strict=True)
        ):
            self._atlas = texture_atlas(material_images(sources))
            self._atlas_sources = sources
        return self._atlas

    def _register_body(self, scene: SceneArrays) -> None:
        ps = self._ps
        spheres = ps.register_point_cloud(
            SPHERES_NAME, scene.sphere_centers, color=SPHERE_COLOR, enabled=self.show_spheres
        )
        spheres.add_scalar_quantity("radius", scene.sphere_radii)
        spheres.set_point_radius_quantity("radius", autoscale=False)
        spheres.add_color_quantity(
            "sphere", sphere_colors(scene.sphere_centers.shape[0]), enabled=True
        )
        links = ps.register_curve_network(
            LINKS_NAME,
            scene.point_positions,
            scene.link_pairs,
            color=LINK_COLOR,
            enabled=self.show_links,
        )
        if scene.sphere_radii.size:
            links.set_radius(LINK_RADIUS_FRACTION * float(scene.sphere_radii.min()), relative=False)

    def _sync_body(self, scene: SceneArrays) -> None:
        ps = self._ps
        if self.show_spheres:
            spheres = ps.get_point_cloud(SPHERES_NAME)
            spheres.update_point_positions(scene.sphere_centers)
            spheres.add_scalar_quantity("radius", scene.sphere_radii)
            spheres.set_point_radius_quantity("radius", autoscale=False)
        if self.show_links:
            ps.get_curve_network(LINKS_NAME).update_node_positions(scene.point_positions)

    def _register_instruments(self, scene: SceneArrays) -> None:
        ps = self._ps
        if ps.has_point_cloud(TOOLS_NAME):
            ps.remove_point_cloud(TOOLS_NAME)
        for name in (SHAFTS_NAME, SCALPEL_NAME):
            if ps.has_curve_network(name):
                ps.remove_curve_network(name)
        tools = _held_tools(scene)
        if tools:
            cloud = ps.register_point_cloud(TOOLS_NAME, np.array([tool.position for tool in tools]))
            cloud.add_scalar_quantity("radius", np.array([tool.radius for tool in tools]))
            cloud.set_point_radius_quantity("radius", autoscale=False)
            cloud.add_color_quantity("state", _tool_colors(tools), enabled=True)
        probes = _tools_of(scene, ToolKind.PROBE)
        if probes:
            nodes = _shaft_nodes(probes)
            edges = np.arange(nodes.shape[0]).reshape(-1, 2)
            shafts = ps.register_curve_network(SHAFTS_NAME, nodes, edges, color=OPEN_COLOR)
            shafts.set_radius(float(probes[0].radius), relative=False)
        scalpels = _tools_of(scene, ToolKind.SCALPEL)
        if scalpels:
            blades = ps.register_curve_network(
                SCALPEL_NAME, _blade_nodes(scalpels), _blade_edges(scalpels)
            )
            blades.set_radius(BLADE_RADIUS, relative=False)
            blades.add_color_quantity(
                "state", _blade_colors(scalpels), defined_on="nodes", enabled=True
            )

    def _sync_instruments(self, scene: SceneArrays) -> None:
        ps = self._ps
        tools = _held_tools(scene)
        if tools:
            cloud = ps.get_point_cloud(TOOLS_NAME)
            cloud.update_point_positions(np.array([tool.position for tool in tools]))
            cloud.add_color_quantity("state", _tool_colors(tools), enabled=True)
        probes = _tools_of(scene, ToolKind.PROBE)
        if probes:
            ps.get_curve_network(SHAFTS_NAME).update_node_positions(_shaft_nodes(probes))
        scalpels = _tools_of(scene, ToolKind.SCALPEL)
        if scalpels:
            blades = ps.get_curve_network(SCALPEL_NAME)
            blades.update_node_positions(_blade_nodes(scalpels))
            blades.add_color_quantity(
                "state", _blade_colors(scalpels), defined_on="nodes", enabled=True
            )

    def _show_sweeps(self, sim: Any) -> None:
        """The swept surfaces mapped into the world (only while shown: the mapping costs)."""
        ps = self._ps
        vertices = self._sweeps.world_vertices(sim) if self.show_sweeps else np.zeros((0, 3))
        if ps.has_surface_mesh(SWEEPS_NAME):
            mesh = ps.get_surface_mesh(SWEEPS_NAME)
            if vertices.shape[0] and mesh.n_vertices() == vertices.shape[0]:
                mesh.update_vertex_positions(vertices)
                return
            ps.remove_surface_mesh(SWEEPS_NAME)
        if not vertices.shape[0]:
            return
        faces = np.arange(vertices.shape[0], dtype=np.int64).reshape(-1, 3)
        mesh = ps.register_surface_mesh(SWEEPS_NAME, vertices, faces, color=SWEEP_COLOR)
        mesh.set_edge_width(1.0)
        mesh.set_back_face_policy("identical")

    def _apply_visibility(self) -> None:
        ps = self._ps
        see_through = self.show_surface and self.surface_opacity < 1.0
        # depth-peeled transparency only while it shows: each peel is another render pass
        ps.set_transparency_mode("pretty" if see_through else "none")
        mesh = ps.get_surface_mesh(SURFACE_NAME)
        mesh.set_enabled(self.show_surface)
        mesh.set_transparency(self.surface_opacity)
        ps.get_point_cloud(SPHERES_NAME).set_enabled(self.show_spheres)
        ps.get_curve_network(LINKS_NAME).set_enabled(self.show_links)
        if self._scene is not None:
            self._sync_body(self._scene)
        if self._sim is not None:
            self._show_sweeps(self._sim)

    def _set_table(self, height: float | None) -> None:
        ps = self._ps
        if height is None:
            ps.set_ground_plane_mode("shadow_only")
            ps.set_ground_plane_height_mode("automatic")
        else:
            ps.set_ground_plane_mode("tile")
            ps.set_ground_plane_height_mode("manual")
            ps.set_ground_plane_height(float(height))

    def _home_view(self) -> None:
        """Look at the organ along ``view_direction`` (from the front, a little above and to
        the right, by default)."""
        assert self._scene is not None
        vertices = self._scene.surface_vertices
        low, high = vertices.min(axis=0), vertices.max(axis=0)
        center = 0.5 * (low + high)
        diagonal = float(np.linalg.norm(high - low)) or 1.0
        self._ps.look_at(tuple(center + 1.0 * diagonal * self.view_direction), tuple(center))

    # live GUI (called by polyscope inside frame_tick)

    def _gui(self) -> None:
        import polyscope.imgui as psim

        sim = self._sim
        if sim is None:
            return
        io = psim.GetIO()
        if not io.WantCaptureKeyboard:
            self._keys(psim)
        if psim.Button("Pause" if self.playing else "Play"):
            self.playing = not self.playing
        psim.SameLine()
        if psim.Button("Step"):
            self._step_once = True
            self.playing = False
        psim.SameLine()
        if psim.Button("Reset"):
            self._reset = True
        changed_surface, self.show_surface = psim.Checkbox("surface (O)", self.show_surface)
        psim.SameLine()
        changed_spheres, self.show_spheres = psim.Checkbox("spheres (S)", self.show_spheres)
        psim.SameLine()
        changed_links, self.show_links = psim.Checkbox("links (L)", self.show_links)
        psim.SameLine()
        changed_sweeps, self.show_sweeps = psim.Checkbox("swept surfaces (W)", self.show_sweeps)
        changed_opacity, self.surface_opacity = psim.SliderFloat(
            "surface opacity", self.surface_opacity, MIN_SURFACE_OPACITY, 1.0
        )
        if changed_surface or changed_spheres or changed_links or changed_sweeps or changed_opacity:
            self._apply_visibility()
        tools = self._mouse_tools()
        if tools:
            changed, grab = psim.Checkbox("drive with the mouse (G)", self.grab_mode)
            if changed:
                self._set_grab_mode(grab)
            for kind in tools:
                psim.SameLine()
                if psim.RadioButton(TOOL_NAMES[kind], self.mouse_tool == kind):
                    self._select_tool(kind)
            if len(tools) > 1:
                psim.SameLine()
                psim.TextUnformatted("(T)")
            if self.grasper is not None and self.mouse_tool == ToolKind.GRASPER:
                psim.SameLine()
                _, self.grip_latched = psim.Checkbox("latch grip (C)", self.grip_latched)
        psim.Separator()
        psim.TextUnformatted(f"frame {sim.frame}   t = {sim.time:.3f} s")
        timers = getattr(sim, "timers", {}) or {}
        total = sum(timers.values())
        parts = "  ".join(f"{name} {ms:.1f}" for name, ms in timers.items())
        psim.TextUnformatted(f"ms: {parts}  (total {total:.1f})")
        if self.grasper is not None:
            psim.TextUnformatted(f"grasper force {np.linalg.norm(_tool_force(self.grasper)):.3f} N")
        if self.scalpel is not None:
            psim.TextUnformatted(self._scalpel_status(sim))
        if self.message:
            psim.TextUnformatted(self.message)
        if tools and self.grab_mode and not io.WantCaptureMouse:
            self._mouse(psim, io)

    def _scalpel_status(self, sim: Any) -> str:
        scalpel = self.scalpel
        if scalpel.is_pressed:
            force = np.linalg.norm(_tool_force(scalpel))
            return f"scalpel pressed: cutting, resistance {force:.3f} N"
        if getattr(sim, "finishing", False):
            return "scalpel lifted: finishing the cut"
        return "scalpel lifted"

    def _keys(self, psim: Any) -> None:
        if psim.IsKeyPressed(psim.ImGuiKey_Space):
            self.playing = not self.playing
        if psim.IsKeyPressed(psim.ImGuiKey_N):
            self._step_once = True
            self.playing = False
        if psim.IsKeyPressed(psim.ImGuiKey_R):
            self._reset = True
        toggles = (
            (psim.ImGuiKey_O, "show_surface"),
            (psim.ImGuiKey_S, "show_spheres"),
            (psim.ImGuiKey_L, "show_links"),
            (psim.ImGuiKey_W, "show_sweeps"),
        )
        for key, name in toggles:
            if psim.IsKeyPressed(key):
                setattr(self, name, not getattr(self, name))
                self._apply_visibility()
        if not self._mouse_tools():
            return
        if psim.IsKeyPressed(psim.ImGuiKey_G):
            self._set_grab_mode(not self.grab_mode)
        if psim.IsKeyPressed(psim.ImGuiKey_T):
            self._next_tool()
        if self.grasper is not None and psim.IsKeyPressed(psim.ImGuiKey_C):
            self.grip_latched = not self.grip_latched
            if self.grip_latched:
                self.grasper.close()
            elif not (self._dragging and self.mouse_tool == ToolKind.GRASPER):
                self.grasper.open()

    # the mouse's instrument

    def _mouse_tools(self) -> list[ToolKind]:
        """The kinds of instrument the mouse can drive, in the order T steps through them."""
        held = ((ToolKind.GRASPER, self.grasper), (ToolKind.SCALPEL, self.scalpel))
        return [kind for kind, tool in held if tool is not None]

    def _select_tool(self, kind: ToolKind) -> None:
        """Drive ``kind`` with the mouse from now on (the one held till now is let go)."""
        if kind not in self._mouse_tools():
            raise ViewerError(f"no {TOOL_NAMES[kind]} to drive with the mouse in this view")
        if kind != self.mouse_tool and self._dragging:
            self._release()
        self.mouse_tool = kind

    def _next_tool(self) -> None:
        tools = self._mouse_tools()
        at = tools.index(self.mouse_tool) if self.mouse_tool in tools else -1
        self._select_tool(tools[(at + 1) % len(tools)])

    def _tool(self) -> Any:
        return self.scalpel if self.mouse_tool == ToolKind.SCALPEL else self.grasper

    def _set_grab_mode(self, on: bool) -> None:
        self.grab_mode = on
        self._ps.set_do_default_mouse_interaction(not on)
        if not on and self._dragging:
            self._release()

    def _mouse(self, psim: Any, io: Any) -> None:
        """Grab mode: press to take hold of the instrument (see :meth:`_press`), drag in the
        plane through its tip facing the camera, release to let go."""
        mouse = (float(io.MousePos[0]), float(io.MousePos[1]))
        if psim.IsMouseClicked(psim.ImGuiMouseButton_Left):
            self._press(mouse)
        elif self._dragging and psim.IsMouseDown(psim.ImGuiMouseButton_Left):
            target = self._drag_target(mouse)
            if target is not None:
                self._tool().move_to(target)
        elif self._dragging and psim.IsMouseReleased(psim.ImGuiMouseButton_Left):
            self._release()

    def _press(self, mouse: tuple[float, float]) -> None:
        """The grasper moves to the organ point under the cursor (if any) and closes. The
        scalpel, over the organ, turns its blade along the ray under the cursor, sinks its tip
        ``BLADE_DEPTH_FRACTION`` of its length below that point and presses (off the organ it
        presses where it is)."""
        ps = self._ps
        hit = ps.pick(screen_coords=mouse)
        point = None
        if hit.is_hit and hit.structure_name == SURFACE_NAME:
            point = np.asarray(hit.position, dtype=np.float64)
        self._drag_normal = np.asarray(ps.get_view_camera_parameters().get_look_dir(), dtype=float)
        tool = self._tool()
        if self.mouse_tool == ToolKind.SCALPEL:
            target = np.asarray(tool.position, dtype=np.float64)
            if point is not None:
                ray = np.asarray(ps.screen_coords_to_world_ray(mouse), dtype=np.float64)
                ray /= np.linalg.norm(ray)
                target = point + BLADE_DEPTH_FRACTION * float(tool.length) * ray
                tool.move_to(target, rotation=blade_rotation(-ray, np.asarray(tool.rotation)))
            try:
                tool.press()
            except SimulationError as error:
                self.message = f"the scalpel cannot cut here: {error}"
                return
        else:
            target = np.asarray(tool.position, dtype=np.float64) if point is None else point
            tool.move_to(target)
            tool.close()
        self._drag_point = target
        self._dragging = True

    def _drag_target(self, mouse: tuple[float, float]) -> np.ndarray | None:
        """Where the ray under the cursor meets the drag plane (None if it runs parallel)."""
        assert self._drag_point is not None and self._drag_normal is not None
        ps = self._ps
        origin = np.asarray(ps.get_view_camera_parameters().get_position(), dtype=np.float64)
        direction = np.asarray(ps.screen_coords_to_world_ray(mouse), dtype=np.float64)
        return ray_plane_intersection(origin, direction, self._drag_point, self._drag_normal)

    def _release(self) -> None:
        """Let go: the scalpel lifts (its cut finishes over the coming frames), the grasper
        opens unless its grip is latched."""
        self._dragging = False
        if self.mouse_tool == ToolKind.SCALPEL:
            try:
                self.scalpel.lift(wait=False)
            except SimulationError as error:
                self.message = f"the cut could not finish: {error}"
        elif not self.grip_latched:
            self.grasper.open()


def ray_plane_intersection(
    origin: np.ndarray, direction: np.ndarray, point: np.ndarray, normal: np.ndarray
) -> np.ndarray | None:
    """Where the ray ``origin + t direction`` (t >= 0) meets the plane through ``point`` with
    ``normal``; None when it runs parallel to the plane or points away from it."""
    denominator = float(np.dot(direction, normal))
    if abs(denominator) < 1e-12:
        return None
    t = float(np.dot(point - origin, normal)) / denominator
    if t < 0.0:
        return None
    return origin + t * direction


def sphere_colors(count: int) -> np.ndarray:
    """(count, 3) float64 muted colours, one per sphere, so that neighbours differ (fixed)."""
    hues = np.mod(np.arange(count) * 0.618033988749895, 1.0)
    value = 0.75 + 0.2 * np.mod(np.arange(count) * 0.37, 1.0)
    rgb = np.clip(
        np.abs(np.mod(hues[:, None] * 6.0 + np.array([0.0, 4.0, 2.0]), 6.0) - 3.0) - 1.0, 0, 1
    )
    return value[:, None] * (1.0 - 0.45 * (1.0 - rgb))


def blade_rotation(axis: np.ndarray, previous: np.ndarray) -> np.ndarray:
    """(3, 3) tool frame (columns x, y, z) whose +y is ``axis`` (the blade from its tip to its
    back end) and whose z is the ``previous`` frame's z made perpendicular to it (its x where
    the z runs along ``axis``), so the edge (-z) keeps facing the same way as far as it can."""
    y = np.asarray(axis, dtype=np.float64)
    y = y / np.linalg.norm(y)
    z = previous[:, 2] - float(np.dot(previous[:, 2], y)) * y
    if np.linalg.norm(z) < 1e-6:
        z = previous[:, 0] - float(np.dot(previous[:, 0], y)) * y
    z /= np.linalg.norm(z)
    return np.column_stack([np.cross(y, z), y, z])


def _held_tools(scene: SceneArrays) -> list[InstrumentView]:
    """The graspers and probes (drawn as balls at their tips)."""
    return [tool for tool in scene.instruments if tool.kind != ToolKind.SCALPEL]


def _tools_of(scene: SceneArrays, kind: ToolKind) -> list[InstrumentView]:
    return [tool for tool in scene.instruments if tool.kind == kind]


def _shaft_nodes(probes: list[InstrumentView]) -> np.ndarray:
    return np.array([[tool.position, tool.shaft_end()] for tool in probes]).reshape(-1, 3)


def _blade_nodes(scalpels: list[InstrumentView]) -> np.ndarray:
    return np.concatenate([tool.blade for tool in scalpels])


def _blade_edges(scalpels: list[InstrumentView]) -> np.ndarray:
    """(E, 2) consecutive samples of each blade joined."""
    edges, first = [], 0
    for tool in scalpels:
        count = tool.blade.shape[0]
        run = np.arange(first, first + count - 1)
        edges.append(np.stack([run, run + 1], axis=1))
        first += count
    return np.concatenate(edges)


def _blade_colors(scalpels: list[InstrumentView]) -> np.ndarray:
    """(N, 3) per blade sample: red while its scalpel is pressed, steel grey lifted."""
    return np.concatenate(
        [
            np.tile(CLOSED_COLOR if tool.pressed else BLADE_COLOR, (tool.blade.shape[0], 1))
            for tool in scalpels
        ]
    )


def _tool_colors(tools: list[InstrumentView]) -> np.ndarray:
    return np.array(
        [CLOSED_COLOR if tool.closed else OPEN_COLOR for tool in tools], dtype=np.float64
    )


def _tool_force(tool: Any) -> np.ndarray:
    """(3,) N on ``tool`` over the last frame; zero before the first step has measured one."""
    try:
        return np.asarray(tool.force, dtype=np.float64)
    except IndexError:
        return np.zeros(3)


def save_screenshot(
    sim: Any,
    path: str | os.PathLike[str],
    *,
    window_size: tuple[int, int] = DEFAULT_WINDOW_SIZE,
    show_surface: bool = True,
    show_spheres: bool = False,
    show_links: bool = False,
    show_sweeps: bool = False,
    surface_opacity: float = 1.0,
    view_direction: tuple[float, float, float] | None = None,
) -> Path:
    """Render ``sim``'s current frame offscreen to ``path`` (PNG) and return the path
    (``view_direction``: as for :class:`ViewerPolyscope`).

    Raises:
        ViewerError: polyscope is missing or no offscreen backend can be had (see
            :func:`init_backend`).
    """
    viewer = ViewerPolyscope(
        offscreen=True,
        window_size=window_size,
        show_surface=show_surface,
        show_spheres=show_spheres,
        show_links=show_links,
        show_sweeps=show_sweeps,
        surface_opacity=surface_opacity,
        view_direction=view_direction,
    )
    viewer.begin(sim)
    try:
        viewer.update(sim)
        return viewer.screenshot(path)
    finally:
        viewer.end()
