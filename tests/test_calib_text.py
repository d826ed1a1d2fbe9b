"""The one parser of KITTI calibration text (afmap_core.calib_text) and its three readers:
the odometry calib.txt, a raw drive's calib files and `afmap depth`'s intrinsics file."""
from __future__ import annotations

import re

import numpy as np
import pytest

from afmap_core.calib_text import check_matrix, matrix, parse_calib_text
from afmap_core.calibration import read_calib
from afmap_core.errors import DataError
from afmap_core.image_folder import read_intrinsics
from afmap_core.kitti_raw import read_cam_to_cam, read_raw_calib_file, read_rigid_calib

P = "7.2e2 0 6.0e2 4.4e1 0 7.2e2 1.7e2 0.2 0 0 1 0.003"


def test_entries_keep_values_and_line_numbers():
    entries, rows = parse_calib_text(f"\nP0: {P}\n  Tr :1 2 3\n", "c.txt")
    assert list(entries) == ["P0", "Tr"] and rows == []
    np.testing.assert_array_equal(entries["P0"][0], np.array(P.split(), float))
    assert entries["P0"][1] == 2 and entries["Tr"][1] == 3
    assert entries["Tr"][0].dtype == np.float64


@pytest.mark.parametrize("text, options, message", [
    ("P0 1 2 3\n", {}, r"c.txt:1: calibration line does not parse: 'P0 1 2 3'; "
                       r"expected 'KEY: numbers'"),
    ("P0 1 2 3\n", {"shape": (3, 4)}, r"c.txt:1: .*expected 'KEY: 12 numbers'"),
    ("\nP1: 1 x\n", {}, r"c.txt:2: calibration line 'P1' holds a value that is not a number: "
                        r"'1 x'; expected numbers"),
    ("P1: 1 2 3\n", {"shape": (3, 4)}, r"c.txt:1: calibration line 'P1' has 3 numbers; "
                                       r"expected 12 \(a 3x4 matrix, row by row\)"),
    (f"P1: {P.replace('0.2', 'nan')}\n", {"shape": (3, 4)},
     r"c.txt:1: calibration line 'P1' holds NaN or infinite values; expected 12 finite"),
    ("K: 1 inf 2\n", {"what": "intrinsics", "finite": True},
     r"c.txt:1: intrinsics line 'K' holds NaN or infinite values: '1 inf 2'; expected finite"),
])
def test_errors_name_the_file_the_line_and_what_was_expected(text, options, message):
    with pytest.raises(DataError, match=message):
        parse_calib_text(text, "c.txt", **options)


def test_the_options_of_the_readers():
    text = "calib_time: 09-Jan-2012 13:57:47\nS_02: 1 2\n1, 2, 3  # a row\nK_02: 1 2 3\n"
    with pytest.raises(DataError, match="does not parse"):
        parse_calib_text(text, "c.txt", skip_text=True)  # a bare row needs bare_rows
    with pytest.raises(DataError, match=r":1: .*'calib_time' holds a value that is not a number"):
        parse_calib_text(text, "c.txt", bare_rows=True)
    entries, rows = parse_calib_text(text, "c.txt", skip_text=True, bare_rows=True,
                                     comments=True, commas=True)
    assert list(entries) == ["S_02", "K_02"] and rows[0][1] == 3
    np.testing.assert_array_equal(rows[0][0], [1, 2, 3])
    entries, _ = parse_calib_text(text, "c.txt", keys=re.compile(r"K_\d+"), bare_rows=True,
                                  comments=True, commas=True)
    assert list(entries) == ["K_02"] and entries["K_02"][1] == 4


def test_checked_matrix_of_a_shape():
    entries, _ = parse_calib_text("R: 1 0 0 0 1 0 0 0 1\nT: 1 2\nbad: 1 nan 3\n", "c.txt")
    np.testing.assert_array_equal(matrix(entries, "R", (3, 3), "c.txt"), np.eye(3))
    with pytest.raises(DataError, match=r"c.txt:2: calibration line 'T' has 2 numbers; "
                                        r"expected 3 \(a 3x1 matrix, row by row\)"):
        matrix(entries, "T", (3, 1), "c.txt")
    with pytest.raises(DataError, match=r"c.txt:3: calibration line 'bad' holds NaN"):
        matrix(entries, "bad", (3, 1), "c.txt")
    with pytest.raises(DataError, match=r"^c.txt: calibration file has no 'Q:' line; expected "
                                        r"12 numbers \(a 3x4 matrix, row by row\)"):
        matrix(entries, "Q", (3, 4), "c.txt")
    shapes = {(3, 4): "a KITTI 3x4 P", (3, 3): "a 3x3 K"}
    assert check_matrix(np.arange(12.0), "P2", shapes, "k.txt", 1).shape == (3, 4)
    assert check_matrix(np.arange(9.0), "K", shapes, "k.txt", 1).shape == (3, 3)
    with pytest.raises(DataError, match=r"k.txt:5: intrinsics line 'K' has 4 numbers; expected "
                                        r"12 \(a KITTI 3x4 P\) or 9 \(a 3x3 K\)"):
        check_matrix(np.arange(4.0), "K", shapes, "k.txt", 5, what="intrinsics")


