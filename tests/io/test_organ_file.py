"""The organ file container: exact round trip, deterministic bytes, atomic saves, clear errors."""

from __future__ import annotations

import errno
import io
import json
import os
import pickle
import zipfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from metacut.errors import OrganFileError
from metacut.io.organ_file import FORMAT_NAME, FORMAT_VERSION, read_organ_file, write_organ_file


def sample_header() -> dict:
    return {
        "name": "liver",
        "units": "m",
        "seed": 7,
        "density_kg_m3": 1060.0,
        "build": {"sphere_count": 3, "scale": 0.03, "note": "façade ✓"},
        "quality": {"coverage": [0.5, 0.25], "ok": True, "missing": None},
    }


def sample_arrays() -> dict[str, np.ndarray]:
    rng = np.random.default_rng(3)
    centers = rng.normal(size=(5, 3))
    centers[0, 0], centers[0, 1] = np.nan, -0.0  # bits must survive, not just values
    return {
        "sphere_centers": centers,
        "link_pairs": np.array([[0, 1], [1, 2], [3, 4]], dtype=np.int64),
        "surface_texture": rng.integers(0, 256, size=(4, 6, 3), dtype=np.uint8),
        "flags": np.array([True, False, True]),
        "big_endian": np.arange(4, dtype=">f4"),
        "scalar": np.array(2.5),
        "empty_faces": np.zeros((0, 3), dtype=np.int64),
    }


@pytest.fixture
def organ_path(tmp_path: Path) -> Path:
    path = tmp_path / "liver.organ"
    write_organ_file(path, sample_header(), sample_arrays())
    return path


def members_of(path: Path) -> dict[str, bytes]:
    with zipfile.ZipFile(path) as archive:
        return {name: archive.read(name) for name in archive.namelist()}


def write_members(path: Path, members: dict[str, bytes]) -> None:
    with zipfile.ZipFile(path, "w") as archive:
        for name, data in members.items():
            archive.writestr(name, data)


def edit_header(path: Path, edit) -> None:
    """Rewrite ``path`` with ``edit(header_dict)`` applied to its header.json."""
    members = members_of(path)
    header = json.loads(members["header.json"])
    edit(header)
    members["header.json"] = json.dumps(header).encode()
    write_members(path, members)


def npy_bytes(array: np.ndarray) -> bytes:
    buffer = io.BytesIO()
    np.save(buffer, array)
    return buffer.getvalue()


@pytest.mark.parametrize("compress", [False, True])
def test_round_trip_is_exact(tmp_path: Path, compress: bool) -> None:
    path = tmp_path / "organ.organ"
    arrays = sample_arrays()
    write_organ_file(path, sample_header(), arrays, compress=compress)

    header, loaded = read_organ_file(path)

    assert header == sample_header()
    assert loaded.keys() == arrays.keys()
    for name, array in arrays.items():
        assert loaded[name].dtype == array.dtype, name
        assert loaded[name].shape == array.shape, name
        assert loaded[name].tobytes() == array.tobytes(), name


@pytest.mark.parametrize("compress", [False, True])
def test_same_content_gives_same_bytes(tmp_path: Path, compress: bool) -> None:
    first, second = tmp_path / "a" / "x.organ", tmp_path / "b" / "y.organ"
    first.parent.mkdir()
    second.parent.mkdir()
    arrays = sample_arrays()
    # Same content, other insertion order and memory layout: the bytes must not change.
    reordered = {name: arrays[name].copy(order="F") for name in reversed(list(arrays))}
    header_reordered = dict(reversed(list(sample_header().items())))

    write_organ_file(first, sample_header(), arrays, compress=compress)
    write_organ_file(second, header_reordered, reordered, compress=compress)

    assert first.read_bytes() == second.read_bytes()


def test_members_are_pinned_and_sorted(organ_path: Path) -> None:
    with zipfile.ZipFile(organ_path) as archive:
        infos = archive.infolist()
    names = [info.filename for info in infos]
    assert names == ["header.json", *sorted(f"{name}.npy" for name in sample_arrays())]
    assert {info.date_time for info in infos} == {(1980, 1, 1, 0, 0, 0)}
    assert {info.external_attr for info in infos} == {0o100644 << 16}
    assert {info.compress_type for info in infos} == {zipfile.ZIP_STORED}


def test_header_json_layout(organ_path: Path) -> None:
    text = members_of(organ_path)["header.json"].decode("utf-8")
    header = json.loads(text)

    assert text == json.dumps(header, sort_keys=True, indent=2, ensure_ascii=False) + "\n"
    assert header["format"] == FORMAT_NAME == "metacut-organ"
    assert header["format_version"] == FORMAT_VERSION == 4
    assert header["arrays"]["sphere_centers"] == {"dtype": "<f8", "shape": [5, 3]}
    assert header["arrays"]["big_endian"] == {"dtype": ">f4", "shape": [4]}
    assert header["arrays"]["scalar"] == {"dtype": "<f8", "shape": []}
    assert header["name"] == "liver"


