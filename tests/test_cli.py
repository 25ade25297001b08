"""The metacut command: build, inspect, export, and user errors without tracebacks (the demo:
tests/test_demo.py)."""

from __future__ import annotations

import json

import pytest

from metacut.cli import main

LIVER = "sofa/liver-smoothUV.obj"


def test_build_inspect_export_on_the_sofa_liver(shared_data, tmp_path, capsys):
    organ = tmp_path / "liver.organ"
    report = tmp_path / "report.json"
    status = main([
        "build", str(shared_data / LIVER), "--texture", str(shared_data / "sofa/liver-texture-square.png"),
        "--scale", "0.03", "--spheres", "150", "-o", str(organ), "--report", str(report), "--quiet",
    ])  # fmt: skip
    assert status == 0
    figures = json.loads(report.read_text())
    assert figures["spheres"] == 150
    assert figures["components"] == 1
    assert abs(figures["mesh_volume_m3"] - 1.0602e-3) < 2e-6

    assert main(["inspect", str(organ)]) == 0
    table = capsys.readouterr().out
    assert "coverage" in table and "spheres               150" in table
    assert main(["inspect", str(organ), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["coverage"] == figures["coverage"]

    assert (
        main(
            [
                "export",
                str(organ),
                "--sph",
                str(tmp_path / "l.sph"),
                "--obj",
                str(tmp_path / "l.obj"),
            ]
        )
        == 0
    )
    assert (tmp_path / "l.sph").read_text().startswith("sph 1.0")
    assert (tmp_path / "l.png").is_file()


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["build", "missing.obj", "-o", "x.organ"], "missing.obj: no such file"),
        (["build", "liver.obj", "--default", "-o", "x.organ"], "not both (got liver.obj)"),
        (["inspect", "missing.organ"], "missing.organ"),
        (["export", "missing.organ"], "nothing to export"),
    ],
)
def test_user_errors_print_a_message_and_exit_2(argv, message, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert message in err
    assert "Traceback" not in err


def test_wrong_file_given_to_inspect(tmp_path, capsys):
    fake = tmp_path / "report.json"
    fake.write_text("{}")
    assert main(["inspect", str(fake)]) == 2
    assert "not a readable zip archive" in capsys.readouterr().err
