"""Property tests of every parser of a user file (KITTI, RobotCar, the original's recordings,
the PNG / NPY inputs of `cict plan`) on damaged copies of valid files: truncated, bytes
flipped, numbers replaced by nan / inf / text, extra columns, other encodings.

The property: the parser returns a correct result, or raises a ValueError / OSError whose
message names the file; never another exception. Where the damage decides the outcome it is
checked too: a truncated file parses to a prefix of the original's rows (the last one maybe
cut), a fixed-width format rejects an extra column, a parser that promises finite values
rejects nan / inf, and one that keeps them (the builders drop and count those frames) returns
them where they were written.
"""

import dataclasses
import re
from collections.abc import Callable

import cv2
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from cict_jax.commands import plan
from cict_jax.io import cict_recording, kitti, robotcar
from data_pipelines.kitti_raw import fixture

FUZZ = settings(max_examples=50, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.function_scoped_fixture])
NON_FINITE = ("nan", "inf", "-inf", "1e999", "NaN")


def _rows(result) -> np.ndarray | None:
    """The parsed rows as an array, for comparisons (None when the result has no rows)."""
    if isinstance(result, tuple) and len(result) == 2 and isinstance(result[1], np.ndarray):
        stamps, values = result
        return np.concatenate([np.asarray(stamps, np.float64)[:, None],
                               np.asarray(values, np.float64).reshape(len(stamps), -1)], 1)
    if isinstance(result, np.ndarray):
        if result.ndim == 0:
            return result.reshape(1, 1)
        return result.reshape(len(result), -1) if result.size else result.reshape(0, 1)
    return None


@dataclasses.dataclass(frozen=True)
class TextFormat:
    """A line-based text format: a valid file, its parser and what the parser promises."""

    name: str
    text: str
    parse: Callable
    finite: bool  # rejects nan / inf (else keeps them where written)
    fixed_width: bool  # an extra number on a line is an error
    separator: str = " "
    header_lines: int = 0
    row_lines: bool = True  # one result row per data line (prefix property)


def _odometry_text(n=6):
    rows = []
    for i in range(n):
        c, s = np.cos(0.1 * i), np.sin(0.1 * i)
        pose = np.array([[c, 0, s, 0.5 * i], [0, 1, 0, 0.01 * i], [-s, 0, c, 2.0 * i]])
        rows.append(" ".join(f"{v:.6e}" for v in pose.ravel()))
    return "\n".join(rows) + "\n"


def _oxts_text():
    record = np.arange(1, 31, dtype=np.float64) * 0.5
    record[:2] = fixture.LAT0, fixture.LON0
    return " ".join(repr(float(v)) for v in record) + "\n"


def _robotcar_odometry():
    rows = ["source_timestamp,destination_timestamp,x,y,z,roll,pitch,yaw"]
    for i in range(6):
        rows.append(f"{1400000000000000 + 50000 * (i + 1)},{1400000000000000 + 50000 * i},"
                    f"{0.5 + 0.01 * i},0.01,0.0,0.001,0.002,{0.003 * i}")
    return "\n".join(rows) + "\n"


def _state(kind):
    width = 6 if kind == "pos" else 3
    return "\n".join(
        "\t".join([f"{100.0 + 0.1 * i:.3f}"] + [f"{0.5 * i + j:.4f}" for j in range(width)])
        for i in range(6)
    ) + "\n"


TEXT_FORMATS = [
    TextFormat("kitti poses", _odometry_text(), kitti.read_odometry_poses, True, True),
    TextFormat("kitti times", "\n".join(f"{0.1 * i:.6e}" for i in range(8)) + "\n",
               kitti.read_times, True, True),
    TextFormat("kitti timestamps", "\n".join(
        f"2011-09-26 13:02:{25 + i:02d}.{123456789 + i:09d}" for i in range(6)) + "\n",
        kitti.read_timestamps, True, True),
    TextFormat("kitti oxts", _oxts_text(), kitti.read_oxts, False, True),
    TextFormat("kitti cam_to_cam", fixture.CALIB_CAM_TO_CAM, kitti.read_cam_to_cam, True,
               True, row_lines=False),
    TextFormat("kitti velo_to_cam", fixture.CALIB_VELO_TO_CAM, kitti.read_rigid, True, True,
               row_lines=False),
    TextFormat("robotcar odometry", _robotcar_odometry(), robotcar.read_relative_poses, False,
               False, separator=",", header_lines=1),
    TextFormat("robotcar timestamps", "\n".join(f"{1400000000000000 + 50000 * i} 1"
                                                for i in range(6)) + "\n",
               robotcar.read_timestamps, True, False),
    TextFormat("robotcar intrinsics", "964.828979 964.828979 643.788025 484.407990\n"
               "0 0 1 0\n1 0 0 0\n0 1 0 0\n0 0 0 1\n", robotcar.read_intrinsics, True, True,
               row_lines=False),
    TextFormat("robotcar extrinsics", "-0.60072 -0.34077 -0.26837 -0.0053948 -0.041998 -3.1337\n",
               robotcar.read_extrinsics, True, True, row_lines=False),
    *[TextFormat(f"recording {kind}", _state(kind),
                 lambda path, kind=kind: cict_recording.read_state(path, kind), False, True,
                 separator="\t") for kind in ("pos", "vel", "acc")],
]


