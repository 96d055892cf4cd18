"""Loop closure candidates (radius in the current estimate, scan-context descriptor) and
the acceptance gates applied to the front end's registration of a candidate pair.

Registration itself (RIENet + ICP) runs in the front end; this module only proposes pairs
and judges the result.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from itertools import combinations
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from mapping.config import LoopClosureConfig
from mapping.errors import MappingError
from mapping.factor_errors import LoopClosureErrors
from mapping.loop_factors import LoopClosure
from mapping.measurement import measurement_error
from mapping.noise import axis_sigmas
from registration.geometry import relative, rotation_angle_deg

PoseLookup = Mapping[int, np.ndarray] | Callable[[int], np.ndarray]


@dataclass(frozen=True)
class OdometryLeg:
    """The odometry chain between two frames, as the consistency check uses it."""

    T: np.ndarray  # (4, 4) T_a_b
    path_m: float  # path length between a and b
    # sums over the leg's odometry factors of the traces of their rotation [rad^2] and
    # translation [m^2] covariance blocks: the leg's variance for independent steps
    var_rot_rad2: float = 0.0
    var_trans_m2: float = 0.0


OdometryLookup = Callable[[int, int], OdometryLeg]  # (a, b) -> the leg from a to b


@dataclass(frozen=True)
class LoopCandidateCheck:
    """Figures of a candidate's registration, as plain floats."""

    inlier_ratio: float  # fraction of correspondences kept as inliers, 0..1
    mean_weight: float  # mean inlier weight, 0..1
    rmse_m: float  # RMSE of the inlier residuals after alignment, metres
    # Consensus: how far ICP moved the learned estimate (two methods must agree).
    consensus_m: float = 0.0
    consensus_deg: float = 0.0
    # Plausibility: the correction to the current estimate, and the path driven since the candidate.
    correction_m: float = 0.0
    travelled_m: float = 0.0
    correction_deg: float = 0.0


@dataclass(frozen=True)
class DescriptorMatch:
    kf_id: int
    distance: float  # scan-context cosine distance, 0 (same) .. 1 (unrelated)
    yaw_rad: float  # yaw of the query scan relative to the candidate: init for R of T_cand_query


@dataclass
class _Keyframe:
    kf_id: int
    frame_index: int
    timestamp: float
    pose: np.ndarray  # (4, 4) pose at insertion time
    descriptor: np.ndarray | None  # (rings, sectors)
    ring_key: np.ndarray | None  # (rings,)


def scan_context(
    points: np.ndarray, rings: int, sectors: int, max_radius_m: float, height_offset_m: float
) -> np.ndarray:
    """(rings, sectors) max height (z + offset, floored at 0) per polar bin of a sensor-frame scan."""
    pts = np.asarray(points, dtype=np.float64)  # (N, 3)
    r = np.hypot(pts[:, 0], pts[:, 1])  # (N,)
    keep = (r > 0.0) & (r < max_radius_m) & np.all(np.isfinite(pts), axis=1)  # (N,)
    pts, r = pts[keep], r[keep]
    theta = np.mod(np.arctan2(pts[:, 1], pts[:, 0]), 2.0 * np.pi)  # (n,) after the crop
    ring = np.minimum((r / max_radius_m * rings).astype(np.int64), rings - 1)  # (n,)
    sector = np.minimum((theta / (2.0 * np.pi) * sectors).astype(np.int64), sectors - 1)  # (n,)
    height = np.maximum(pts[:, 2] + height_offset_m, 0.0)  # (n,)
    desc = np.zeros((rings, sectors))
    np.maximum.at(desc, (ring, sector), height)
    return desc


def scan_context_distance(a: np.ndarray, b: np.ndarray) -> tuple[float, int]:
    """Yaw-invariant distance of two descriptors: min over column shifts s of the mean
    column cosine distance between a[:, k] and b[:, k + s]. Returns (distance, best s)."""
    R, S = a.shape
    idx = (np.arange(S)[:, None] + np.arange(S)[None, :]) % S  # (S shifts, S)
    B = np.transpose(b[:, idx], (1, 0, 2))  # (S shifts, R, S)
    num = np.einsum("rk,srk->sk", a, B)  # (S, S)
    na = np.linalg.norm(a, axis=0)  # (S,)
    nb = np.linalg.norm(B, axis=1)  # (S shifts, S)
    valid = (na[None, :] > 0) & (nb > 0)
    cos = np.where(valid, num / np.where(valid, na[None, :] * nb, 1.0), 0.0)  # (S shifts, S)
    n_valid = valid.sum(axis=1)  # (S shifts,)
    dist = np.where(n_valid > 0, 1.0 - cos.sum(axis=1) / np.maximum(n_valid, 1), 1.0)  # (S,)
    s = int(np.argmin(dist))
    return float(dist[s]), s


