"""Gradients of the unsupervised losses, and that a few optimisation steps reduce the error."""

from __future__ import annotations

import numpy as np
import torch

from registration.config import RIENetConfig
from registration.losses import get_loss
from registration.model import get_model
from oracles import knn_graph
from registration.synthetic import structured_cloud

SMALL = dict(k=8, conv_channels=[8, 8, 16, 16], emb_dims=32, k2=4, num_points=64, top_k_inliers=32, huber_beta=0.01)


def _batch(n: int, seed: int, angle_deg: float = 10.0, shift: float = 0.3, noise: float = 0.005):
    rng = np.random.default_rng(seed)
    src = structured_cloud(n, rng, extent=3.0) / 3.0
    ang = np.radians(angle_deg)
    R = np.array([[np.cos(ang), -np.sin(ang), 0], [np.sin(ang), np.cos(ang), 0], [0, 0, 1.0]])
    t = np.array([shift, -shift / 2, 0.05])
    tgt = src @ R.T + t + rng.normal(0, noise, src.shape)
    s = torch.tensor(src, dtype=torch.float32)[None]
    q = torch.tensor(tgt, dtype=torch.float32)[None]
    K = max(SMALL["k"], SMALL["k2"])
    return s, q, knn_graph(s, K), knn_graph(q, K), R, t


def _grads(model, loss) -> dict[str, float]:
    model.zero_grad()
    loss.backward(retain_graph=True)
    return {n: (0.0 if p.grad is None else p.grad.abs().sum().item()) for n, p in model.named_parameters()}


def test_gradients_reach_every_parameter() -> None:
    torch.manual_seed(0)
    cfg = RIENetConfig(**SMALL, n_iters=2)
    model, loss_fn = get_model(cfg).train(), get_loss(cfg)
    s, q, ks, kq, _, _ = _batch(96, 0)
    terms = loss_fn(model(s, q, ks, kq))
    total = _grads(model, terms.total)
    assert all(v > 0 for v in total.values()), [n for n, v in total.items() if v == 0]
    reach_g = _grads(model, terms.global_alignment)
    reach_n = _grads(model, terms.neighbourhood_consensus)
    # L_g and L_n act through the SVD, so they reach the features and the inlier module
    assert all(v > 0 for v in reach_g.values())
    assert all(v > 0 for v in reach_n.values())

    # with one iteration L_s only sees M': the features, never the inlier module
    model1 = get_model(RIENetConfig(**SMALL, n_iters=1)).train()
    terms1 = loss_fn(model1(s, q, ks, kq))
    reach_s = _grads(model1, terms1.spatial_consistency)
    assert all(v > 0 for n, v in reach_s.items() if n.startswith("features."))
    assert all(v == 0 for n, v in reach_s.items() if n.startswith("inlier."))


def _rotation_error_deg(R_est: np.ndarray, R: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip((np.trace(R_est.T @ R) - 1) / 2, -1, 1))))


def test_unsupervised_training_reduces_registration_error() -> None:
    torch.manual_seed(0)
    cfg = RIENetConfig(**SMALL, n_iters=2)
    model, loss_fn = get_model(cfg), get_loss(cfg)
    s, q, ks, kq, R, t = _batch(128, 1)

    def error() -> float:
        model.eval()
        with torch.no_grad():
            out = model(s, q, ks, kq)
        model.train()
        R_est, t_est = out.rotation[0].double().numpy(), out.translation[0].double().numpy()
        return _rotation_error_deg(R_est, R) + 10.0 * float(np.linalg.norm(t_est - t))  # deg + 10 deg per unit

    before = error()
    opt = torch.optim.Adam(model.parameters(), lr=1e-2)
    for _ in range(100):
        opt.zero_grad()
        loss_fn(model(s, q, ks, kq)).total.backward()
        opt.step()
    after = error()
    assert after < 0.5 * before, (before, after)
