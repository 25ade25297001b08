"""The organ file through the model: exact round trip, atomic save, clear errors, exports."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from metacut import Organ, OrganFileError, SurfaceMesh, build_organ, load_organ
from metacut.io.export import read_sph
from metacut.model.organ import ORGAN_ARRAYS


@pytest.fixture(scope="module")
def organ() -> Organ:
    mesh = trimesh.creation.capsule(height=0.08, radius=0.02, count=[24, 24])
    uvs = np.random.default_rng(0).random((len(mesh.faces), 3, 2))
    texture = np.random.default_rng(1).integers(0, 255, (16, 16, 3), dtype=np.uint8)
    surface = SurfaceMesh(
        vertices=np.asarray(mesh.vertices, dtype=np.float64),
        faces=np.asarray(mesh.faces, dtype=np.int64),
        corner_uvs=uvs,
        texture=texture,
        name="capsule",
    )
    return build_organ(surface, spheres=80, seed=2)


def test_round_trip_is_exact(organ, tmp_path):
    path = tmp_path / "capsule.organ"
    organ.save(path)
    loaded = load_organ(path)
    for name in ORGAN_ARRAYS:
        original, read = getattr(organ, name), getattr(loaded, name)
        assert read.dtype == original.dtype, name
        np.testing.assert_array_equal(read, original, err_msg=name)
    for name in ("vertices", "faces", "corner_uvs", "texture"):
        np.testing.assert_array_equal(getattr(loaded.surface, name), getattr(organ.surface, name))
    assert loaded.quality == organ.quality
    assert loaded.build == organ.build
    report, loaded_report = organ.report(), loaded.report()
    assert loaded_report.pop("build_seconds") is None
    assert report.pop("build_seconds") > 0.0
    assert loaded_report == report


def test_failed_save_keeps_the_old_file(organ, tmp_path, monkeypatch):
    path = tmp_path / "capsule.organ"
    organ.save(path)
    before = path.read_bytes()

    import numpy.lib.format as npy_format

    def broken(*args, **kwargs):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(npy_format, "write_array", broken)
    with pytest.raises(Exception):  # noqa: B017 - the writer's own error type is tested in io
        organ.save(path)
    monkeypatch.undo()
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["capsule.organ"]


def test_truncated_file_gives_an_organ_file_error(organ, tmp_path):
    path = tmp_path / "capsule.organ"
    organ.save(path)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(OrganFileError, match="truncated or corrupt"):
        load_organ(path)


def test_inconsistent_arrays_give_an_organ_file_error(organ, tmp_path):
    from metacut.io.organ_file import read_organ_file, write_organ_file

    path = tmp_path / "capsule.organ"
    organ.save(path)
    header, arrays = read_organ_file(path)
    arrays["sphere_radii"] = arrays["sphere_radii"][:-1]
    write_organ_file(path, header, arrays)
    with pytest.raises(OrganFileError, match=r"sphere_radii|inconsistent"):
        load_organ(path)


def test_sph_export_reads_back(organ, tmp_path):
    path = tmp_path / "capsule.sph"
    organ.export_sph(path)
    centers, radii = read_sph(path)
    np.testing.assert_allclose(centers, organ.sphere_centers, rtol=0, atol=1e-15)
    np.testing.assert_allclose(radii, organ.sphere_radii, rtol=0, atol=1e-15)


def test_obj_export_writes_obj_mtl_and_texture(organ, tmp_path):
    written = organ.export_obj(tmp_path / "capsule.obj")
    assert sorted(p.suffix for p in written) == [".mtl", ".obj", ".png"]
    loaded = trimesh.load(tmp_path / "capsule.obj", process=False)
    assert len(loaded.faces) == organ.surface.face_count