class LoopClosureDetector:
    """Keeps one record per keyframe and proposes loop closure candidates."""

    def __init__(self, config: LoopClosureConfig | None = None) -> None:
        self.config = config or LoopClosureConfig()
        self._keyframes: dict[int, _Keyframe] = {}

    def add_keyframe(
        self,
        kf_id: int,
        frame_index: int,
        timestamp: float,
        pose: np.ndarray,
        points_local: np.ndarray,
    ) -> None:
        """Register a keyframe; only its descriptor is kept, not the points."""
        if kf_id in self._keyframes:
            raise MappingError(f"keyframe {kf_id} was already added")
        pose = np.asarray(pose, dtype=np.float64)  # (4, 4)
        if pose.shape != (4, 4):
            raise MappingError(f"keyframe pose must be (4, 4), got {pose.shape}")
        points_local = np.asarray(points_local)  # (N, 3)
        if points_local.ndim != 2 or points_local.shape[1] != 3:
            raise MappingError(f"keyframe points must be (N, 3), got {points_local.shape}")
        desc = ring_key = None
        if self.config.use_descriptor:
            c = self.config
            desc = scan_context(
                points_local, c.descriptor_rings, c.descriptor_sectors,
                c.descriptor_max_radius_m, c.descriptor_height_offset_m,
            )
            ring_key = desc.mean(axis=1)  # rotation invariant, for pre-selection
        self._keyframes[kf_id] = _Keyframe(kf_id, frame_index, float(timestamp), pose.copy(), desc, ring_key)

    def candidates(self, kf_id: int, poses: PoseLookup | None = None) -> list[int]:
        """Keyframe ids to try to register against ``kf_id``: the radius candidates,
        nearest first, then descriptor matches not already listed.

        ``poses`` gives the current estimate of a keyframe pose by id (dict or callable);
        without it the poses given to ``add_keyframe`` are used.
        """
        if not self.config.enabled:
            return []
        out = self.radius_candidates(kf_id, poses)
        if self.config.use_descriptor and self.config.descriptor_max_candidates > 0:
            extra = [m.kf_id for m in self.descriptor_candidates(kf_id) if m.kf_id not in out]
            out += extra[: self.config.descriptor_max_candidates]
        return out

    def radius_candidates(self, kf_id: int, poses: PoseLookup | None = None) -> list[int]:
        """Keyframes within radius_m of ``kf_id`` in the current estimate and far apart in
        time and frames, nearest first, at most max_candidates."""
        query = self._get(kf_id)
        others = self._eligible(query)
        if not others:
            return []
        p_query = self._pose(query, poses)[:3, 3]
        positions = np.stack([self._pose(kf, poses)[:3, 3] for kf in others])  # (K, 3)
        dist = np.linalg.norm(positions - p_query, axis=1)  # (K,)
        order = np.argsort(dist, kind="stable")  # (K,)
        return [others[k].kf_id for k in order if dist[k] <= self.config.radius_m][: self.config.max_candidates]

    def descriptor_candidates(self, kf_id: int) -> list[DescriptorMatch]:
        """Keyframes whose scan context matches ``kf_id``'s under any yaw, best first,
        within descriptor_max_distance; independent of the (possibly drifted) poses."""
        query = self._get(kf_id)
        if query.descriptor is None:
            raise MappingError("descriptor candidates need loop_closure.use_descriptor=true")
        others = self._eligible(query)
        if not others:
            return []
        c = self.config
        keys = np.stack([kf.ring_key for kf in others])  # (K, rings)
        key_dist = np.linalg.norm(keys - query.ring_key, axis=1)  # (K,)
        pre = np.argsort(key_dist, kind="stable")[: c.descriptor_ring_key_candidates]
        matches = []
        for k in pre:
            d, s = scan_context_distance(query.descriptor, others[k].descriptor)
            if d <= c.descriptor_max_distance:
                yaw = np.angle(np.exp(1j * 2.0 * np.pi * s / c.descriptor_sectors))
                matches.append(DescriptorMatch(others[k].kf_id, d, float(yaw)))
        matches.sort(key=lambda m: m.distance)
        return matches

    def reject_reason(self, check: LoopCandidateCheck) -> str | None:
        """Why a registered candidate fails the gates, or None if it passes."""
        c = self.config
        values = (check.inlier_ratio, check.mean_weight, check.rmse_m)
        if not all(np.isfinite(v) for v in values):
            return f"non-finite figures {values}"
        if check.inlier_ratio < c.min_inlier_ratio:
            return f"inlier ratio {check.inlier_ratio:.3f} < {c.min_inlier_ratio}"
        if check.mean_weight < c.min_mean_weight:
            return f"mean weight {check.mean_weight:.3f} < {c.min_mean_weight}"
        if check.rmse_m > c.max_rmse_m:
            return f"rmse {check.rmse_m:.3f} m > {c.max_rmse_m} m"
        if not self.learned_consensus(check) and not self.guess_consensus(check):
            why = f"icp moved the learned estimate {check.consensus_m:.2f} m / {check.consensus_deg:.2f} deg"
            if c.guess_consensus:
                why += f" and the odometry guess {check.correction_m:.2f} m / {check.correction_deg:.2f} deg"
            return why
        bound = c.min_correction_bound_m + c.max_drift_frac * check.travelled_m
        if check.correction_m > bound:
            return f"correction {check.correction_m:.2f} m exceeds the drift bound {bound:.2f} m"
        return None

    def learned_consensus(self, check: LoopCandidateCheck) -> bool:
        """ICP ended within the consensus bounds of RIENet's estimate."""
        return self._agrees(check.consensus_m, check.consensus_deg)

    def guess_consensus(self, check: LoopCandidateCheck) -> bool:
        """ICP, started from RIENet's estimate, ended within the consensus bounds of the odometry
        guess (loop_closure.guess_consensus): the guess is the second opinion."""
        return self.config.guess_consensus and self._agrees(check.correction_m, check.correction_deg)

    def _agrees(self, metres: float, degrees: float) -> bool:
        return metres <= self.config.max_consensus_m and degrees <= self.config.max_consensus_deg

    # ---- internals ------------------------------------------------------------------

    def _get(self, kf_id: int) -> _Keyframe:
        if kf_id not in self._keyframes:
            raise MappingError(f"unknown keyframe {kf_id}")
        return self._keyframes[kf_id]

    def _eligible(self, query: _Keyframe) -> list[_Keyframe]:
        c = self.config
        return [
            kf
            for kf in self._keyframes.values()
            if kf.kf_id != query.kf_id
            and abs(kf.timestamp - query.timestamp) >= c.min_time_gap_s
            and abs(kf.frame_index - query.frame_index) >= c.min_frame_gap
        ]

    @staticmethod
    def _pose(kf: _Keyframe, poses: PoseLookup | None) -> np.ndarray:
        if poses is None:
            return kf.pose
        if callable(poses):
            return np.asarray(poses(kf.kf_id))
        if kf.kf_id not in poses:
            raise MappingError(f"no current pose for keyframe {kf.kf_id}")
        return np.asarray(poses[kf.kf_id])