def test_readable_with_numpy_alone(organ_path: Path) -> None:
    # The snippet of docs/organ_file.md.
    with zipfile.ZipFile(organ_path) as archive:
        header = json.loads(archive.read("header.json"))
        arrays = {
            name: np.load(archive.open(f"{name}.npy"), allow_pickle=False)
            for name in header["arrays"]
        }
    assert np.array_equal(arrays["link_pairs"], sample_arrays()["link_pairs"])
    assert arrays["surface_texture"].dtype == np.uint8


def test_numpy_scalars_in_header_become_python_values(tmp_path: Path) -> None:
    path = tmp_path / "o.organ"
    header = {"seed": np.int64(7), "quality": {"min": np.float64(0.5)}, "ok": [np.bool_(True)]}
    write_organ_file(path, header, {})

    loaded, arrays = read_organ_file(path)

    assert loaded == {"seed": 7, "quality": {"min": 0.5}, "ok": [True]}
    assert type(loaded["seed"]) is int
    assert type(loaded["ok"][0]) is bool
    assert arrays == {}


@pytest.mark.parametrize(
    ("value", "where"),
    [
        ((1, 2), "header.build"),
        (np.zeros(3), "header.build"),
        ({"bad": float("nan")}, "header.build.bad"),
        ([1, {"x": np.complex128(1j)}], r"header.build\[1\].x"),
        ({1: "int key"}, "header.build"),
        ({"a", "set"}, "header.build"),
    ],
)
def test_header_values_must_be_json_native(tmp_path: Path, value: object, where: str) -> None:
    with pytest.raises(OrganFileError, match=f"header value {where} = .* is not JSON-native"):
        write_organ_file(tmp_path / "o.organ", {"build": value}, {})
    assert list(tmp_path.iterdir()) == []


def test_reserved_header_keys_are_refused(tmp_path: Path) -> None:
    with pytest.raises(OrganFileError, match=r"header keys \['format_version'\] are reserved"):
        write_organ_file(tmp_path / "o.organ", {"format_version": 2}, {})


@pytest.mark.parametrize(
    ("name", "array", "message"),
    [
        ("links", np.array([1, "a"], dtype=object), "dtype object, which is not stored"),
        ("names", np.array(["liver"]), "dtype <U5, which is not stored"),
        ("links", [[0, 1]], "is a list, not a numpy array"),
        ("a/b", np.zeros(2), r"array name 'a/b' is not allowed"),
        ("", np.zeros(2), r"array name '' is not allowed"),
    ],
)
def test_unstorable_arrays_are_refused(
    tmp_path: Path, name: str, array: object, message: str
) -> None:
    with pytest.raises(OrganFileError, match=message):
        write_organ_file(tmp_path / "o.organ", {}, {name: array})
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("failing", ["write_array", "fsync", "replace"])
@pytest.mark.parametrize("had_old_file", [True, False])
def test_failed_save_keeps_old_file_and_leaves_no_temp(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, failing: str, had_old_file: bool
) -> None:
    path = tmp_path / "liver.organ"
    if had_old_file:
        write_organ_file(path, {"name": "old"}, {"a": np.arange(3)})
    old_bytes = path.read_bytes() if had_old_file else None
    disk_full = OSError(errno.ENOSPC, "No space left on device")
    real_write_array = np.lib.format.write_array
    calls = []

    def write_array_then_fail(stream, array, **kwargs):
        calls.append(array)
        if len(calls) == 2:
            # Mid-way: header.json and the first array are already in the temp file.
            temp_files = [p for p in tmp_path.iterdir() if p.name.endswith(".tmp")]
            assert len(temp_files) == 1 and temp_files[0].stat().st_size > 0
            raise disk_full
        real_write_array(stream, array, **kwargs)

    def fail(*args, **kwargs):
        raise disk_full

    if failing == "write_array":
        monkeypatch.setattr(np.lib.format, "write_array", write_array_then_fail)
    else:
        monkeypatch.setattr(os, failing, fail)

    with pytest.raises(OrganFileError, match=r"liver.organ: cannot be written .*No space left"):
        write_organ_file(path, sample_header(), sample_arrays())

    monkeypatch.undo()
    assert sorted(p.name for p in tmp_path.iterdir()) == (["liver.organ"] if had_old_file else [])
    if had_old_file:
        assert path.read_bytes() == old_bytes
        assert read_organ_file(path)[0] == {"name": "old"}


def test_save_replaces_old_file(organ_path: Path) -> None:
    write_organ_file(organ_path, {"name": "new"}, {"b": np.ones(2)})

    header, arrays = read_organ_file(organ_path)

    assert header == {"name": "new"}
    assert list(arrays) == ["b"]
    assert [p.name for p in organ_path.parent.iterdir()] == ["liver.organ"]


def _truncate_to_half(path: Path) -> None:
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])