def _check_error(err: BaseException, path) -> None:
    assert isinstance(err, ValueError | OSError), f"{type(err).__name__}: {err}"
    assert str(path) in str(err) or path.name in str(err), f"file not named: {err}"


def _parse(fmt: TextFormat, path, data: bytes):
    """``fmt.parse`` of ``data`` written to ``path``: (result, None) or (None, error)."""
    path.write_bytes(data)
    try:
        return fmt.parse(path), None
    except Exception as err:  # noqa: BLE001 (the property: only named ValueError / OSError)
        _check_error(err, path)
        return None, err


def _equal(a, b) -> bool:
    if dataclasses.is_dataclass(a):
        return all(_equal(getattr(a, f.name), getattr(b, f.name)) for f in dataclasses.fields(a))
    if isinstance(a, tuple | list):
        return len(a) == len(b) and all(_equal(x, y) for x, y in zip(a, b, strict=True))
    return np.array_equal(np.asarray(a), np.asarray(b), equal_nan=True)


def _tokens(text: str, fmt: TextFormat) -> list[re.Match]:
    """The numbers of the data lines (not the header, not calibration keys)."""
    skip = sum(len(line) + 1 for line in text.splitlines()[: fmt.header_lines])
    dates = [m.span() for m in re.finditer(r"calib_time:.*", text)]
    return [m for m in re.finditer(r"[-+]?\d[\d.eE+-]*", text) if m.start() >= skip
            and not any(a <= m.start() < b for a, b in dates)]


@pytest.fixture(params=TEXT_FORMATS, ids=[f.name for f in TEXT_FORMATS])
def text_format(request, tmp_path):
    fmt = request.param
    original, err = _parse(fmt, tmp_path / "valid.txt", fmt.text.encode())
    assert err is None, err
    return fmt, original, tmp_path / "damaged.txt"


@FUZZ
@given(cut=st.floats(0.0, 1.0))
def test_truncated_text_is_an_error_or_a_prefix(text_format, cut):
    fmt, original, path = text_format
    data = fmt.text.encode()
    result, err = _parse(fmt, path, data[: int(cut * len(data))])
    if err is not None or not fmt.row_lines:
        return
    got, want = _rows(result), _rows(original)
    assert len(got) <= len(want)  # RobotCar's timestamp lists may be empty; the others not
    # Every row but the last is exactly the original's; the last may be a cut-off number.
    if len(got) > 1:
        np.testing.assert_array_equal(got[:-1], want[: len(got) - 1])


@FUZZ
@given(flips=st.lists(st.tuples(st.floats(0.0, 0.999), st.integers(0, 255)), min_size=1,
                      max_size=4))
def test_flipped_bytes_are_an_error_or_a_result(text_format, flips):
    fmt, _, path = text_format
    data = bytearray(fmt.text.encode())
    for where, value in flips:
        data[int(where * len(data))] = value
    result, err = _parse(fmt, path, bytes(data))
    if err is None and fmt.finite and _rows(result) is not None:
        assert np.all(np.isfinite(_rows(result)))