@dataclass(frozen=True)
class PairCheck:
    """Two closures of one revisit composed around their cycle: closure k (i -> j) against
    inv(odometry j -> d) . closure l (c -> d) . odometry i -> c; zero for two exact closures."""

    k: int  # the later closure
    l: int
    frames_k: tuple[int, int]  # (i, j) of closure k
    frames_l: tuple[int, int]
    trans_m: float  # translation of the cycle's discrepancy
    rot_deg: float
    bound_m: float  # the bounds it was held to
    bound_deg: float
    odometry_m: float  # path length of the two odometry legs

    @property
    def consistent(self) -> bool:
        return self.trans_m <= self.bound_m and self.rot_deg <= self.bound_deg


def cycle_discrepancy(T_i_j: np.ndarray, T_c_d: np.ndarray, T_i_c: np.ndarray,
                      T_d_j: np.ndarray) -> tuple[float, float]:
    """(metres, degrees) of inv(T_i_j) @ T_i_c @ T_c_d @ T_d_j: closure i -> j against closure
    c -> d carried to i and j by the odometry T_i_c and T_d_j (each (4, 4))."""
    E = np.linalg.inv(T_i_j) @ T_i_c @ T_c_d @ T_d_j  # (4, 4)
    return float(np.linalg.norm(E[:3, 3])), float(rotation_angle_deg(E[:3, :3]))


