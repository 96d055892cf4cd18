"""Weighted SVD, the neighbourhood score, kNN helpers and the metric normalisation."""

from __future__ import annotations

import numpy as np
import torch
from scipy.spatial.transform import Rotation

from registration.matching import NeighbourhoodScore, neighbourhood_score_bruteforce
from registration.preprocess import Normalization, knn_graph, knn_numpy, sample_indices
from registration.svd import weighted_procrustes


def _random_rigid(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    return Rotation.random(random_state=rng.integers(1 << 31)).as_matrix(), rng.normal(size=3) * 5.0


def test_weighted_svd_recovers_rigid_transform() -> None:
    rng = np.random.default_rng(0)
    R, t = _random_rigid(rng)
    p = rng.normal(size=(2, 200, 3)) * 10.0
    q = p @ R.T + t
    R_est, t_est = weighted_procrustes(torch.from_numpy(p), torch.from_numpy(q), torch.rand(2, 200, dtype=torch.float64))
    for b in range(2):
        np.testing.assert_allclose(R_est[b].numpy(), R, atol=1e-6)
        np.testing.assert_allclose(t_est[b].numpy(), t, atol=1e-6)


def test_weighted_svd_ignores_zero_weight_outliers() -> None:
    rng = np.random.default_rng(1)
    R, t = _random_rigid(rng)
    p = rng.normal(size=(1, 300, 3)) * 10.0
    q = p @ R.T + t
    bad = rng.random(300) < 0.3
    q[0, bad] += rng.normal(size=(bad.sum(), 3)) * 20.0
    w = torch.from_numpy((~bad).astype(np.float64))[None]
    R_est, t_est = weighted_procrustes(torch.from_numpy(p), torch.from_numpy(q), w)
    np.testing.assert_allclose(R_est[0].numpy(), R, atol=1e-6)
    np.testing.assert_allclose(t_est[0].numpy(), t, atol=1e-6)
    # with uniform weights the outliers do bias it: the test above can fail
    R_bad, _ = weighted_procrustes(torch.from_numpy(p), torch.from_numpy(q), torch.ones_like(w))
    assert np.abs(R_bad[0].numpy() - R).max() > 1e-3


def test_weighted_svd_fixes_reflections() -> None:
    rng = np.random.default_rng(2)
    p = rng.normal(size=(1, 50, 3))
    q = p * np.array([1.0, 1.0, -1.0])  # a mirror image: the best orthogonal map is a reflection
    R_est, _ = weighted_procrustes(torch.from_numpy(p), torch.from_numpy(q), torch.ones(1, 50, dtype=torch.float64))
    assert abs(torch.det(R_est[0]).item() - 1.0) < 1e-9


def test_neighbourhood_score_matches_bruteforce() -> None:
    g = torch.Generator().manual_seed(0)
    B, N, Mq, k2 = 2, 23, 31, 4
    M = torch.softmax(torch.randn(B, N, Mq, generator=g, dtype=torch.float64), dim=-1)
    knn_p = knn_graph(torch.randn(B, N, 3, generator=g, dtype=torch.float64), k2)
    knn_q = knn_graph(torch.randn(B, Mq, 3, generator=g, dtype=torch.float64), k2)
    fast = NeighbourhoodScore(k2)(M, knn_p, knn_q)
    brute = neighbourhood_score_bruteforce(M, knn_p, knn_q)
    assert fast.shape == (B, N, Mq)
    torch.testing.assert_close(fast, brute, atol=1e-12, rtol=0)
    # the neighbours exclude the point itself
    assert not (knn_p == torch.arange(N).view(1, N, 1)).any()
    # an explicit loop over Eq. 2 for one entry
    i, j, b = 5, 7, 1
    ref = sum(M[b, a, c] for a in knn_p[b, i] for c in knn_q[b, j]) / k2
    assert abs(fast[b, i, j].item() - ref.item()) < 1e-12


def test_knn_numpy_and_torch_agree() -> None:
    rng = np.random.default_rng(3)
    xyz = rng.normal(size=(100, 3))
    a = knn_numpy(xyz, 6)
    b = knn_graph(torch.from_numpy(xyz)[None], 6)[0].numpy()
    np.testing.assert_array_equal(a, b)
    d = np.linalg.norm(xyz[:, None] - xyz[None], axis=-1)
    np.fill_diagonal(d, np.inf)
    np.testing.assert_array_equal(np.sort(a, 1), np.sort(np.argsort(d, 1)[:, :6], 1))


def test_knn_numpy_never_lists_a_point_as_its_own_neighbour() -> None:
    # sampling pads small clouds by repetition: exact twins must not break the k columns
    rng = np.random.default_rng(4)
    xyz = rng.normal(size=(40, 3))
    xyz = np.concatenate([xyz, xyz[:10]])  # (50, 3), points 40..49 twin 0..9
    idx = knn_numpy(xyz, 5)
    assert idx.shape == (50, 5)
    assert not (idx == np.arange(50)[:, None]).any()
    twins = np.concatenate([np.arange(40, 50), np.arange(10)])
    assert all(twins[i] in idx[i if i < 10 else i + 30] for i in range(20))


def test_sample_indices_pads_by_repetition() -> None:
    rng = np.random.default_rng(0)
    idx = sample_indices(10, 25, rng)
    assert idx.shape == (25,) and set(idx.tolist()) == set(range(10))
    idx = sample_indices(100, 25, rng)
    assert len(np.unique(idx)) == 25 and idx.max() < 100


def test_metric_transform_recovered_exactly_after_normalisation() -> None:
    rng = np.random.default_rng(4)
    norm = Normalization(center=rng.normal(size=3) * 50.0, scale=37.5)
    R, t = _random_rigid(rng)
    T_n = np.eye(4)
    T_n[:3, :3], T_n[:3, 3] = R, t / 10.0
    x = rng.normal(size=(500, 3)) * 30.0 + norm.center
    y_n = norm.apply(x) @ R.T + T_n[:3, 3]  # what the network sees and predicts
    T = norm.to_metric(T_n)
    np.testing.assert_allclose(x @ T[:3, :3].T + T[:3, 3], norm.points_to_metric(y_n), atol=1e-9, rtol=0)