@FUZZ
@given(pick=st.floats(0.0, 0.999), token=st.sampled_from(NON_FINITE))
def test_non_finite_numbers_are_rejected_or_kept_in_place(text_format, pick, token):
    fmt, original, path = text_format
    numbers = _tokens(fmt.text, fmt)
    m = numbers[int(pick * len(numbers))]
    text = fmt.text[: m.start()] + token + fmt.text[m.end():]
    result, err = _parse(fmt, path, text.encode())
    if fmt.name == "kitti timestamps" or fmt.name == "robotcar timestamps":
        # Dates and integer microseconds have no nan (RobotCar's chunk column is not read).
        assert err is not None or _equal(result, original)
        return
    if fmt.finite:  # rejected, or the number was one the parser does not use
        assert err is not None or _equal(result, original), f"{fmt.name}: {token} accepted"
        return
    if err is not None:  # only integer fields (timestamps) may refuse it
        assert "int()" in str(err.__cause__ or err), err
        return
    # Kept where written (for the builder to drop and count), everything else unchanged; or
    # the number was one the parser does not read.
    got, want = _rows(result), _rows(original)
    assert got.shape == want.shape and np.sum(~np.isfinite(got)) <= 1
    assert np.array_equal(got[np.isfinite(got)], want[np.isfinite(got)])


@FUZZ
@given(line=st.floats(0.0, 0.999), value=st.sampled_from(["1.5", "0", "-2e3"]))
def test_an_extra_column_is_an_error_or_ignored(text_format, line, value):
    fmt, original, path = text_format
    lines = fmt.text.splitlines()
    data_lines = [i for i in range(fmt.header_lines, len(lines))
                  if lines[i].strip() and not lines[i].startswith("calib_time")]
    i = data_lines[int(line * len(data_lines))]
    lines[i] = lines[i] + fmt.separator + value
    result, err = _parse(fmt, path, ("\n".join(lines) + "\n").encode())
    if fmt.fixed_width:  # rejected, or on a line the parser does not read
        assert err is not None or _equal(result, original), f"{fmt.name}: extra column read"
    else:
        assert err is None and _equal(result, original)


@FUZZ
@given(encoding=st.sampled_from(["utf-16", "utf-32", "latin-1 byte"]), where=st.floats(0, 1))
def test_another_encoding_is_an_error_naming_the_file(text_format, encoding, where):
    fmt, _, path = text_format
    if encoding == "latin-1 byte":  # e.g. an accented comment written by an old editor
        raw = fmt.text.encode()
        at = int(where * len(raw))
        data = raw[:at] + "é".encode("latin-1") + raw[at:]
    else:
        data = fmt.text.encode(encoding)
    _, err = _parse(fmt, path, data)
    assert err is not None and "not a UTF-8 text file" in str(err)


# Binary formats -----------------------------------------------------------------------------


def _points(n=40, seed=0):
    rng = np.random.default_rng(seed)
    xyz = rng.uniform(-30, 30, (n, 3))
    return np.concatenate([xyz, rng.integers(0, 256, (n, 1))], 1).astype("<f4")


@dataclasses.dataclass(frozen=True)
class BinaryFormat:
    name: str
    data: bytes
    parse: Callable


LUT_SHAPE = (3, 5)
BINARY_FORMATS = [
    BinaryFormat("kitti velodyne", _points().tobytes(), kitti.read_velodyne),
    BinaryFormat("robotcar velodyne", _points().T.copy().tobytes(), robotcar.read_velodyne),
    BinaryFormat("robotcar distortion lut",
                 np.random.default_rng(1).uniform(0, 5, (2, 15)).astype("<f8").tobytes(),
                 lambda path: robotcar.read_distortion_lut(path, LUT_SHAPE)),
]


@pytest.mark.parametrize("fmt", BINARY_FORMATS, ids=[f.name for f in BINARY_FORMATS])
@FUZZ
@given(cut=st.integers(0, 10_000), flips=st.lists(st.tuples(st.floats(0, 0.999),
                                                             st.integers(0, 255)), max_size=3))
