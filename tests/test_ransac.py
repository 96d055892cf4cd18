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
    np.testing.assert_array_equal(a.inlier_weights, b.inlier_weights)  # the network's outputs stay
    guess = _motion(2.0, (0.5, 0.0, 0.0))
    np.testing.assert_allclose(svd.register(src, tgt, init=guess).transform,
                               ransac.register(src, tgt, init=guess).transform, atol=1e-12)


def test_global_ransac_settings_are_checked() -> None:
    with pytest.raises(ValueError):
        RIENetConfig(global_estimator="lmeds")
    with pytest.raises(ValueError):
        RIENetConfig(global_ransac={"inlier_m": 0.0})
