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
surface, S spheres, L links, G grab mode; a slider sets the surface's opacity. In grab mode the
left mouse button grasps: pressing it over the organ moves the grasper to the point under the
cursor and closes the jaws, dragging moves the grasper in the plane through it facing the
camera, releasing opens the jaws (C latches them closed). Outside grab mode the mouse turns,
pans and zooms the camera as usual in polyscope.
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
from metacut.viewer.viewer import (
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

SPHERE_COLOR = (0.95, 0.78, 0.30)
LINK_COLOR = (0.20, 0.25, 0.35)
OPEN_COLOR = (0.20, 0.75, 0.35)
CLOSED_COLOR = (0.90, 0.20, 0.20)
PLAIN_SURFACE_COLOR = (0.80, 0.45, 0.42)
MIN_SURFACE_OPACITY = 0.1
"""Lowest surface opacity the panel's slider offers (below 1 costs depth-peeling passes)."""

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

    Shows the skinned surface with its texture (plain colour without one; opaque or
    see-through), the spheres at their radii and the links between material points (each
    toggled), the instruments (a
    grasper as a ball of its jaw radius, green open and red closed; a probe as a capsule) and
    the table as polyscope's ground plane. Live, its panel has Play/Pause, Step and Reset, the
    toggles, the frame, time and stage timers, and the grab mode (module docstring).
    """

    def __init__(
        self,
        *,
        offscreen: bool = False,
        window_size: tuple[int, int] = DEFAULT_WINDOW_SIZE,
        show_surface: bool = True,
        show_spheres: bool = False,
        show_links: bool = False,
        surface_opacity: float = 1.0,
        paused: bool = False,
        grasper: Any | None = None,
    ) -> None:
        """Args:
        offscreen: render without a window (for :meth:`screenshot`); no GUI, always playing.
        window_size: (width, height) pixels.
        show_surface, show_spheres, show_links: start with the surface / spheres / links
            shown (hide the surface to see all the spheres or the links inside it).
        surface_opacity: in [MIN_SURFACE_OPACITY, 1]; below 1 the surface is see-through
            (depth-peeled transparency: cheap on a GPU, slow in software rendering).
        paused: start paused (live only).
        grasper: the instrument grab mode moves (a grasper of ``sim.tools``); None
            disables grab mode (a scenario drives the tools).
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
        self.playing = not paused
        self.grasper = grasper
        self.backend = ""
        self.grab_mode = False
        self.grip_latched = False
        self.message = ""
        self._ps: Any = None
        self._sim: Any = None
        self._scene: SceneArrays | None = None
        self._counts: tuple[int, ...] = ()
        self._step_once = False
        self._reset = False
        self._dragging = False
        self._drag_point: np.ndarray | None = None
        self._drag_normal: np.ndarray | None = None
        self.surface_opacity = float(surface_opacity)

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
        self._register(scene_of(sim), sim)
        self._home_view()
        if not self.offscreen:
            ps.set_user_callback(self._gui)

    def update(self, sim: Any) -> None:
        """Draw ``sim``'s current frame; live, render it and handle the user's input."""
        self._sim = sim
        scene = scene_of(sim)
        if self._structure_counts(scene) != self._counts:
            self._register(scene, sim)
        else:
            self._sync(scene)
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
        self._dragging = False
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

    def _structure_counts(self, scene: SceneArrays) -> tuple[int, ...]:
        return (
            scene.surface_vertices.shape[0],
            scene.surface_faces.shape[0],
            scene.sphere_centers.shape[0],
            scene.point_positions.shape[0],
            scene.link_pairs.shape[0],
            len(scene.instruments),
        )

    def _register(self, scene: SceneArrays, sim: Any) -> None:
        """(Re-)register every structure (at begin, and after the topology changed)."""
        ps = self._ps
        ps.remove_all_structures()
        self._counts = self._structure_counts(scene)
        self._scene = scene
        mesh = ps.register_surface_mesh(
            SURFACE_NAME, scene.surface_vertices, scene.surface_faces, smooth_shade=True
        )
        mesh.set_back_face_policy("custom")
        mesh.set_back_face_color((0.55, 0.20, 0.20))
        surface = _organ_surface(sim)
        corner_uvs = None if surface is None else surface.corner_uvs
        texture = None if surface is None else surface.texture
        if (
            corner_uvs is not None
            and texture is not None
            and corner_uvs.shape[0] == scene.surface_faces.shape[0]
        ):
            mesh.add_parameterization_quantity(
                "uv", corner_uvs.reshape(-1, 2), defined_on="corners", enabled=False
            )
            mesh.add_color_quantity(
                "texture",
                texture[..., :3].astype(np.float32) / 255.0,
                defined_on="texture",
                param_name="uv",
                image_origin="upper_left",
                enabled=True,
            )
        else:
            mesh.set_color(PLAIN_SURFACE_COLOR)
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
        self._register_instruments(scene)
        self._apply_visibility()
        self._set_table(scene.table_height)

    def _register_instruments(self, scene: SceneArrays) -> None:
        ps = self._ps
        tools = scene.instruments
        if not tools:
            return
        positions = np.array([tool.position for tool in tools])
        cloud = ps.register_point_cloud(TOOLS_NAME, positions)
        cloud.add_scalar_quantity("radius", np.array([tool.radius for tool in tools]))
        cloud.set_point_radius_quantity("radius", autoscale=False)
        cloud.add_color_quantity("state", _tool_colors(tools), enabled=True)
        probes = [tool for tool in tools if tool.kind == ToolKind.PROBE]
        if probes:
            nodes = np.array([[tool.position, tool.shaft_end()] for tool in probes]).reshape(-1, 3)
            edges = np.arange(nodes.shape[0]).reshape(-1, 2)
            shafts = ps.register_curve_network(SHAFTS_NAME, nodes, edges, color=OPEN_COLOR)
            shafts.set_radius(float(probes[0].radius), relative=False)

    def _sync(self, scene: SceneArrays) -> None:
        """Move the registered structures to this frame's arrays."""
        ps = self._ps
        self._scene = scene
        ps.get_surface_mesh(SURFACE_NAME).update_vertex_positions(scene.surface_vertices)
        if self.show_spheres:
            spheres = ps.get_point_cloud(SPHERES_NAME)
            spheres.update_point_positions(scene.sphere_centers)
            spheres.add_scalar_quantity("radius", scene.sphere_radii)
            spheres.set_point_radius_quantity("radius", autoscale=False)
        if self.show_links:
            ps.get_curve_network(LINKS_NAME).update_node_positions(scene.point_positions)
        tools = scene.instruments
        if tools:
            cloud = ps.get_point_cloud(TOOLS_NAME)
            cloud.update_point_positions(np.array([tool.position for tool in tools]))
            cloud.add_color_quantity("state", _tool_colors(tools), enabled=True)
            probes = [tool for tool in tools if tool.kind == ToolKind.PROBE]
            if probes:
                nodes = np.array([[tool.position, tool.shaft_end()] for tool in probes])
                ps.get_curve_network(SHAFTS_NAME).update_node_positions(nodes.reshape(-1, 3))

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
            self._sync(self._scene)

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
        """Look at the organ from the front, from a little above and to the right."""
        assert self._scene is not None
        vertices = self._scene.surface_vertices
        low, high = vertices.min(axis=0), vertices.max(axis=0)
        center = 0.5 * (low + high)
        diagonal = float(np.linalg.norm(high - low)) or 1.0
        direction = np.array([0.3, 0.4, 1.0])
        direction /= np.linalg.norm(direction)
        self._ps.look_at(tuple(center + 1.0 * diagonal * direction), tuple(center))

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
        changed_opacity, self.surface_opacity = psim.SliderFloat(
            "surface opacity", self.surface_opacity, MIN_SURFACE_OPACITY, 1.0
        )
        if changed_surface or changed_spheres or changed_links or changed_opacity:
            self._apply_visibility()
        if self.grasper is not None:
            changed, grab = psim.Checkbox("grab with the mouse (G)", self.grab_mode)
            if changed:
                self._set_grab_mode(grab)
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
        if self.message:
            psim.TextUnformatted(self.message)
        if self.grasper is not None and self.grab_mode and not io.WantCaptureMouse:
            self._mouse(psim, io)

    def _keys(self, psim: Any) -> None:
        if psim.IsKeyPressed(psim.ImGuiKey_Space):
            self.playing = not self.playing
        if psim.IsKeyPressed(psim.ImGuiKey_N):
            self._step_once = True
            self.playing = False
        if psim.IsKeyPressed(psim.ImGuiKey_R):
            self._reset = True
        if psim.IsKeyPressed(psim.ImGuiKey_O):
            self.show_surface = not self.show_surface
            self._apply_visibility()
        if psim.IsKeyPressed(psim.ImGuiKey_S):
            self.show_spheres = not self.show_spheres
            self._apply_visibility()
        if psim.IsKeyPressed(psim.ImGuiKey_L):
            self.show_links = not self.show_links
            self._apply_visibility()
        if self.grasper is not None:
            if psim.IsKeyPressed(psim.ImGuiKey_G):
                self._set_grab_mode(not self.grab_mode)
            if psim.IsKeyPressed(psim.ImGuiKey_C):
                self.grip_latched = not self.grip_latched
                if self.grip_latched:
                    self.grasper.close()
                elif not self._dragging:
                    self.grasper.open()

    def _set_grab_mode(self, on: bool) -> None:
        self.grab_mode = on
        self._ps.set_do_default_mouse_interaction(not on)
        if not on and self._dragging:
            self._release()

    def _mouse(self, psim: Any, io: Any) -> None:
        """Grab mode: press to grasp (at the organ point under the cursor, if any), drag in the
        plane through the grasper facing the camera, release to let go."""
        ps = self._ps
        mouse = (float(io.MousePos[0]), float(io.MousePos[1]))
        if psim.IsMouseClicked(psim.ImGuiMouseButton_Left):
            target = np.asarray(self.grasper.position, dtype=np.float64)
            hit = ps.pick(screen_coords=mouse)
            if hit.is_hit and hit.structure_name == SURFACE_NAME:
                target = np.asarray(hit.position, dtype=np.float64)
            camera = ps.get_view_camera_parameters()
            self._drag_point = target
            self._drag_normal = np.asarray(camera.get_look_dir(), dtype=np.float64)
            self._dragging = True
            self.grasper.move_to(target)
            self.grasper.close()
        elif self._dragging and psim.IsMouseDown(psim.ImGuiMouseButton_Left):
            target = self._drag_target(mouse)
            if target is not None:
                self.grasper.move_to(target)
        elif self._dragging and psim.IsMouseReleased(psim.ImGuiMouseButton_Left):
            self._release()

    def _drag_target(self, mouse: tuple[float, float]) -> np.ndarray | None:
        """Where the ray under the cursor meets the drag plane (None if it runs parallel)."""
        assert self._drag_point is not None and self._drag_normal is not None
        ps = self._ps
        origin = np.asarray(ps.get_view_camera_parameters().get_position(), dtype=np.float64)
        direction = np.asarray(ps.screen_coords_to_world_ray(mouse), dtype=np.float64)
        return ray_plane_intersection(origin, direction, self._drag_point, self._drag_normal)

    def _release(self) -> None:
        self._dragging = False
        if not self.grip_latched:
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


def _tool_colors(tools: tuple[Any, ...]) -> np.ndarray:
    return np.array(
        [CLOSED_COLOR if tool.closed else OPEN_COLOR for tool in tools], dtype=np.float64
    )


def _tool_force(tool: Any) -> np.ndarray:
    """(3,) N on ``tool`` over the last frame; zero before the first step has measured one."""
    try:
        return np.asarray(tool.force, dtype=np.float64)
    except IndexError:
        return np.zeros(3)


def _organ_surface(sim: Any) -> Any | None:
    """The organ's SurfaceMesh (for UVs and texture), if the simulation exposes it."""
    organ = getattr(sim, "organ", None)
    return getattr(organ, "surface", None)


def save_screenshot(
    sim: Any,
    path: str | os.PathLike[str],
    *,
    window_size: tuple[int, int] = DEFAULT_WINDOW_SIZE,
    show_surface: bool = True,
    show_spheres: bool = False,
    show_links: bool = False,
    surface_opacity: float = 1.0,
) -> Path:
    """Render ``sim``'s current frame offscreen to ``path`` (PNG) and return the path.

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
        surface_opacity=surface_opacity,
    )
    viewer.begin(sim)
    try:
        viewer.update(sim)
        return viewer.screenshot(path)
    finally:
        viewer.end()
