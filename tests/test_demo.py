"""``metacut demo``: the scripted dissection end to end, in a fresh process as the README runs it.

One run of the full-size default organ (module fixture, about 30-50 s here) is checked for its
files, its metrics and the outcome: two pieces of the organ's mass, the cut-off lobe on the
table below where the grasper let it go. Without a renderer the demo says so and draws nothing.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import trimesh
from PIL import Image

import metacut
from metacut.demo import CUT_ORGAN_FILE, METRICS_FILE, RENDER_SIZE, SHOTS, _Renderer

STAGES = {"instruments", "solver", "skinning", "finishing"}
FRAME_KEYS = {
    "frame",
    "time_s",
    "frame_ms",
    "stage_ms",
    "spheres",
    "points",
    "surface_vertices",
    "surface_faces",
    "cut_faces",
    "grasped_points",
    "blade_pressed",
    "strokes_finished",
}
TOTAL_KEYS = {"pieces", "mass_kg", "volume_m3", "rest_volume_m3", "pieces_without_surface"}


@pytest.fixture(scope="module")
def demo(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, Any], str]:
    """The output folder, its metrics.json and what the command printed."""
    out = tmp_path_factory.mktemp("demo") / "out"
    result = subprocess.run(
        [sys.executable, "-m", "metacut", "demo", "--out", str(out)],
        capture_output=True, text=True, timeout=600, check=False,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    return out, json.loads((out / METRICS_FILE).read_text()), result.stdout


@pytest.mark.slow
def test_every_file_is_written(demo: tuple[Path, dict[str, Any], str]) -> None:
    out, metrics, stdout = demo

    names = sorted(path.name for path in out.iterdir())

    pieces = [f"piece_{k}.{ext}" for k in range(2) for ext in ("obj", "mtl", "png")]
    frames = [f"frame_{k}_{name}.png" for k, (name, _) in enumerate(SHOTS, 1)]
    assert set(pieces) | {CUT_ORGAN_FILE, METRICS_FILE} <= set(names)
    assert names == metrics["outputs"]
    if metrics["renderer"] is None:  # no EGL, display or Xvfb here: said so, the rest written
        assert metrics["renderer_error"] and "no renderer" in stdout
        assert not set(frames) & set(names)
    else:
        assert set(frames) <= set(names)
        for name in frames:
            with Image.open(out / name) as image:
                assert image.size == RENDER_SIZE
    for piece in metrics["pieces"]:
        assert {name.rsplit(".", 1)[1] for name in piece["files"]} >= {"obj", "mtl", "png"}
    assert "piece 1 (cut off)" in stdout and f"wrote {len(names)} files" in stdout


@pytest.mark.slow
def test_the_cut_organ_file_loads(demo: tuple[Path, dict[str, Any], str]) -> None:
    out, metrics, _ = demo

    organ = metacut.load_organ(out / CUT_ORGAN_FILE)

    assert organ.sphere_count == metrics["frames"][-1]["spheres"]


@pytest.mark.slow
def test_metrics_hold_frames_strokes_and_totals(demo: tuple[Path, dict[str, Any], str]) -> None:
    _, metrics, _ = demo
    frames = metrics["frames"]

    assert [row["frame"] for row in frames] == list(range(1, len(frames) + 1))
    assert all(set(row) == FRAME_KEYS and set(row["stage_ms"]) == STAGES for row in frames)
    assert all(row["frame_ms"] > 0 for row in frames)
    assert any(row["blade_pressed"] for row in frames) and any(
        row["grasped_points"] for row in frames
    )
    assert frames[-1]["strokes_finished"] == 1 and frames[-1]["cut_faces"] > 0
    (stroke,) = metrics["strokes"]
    assert stroke["finish_s"] > 0 and stroke["peak_nodes"] > 0
    assert stroke["pressed_s"] < stroke["lifted_s"]
    assert set(metrics["before"]) == set(metrics["after"]) == TOTAL_KEYS
    assert metrics["before"]["pieces"] == 1 and metrics["after"]["pieces"] == 2
    assert metrics["before"]["volume_m3"] > 0 and metrics["after"]["volume_m3"] > 0
    assert [event["action"] for event in metrics["events"]] == ["close", "press", "lift", "open"]
    assert metrics["warnings"] == []


@pytest.mark.slow
def test_two_pieces_keep_the_organs_mass(demo: tuple[Path, dict[str, Any], str]) -> None:
    _, metrics, _ = demo
    mass = metrics["organ"]["mass_kg"]

    masses = [piece["mass_kg"] for piece in metrics["pieces"]]

    assert len(masses) == 2 and masses[0] > masses[1] > 0.05 * mass  # the lobe, not a crumb
    assert sum(masses) == pytest.approx(mass, rel=1e-9)
    assert metrics["before"]["mass_kg"] == pytest.approx(mass, rel=1e-9)
    assert metrics["after"]["mass_kg"] == pytest.approx(mass, rel=1e-9)


@pytest.mark.slow
def test_the_cut_off_lobe_fell_onto_the_table(demo: tuple[Path, dict[str, Any], str]) -> None:
    _, metrics, _ = demo
    table = metrics["table_height_m"]

    lobe = metrics["pieces"][metrics["cut_off_piece"]]

    assert metrics["cut_off_piece"] == 1 and lobe["grasped_points_at_release"] > 0
    assert abs(lobe["lowest_point_m"] - table) < 1e-3  # its material touches the table
    assert lobe["on_table"] and metrics["pieces"][0]["on_table"]
    fall = lobe["centre_of_mass_at_release_m"][1] - lobe["centre_of_mass_m"][1]
    assert fall > 0.03


@pytest.mark.slow
def test_exported_pieces_are_closed_and_rest_on_the_table(
    demo: tuple[Path, dict[str, Any], str],
) -> None:
    out, metrics, _ = demo
    table = metrics["table_height_m"]

    for index, piece in enumerate(metrics["pieces"]):
        mesh = trimesh.load(out / f"piece_{index}.obj", process=False, force="mesh")
        mesh.merge_vertices(merge_tex=True, merge_norm=True)

        assert mesh.is_watertight and mesh.is_winding_consistent, f"piece {index}"
        # The material rests on the table; the skin, which reaches past the spheres at the
        # thin lobe's edge, sinks below it by up to 9 mm where the fallen lobe turned over
        # (1.3 mm for the uncut organ at rest).
        assert -0.012 < float(np.min(mesh.vertices[:, 1])) - table < 3e-3, f"piece {index}"
        assert piece["lowest_point_m"] == pytest.approx(table, abs=1e-3)
        assert mesh.volume == pytest.approx(piece["surface_volume_m3"], rel=1e-6)


def test_without_a_renderer_it_says_so_in_one_line_and_draws_nothing(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setitem(sys.modules, "polyscope", None)  # import polyscope fails

    renderer = _Renderer(tmp_path, progress=True)
    renderer.shot(None, 1, "uncut")

    assert renderer.backend is None and "polyscope" in renderer.error
    printed = capsys.readouterr().out.splitlines()
    assert len(printed) == 1 and printed[0].startswith("metacut demo: no renderer")
    assert renderer.files == [] and list(tmp_path.iterdir()) == []