# Exhaustive search of a conflict component up to this many closures (2^16 subsets), greedy above.
_MAX_EXACT = 16


class ClosureConsistency:
    """Pairwise consistency of the accepted loop closures, in the spirit of PCM (Mangelson et al.,
    ICRA 2018), online and local: each closure is checked against the earlier closures of the same
    revisit (both ends within consistency_window_frames), and of those that disagree the largest
    agreeing set is kept (ties broken by how many comparable closures agree with each; a tie that
    remains withdraws them all). Single wrong closures from a repetitive scene survive the
    registration gates but rarely agree with their neighbours."""

    def __init__(self, config: LoopClosureConfig | None = None) -> None:
        self.config = config or LoopClosureConfig()
        self._closures: list[tuple[int, int, np.ndarray]] = []  # (i, j, T_i_j) by id
        self._support: list[int] = []  # comparable closures that agree with each
        self._conflicts: dict[int, set[int]] = {}
        self._active: set[int] = set()
        self.checks: list[PairCheck] = []  # every comparison made, for diagnostics

    def add(self, i: int, j: int, T_i_j: np.ndarray, odometry: OdometryLookup) -> set[int]:
        """Check closure i -> j (its id is the number of closures added before it) against the
        comparable earlier ones; the ids of the closures that belong in the graph now."""
        T_i_j = np.asarray(T_i_j, dtype=np.float64)  # (4, 4)
        if T_i_j.shape != (4, 4) or not np.all(np.isfinite(T_i_j)):
            raise MappingError(f"loop closure {i} -> {j} must be a finite (4, 4) transform")
        k = len(self._closures)
        self._closures.append((i, j, T_i_j))
        self._support.append(0)
        c = self.config
        if c.consistency_check:
            for l, (a, b, _) in enumerate(self._closures[:k]):
                if abs(a - i) > c.consistency_window_frames or abs(b - j) > c.consistency_window_frames:
                    continue
                check = self.pair_check(k, l, odometry)
                self.checks.append(check)
                if check.consistent:
                    self._support[k] += 1
                    self._support[l] += 1
                else:
                    self._conflicts.setdefault(k, set()).add(l)
                    self._conflicts.setdefault(l, set()).add(k)
        self._active = self._resolve()
        return set(self._active)

    def pair_check(self, k: int, l: int, odometry: OdometryLookup) -> PairCheck:
        """Closure k against closure l through the odometry between their ends."""
        i, j, T_i_j = self._closures[k]
        a, b, T_a_b = self._closures[l]
        ia, bj = odometry(i, a), odometry(b, j)
        trans_m, rot_deg = cycle_discrepancy(T_i_j, T_a_b, ia.T, bj.T)
        c = self.config
        path = ia.path_m + bj.path_m
        var_rot = ia.var_rot_rad2 + bj.var_rot_rad2
        # A rotation error along a leg swings the rest of the cycle about it: for errors spread
        # evenly along the leg the lever arm's RMS is the leg's length / sqrt(3).
        var_trans = (ia.var_trans_m2 + bj.var_trans_m2
                     + (ia.path_m**2 * ia.var_rot_rad2 + bj.path_m**2 * bj.var_rot_rad2) / 3.0)
        n = c.consistency_odometry_sigmas
        return PairCheck(k, l, (i, j), (a, b), trans_m, rot_deg,
                         c.consistency_max_m + c.consistency_drift_frac * path + n * float(np.sqrt(var_trans)),
                         c.consistency_max_deg + n * float(np.degrees(np.sqrt(var_rot))), path)

    def withdrawn(self) -> list[int]:
        """Ids of the closures outside the graph now, ascending."""
        return [k for k in range(len(self._closures)) if k not in self._active]

    def conflicts(self, k: int) -> set[int]:
        return set(self._conflicts.get(k, set()))

    # ---- internals ------------------------------------------------------------------

    def _resolve(self) -> set[int]:
        active = set(range(len(self._closures)))
        seen: set[int] = set()
        for start in sorted(self._conflicts):
            if start in seen:
                continue
            component, stack = [], [start]  # connected through conflicts
            seen.add(start)
            while stack:
                n = stack.pop()
                component.append(n)
                for m in self._conflicts[n] - seen:
                    seen.add(m)
                    stack.append(m)
            active -= set(component) - self._keep(sorted(component))
        return active

    def _keep(self, component: list[int]) -> set[int]:
        """The closures of a conflict component to keep: in every best conflict-free subset
        (most closures, then most support), so a tie keeps none of the tied."""
        if len(component) > _MAX_EXACT:
            return self._keep_greedy(component)
        best: tuple[int, int] = (-1, -1)
        keep: set[int] | None = None
        for size in range(len(component), 0, -1):
            if size < best[0]:
                break
            for subset in combinations(component, size):
                chosen = set(subset)
                if any(self._conflicts[n] & chosen for n in subset):
                    continue
                score = (size, sum(self._support[n] for n in subset))
                if score > best:
                    best, keep = score, chosen
                elif score == best:
                    keep = keep & chosen
        return keep or set()

    def _keep_greedy(self, component: list[int]) -> set[int]:
        """Drop the closure with the most conflicts (then the least support, then the latest)
        until none conflict."""
        keep = set(component)
        while True:
            degree = {n: len(self._conflicts[n] & keep) for n in keep}
            worst = max(keep, key=lambda n: (degree[n], -self._support[n], n))
            if degree[worst] == 0:
                return keep
            keep.discard(worst)


