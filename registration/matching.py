"""Matching map (Eq. 1), neighbourhood score (Eq. 2), refined map (Eq. 3), point predictor (Eq. 4)."""

from __future__ import annotations

import warnings

import torch
from torch import nn


def _no_grad(*tensors: torch.Tensor) -> bool:
    """True when no autograd graph is being built: (B, N, M) buffers may then be reused in place."""
    return not torch.is_grad_enabled() or not any(t.requires_grad for t in tensors)


def feature_distance(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """(B, N, d), (B, M, d) -> (B, N, M) Euclidean distances, via one fused matmul."""
    norms = a.pow(2).sum(-1, keepdim=True) + b.pow(2).sum(-1).unsqueeze(1)  # (B, N, M)
    sq = torch.baddbmm(norms, a, b.transpose(1, 2), alpha=-2.0)
    if _no_grad(a, b):
        return sq.clamp_min_(1e-12).sqrt_()
    return sq.clamp_min(1e-12).sqrt()


class MatchingMap(nn.Module):
    """D_ij = ||phi_pi - phi_qj||, M = softmax_j(-D)."""

    def forward(self, phi_p: torch.Tensor, phi_q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        D = feature_distance(phi_p, phi_q)  # (B, N, M)
        return D, torch.softmax(-D, dim=-1)


def adjacency_csr(knn: torch.Tensor, dtype: torch.dtype) -> torch.Tensor:
    """Block-diagonal (B*N, B*N) sparse CSR kNN adjacency A[i, i'] = 1 for i' in N(i)."""
    B, N, k = knn.shape
    torch.sparse.check_sparse_tensor_invariants.disable()  # built valid by construction
    cols = (knn + (torch.arange(B, device=knn.device) * N).view(B, 1, 1)).reshape(-1)
    crow = torch.arange(0, B * N * k + 1, k, device=knn.device)
    values = torch.ones(B * N * k, dtype=dtype, device=knn.device)
    with warnings.catch_warnings():  # "CSR support is in beta": the ops used here are stable
        warnings.simplefilter("ignore", UserWarning)
        return torch.sparse_csr_tensor(crow, cols, values, (B * N, B * N))


class NeighbourhoodScore(nn.Module):
    """S_ij = (1/k2) sum_{i' in N(p_i)} sum_{j' in N(q_j)} M_i'j', neighbours exclude the point.

    Computed as A_P M A_Q^T / k2 with sparse adjacencies: O(N*M) memory, 2*k2*N*M flops.
    We divide by k2 (not k2^2) so that S lies in [0, 1] (a row of M sums to 1) and alpha = 0.5
    sits in the middle of its range: S is the mean mass that p_i's neighbours put on q_j's
    neighbourhood.
    """

    def __init__(self, k2: int) -> None:
        super().__init__()
        self.k2 = k2

    def forward(self, M: torch.Tensor, knn_p: torch.Tensor, knn_q: torch.Tensor) -> torch.Tensor:
        """M (B, N, Mq), knn_p (B, N, >=k2), knn_q (B, Mq, >=k2) -> S (B, N, Mq)."""
        B, N, Mq = M.shape
        A_p = adjacency_csr(knn_p[..., : self.k2], M.dtype)
        A_q = adjacency_csr(knn_q[..., : self.k2], M.dtype)
        AM = (A_p @ M.reshape(B * N, Mq)).view(B, N, Mq)  # sum over i'
        S_t = A_q @ AM.transpose(1, 2).reshape(B * Mq, N)  # sum over j', (B*Mq, N)
        # a transposed view of a (B, Mq, N) buffer: the refinement reads it once, no extra copy
        return S_t.view(B, Mq, N).transpose(1, 2) / self.k2


def neighbourhood_score_bruteforce(M: torch.Tensor, knn_p: torch.Tensor, knn_q: torch.Tensor) -> torch.Tensor:
    """Direct evaluation of Eq. 2 with the (B, N, k2, Mq, k2) gather; for tests only."""
    B, N, Mq = M.shape
    k2 = knn_p.shape[-1]
    b = torch.arange(B).view(B, 1, 1, 1, 1)
    ii = knn_p.view(B, N, k2, 1, 1)
    jj = knn_q.view(B, 1, 1, Mq, k2)
    return M[b, ii, jj].sum(dim=(2, 4)) / k2  # (B, N, Mq)


class MatchingRefinement(nn.Module):
    """M' = softmax_j(-exp(alpha - S) * D)."""

    def __init__(self, alpha: float = 0.5) -> None:
        super().__init__()
        self.alpha = alpha

    def forward(self, D: torch.Tensor, S: torch.Tensor) -> torch.Tensor:
        """D, S (B, N, M) -> M'. Without autograd, D's and S's buffers are overwritten (fewer passes)."""
        if _no_grad(D, S):
            factor = S.neg_().add_(self.alpha).exp_().neg_()  # -exp(alpha - S), in S's memory order
            return torch.softmax(D.mul_(factor), dim=-1)
        return torch.softmax(-torch.exp(self.alpha - S) * D, dim=-1)


class PointPredictor(nn.Module):
    """Pseudo targets q'_i = sum_j M'_ij q_j."""

    def forward(self, M: torch.Tensor, q: torch.Tensor) -> torch.Tensor:  # (B,N,M),(B,M,3) -> (B,N,3)
        return M @ q
