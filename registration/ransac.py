"""Rigid RANSAC over the dense matching map's mutual best matches: registration from no guess.

From no guess the point predictor's pseudo targets q'_i = sum_j M'_ij q_j average the map's
mass over the whole target, and most of it lies metres from the true match: on the held-out real
drive at gap 10 about 2 % of them fall within 0.6 m of it, where the map's own argmax is right for
8 % of the points (MODEL_CARD, "The global regime's matches"). Weighted SVD over the pseudo
targets inherits their bias; a consensus over the argmax matches does not.

Each hypothesis is the Kabsch fit of three matches whose pairwise lengths agree in both clouds
(a rigid motion keeps them), scored by how many matches it brings within `inlier_m`. The best one
is refitted on its inliers.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from registration.svd import weighted_procrustes

INLIER_M = 1.0  # a match within this of its target counts for a hypothesis
SAMPLES = 50000  # triplets drawn
MAX_HYPOTHESES = 5000  # of those that keep their lengths, the ones fitted and scored
LENGTH_TOLERANCE_M = 0.6  # a triplet's sides agree within this in both clouds (0.3 m voxels, 2048 samples)
MIN_SIDE_M = 2.0  # and are at least this long: a thin triangle pins no rotation


@dataclass
class RansacFit:
    """The consensus motion of a set of matches."""

    transform: np.ndarray  # (4, 4) source -> target
    inliers: np.ndarray  # (n,) bool: the matches it brings within inlier_m
    hypotheses: int  # how many triplets passed the length check and were scored


def mutual_matches(M: torch.Tensor) -> tuple[np.ndarray, np.ndarray]:
    """Of a matching map M (N, Mq), the source points whose argmax target point has them as its
    own argmax source point: (s,) source and (s,) target indices."""
    # A column-wise argmax of a (2048, 2048) map costs 8x its column-wise max here: a row's best
    # entry that is its column's maximum is mutual, and where a column's maximum repeats (sampled
    # points repeat) the first source point keeps it, as argmax's first index would.
    best, forward = M.max(dim=1)  # (N,), (N,)
    keep = torch.nonzero(best == M.amax(dim=0)[forward]).squeeze(1).cpu().numpy()  # ascending
    target = forward.cpu().numpy()[keep]
    _, first = np.unique(target, return_index=True)
    first.sort()
    return keep[first], target[first]


def rigid_ransac(p: np.ndarray, q: np.ndarray, *, inlier_m: float, samples: int, max_hypotheses: int,
                 length_tolerance_m: float = LENGTH_TOLERANCE_M, min_side_m: float = MIN_SIDE_M,
                 seed: int = 0) -> RansacFit | None:
    """The rigid motion T with T p_i ~ q_i for most matches (p (n, 3), q (n, 3), metres); None with
    fewer than 3 matches or no triplet that keeps its lengths."""
    n = len(p)
    if n < 3:
        return None
    rng = np.random.default_rng(seed)
    tri = rng.integers(0, n, size=(samples, 3))  # (S, 3)
    kept = np.arange(samples)  # the triplets whose sides so far keep their lengths: a side at a
    for u, v in ((0, 1), (1, 2), (2, 0)):  # time, as about 1 in 10 passes each
        a, b = tri[kept, u], tri[kept, v]
        side_p = np.linalg.norm(p[a] - p[b], axis=1)  # (k,)
        side_q = np.linalg.norm(q[a] - q[b], axis=1)
        kept = kept[(np.abs(side_p - side_q) < length_tolerance_m) & (side_p > min_side_m)]
    if len(kept) == 0:
        return None
    chosen = tri[kept[:max_hypotheses]]  # (H, 3)
    P, Q = p[chosen], q[chosen]  # (H, 3, 3)
    Pt, Qt = torch.from_numpy(P), torch.from_numpy(Q)
    R, t = weighted_procrustes(Pt, Qt, torch.ones(Pt.shape[:2], dtype=Pt.dtype))  # (H, 3, 3), (H, 3)
    pt, qt = torch.from_numpy(p).float(), torch.from_numpy(q).float()
    counts = torch.empty(len(P), dtype=torch.int64)
    for a in range(0, len(P), 256):  # (256, n, 3) at a time
        moved = torch.einsum("hij,nj->hni", R[a : a + 256].float(), pt) + t[a : a + 256].float().unsqueeze(1)
        counts[a : a + 256] = ((moved - qt).pow(2).sum(-1) < inlier_m**2).sum(1)
    best = int(counts.argmax())
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R[best].numpy(), t[best].numpy()
    for _ in range(2):  # refit on the inliers, then take the inliers of the refit
        inliers = np.linalg.norm(p @ T[:3, :3].T + T[:3, 3] - q, axis=1) < inlier_m
        if inliers.sum() < 3:
            break
        Ri, ti = weighted_procrustes(torch.from_numpy(p[inliers])[None], torch.from_numpy(q[inliers])[None],
                                     torch.ones(1, int(inliers.sum()), dtype=torch.float64))
        T[:3, :3], T[:3, 3] = Ri[0].numpy(), ti[0].numpy()
    inliers = np.linalg.norm(p @ T[:3, :3].T + T[:3, 3] - q, axis=1) < inlier_m
    return RansacFit(T, inliers, len(P))


def best_consensus(maps: list[torch.Tensor], p: np.ndarray, q: np.ndarray, *, inlier_m: float = INLIER_M,
                   samples: int = SAMPLES, max_hypotheses: int = MAX_HYPOTHESES, seed: int = 0) -> RansacFit | None:
    """Of the RANSACs over each matching map's (N, Mq) mutual best matches, pairing p (N, 3) with
    q (Mq, 3), the fit with the most inliers; None where none fits."""
    best: RansacFit | None = None
    for M in maps:
        i, j = mutual_matches(M)
        fit = rigid_ransac(p[i], q[j], inlier_m=inlier_m, samples=samples, max_hypotheses=max_hypotheses, seed=seed)
        if fit is not None and fit.inliers.sum() > (0 if best is None else best.inliers.sum()):
            best = fit
    return best
