"""RIENet's unsupervised losses (no ground truth): L = sum_iters L_g + gamma L_n + theta L_s."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import torch
import torch.nn.functional as F
from torch import nn

from registration.features import gather_neighbours
from registration.model import RIENetOutput

if TYPE_CHECKING:
    from registration.config import RIENetConfig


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


def get_loss(config: "RIENetConfig") -> RIENetLoss:
    """The loss sees network coordinates, so beta (metres^2) is rescaled by coord_scale^2."""
    return RIENetLoss(
        GlobalAlignmentLoss(config.huber_beta / config.coord_scale**2),
        NeighbourhoodConsensusLoss(config.k2),
        SpatialConsistencyLoss(),
        gamma=config.gamma,
        theta=config.theta,
        top_k_inliers=config.top_k_inliers,
    )


@dataclass
class TeacherTerms:
    """Losses against a teacher's motion (kiss-icp's trajectory over unlabelled scans; no ground truth)."""

    total: torch.Tensor
    pose: torch.Tensor
    correspondence: torch.Tensor
    inlier: torch.Tensor

    def as_floats(self) -> dict[str, float]:
        return {f"teacher_{k}": float(v.detach()) for k, v in self.__dict__.items()}


def _match_probability(it, target_index: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The refined map's mass on each source point's labelled target point, and whether the
    point can be scored (guided: the label is among its candidates). (B, N) each."""
    if it.candidates is None:  # dense (B, N, M)
        return it.matching.gather(2, target_index.unsqueeze(-1)).squeeze(-1), torch.ones_like(target_index, dtype=torch.bool)
    hit = it.candidates == target_index.unsqueeze(-1)  # (B, N, K)
    return (it.matching * hit).sum(-1), hit.any(-1)


class TeacherLoss(nn.Module):
    """Self-supervision from a teacher's motion T (network frame) of each pair, per iteration:

    - pose: smooth-L1 of ||R_total - R_T||_F and ||t_total - t_T|| (metres);
    - correspondence: cross-entropy of the refined map against, for each source point, the target
      point nearest to where T puts it (labelled only within label_radius);
    - inlier: class-balanced binary cross-entropy of the weight w_i against whether the pseudo
      target q'_i lies within inlier_radius of where T puts p_i: the weights learn to tell right
      correspondences from wrong ones.
    """

    def __init__(self, pose: float = 1.0, correspondence: float = 1.0, inlier: float = 1.0,
                 label_radius: float = 1.0, inlier_radius: float = 0.6, coord_scale: float = 1.0) -> None:
        super().__init__()
        self.w_pose, self.w_corr, self.w_inlier = pose, correspondence, inlier
        self.label_radius = label_radius / coord_scale
        self.inlier_radius = inlier_radius / coord_scale

    def forward(self, output: RIENetOutput, source: torch.Tensor, T: torch.Tensor) -> TeacherTerms:
        """source (B, N, 3): the network's input source; T (B, 4, 4) its teacher motion."""
        R_T, t_T = T[:, :3, :3], T[:, :3, 3]
        truth = source @ R_T.transpose(1, 2) + t_T.unsqueeze(1)  # (B, N, 3) where each point goes
        with torch.no_grad():
            dist, nearest = torch.cdist(truth, output.target).min(dim=2)  # (B, N)
            labelled = dist < self.label_radius
        pose = corr = inl = truth.new_zeros(())
        for it in output.iterations:
            r_err = (it.rotation_total - R_T).flatten(1).norm(dim=1)
            t_err = (it.translation_total - t_T).norm(dim=1)
            pose = pose + F.smooth_l1_loss(r_err, torch.zeros_like(r_err), beta=0.05) + F.smooth_l1_loss(t_err, torch.zeros_like(t_err), beta=0.1)
            prob, scorable = _match_probability(it, nearest)
            mask = labelled & scorable
            if mask.any():
                corr = corr + -(prob.clamp_min(1e-9).log()[mask]).mean()
            with torch.no_grad():
                right = (it.pseudo_target - truth).norm(dim=-1) < self.inlier_radius  # (B, N)
            inl = inl + _balanced_bce(it.weights, right)
        total = self.w_pose * pose + self.w_corr * corr + self.w_inlier * inl
        return TeacherTerms(total, pose, corr, inl)


def _balanced_bce(w: torch.Tensor, right: torch.Tensor) -> torch.Tensor:
    """Mean BCE over the right and over the wrong correspondences, averaged (either may be empty)."""
    w = w.clamp(1e-4, 1.0 - 1e-4)
    terms = []
    if right.any():
        terms.append(-w[right].log().mean())
    if (~right).any():
        terms.append(-(1.0 - w[~right]).log().mean())
    return torch.stack(terms).mean()
