"""Differentiable weighted Kabsch / Procrustes with the reflection fix."""

from __future__ import annotations

import torch
from torch import nn


def weighted_procrustes(
    src: torch.Tensor, tgt: torch.Tensor, weights: torch.Tensor, eps: float = 1e-8
) -> tuple[torch.Tensor, torch.Tensor]:
    """R (B, 3, 3), t (B, 3) minimising sum_i w_i ||R p_i + t - q_i||^2.

    src, tgt (B, N, 3), weights (B, N) >= 0.
    """
    w = weights / (weights.sum(dim=1, keepdim=True) + eps)  # (B, N)
    w3 = w.unsqueeze(-1)
    mu_p = (w3 * src).sum(1, keepdim=True)  # (B, 1, 3)
    mu_q = (w3 * tgt).sum(1, keepdim=True)
    H = (src - mu_p).transpose(1, 2) @ (w3 * (tgt - mu_q))  # (B, 3, 3)
    U, _, Vh = torch.linalg.svd(H)
    V = Vh.transpose(1, 2)
    d = torch.det(V @ U.transpose(1, 2))  # -1 for a reflection
    fix = torch.ones_like(H[:, 0])  # (B, 3)
    fix = torch.cat([fix[:, :2], d.unsqueeze(1)], dim=1)
    R = V @ torch.diag_embed(fix) @ U.transpose(1, 2)
    t = mu_q.squeeze(1) - (R @ mu_p.transpose(1, 2)).squeeze(-1)
    return R, t


class WeightedSVD(nn.Module):
    def __init__(self, eps: float = 1e-8) -> None:
        super().__init__()
        self.eps = eps

    def forward(self, src: torch.Tensor, tgt: torch.Tensor, weights: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return weighted_procrustes(src, tgt, weights, self.eps)
