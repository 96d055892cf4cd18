"""RIENet's unsupervised losses (no ground truth): L = sum_iters L_g + gamma L_n + theta L_s."""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from registration.config import RIENetConfig
from registration.features import gather_neighbours
from registration.model import RIENetOutput


def select_inliers(weights: torch.Tensor, top_k: int) -> torch.Tensor:
    """(B, N) weights -> (B, k') indices of the k' = min(top_k, N) largest (not differentiated)."""
    return weights.detach().topk(min(top_k, weights.shape[1]), dim=1).indices


def _rows(x: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """x (B, N, ...) at idx (B, K) -> (B, K, ...)."""
    return x[torch.arange(x.shape[0], device=x.device).unsqueeze(1), idx]


class GlobalAlignmentLoss(nn.Module):
    """Huber (smooth-L1, threshold beta) on squared nearest-neighbour distances, both directions.

    beta is in the units of the squared coordinates the loss sees (metres^2 for metric clouds).
    """

    def __init__(self, beta: float) -> None:
        super().__init__()
        self.beta = beta

    def forward(self, source: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        """source (B, N, 3) already transformed, target (B, M, 3) -> scalar."""
        # Nearest neighbours without autograd, then differentiable distances of those pairs only:
        # the same value and gradient as amin over the full (B, N, M) map, without its backward.
        with torch.no_grad():
            d = torch.cdist(source, target)  # (B, N, M)
            nn_t = d.argmin(dim=2)  # (B, N) nearest target of each source point
            nn_s = d.argmin(dim=1)  # (B, M) nearest source of each target point
            del d
        d2_fwd = (source - _rows(target, nn_t)).pow(2).sum(-1)  # (B, N)
        d2_bwd = (target - _rows(source, nn_s)).pow(2).sum(-1)  # (B, M)
        fwd = F.smooth_l1_loss(d2_fwd, torch.zeros_like(d2_fwd), beta=self.beta)
        bwd = F.smooth_l1_loss(d2_bwd, torch.zeros_like(d2_bwd), beta=self.beta)
        return fwd + bwd


class NeighbourhoodConsensusLoss(nn.Module):
    """Over the top-k' inliers and their k2 source neighbours j (plus themselves), the mean of
    ||R p_j + t - q'_j||: a good transform must also fit the selected points' neighbourhoods.
    (A mean rather than the plain sum so that gamma = 1 balances it against L_g for any N.)"""

    def __init__(self, k2: int) -> None:
        super().__init__()
        self.k2 = k2

    def forward(
        self,
        R: torch.Tensor,  # (B, 3, 3)
        t: torch.Tensor,  # (B, 3)
        source: torch.Tensor,  # (B, N, 3)
        pseudo: torch.Tensor,  # (B, N, 3)
        knn: torch.Tensor,  # (B, N, >=k2)
        selected: torch.Tensor,  # (B, K')
    ) -> torch.Tensor:
        sel_knn = _rows(knn[..., : self.k2], selected)  # (B, K', k2)
        hood = torch.cat([selected.unsqueeze(-1), sel_knn], dim=-1)  # (B, K', k2+1)
        p = gather_neighbours(source, hood)  # (B, K', k2+1, 3)
        q = gather_neighbours(pseudo, hood)
        moved = p @ R.transpose(1, 2).unsqueeze(1) + t.view(-1, 1, 1, 3)
        return (moved - q).norm(dim=-1).mean()


class SpatialConsistencyLoss(nn.Module):
    """Cross-entropy of each selected row M'_i against its own argmax: sharpens the matches."""

    def forward(self, matching: torch.Tensor, selected: torch.Tensor) -> torch.Tensor:
        rows = _rows(matching, selected)  # (B, K', M)
        return -rows.amax(dim=-1).clamp_min(1e-12).log().mean()


@dataclass
class LossTerms:
    total: torch.Tensor
    global_alignment: torch.Tensor
    neighbourhood_consensus: torch.Tensor
    spatial_consistency: torch.Tensor

    def as_floats(self) -> dict[str, float]:
        return {k: float(v.detach()) for k, v in self.__dict__.items()}


class RIENetLoss(nn.Module):
    def __init__(
        self,
        global_alignment: GlobalAlignmentLoss,
        consensus: NeighbourhoodConsensusLoss,
        spatial: SpatialConsistencyLoss,
        gamma: float = 1.0,
        theta: float = 1.0,
        top_k_inliers: int = 1024,
    ) -> None:
        super().__init__()
        self.global_alignment = global_alignment
        self.consensus = consensus
        self.spatial = spatial
        self.gamma = gamma
        self.theta = theta
        self.top_k_inliers = top_k_inliers

    def forward(self, output: RIENetOutput) -> LossTerms:
        lg = ln = ls = output.target.new_zeros(())
        for it in output.iterations:
            moved = it.source @ it.rotation.transpose(1, 2) + it.translation.unsqueeze(1)
            selected = select_inliers(it.weights, self.top_k_inliers)
            lg = lg + self.global_alignment(moved, output.target)
            ln = ln + self.consensus(it.rotation, it.translation, it.source, it.pseudo_target, output.source_knn, selected)
            ls = ls + self.spatial(it.matching, selected)
        return LossTerms(lg + self.gamma * ln + self.theta * ls, lg, ln, ls)


def get_loss(config: RIENetConfig) -> RIENetLoss:
    """The loss sees network coordinates, so beta (metres^2) is rescaled by coord_scale^2."""
    return RIENetLoss(
        GlobalAlignmentLoss(config.huber_beta / config.coord_scale**2),
        NeighbourhoodConsensusLoss(config.k2),
        SpatialConsistencyLoss(),
        gamma=config.gamma,
        theta=config.theta,
        top_k_inliers=config.top_k_inliers,
    )