# ---------------------------------------------------------------------- the three readers
def test_odometry_calib_checks_every_line_as_a_3x4(tmp_path):
    path = tmp_path / "calib.txt"
    path.write_text(f"P0: {P}\nP1: {P}\nTr: {P}\nP9: {P}\n")
    calib = read_calib(path)
    assert calib.cameras == (0, 1) and calib.has_lidar and list(calib.extra) == ["P9"]
    np.testing.assert_array_equal(calib.P[1], np.array(P.split(), float).reshape(3, 4))
    path.write_text(f"P0: {P}\nX: 1 2\nP1: nope\n")  # the first bad line is the one named
    with pytest.raises(DataError, match=r"calib.txt:2: calibration line 'X' has 2 numbers"):
        read_calib(path)


def test_raw_calib_skips_text_fields_and_checks_the_matrices_it_uses(tmp_path):
    c2c = tmp_path / "calib_cam_to_cam.txt"
    c2c.write_text(f"calib_time: 09-Jan-2012 13:57:47\nR_rect_00: 1 0 0 0 1 0 0 0 1\n"
                   f"P_rect_02: {P}\nD_00: 1 nan\n")
    assert list(read_raw_calib_file(c2c)) == ["R_rect_00", "P_rect_02", "D_00"]
    Ps, R_rect = read_cam_to_cam(c2c)
    assert list(Ps) == [2] and np.array_equal(R_rect, np.eye(3))
    c2c.write_text(f"R_rect_00: 1 0 0 0 1 0 0 0\nP_rect_02: {P}\n")
    with pytest.raises(DataError, match=r"calib_cam_to_cam.txt:1: calibration line 'R_rect_00' "
                                        r"has 8 numbers; expected 9"):
        read_cam_to_cam(c2c)
    v2c = tmp_path / "calib_velo_to_cam.txt"
    v2c.write_text("calib_time: 15-Mar-2012 11:37:16\nR: 1 0 0 0 1 0 0 0 1\nT: 1 2 3\n")
    T = read_rigid_calib(v2c)
    np.testing.assert_array_equal(T[:3, 3], [1, 2, 3])
    v2c.write_text("R: 1 0 0 0 1 0 0 0 1\n")
    with pytest.raises(DataError, match=r"calib_velo_to_cam.txt: calibration file has no 'T:' "
                                        r"line; expected 3 numbers"):
        read_rigid_calib(v2c)


def test_intrinsics_read_bare_rows_and_skip_other_keys(tmp_path):
    path = tmp_path / "K.txt"
    path.write_text("# K of camera 2\n718.8, 0, 607.2\n0 718.8 185.2\n0 0 1  # last row\n")
    np.testing.assert_array_equal(read_intrinsics(path)[1], [0, 718.8, 185.2])
    path.write_text(f"calib_time: 09-Jan-2012 13:57:47\nS_02: 1.392e+03 5.12e+02\nP_rect_02: {P}\n")
    np.testing.assert_array_equal(read_intrinsics(path)[0], [720, 0, 600])
    path.write_text("R_02: 1 2\nK_02: 1 2 3 4\n")
    with pytest.raises(DataError, match=r"K.txt:2: intrinsics line 'K_02' has 4 numbers; "
                                        r"expected 12 \(a KITTI 3x4 P\) or 9 \(a 3x3 K\)"):
        read_intrinsics(path)
    path.write_text(f"P_rect_02: {P}\nK_02: 1 2 3 4\n")
    with pytest.raises(DataError, match=r"K.txt: intrinsics file has several matrices"):
        read_intrinsics(path, camera=0)
    np.testing.assert_array_equal(read_intrinsics(path, camera=2)[2], [0, 0, 1])
