"""Atomic whole-file writes: the content round-trips, nothing temporary is left behind, and a
failed write leaves the previous file as it was."""

import json

import cv2
import numpy as np
import pytest

from cict_jax.io import files


def test_writes_round_trip_and_leave_no_temporary_files(tmp_path):
    target = tmp_path / "sub" / "result.json"
    files.write_json(target, {"a": [1, 2.5], "b": "x"})
    assert json.loads(target.read_text()) == {"a": [1, 2.5], "b": "x"}
    files.write_text(tmp_path / "note.md", "| a |\n")
    assert (tmp_path / "note.md").read_text() == "| a |\n"
    rgb = np.zeros((4, 6, 3), np.uint8)
    rgb[..., 0] = 200  # red
    files.write_png(tmp_path / "image.png", rgb)
    bgr = cv2.imread(str(tmp_path / "image.png"))
    np.testing.assert_array_equal(bgr[..., ::-1], rgb)
    leftovers = [p.name for p in tmp_path.rglob("*") if p.name.endswith(".tmp")]
    assert leftovers == []


def test_a_failed_write_keeps_the_previous_file(tmp_path):
    target = tmp_path / "image.png"
    files.write_png(target, np.full((2, 2, 3), 7, np.uint8))
    before = target.read_bytes()
    with pytest.raises(ValueError, match=r"image.png: expected an \(H, W, 3\).*uint8.*float64"):
        files.write_png(target, np.zeros((2, 2, 3)))
    assert target.read_bytes() == before
    with pytest.raises(TypeError):
        files.write_json(tmp_path / "bad.json", {"x": object()})
    assert not (tmp_path / "bad.json").exists()
    assert [p.name for p in tmp_path.iterdir()] == ["image.png"]


def test_written_files_get_the_mode_of_a_plain_open(tmp_path):
    path = files.write_text(tmp_path / "a.json", "{}")
    (tmp_path / "plain").write_text("x")
    assert path.stat().st_mode & 0o777 == (tmp_path / "plain").stat().st_mode & 0o777


def test_check_output_dir_says_what_is_in_the_way(tmp_path):
    (tmp_path / "a_file").write_text("x")
    assert files.check_output_dir(tmp_path / "new" / "deeper") == tmp_path / "new" / "deeper"
    assert not (tmp_path / "new").exists()  # checked, not made
    with pytest.raises(NotADirectoryError, match=r"workdir \S*a_file: exists and is not"):
        files.check_output_dir(tmp_path / "a_file", "workdir")
    with pytest.raises(NotADirectoryError, match=r"a_file/x/y: has \S*a_file in its path"):
        files.check_output_dir(tmp_path / "a_file" / "x" / "y", "")


def test_read_text_names_a_file_that_is_not_utf8(tmp_path):
    class FormatError(ValueError):
        pass

    path = tmp_path / "poses.txt"
    path.write_bytes("1 2 3\n".encode("utf-16"))
    with pytest.raises(FormatError, match=r"poses.txt: not a UTF-8 text file \(byte 0: b'\\xff'\)"):
        files.read_text(path, FormatError)
    path.write_text("1 2 \u00e9\n", encoding="utf-8")
    assert files.read_text(path) == "1 2 \u00e9\n"
    with pytest.raises(IsADirectoryError, match="tmp"):
        files.read_text(tmp_path)