def test_damaged_binary_files_are_an_error_or_whole_records(fmt, cut, flips, tmp_path):
    data = bytearray(fmt.data[: cut % (len(fmt.data) + 1)])
    for where, value in flips:
        if data:
            data[int(where * len(data))] = value
    path = tmp_path / "damaged.bin"
    path.write_bytes(bytes(data))
    try:
        result = fmt.parse(path)
    except Exception as err:  # noqa: BLE001
        _check_error(err, path)
        return
    if fmt.name.endswith("velodyne"):
        assert result.shape == (len(data) // 16, 4) and result.dtype == np.float32
        if not flips and fmt.name == "kitti velodyne":  # a whole-point prefix: exact
            np.testing.assert_array_equal(result, _points()[: len(result)])
    else:
        assert len(data) == len(fmt.data)  # the LUT's size is fixed by the image
        assert all(np.all(np.isfinite(m)) for m in result)


def test_a_truncated_robotcar_scan_is_recognised_by_its_values():
    # A scan cut by whole points still reshapes into 4 rows, each starting with the tail of
    # the row before: the intensities then hold coordinates.
    whole = _points(64).T.copy().tobytes()
    cut = np.frombuffer(whole[: len(whole) - 16 * 8], "<f4").reshape(4, -1).T
    assert robotcar.velodyne_problems(_points(64)) == []
    assert robotcar.velodyne_problems(cut) != []


# The inputs of `cict plan` -------------------------------------------------------------------


@FUZZ
@given(cut=st.floats(0.0, 1.0), flips=st.lists(st.tuples(st.floats(0, 0.999),
                                                         st.integers(0, 255)), max_size=3))
def test_damaged_plan_images_are_an_error_naming_the_file_or_an_rgb_image(cut, flips, tmp_path):
    rgb = np.random.default_rng(2).integers(0, 256, (16, 32, 3), dtype=np.uint8)
    ok, buf = cv2.imencode(".png", rgb[..., ::-1])
    data = bytearray(buf.tobytes()[: int(cut * len(buf))])
    for where, value in flips:
        if data:
            data[int(where * len(data))] = value
    path = tmp_path / "camera.png"
    path.write_bytes(bytes(data))
    try:
        image = plan._read_rgb(str(path), "camera")
    except Exception as err:  # noqa: BLE001
        _check_error(err, path)
        return
    assert image.dtype == np.uint8 and image.ndim == 3 and image.shape[2] == 3
    if not flips and len(data) == len(buf):
        np.testing.assert_array_equal(image, rgb)


def test_plan_images_of_other_kinds_are_named(tmp_path):
    path = tmp_path / "grey.png"
    cv2.imwrite(str(path), np.zeros((16, 32), np.uint8))
    with pytest.raises(ValueError, match=r"--camera \S*grey.png: expected an RGB image"):
        plan._read_rgb(str(path), "camera")
    cv2.imwrite(str(path), np.zeros((16, 32, 3), np.uint16))
    with pytest.raises(ValueError, match=r"--camera \S*grey.png: expected 8-bit"):
        plan._read_rgb(str(path), "camera")


def _npy_bytes(array, tmp_path) -> bytes:
    np.save(tmp_path / "valid.npy", array)
    return (tmp_path / "valid.npy").read_bytes()


@FUZZ
@given(cut=st.floats(0.0, 1.0), flips=st.lists(st.tuples(st.floats(0, 0.999),
                                                         st.integers(0, 255)), max_size=3))
def test_damaged_lidar_npy_is_an_error_naming_the_file_or_finite_points(cut, flips, tmp_path):
    points = _points(20)
    raw = _npy_bytes(points, tmp_path)
    data = bytearray(raw[: int(cut * len(raw))])
    for where, value in flips:
        if data:
            data[int(where * len(data))] = value
    path = tmp_path / "lidar.npy"
    path.write_bytes(bytes(data))
    try:
        got = plan.read_lidar(str(path))
    except Exception as err:  # noqa: BLE001
        _check_error(err, path)
        return
    assert got.ndim == 2 and got.shape[1] in (3, 4) and np.all(np.isfinite(got))
    if not flips and len(data) == len(raw):
        np.testing.assert_array_equal(got, points)


@pytest.mark.parametrize("array, message", [
    (np.zeros((5, 5), np.float32), r"expected \(N, 4\) or \(N, 3\) points"),
    (np.zeros((0, 4), np.float32), "no points"),
    (np.array([[1, 2, np.nan, 0], [1, 2, 3, 4]], np.float32), "1 of 2 points are not finite"),
    (np.array([["a", "b", "c"]]), "expected a numeric .npy array"),
    (np.array([{"x": 1}], dtype=object), "not a readable .npy array"),
])
def test_lidar_npy_of_the_wrong_form_is_named(array, message, tmp_path):
    path = tmp_path / "lidar.npy"
    np.save(path, array, allow_pickle=True)
    with pytest.raises(ValueError, match=rf"--lidar \S*lidar.npy: .*{message}"):
        plan.read_lidar(str(path))
