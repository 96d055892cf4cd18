"""Matching map (Eq. 1), neighbourhood score (Eq. 2), refined map (Eq. 3), point predictor (Eq. 4)."""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from registration.knn import nearest_neighbours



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


def transpose_copy(x: torch.Tensor, block: int = 32) -> torch.Tensor:
    """Contiguous (B, C, R) transpose of a contiguous (B, R, C) tensor.

    Done in two cache-friendly passes over column blocks: a one-pass strided copy of a
    2048 x 2048 map thrashes the cache (power-of-two row stride) and measured 2-3x slower here.
    """
    B, R, C = x.shape
    if C % block or R < block:
        return x.transpose(1, 2).contiguous()
    blocks = x.reshape(B, R, C // block, block).permute(0, 2, 1, 3).contiguous()  # (B, C/b, R, b)
    return blocks.transpose(2, 3).reshape(B, C, R)


class NeighbourhoodScore(nn.Module):
    """S_ij = (1/k2) sum_{i' in N(p_i)} sum_{j' in N(q_j)} M_i'j', neighbours exclude the point.

    This is S = A_P M A_Q^T / k2 for the sparse kNN adjacencies A, evaluated as two row
    gather-sums (embedding_bag: sum over i', then over j' on the transposed map): O(N*M)
    memory and 2*k2*N*M adds, instead of the N*k2*M*k2 gather.
    We divide by k2 (not k2^2) so that S lies in [0, 1] (a row of M sums to 1) and alpha = 0.5
    sits in the middle of its range: S is the mean mass that p_i's neighbours put on q_j's
    neighbourhood.
    """

    def __init__(self, k2: int) -> None:
        super().__init__()
        self.k2 = k2

    def forward(self, M: torch.Tensor, knn_p: torch.Tensor, knn_q: torch.Tensor) -> torch.Tensor:
        """M (B, N, Mq), knn_p (B, N, >=k2), knn_q (B, Mq, >=k2) -> S (B, N, Mq).

        S is returned as a transposed view of a contiguous (B, Mq, N) buffer.
        """
        B, N, Mq = M.shape
        off = torch.arange(B, device=M.device).view(B, 1, 1)
        bags_p = (knn_p[..., : self.k2] + off * N).reshape(B * N, self.k2)
        bags_q = (knn_q[..., : self.k2] + off * Mq).reshape(B * Mq, self.k2)
        AM = F.embedding_bag(bags_p, M.reshape(B * N, Mq), mode="mean")  # (B*N, Mq): A_P M / k2
        AM_t = transpose_copy(AM.view(B, N, Mq)).view(B * Mq, N)
        S_t = F.embedding_bag(bags_q, AM_t, mode="sum")  # (B*Mq, N): (A_Q (A_P M)^T / k2)
        return S_t.view(B, Mq, N).transpose(1, 2)


class MatchingRefinement(nn.Module):
    """M' = softmax_j(-exp(alpha - S) * D)."""

    def __init__(self, alpha: float = 0.5) -> None:
        super().__init__()
        self.alpha = alpha

    def forward(self, D: torch.Tensor, S: torch.Tensor) -> torch.Tensor:
        """D, S (B, N, M) -> M'. Without autograd, D's buffer is overwritten (fewer passes over (B, N, M))."""
        if _no_grad(D, S):
            S_t = S.transpose(1, 2)  # NeighbourhoodScore's contiguous (B, M, N) buffer
            factor = transpose_copy(torch.rsub(S_t, self.alpha).exp_()) if S_t.is_contiguous() else torch.exp(self.alpha - S)
            return torch.softmax(D.mul_(factor).neg_(), dim=-1)
        return torch.softmax(-torch.exp(self.alpha - S) * D, dim=-1)


class PointPredictor(nn.Module):
    """Pseudo targets q'_i = sum_j M'_ij q_j."""

    def forward(self, M: torch.Tensor, q: torch.Tensor) -> torch.Tensor:  # (B,N,M),(B,M,3) -> (B,N,3)
        return M @ q


def candidate_indices(src: torch.Tensor, tgt: torch.Tensor, k: int) -> torch.Tensor:
    """(B, N, 3), (B, M, 3) -> (B, N, k) int64: the k nearest target points of each source point."""
    k = min(k, tgt.shape[1])
    if src.device.type != "cpu":
        return torch.cdist(src, tgt).topk(k, dim=-1, largest=False, sorted=False).indices
    # A kNN index is ~5x faster than the dense (N, M) distances and top-k on CPU.
    out = [nearest_neighbours(s_.detach().numpy(), t.detach().numpy(), k) for s_, t in zip(src, tgt)]
    return torch.from_numpy(np.stack(out).reshape(src.shape[0], src.shape[1], k))


def _take(x: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """x (B, M, C) at idx (B, N, K) -> (B, N, K, C)."""
    B, M, C = x.shape
    off = (torch.arange(B, device=x.device) * M).view(B, 1, 1)
    # index_select, not advanced indexing: the same values 3-5x faster on CPU
    return x.reshape(B * M, C).index_select(0, (idx + off).reshape(-1)).view(*idx.shape, C)


class GuidedMatching(nn.Module):
    """Eqs. 1-4 with each source point's matches restricted to its K nearest target points at the
    current pose: for registration from an initial guess (odometry), where the guess already
    places a point's correspondence within a few metres.

    The dense map compares every pair of the 2048 x 2048 points, and with under-trained features
    most of its mass lies metres from the true correspondence. Here M and M' are softmaxes over
    the K candidates only (zero elsewhere), and the neighbourhood score S = A_P M A_Q^T / k2 is
    that of the dense map with those zeros, evaluated at the candidates. Cost O(N M) memory for
    a zeroed table, but no (N, M) softmax, transpose or distance matrix.
    """

    def __init__(self, k2: int, alpha: float = 0.5, refine: bool = True) -> None:
        super().__init__()
        self.k2 = k2
        self.alpha = alpha
        self.refine = refine
        self._table: torch.Tensor | None = None  # (>= B*N*Mq,) zeros between inference calls

    def forward(
        self,
        phi_p: torch.Tensor,  # (B, N, d)
        phi_q: torch.Tensor,  # (B, M, d)
        src: torch.Tensor,  # (B, N, 3) at the current pose, target frame
        tgt: torch.Tensor,  # (B, M, 3)
        knn_p: torch.Tensor,  # (B, N, >=k2)
        knn_q: torch.Tensor,  # (B, M, >=k2)
        candidates: int,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """-> pseudo targets (B, N, 3), the map M' over the candidates (B, N, K), candidates (B, N, K)."""
        B, N, _ = src.shape
        Mq = tgt.shape[1]
        cand = candidate_indices(src, tgt, candidates)  # (B, N, K)
        phi_c = _take(phi_q, cand)  # (B, N, K, d)
        dot = (phi_c @ phi_p.unsqueeze(-1)).squeeze(-1)  # (B, N, K)
        sq = phi_p.pow(2).sum(-1, keepdim=True) + _take(phi_q.pow(2).sum(-1, keepdim=True), cand).squeeze(-1) - 2 * dot
        D = sq.clamp_min(1e-12).sqrt()  # (B, N, K)
        M = torch.softmax(-D, dim=-1)
        if self.refine:
            S = self._score(M, cand, knn_p, knn_q, Mq)  # (B, N, K)
            M = torch.softmax(-torch.exp(self.alpha - S) * D, dim=-1)
        pseudo = (M.unsqueeze(-1) * _take(tgt, cand)).sum(2)  # (B, N, 3)
        return pseudo, M, cand

    def _score(self, M: torch.Tensor, cand: torch.Tensor, knn_p: torch.Tensor, knn_q: torch.Tensor, Mq: int) -> torch.Tensor:
        """S_ic = (1/k2) sum_{j' in N(q_c)} (A_P M)_ij' for M (B, N, K) over the candidates cand.

        A_P M (the mass p_i's neighbours put on each target point) has at most k2 * K non-zeros per
        row: they are scatter-added into a zeroed (N, Mq) table and read back at the candidates'
        neighbourhoods, 2 * N * K * k2 accesses (6.7 -> 2.0 ms at 2048 points, K = 8, k2 = 8,
        against a lookup of each of the k2^2 (i', j') pairs).
        """
        B, N, K = M.shape
        k2 = self.k2
        nb = knn_p[..., :k2] + (torch.arange(B, device=M.device) * N).view(B, 1, 1)  # (B, N, k2): flat rows i'
        rows = nb.reshape(-1)
        cols = cand.reshape(B * N, K).index_select(0, rows).view(B, N, k2, K)  # target points j' of the rows i'
        mass = M.reshape(B * N, K).index_select(0, rows).view(B, N, k2, K)  # M_i'j'
        row = (torch.arange(B * N, device=M.device) * Mq).view(B, N, 1, 1)  # flat offset of row i
        scatter = (row + cols).reshape(-1)
        hood = _take(knn_q[..., :k2], cand)  # (B, N, K, k2): j' in N(q_c)
        # Inference keeps one zeroed table between calls and re-zeroes what it wrote (filling 16 MB
        # anew cost 1.6 ms a call); with autograd every call gets its own.
        inference = _no_grad(M)
        table = self._table if inference else None
        if table is None or table.numel() < B * N * Mq or table.dtype != M.dtype or table.device != M.device:
            table = M.new_zeros(B * N * Mq)
            if inference:
                self._table = table
        try:
            table.index_add_(0, scatter, mass.reshape(-1))
            return table.index_select(0, (row + hood).reshape(-1)).view(B, N, K, k2).sum(-1) / k2
        finally:
            if inference:
                table.index_fill_(0, scatter, 0.0)