def _drop_member(name: str):
    def edit(path: Path) -> None:
        members = members_of(path)
        del members[name]
        write_members(path, members)

    return edit


def _replace_member(name: str, data: bytes):
    def edit(path: Path) -> None:
        write_members(path, {**members_of(path), name: data})

    return edit


def _set_header(key: str, value: object):
    return lambda path: edit_header(path, lambda header: header.__setitem__(key, value))


def _set_shape(name: str, shape: list[int]):
    return lambda path: edit_header(
        path, lambda header: header["arrays"][name].__setitem__("shape", shape)
    )


READ_ERRORS = {
    "missing": (lambda path: path.unlink(), "not found; check the path"),
    "truncated": (_truncate_to_half, "is not a readable zip archive, or is truncated"),
    "not a zip": (lambda path: path.write_text("solid liver\n"), "not a readable zip archive"),
    "no header": (_drop_member("header.json"), "has no header.json member"),
    "header not json": (_replace_member("header.json", b"{nope"), "not valid UTF-8 JSON"),
    "header not a table": (_replace_member("header.json", b"[1, 2]"), "format is \\[1, 2\\]"),
    "missing array": (_drop_member("link_pairs.npy"), r"\['link_pairs.npy'\] .* are missing"),
    "unlisted member": (_replace_member("extra.npy", b""), r"\['extra.npy'\] are not listed"),
    "other format": (_set_header("format", "gltf"), "format is 'gltf', not 'metacut-organ'"),
    "newer version": (
        _set_header("format_version", FORMAT_VERSION + 1),
        f"format_version {FORMAT_VERSION + 1} was written by a newer metacut .*; upgrade metacut",
    ),
    "version zero": (_set_header("format_version", 0), "format_version 0 is not supported"),
    "version text": (_set_header("format_version", "1"), "format_version '1' is not supported"),
    "version bool": (_set_header("format_version", True), "format_version True is not supported"),
    "no version": (_set_header("format_version", None), "format_version None is not supported"),
    "table malformed": (_set_header("arrays", {"a": {"dtype": 1}}), "arrays table .* malformed"),
    "table missing": (_set_header("arrays", None), "'arrays' is None, not a table"),
    "shape mismatch": (
        _set_shape("sphere_centers", [3, 5]),
        r"'sphere_centers' is <f8 \(5, 3\) but header.json says <f8 \(3, 5\)",
    ),
    "dtype mismatch": (
        _replace_member("link_pairs.npy", npy_bytes(np.zeros((3, 2), dtype=np.int32))),
        r"'link_pairs' is <i4 \(3, 2\) but header.json says <i8 \(3, 2\)",
    ),
    "corrupt npy": (
        _replace_member("link_pairs.npy", b"\x93NUMPY garbage"),
        "member link_pairs.npy is not a valid .npy array",
    ),
    "pickled npy": (
        _replace_member("link_pairs.npy", pickle.dumps(np.zeros((3, 2), dtype=np.int64))),
        "member link_pairs.npy is not a valid .npy array",
    ),
    "object npy": (
        _replace_member(
            "link_pairs.npy", npy_bytes(np.array([None, 1], dtype=object).reshape(1, 2))
        ),
        "member link_pairs.npy is not a valid .npy array",
    ),
}


@pytest.mark.parametrize("case", READ_ERRORS)
def test_read_errors_name_file_defect_and_remedy(organ_path: Path, case: str) -> None:
    damage, message = READ_ERRORS[case]
    damage(organ_path)

    with pytest.raises(OrganFileError, match=message) as caught:
        read_organ_file(organ_path)

    assert str(caught.value).startswith(f"organ file {organ_path}: ")


@pytest.fixture(scope="module", params=[False, True], ids=["stored", "deflated"])
def pristine(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory):
    folder = tmp_path_factory.mktemp("fuzz")
    path = folder / "pristine.organ"
    write_organ_file(path, sample_header(), sample_arrays(), compress=request.param)
    return folder, path.read_bytes()


@settings(max_examples=150, deadline=None)
@given(data=st.data())
def test_damaged_bytes_give_organ_file_error_or_the_exact_content(pristine, data) -> None:
    folder, original = pristine
    position = data.draw(st.integers(0, len(original) - 1), label="position")
    if data.draw(st.booleans(), label="truncate"):
        damaged = original[:position]
    else:
        flip = data.draw(st.integers(1, 255), label="xor")
        damaged = bytearray(original)
        damaged[position] ^= flip
    path = folder / "damaged.organ"
    path.write_bytes(bytes(damaged))

    try:
        header, arrays = read_organ_file(path)
    except OrganFileError as exc:
        assert str(path) in str(exc)
        return
    # Some bytes (e.g. the "made by" field of the central directory) carry no content.
    assert header == sample_header()
    assert {k: v.tobytes() for k, v in arrays.items()} == {
        k: v.tobytes() for k, v in sample_arrays().items()
    }
