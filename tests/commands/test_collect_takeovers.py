"""The summary `cict collect-takeovers` prints, from hand-made episode infos."""

import pytest

from cict_jax.commands import collect_takeovers


def _info(frames, left, right, success, **extra):
    return {"frames": frames, "learner_share": 1.0, "frames_left_1m": left,
            "frames_right_1m": right, "success": success, "complete_rollouts": frames - 1,
            **extra}


def test_the_summary_of_a_relabelled_collection():
    infos = [_info(100, 30, 0, False), _info(50, 0, 10, True)]
    summary = collect_takeovers.collection_summary(infos, relabel=True)
    assert summary["episodes"] == 2 and summary["frames"] == 150
    assert summary["complete_rollouts"] == 148
    assert summary["frames_left_1m_pct"] == pytest.approx(20.0)  # 30 of 150
    assert summary["frames_right_1m_pct"] == pytest.approx(100 * 10 / 150)
    assert summary["success_rate"] == pytest.approx(50.0)
    assert "takeovers" not in summary


def test_episodes_recorded_without_side_counts_are_left_out_of_the_shares():
    old = {"frames": 200, "learner_share": 0.5, "success": False,
           "takeovers": {"offset": 2, "brake": 1, "random": 0}}
    new = _info(100, 25, 5, False, takeovers={"offset": 1, "brake": 0, "random": 3})
    summary = collect_takeovers.collection_summary([old, new], relabel=False)
    assert summary["learner_share"] == pytest.approx((0.5 * 200 + 100) / 300)
    assert summary["takeovers"] == {"offset": 3, "brake": 1, "random": 3}
    assert summary["frames_left_1m_pct"] == pytest.approx(25.0)  # of the 100 counted frames
    assert summary["frames_right_1m_pct"] == pytest.approx(5.0)