LOOP_CSV_HEADER = ("frame_a,frame_b,dx_m,dy_m,dz_m,rx_rad,ry_rad,rz_rad,rot_deg,sigma_rot_deg,sigma_trans_m,"
                   "err_rot_deg,err_trans_m,mahalanobis2,active")


PAIR_CSV_HEADER = "frame_a,frame_b,other_a,other_b,trans_m,rot_deg,bound_m,bound_deg,odometry_m,consistent"


def write_pair_checks(path: str | Path, checks: Sequence[PairCheck]) -> None:
    """loop_consistency.csv: one row per comparison of two closures of one revisit (the later one's
    frames first), the cycle's discrepancy, its bounds, the odometry path between them and the verdict."""
    rows = [PAIR_CSV_HEADER]
    for c in checks:
        rows.append(",".join([*(str(v) for v in (*c.frames_k, *c.frames_l)),
                              *(f"{v:.6g}" for v in (c.trans_m, c.rot_deg, c.bound_m, c.bound_deg, c.odometry_m)),
                              str(int(c.consistent))]))
    Path(path).write_text("\n".join(rows) + "\n")


def write_loop_closures(path: str | Path, closures: Sequence[LoopClosure],
                        gt_poses: np.ndarray | None = None) -> LoopClosureErrors | None:
    """loop_closures.csv: one row per verified loop closure, its measured T_a_b (translation, rotation
    vector and rotation angle), the factor's sigmas (RMS over the three axes of each block), with the
    ground truth (F, 4, 4) the measurement's errors, and whether it is in the graph (active 1) or was
    withdrawn as inconsistent (0). Returns the summary of the active closures' errors, or None
    without ground truth or active closures."""
    rows, rot, trans, m2 = [LOOP_CSV_HEADER], [], [], []
    for c in closures:
        C = c.covariance
        fields = [str(c.i), str(c.j), *(f"{v:.6f}" for v in c.T_i_j[:3, 3]),
                  *(f"{v:.9f}" for v in Rotation.from_matrix(c.T_i_j[:3, :3]).as_rotvec()),
                  f"{float(rotation_angle_deg(c.T_i_j[:3, :3])):.6f}",
                  *(f"{v:.6g}" for v in axis_sigmas(C))]
        if gt_poses is not None:
            err = measurement_error(c.T_i_j, relative(gt_poses[c.i], gt_poses[c.j]), C)
            if c.active:
                rot.append(err.rot_deg)
                trans.append(err.trans_m)
                m2.append(err.mahalanobis2)
            fields += [f"{err.rot_deg:.6g}", f"{err.trans_m:.6g}", f"{err.mahalanobis2:.6g}"]
        else:
            fields += ["", "", ""]
        rows.append(",".join([*fields, str(int(c.active))]))
    Path(path).write_text("\n".join(rows) + "\n")
    return LoopClosureErrors.from_errors(rot, trans, m2) if rot else None
