"""Drive cleaning rules, one case each, and the build summary."""

import numpy as np

from data_pipelines import drives


def line_drive(n=20, dt=0.1, speed=10.0):
    t = np.arange(n) * dt
    return t, np.stack([speed * t, np.zeros(n)], -1)


def test_clean_drive_is_left_whole():
    t, xy = line_drive()
    clean = drives.clean_drive(t, xy)
    assert len(clean.pieces) == 1
    np.testing.assert_array_equal(clean.pieces[0], np.arange(20))
    assert not clean.dropped and not clean.splits


def test_non_finite_duplicate_and_backward_frames_are_dropped():
    t, xy = line_drive()
    xy[3, 1] = np.nan
    t[7] = t[6]  # duplicated timestamp
    t[12] = t[10] - 0.05  # out of order
    yaw = np.zeros(20)
    yaw[15] = np.inf
    clean = drives.clean_drive(t, xy, yaw=yaw)
    assert clean.dropped == {
        "non-finite pose": 2, "duplicate timestamp": 1, "timestamp out of order": 1
    }
    expected = [i for i in range(20) if i not in (3, 7, 12, 15)]
    np.testing.assert_array_equal(np.concatenate(clean.pieces), expected)
    assert len(clean.pieces) == 1  # a 0.2 s hole is no gap


def test_gaps_and_position_jumps_split_short_pieces_are_dropped():
    t, xy = line_drive(30)
    t[10:] += 1.0  # 1.1 s without frames
    xy[25:] += [0.0, 50.0]  # 50 m sideways in 0.1 s
    clean = drives.clean_drive(t, xy, min_frames=6)
    assert clean.splits == {"gap": 1, "position jump": 1}
    assert [p.tolist() for p in clean.pieces] == [list(range(10)), list(range(10, 25))]
    assert clean.dropped == {"piece shorter than 6 frames": 5}


def test_summary_report_lists_reasons():
    t, xy = line_drive()
    t[5] = t[4]
    summary = drives.BuildSummary("train")
    summary.drives, summary.frames_read, summary.examples = 1, 20, 10
    summary.add_clean(drives.clean_drive(t, xy))
    summary.drop("drive end", 9)
    text = summary.report()
    assert text.startswith("[train] 10 examples from 20 frames of 1 drives (1 continuous")
    assert "0 relabelled" in text
    assert "dropped 10 frames (drive end: 9, duplicate timestamp: 1)" in text
