"""The consensus over mutual best matches (registration.ransac) and the registrar's `global_estimator`."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from registration import RIENetConfig, Registrar
from registration.ransac import mutual_matches, rigid_ransac
from registration.synthetic import synthetic_pair

SETTINGS = dict(inlier_m=1.0, samples=50000, max_hypotheses=5000)


def _motion(yaw_deg: float, t: tuple[float, float, float]) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("xyz", [1.0, -0.5, yaw_deg], degrees=True).as_matrix()
    T[:3, 3] = t
    return T


def test_mutual_matches_keep_only_the_pairs_that_choose_each_other() -> None:
    M = torch.tensor([[0.7, 0.2, 0.1],  # 0 -> 0, and 0's best source is 0: kept
                      [0.6, 0.3, 0.1],  # 1 -> 0, but 0 prefers source 0: dropped
                      [0.1, 0.1, 0.8],  # 2 -> 2, and 2's best source is 2: kept
                      [0.1, 0.5, 0.4]])  # 3 -> 1, and 1's best source is 3: kept
    src, tgt = mutual_matches(M)
    assert src.tolist() == [0, 2, 3]
    assert tgt.tolist() == [0, 2, 1]


def test_mutual_matches_are_argmax_pairs_where_sampled_points_repeat() -> None:
    """Repeated rows and columns (a sampled point drawn twice) tie: each target keeps the first
    source point that reaches its column's maximum, as argmax over both axes would."""
    rng = np.random.default_rng(5)
    M = torch.rand(60, 50, generator=torch.Generator().manual_seed(5))
    M[rng.integers(0, 60, 20)] = M[rng.integers(0, 60, 20)]  # repeated source points
    M[:, rng.integers(0, 50, 15)] = M[:, rng.integers(0, 50, 15)]  # repeated target points
    M[:, 7] = M[:, 3]
    M[11] = M[2]
    forward, backward = M.argmax(dim=1), M.argmax(dim=0)
    src = torch.arange(60)
    keep = backward[forward] == src
    expected_src, expected_tgt = src[keep].numpy(), forward[keep].numpy()
    got_src, got_tgt = mutual_matches(M)
    assert len(expected_src) >= 5
    np.testing.assert_array_equal(got_src, expected_src)
    np.testing.assert_array_equal(got_tgt, expected_tgt)


def test_rigid_ransac_finds_the_motion_among_85_percent_wrong_matches() -> None:
    rng = np.random.default_rng(3)
    T = _motion(35.0, (6.0, -2.0, 0.3))
    p = rng.uniform([-40, -40, -2], [40, 40, 4], size=(400, 3))
    q = p @ T[:3, :3].T + T[:3, 3] + rng.normal(0.0, 0.05, size=p.shape)
    wrong = rng.permutation(400)[:340]  # 85 % of the matches point somewhere else
    q[wrong] = rng.uniform([-40, -40, -2], [40, 40, 4], size=(340, 3))
    fit = rigid_ransac(p, q, **SETTINGS)
    assert fit is not None
    dR = fit.transform[:3, :3].T @ T[:3, :3]
    assert np.degrees(np.arccos(np.clip((np.trace(dR) - 1) / 2, -1, 1))) < 0.1
    assert np.linalg.norm(fit.transform[:3, 3] - T[:3, 3]) < 0.05
    right = np.ones(400, dtype=bool)
    right[wrong] = False
    assert (fit.inliers & ~right).sum() <= 3  # a wrong match can land within 1 m by chance
    assert (right & ~fit.inliers).sum() == 0
    assert 0 < fit.hypotheses <= SETTINGS["max_hypotheses"]


def test_rigid_ransac_needs_three_matches_that_keep_their_lengths() -> None:
    p = np.array([[0.0, 0.0, 0.0], [5.0, 0.0, 0.0]])
    assert rigid_ransac(p, p, **SETTINGS) is None
    p = np.array([[0.0, 0.0, 0.0], [5.0, 0.0, 0.0], [0.0, 5.0, 0.0]])
    q = np.array([[0.0, 0.0, 0.0], [15.0, 0.0, 0.0], [0.0, -9.0, 0.0]])  # no rigid motion maps p onto q
    assert rigid_ransac(p, q, **SETTINGS) is None


def test_global_estimator_ransac_runs_only_without_a_guess() -> None:
    """The same network and matches: svd and ransac differ from no guess and agree with a guess."""
    small = dict(preset="test", k=8, conv_channels=[8, 8, 16, 16], emb_dims=32, k2=4, num_points=256,
                 voxel_size=0.2, n_iters=2, n_iters_with_init=1, device="cpu")
    src, tgt, _ = synthetic_pair(3000, np.random.default_rng(0))
    svd = Registrar(RIENetConfig(**small), weights=None)
    ransac = Registrar(RIENetConfig(**small, global_estimator="ransac"), weights=None)
    a, b = svd.register(src, tgt), ransac.register(src, tgt)
    assert not np.allclose(a.transform, b.transform)
    assert a.consensus_inliers is None and b.consensus_inliers >= 3
    np.testing.assert_array_equal(a.inlier_weights, b.inlier_weights)  # the network's outputs stay
    guess = _motion(2.0, (0.5, 0.0, 0.0))
    guided = ransac.register(src, tgt, init=guess)
    np.testing.assert_allclose(svd.register(src, tgt, init=guess).transform, guided.transform, atol=1e-12)
    assert guided.consensus_inliers is None


def test_global_ransac_settings_are_checked() -> None:
    with pytest.raises(ValueError):
        RIENetConfig(global_estimator="lmeds")
    with pytest.raises(ValueError):
        RIENetConfig(global_ransac={"inlier_m": 0.0})
