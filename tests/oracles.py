"""Direct, slow evaluations that tests compare the library's fast ones against."""

from __future__ import annotations

import torch


def knn_graph(xyz: torch.Tensor, k: int) -> torch.Tensor:
    """(B, N, k) kNN indices of (B, N, 3) points from the full distance matrix, the point itself
    excluded (a duplicate listed before it takes its place, and the farthest of the k + 1 goes)."""
    with torch.no_grad():
        idx = torch.cdist(xyz, xyz).topk(k + 1, dim=-1, largest=False, sorted=True).indices  # (B, N, k+1)
    B, N, kp1 = idx.shape
    keep = idx != torch.arange(N).view(1, N, 1)
    keep[..., -1] &= ~keep.all(-1)  # no self in the row: drop the farthest
    return idx[keep].view(B, N, kp1 - 1)


def neighbourhood_score_bruteforce(M: torch.Tensor, knn_p: torch.Tensor, knn_q: torch.Tensor) -> torch.Tensor:
    """Eq. 2 directly, with the (B, N, k2, Mq, k2) gather: S_ij = (1/k2) sum_{i' in N(p_i)} sum_{j' in N(q_j)} M_i'j'."""
    B, N, Mq = M.shape
    k2 = knn_p.shape[-1]
    b = torch.arange(B).view(B, 1, 1, 1, 1)
    ii = knn_p.view(B, N, k2, 1, 1)
    jj = knn_q.view(B, 1, 1, Mq, k2)
    return M[b, ii, jj].sum(dim=(2, 4)) / k2  # (B, N, Mq)
