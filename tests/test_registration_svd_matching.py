"""Weighted SVD, the neighbourhood score, kNN helpers and the metric normalisation."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from registration.matching import (
    GuidedMatching,
    MatchingMap,
    MatchingRefinement,
    NeighbourhoodScore,
    PointPredictor,
)
from oracles import knn_graph, neighbourhood_score_bruteforce
from registration.preprocess import Normalization, knn_numpy, sample_indices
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


def _guided_inputs(seed: int, B: int = 2, N: int = 40, Mq: int = 33, d: int = 6, k2: int = 4):
    g = torch.Generator().manual_seed(seed)
    src = torch.randn(B, N, 3, generator=g, dtype=torch.float64)
    tgt = torch.randn(B, Mq, 3, generator=g, dtype=torch.float64)
    phi_p = torch.randn(B, N, d, generator=g, dtype=torch.float64)
    phi_q = torch.randn(B, Mq, d, generator=g, dtype=torch.float64)
    return phi_p, phi_q, src, tgt, knn_graph(src, k2), knn_graph(tgt, k2)


@pytest.mark.parametrize("refine", [True, False])
def test_guided_matching_with_every_candidate_is_the_dense_map(refine: bool) -> None:
    phi_p, phi_q, src, tgt, knn_p, knn_q = _guided_inputs(3)
    k2, Mq = 4, tgt.shape[1]
    pseudo, M_c, cand = GuidedMatching(k2, alpha=0.5, refine=refine)(phi_p, phi_q, src, tgt, knn_p, knn_q, candidates=Mq)
    D, M = MatchingMap()(phi_p, phi_q)
    if refine:
        M = MatchingRefinement(0.5)(D.clone(), NeighbourhoodScore(k2)(M, knn_p, knn_q))
    dense_from_guided = torch.zeros_like(M).scatter_(2, cand, M_c)
    torch.testing.assert_close(dense_from_guided, M, atol=1e-12, rtol=0)
    torch.testing.assert_close(pseudo, PointPredictor()(M, tgt), atol=1e-12, rtol=0)


def test_guided_matching_scores_the_dense_map_zeroed_off_the_candidates() -> None:
    phi_p, phi_q, src, tgt, knn_p, knn_q = _guided_inputs(4)
    k2, K = 4, 6
    pseudo, M_ref, cand = GuidedMatching(k2, 0.5, refine=True)(phi_p, phi_q, src, tgt, knn_p, knn_q, candidates=K)
    _, M_raw, cand2 = GuidedMatching(k2, 0.5, refine=False)(phi_p, phi_q, src, tgt, knn_p, knn_q, candidates=K)
    assert cand.shape == (2, 40, K) and torch.equal(torch.sort(cand, -1).values, torch.sort(cand2, -1).values)
    # the candidates are exactly the K nearest target points
    nearest = torch.cdist(src, tgt).topk(K, largest=False).indices
    assert torch.equal(torch.sort(cand, -1).values, torch.sort(nearest, -1).values)
    # Eq. 2 by brute force on the masked map, then Eq. 3 restricted to the candidates
    masked = torch.zeros(2, 40, tgt.shape[1], dtype=torch.float64).scatter_(2, cand2, M_raw)
    S = neighbourhood_score_bruteforce(masked, knn_p, knn_q).gather(2, cand)
    D = torch.cdist(phi_p, phi_q).gather(2, cand)
    expected = torch.softmax(-torch.exp(0.5 - S) * D, dim=-1)
    torch.testing.assert_close(M_ref, expected, atol=1e-10, rtol=0)
    q_c = tgt[torch.arange(2).view(2, 1, 1), cand]  # (B, N, K, 3)
    torch.testing.assert_close(pseudo, (expected.unsqueeze(-1) * q_c).sum(2), atol=1e-10, rtol=0)


def test_graph_inlier_inference_path_equals_the_convolutions() -> None:
    from registration.inlier import GraphInlierEvaluator

    torch.manual_seed(5)
    module = GraphInlierEvaluator(k2=8, kernel_size=3, edge_channels=(16, 32), attention_channels=16, weight_hidden=8)
    with torch.no_grad():  # non-trivial BN statistics and affine parameters to fold
        bn = module.v[1]
        bn.running_mean.uniform_(-0.5, 0.5)
        bn.running_var.uniform_(0.5, 2.0)
        bn.weight.uniform_(0.5, 1.5)
        bn.bias.uniform_(-0.2, 0.2)
    src = torch.randn(2, 300, 3) * 5
    pseudo = src + 0.3 * torch.randn_like(src)
    knn = torch.randint(0, 300, (2, 300, 10))
    module.eval()
    fast = module(src, pseudo, knn)  # (B, N) channels-last inference path
    for m in module.modules():  # the convolution path with the same (eval) BN statistics
        m.training = False
    module.training = True
    module.v.training = False
    ref = module(src, pseudo, knn)
    assert fast.shape == (2, 300)
    torch.testing.assert_close(fast, ref, atol=1e-6, rtol=1e-5)
    assert (fast - fast.mean()).abs().max() > 1e-3  # the weights vary: the comparison means something


def _graph_inlier_logits(module, src: torch.Tensor, pseudo: torch.Tensor, knn: torch.Tensor) -> torch.Tensor:
    """g (B, N) of GraphInlierEvaluator by hand, through its nn.Sequential layers in whatever mode they are in:
    edges e_ik = x_i - x_k over p_i's k2 neighbours, v on the p and q' edges in one batch, e = v(e^p) - v(e^q'),
    tau = softmax over the neighbours of u(e), g on the tau-weighted sum of u's hidden layer."""
    B, N, _ = src.shape
    idx = knn[..., : module.k2]  # (B, N, k2)
    both = torch.cat([src, pseudo])  # (2B, N, 3)
    rows = torch.arange(2 * B)[:, None, None]  # (2B, 1, 1)
    edges = both[:, :, None, :] - both[rows, torch.cat([idx, idx])]  # (2B, N, k2, 3)
    f = module.v(edges.permute(0, 3, 2, 1))  # (2B, c2, k', N)
    e = f[:B] - f[B:]  # (B, c2, k', N)
    h = module.u_hidden(e)  # (B, att, k', N)
    tau = torch.softmax(module.u_logits(h), dim=2)  # (B, att, k', N)
    return module.g((tau * h).sum(dim=2))[:, 0]  # (B, N)


def test_graph_inlier_weight_is_one_minus_tanh_of_the_logit() -> None:
    from registration.inlier import GraphInlierEvaluator

    torch.manual_seed(11)
    # float64: the logits are spread below by a factor ~600, which float32's rounding would follow
    module = GraphInlierEvaluator(k2=8, kernel_size=3, edge_channels=(16, 32), attention_channels=16, weight_hidden=8).double()
    with torch.no_grad():
        bn = module.v[1]
        bn.running_mean.uniform_(-0.5, 0.5)
        bn.running_var.uniform_(0.5, 2.0)
        bn.weight.uniform_(0.5, 1.5)
        bn.bias.uniform_(-0.2, 0.2)
    src = torch.randn(2, 200, 3, dtype=torch.float64) * 5  # (B, N, 3)
    pseudo = src + torch.rand(2, 200, 1, dtype=torch.float64) * torch.randn_like(src)  # each correspondence 0-1 m off on its own scale
    knn = torch.randint(0, 200, (2, 200, 10))  # (B, N, K)
    module.eval()  # the channels-last path with BN folded: it does not call module.g
    with torch.no_grad():  # the seeded init gives g within 0.22-0.26: spread it to std 2 around 0
        g0 = _graph_inlier_logits(module, src, pseudo, knn)
        last = module.g[2]
        scale = 2.0 / g0.std()
        last.bias.copy_((last.bias - g0.mean()) * scale)
        last.weight.mul_(scale)
    with torch.no_grad():
        w_eval = module(src, pseudo, knn)
        g_eval = _graph_inlier_logits(module, src, pseudo, knn)  # the Sequential layers, BN on running stats
    torch.testing.assert_close(w_eval, 1.0 - torch.tanh(g_eval.abs()), atol=1e-6, rtol=0)
    module.train()  # BN on the batch statistics, the convolution path
    logits = []  # module.g's output inside forward
    hook = module.g.register_forward_hook(lambda _m, _i, out: logits.append(out[:, 0]))
    with torch.no_grad():
        w_train = module(src, pseudo, knn)
    hook.remove()
    with torch.no_grad():
        g_train = _graph_inlier_logits(module, src, pseudo, knn)
    assert len(logits) == 1
    torch.testing.assert_close(logits[0], g_train, atol=1e-6, rtol=0)
    torch.testing.assert_close(w_train, 1.0 - torch.tanh(logits[0].abs()), atol=1e-6, rtol=0)
    assert g_eval.abs().max() > 3.0 and (g_eval.abs() < 0.2).any()  # w from ~0 to ~1
    assert (g_train > 0).any() and (g_train < 0).any()  # |g| matters
    assert (g_eval - g_train).abs().max() > 1e-2  # the two BN modes differ: each path is checked on its own


def test_mlp_inlier_weight_is_one_minus_tanh_of_the_logit() -> None:
    from registration.inlier import MLPInlierEvaluator

    torch.manual_seed(12)
    module = MLPInlierEvaluator((32, 16))
    with torch.no_grad():
        module.mlp[4].weight.mul_(4.0)
    src = torch.randn(2, 100, 3) * 5  # (B, N, 3)
    pseudo = src + torch.randn_like(src)
    with torch.no_grad():
        w = module(src, pseudo, torch.zeros(2, 100, 4, dtype=torch.long))
        g = module.mlp(torch.cat([src, pseudo], dim=-1))[..., 0]  # (B, N)
    torch.testing.assert_close(w, 1.0 - torch.tanh(g.abs()), atol=1e-6, rtol=0)
    assert g.abs().max() > 1.5 and (g.abs() < 0.3).any()


@pytest.mark.parametrize("training", [False, True])
def test_edge_layer_pooled_equals_pooling_its_output(training: bool) -> None:
    from registration.features import EdgeLayer

    torch.manual_seed(3)
    layer = EdgeLayer(8, 12)
    with torch.no_grad():  # a BN with negative scales too: the fold must still commute with the max
        layer.bn.running_mean.uniform_(-0.5, 0.5)
        layer.bn.running_var.uniform_(0.5, 2.0)
        layer.bn.weight.uniform_(-1.5, 1.5)
        layer.bn.bias.uniform_(-0.5, 0.5)
    layer.train(training)
    x = torch.randn(2, 64, 16, 8)  # (B, N, k, C_in)
    with torch.no_grad():
        pooled, ref = layer.pooled(x), layer(x).amax(dim=-2)
    assert pooled.shape == (2, 64, 12)
    if training:
        torch.testing.assert_close(pooled, ref, atol=0, rtol=0)
    else:  # bias and ReLU after the max: the same up to the gemm's rounding of the folded bias
        torch.testing.assert_close(pooled, ref, atol=1e-6, rtol=1e-6)
    assert (ref == 0).float().mean() > 0.05 and (ref > 0).float().mean() > 0.3  # the ReLU acts


def test_nearest_neighbours_match_brute_force() -> None:
    from registration.preprocess import nearest_neighbours

    rng = np.random.default_rng(4)
    points, query = rng.uniform(-30, 30, size=(800, 3)), rng.uniform(-30, 30, size=(300, 3))
    idx = nearest_neighbours(query, points, 9)
    d = np.linalg.norm(query[:, None] - points[None], axis=2)
    assert idx.shape == (300, 9) and idx.dtype == np.int64
    np.testing.assert_array_equal(idx, np.argsort(d, axis=1)[:, :9])
    assert nearest_neighbours(query, points[:4], 9).shape == (300, 4)  # k capped at the cloud size
