"""RIENet: iterative matching, inlier evaluation and weighted SVD on DGCNN features."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import torch
from torch import nn

from registration.errors import RegistrationError
from registration.features import DGCNN
from registration.inlier import GraphInlierEvaluator, MLPInlierEvaluator
from registration.matching import GuidedMatching, MatchingMap, MatchingRefinement, NeighbourhoodScore, PointPredictor
from registration.svd import WeightedSVD

if TYPE_CHECKING:  # the model itself needs only torch: the GPU kit builds it without pydantic
    from registration.config import RIENetConfig


@dataclass
class IterationOutput:
    """One iteration; `source` is the source as it entered this iteration."""

    rotation: torch.Tensor  # (B, 3, 3) this iteration's increment: source -> target
    translation: torch.Tensor  # (B, 3)
    rotation_total: torch.Tensor  # (B, 3, 3) composed over iterations 0..this one
    translation_total: torch.Tensor  # (B, 3)
    source: torch.Tensor  # (B, N, 3)
    pseudo_target: torch.Tensor  # (B, N, 3) Q' = M' Q
    weights: torch.Tensor  # (B, N) inlier weights w
    matching: torch.Tensor  # (B, N, M) refined map M' (M when refinement is off); (B, N, K) when guided
    candidates: torch.Tensor | None = None  # (B, N, K) target indices of `matching`'s columns when guided


@dataclass
class RIENetOutput:
    iterations: list[IterationOutput]
    target: torch.Tensor  # (B, M, 3)
    source_knn: torch.Tensor  # (B, N, K)
    target_knn: torch.Tensor  # (B, M, K)

    @property
    def rotation(self) -> torch.Tensor:  # (B, 3, 3)
        return self.iterations[-1].rotation_total

    @property
    def translation(self) -> torch.Tensor:  # (B, 3)
        return self.iterations[-1].translation_total


class RIENet(nn.Module):
    def __init__(
        self,
        features: DGCNN,
        matching: MatchingMap,
        score: NeighbourhoodScore | None,
        refinement: MatchingRefinement | None,
        predictor: PointPredictor,
        inlier: nn.Module,
        svd: WeightedSVD,
        n_iters: int = 3,
        reextract_features: bool = True,
        guided: GuidedMatching | None = None,
    ) -> None:
        super().__init__()
        self.features = features
        self.matching = matching
        self.score = score  # None: matching-map refinement off (ablation)
        self.refinement = refinement
        self.predictor = predictor
        self.inlier = inlier
        self.svd = svd
        self.n_iters = n_iters
        self.reextract_features = reextract_features
        self.guided = guided  # parameter-free: the same weights serve dense and guided matching

    def extract(self, xyz: torch.Tensor, knn: torch.Tensor) -> torch.Tensor:
        """(B, N, 3), (B, N, K) -> (B, N, d). Cache this for a target reused across calls."""
        return self.features(xyz, knn)

    def forward(
        self,
        source: torch.Tensor,
        target: torch.Tensor,
        source_knn: torch.Tensor,
        target_knn: torch.Tensor,
        target_features: torch.Tensor | None = None,
        n_iters: int | None = None,
        candidates: int | None = None,
        source_features: torch.Tensor | None = None,
    ) -> RIENetOutput:
        """source (B, N, 3), target (B, M, 3), kNN (B, *, K) without self (K >= k, k2).

        The kNN graph of the source is rigid-invariant, so it is reused at every iteration.
        `candidates`: match each source point only among its that many nearest target points at
        the current estimate (GuidedMatching), for a source already placed by an initial guess.
        """
        if candidates is not None and self.guided is None:
            raise RegistrationError("this model was built without guided matching")
        phi_q = self.extract(target, target_knn) if target_features is None else target_features
        B = source.shape[0]
        R_tot = torch.eye(3, dtype=source.dtype, device=source.device).expand(B, 3, 3)
        t_tot = torch.zeros(B, 3, dtype=source.dtype, device=source.device)
        phi_p = source_features  # (B, N, d) for the first iteration, when given
        iterations = []
        for it in range(n_iters or self.n_iters):
            src = source if it == 0 else source @ R_tot.transpose(1, 2) + t_tot.unsqueeze(1)
            if phi_p is None or (self.reextract_features and it > 0):
                phi_p = self.extract(src, source_knn)  # DGCNN is not rotation invariant
            cand = None
            if candidates is not None:
                pseudo, M, cand = self.guided(phi_p, phi_q, src, target, source_knn, target_knn, candidates)
            else:
                D, M = self.matching(phi_p, phi_q)
                if self.score is not None:
                    M = self.refinement(D, self.score(M, source_knn, target_knn))
                pseudo = self.predictor(M, target)
            w = self.inlier(src, pseudo, source_knn)
            R, t = self.svd(src, pseudo, w)
            R_tot = R @ R_tot
            t_tot = (R @ t_tot.unsqueeze(-1)).squeeze(-1) + t
            iterations.append(IterationOutput(R, t, R_tot, t_tot, src, pseudo, w, M, cand))
        return RIENetOutput(iterations, target, source_knn, target_knn)


def get_model(config: "RIENetConfig") -> RIENet:
    if config.inlier_module == "graph":
        inlier: nn.Module = GraphInlierEvaluator(
            config.k2, config.kernel_size, config.edge_channels, config.attention_channels, config.weight_hidden
        )
    else:
        inlier = MLPInlierEvaluator((config.edge_channels[1], config.attention_channels))
    return RIENet(
        features=DGCNN(config.k, config.conv_channels, config.emb_dims, config.edge_conv),
        matching=MatchingMap(),
        score=NeighbourhoodScore(config.k2) if config.refine_matching else None,
        refinement=MatchingRefinement(config.alpha) if config.refine_matching else None,
        predictor=PointPredictor(),
        inlier=inlier,
        svd=WeightedSVD(),
        n_iters=config.n_iters,
        reextract_features=config.reextract_features,
        guided=GuidedMatching(config.k2, config.alpha, refine=config.refine_matching),
    )


def knn_size(config: "RIENetConfig") -> int:
    """Neighbours to precompute per cloud: enough for the DGCNN graph and the k2 neighbourhoods."""
    return max(config.k, config.k2)
