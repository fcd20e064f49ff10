"""Odometry metrics: SfMLearner's snippet ATE by hand, and metric errors on trajectories of known scale."""

from __future__ import annotations

import numpy as np
import pytest

from objdepth_ros.evaluation.odometry import (
    compute_ate,
    dump_xyz,
    evaluate_odometry,
    local_poses,
    snippet_ates,
    trajectory_errors,
)
from objdepth_ros.geometry.cuboid import rotation_y


def straight(n: int, step: float = 1.0) -> np.ndarray:
    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[:, 2, 3] = step * np.arange(n)  # forward along the optical axis z
    return poses


def curved(n: int, step: float = 1.0, turn: float = 0.05) -> np.ndarray:
    poses = [np.eye(4)]
    for _ in range(n - 1):
        T = np.eye(4)
        T[:3, :3] = rotation_y(turn)
        T[2, 3] = step
        poses.append(poses[-1] @ T)
    return np.array(poses)


def test_compute_ate_by_hand():
    gt = np.array([[0.0, 0, 0], [1, 0, 0], [2, 0, 0]])
    assert compute_ate(gt, 0.5 * gt) == pytest.approx(0.0)
    pred = np.array([[0.0, 0, 0], [1, 1, 0], [2, 0, 0]])
    # scale 5/6; errors (-1/6, 5/6, 0) and (-1/3, 0, 0): sqrt(30/36) / 3
    assert compute_ate(gt, pred) == pytest.approx(np.sqrt(30 / 36) / 3)
    # the first points are aligned before the scale fit
    assert compute_ate(gt + 5.0, 0.5 * gt + 1.0) == pytest.approx(compute_ate(gt + 5.0, 0.5 * (gt + 5.0)))


def test_local_poses_and_dump_xyz_follow_monodepth2():
    g = straight(4, 2.0)
    local = local_poses(g)
    assert local.shape == (3, 4, 4)
    np.testing.assert_allclose(local[0][:3, 3], [0, 0, -2.0])  # inv(inv(G0) G1): frame 0 in frame 1
    np.testing.assert_allclose(dump_xyz(local)[:, 2], [0, -2, -4, -6])


def test_snippets_of_a_known_trajectory_with_a_known_scale():
    gt = curved(12)
    pred = curved(12, step=0.5)  # right shape, half the scale
    ates = snippet_ates(gt, pred)
    assert len(ates) == 11  # one per start frame 0..N-2; the last ones are shorter than 5 frames
    np.testing.assert_allclose(ates, 0.0, atol=1e-12)  # the scale fit hides the factor 2
    errs = trajectory_errors(gt, pred)
    assert errs["scale_ratio"] == pytest.approx(0.5)
    assert errs["scale_ratio_median"] == pytest.approx(0.5)
    assert errs["rte"] == pytest.approx(0.5)
    assert errs["rte_percent"] == pytest.approx(50.0)
    assert errs["rre_deg"] == pytest.approx(0.0, abs=1e-9)
    assert errs["distance"] == pytest.approx(11.0)


def test_unscaled_ate_on_a_straight_drive():
    gt, pred = straight(5), straight(5, 0.5)
    errs = trajectory_errors(gt, pred)
    # position errors 0, 0.5, 1, 1.5, 2 along z
    assert errs["ate"] == pytest.approx(np.sqrt(np.mean(np.square([0, 0.5, 1, 1.5, 2]))))
    # the rigid fit cannot scale: it centres both lines, errors -1, -0.5, 0, 0.5, 1
    assert errs["ate_rigid"] == pytest.approx(np.sqrt(np.mean(np.square([1, 0.5, 0, 0.5, 1]))))


def test_odom_origin_does_not_matter():
    gt = curved(8)
    A = np.eye(4)
    A[:3, :3] = rotation_y(1.0)
    A[:3, 3] = [10.0, -2.0, 3.0]
    errs = trajectory_errors(gt, A @ gt)
    assert errs["ate"] == pytest.approx(0.0, abs=1e-9)
    assert errs["rte"] == pytest.approx(0.0, abs=1e-9)
    np.testing.assert_allclose(snippet_ates(gt, A @ gt), 0.0, atol=1e-9)


def test_pooled_results_over_sequences():
    out = evaluate_odometry([(straight(5), straight(5, 0.5)), (straight(3), straight(3, 2.0))], ["a", "b"])
    assert out["frames"] == 8 and out["snippets"] == 4 + 2
    # distance 4 m at half scale and 2 m at double: (2 + 4) / 6
    assert out["scale_ratio"] == pytest.approx(1.0)
    assert out["scale_ratio_median"] == pytest.approx(np.median([0.5] * 4 + [2.0] * 2))
    assert out["rte"] == pytest.approx((4 * 0.5 + 2 * 1.0) / 6)
    assert set(out["sequences"]) == {"a", "b"}
    assert out["snippet_ate"]["mean"] == pytest.approx(0.0, abs=1e-12)


def test_bad_inputs():
    with pytest.raises(ValueError, match="5 ground-truth poses but 4"):
        trajectory_errors(straight(5), straight(4))
    bad = straight(3)
    bad[1, 0, 3] = np.nan
    with pytest.raises(ValueError, match=r"non-finite poses at indices \[1\]"):
        trajectory_errors(straight(3), bad)
    with pytest.raises(ValueError, match=r"\(N, 4, 4\)"):
        local_poses(np.eye(4))
