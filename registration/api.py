"""Inference API: Registrar.prepare / Registrar.register and RegistrationResult.

Convention: result.transform @ source ~ target (T_target_source, 4x4 float64, metres).
"""

from __future__ import annotations

import ctypes
import sys
import time
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np
import torch
from pykdtree.kdtree import KDTree

from registration.errors import CheckpointError, ConfigError, RegistrationError
from registration.geometry import orthonormalize, rotation_angle_deg
from registration.checkpoint import load_model_weights
from registration.config import RIENetConfig
from registration.covariance import estimate_normals, registration_covariance
from registration.model import RIENet, get_model, knn_size
from registration.preprocess import Normalization, clean_points, knn_numpy, sample_indices, voxel_downsample
from registration.ransac import best_consensus

WEIGHTS_DIR = Path(__file__).resolve().parent / "weights"


def default_weights_path(preset: str) -> Path:
    return WEIGHTS_DIR / f"{preset}.pt"


@dataclass
class Fitness:
    mean_weight: float
    inlier_ratio: float  # fraction of inlier weights above config.inlier_threshold


@dataclass
class Timing:
    preprocess_ms: float  # voxelisation, sampling, kNN of inputs given as arrays
    features_ms: float  # target features (0 when cached in the PreparedCloud)
    network_ms: float  # the iterations (source features, matching, inliers, SVD)
    total_ms: float


@dataclass
class RegistrationResult:
    transform: np.ndarray  # (4, 4) float64, transform @ source ~ target
    source_points: np.ndarray  # (n, 3) sampled source points, source frame
    pseudo_targets: np.ndarray  # (n, 3) their predicted correspondences, target frame
    inlier_weights: np.ndarray  # (n,) in (0, 1]
    fitness: Fitness
    timing: Timing
    source_normals: np.ndarray | None = field(default=None, repr=False)  # (n, 3) for the point-to-plane model
    sigma_floor: float = 0.0
    # global_estimator ransac, from no guess: the consensus's inliers (0: none fitted, the SVD's
    # motion stands); None where no consensus ran
    consensus_inliers: int | None = None

    @cached_property
    def covariance(self) -> np.ndarray:
        """(6, 6) GTSAM order [rx, ry, rz, tx, ty, tz], from the inlier weights and residuals to the
        pseudo targets. Computed on first use: the odometry's factors use covariance_at instead."""
        return registration_covariance(self.transform, self.source_points, self.pseudo_targets, self.inlier_weights,
                                       self.sigma_floor, self.source_normals)


@dataclass(eq=False)
class PreparedCloud:
    """A down-sampled, sampled cloud with its kNN graph and (once computed) its target features."""

    points: np.ndarray  # (n, 3) float64, input frame; points = voxel_points[indices]
    indices: np.ndarray  # (n,) int64 into voxel_points (repeats when padded)
    voxel_points: np.ndarray  # (V, 3) the voxel-down-sampled cloud
    knn: torch.Tensor  # (1, n, K) int64, the point itself excluded; rigid-invariant
    centroid: np.ndarray  # (3,) of points: the network origin when this cloud is the target
    preprocess_ms: float = 0.0
    features: torch.Tensor | None = field(default=None, repr=False)  # (1, n, d)
    features_owner: int | None = field(default=None, repr=False)  # id() of the model that made them
    # Computed on first use and kept: a cloud serves as source, target and keyframe several times.
    normals: np.ndarray | None = field(default=None, repr=False)  # (n, 3) planarity-scaled
    _voxel_tree: KDTree | None = field(default=None, repr=False)

    def voxel_tree(self) -> KDTree:
        """KD-tree of voxel_points (built once)."""
        if self._voxel_tree is None:
            # pykdtree: 2.7 ms to build at 34k voxels and 0.4 ms per 2048-point query (OpenMP),
            # against scipy cKDTree's best (unbalanced, 32-point leaves) 4.0 and 0.9 ms.
            self._voxel_tree = KDTree(np.ascontiguousarray(self.voxel_points, dtype=np.float64), leafsize=32)
        return self._voxel_tree


_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3  # glibc mallopt parameters


def keep_freed_memory() -> None:
    """Make glibc keep freed large blocks for reuse instead of returning them to the OS.

    Each registration allocates a dozen (N, M) float maps (16 MB at 2048 points). By default
    glibc serves them with fresh mmaps, and the page faults on first touch measured ~40% of
    the fast preset's time on this 2-core CPU (112 -> 70 ms). Process-wide; RSS then stays at
    its high-water mark. No-op where glibc is not the C library.
    """
    if not sys.platform.startswith("linux"):
        return
    try:
        libc = ctypes.CDLL("libc.so.6")
        libc.mallopt(_M_MMAP_THRESHOLD, 1 << 30)
        libc.mallopt(_M_TRIM_THRESHOLD, (1 << 31) - 1)  # C int max
    except (OSError, AttributeError):  # musl or another libc: keep its defaults
        pass


def resolve_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise ConfigError("device 'cuda' requested but CUDA is not available")
    return torch.device(name)


class Registrar:
    """RIENet registration with cached per-cloud preparation and target features."""

    def __init__(self, config: RIENetConfig, weights: str | Path | None = "default") -> None:
        self.config = config
        self.device = resolve_device(config.device)
        if config.keep_freed_memory and self.device.type == "cpu":
            keep_freed_memory()
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(config.seed)  # weights=None: a reproducible random init
            model = get_model(config)
        if weights is not None:
            path = default_weights_path(config.preset) if str(weights) == "default" else Path(weights)
            if str(weights) == "default" and not path.is_file():
                raise CheckpointError(f"{path}: no shipped weights for preset {config.preset!r} (train them or pass weights=None)")
            load_model_weights(path, model, config)
        self.model: RIENet = model.to(self.device).eval()
        self._knn = knn_size(config)

    # -- preparation -------------------------------------------------------------------------
    def prepare(self, xyz: np.ndarray, features: bool = True) -> PreparedCloud:
        """Down-sample, sample config.num_points, build the kNN graph and (optionally) the features."""
        t0 = time.perf_counter()
        cfg = self.config
        pts = clean_points(xyz, cfg.min_points)
        voxels = voxel_downsample(pts, cfg.voxel_size, cfg.voxel_method)
        if len(voxels) < cfg.min_points:
            raise RegistrationError(f"{len(voxels)} points after {cfg.voxel_size} m voxels, need {cfg.min_points}")
        rng = np.random.default_rng([cfg.seed, len(voxels)])
        idx = sample_indices(len(voxels), cfg.num_points, rng)
        sampled = voxels[idx]
        knn = torch.from_numpy(knn_numpy(sampled, self._knn))[None].to(self.device)
        cloud = PreparedCloud(sampled, idx, voxels, knn, sampled.mean(axis=0))
        cloud.preprocess_ms = (time.perf_counter() - t0) * 1e3
        if features:
            self.target_features(cloud)
        return cloud

    def _tensor(self, xyz: np.ndarray) -> torch.Tensor:
        return torch.as_tensor(xyz, dtype=torch.float32, device=self.device).unsqueeze(0)  # (1, n, 3)

    def _has_features(self, cloud: PreparedCloud) -> bool:
        """Whether `cloud` caches features of this registrar's model."""
        return cloud.features is not None and cloud.features_owner == id(self.model)

    @torch.inference_mode()
    def target_features(self, cloud: PreparedCloud) -> torch.Tensor:
        """(1, n, d) features of `cloud` as a target, computed once and cached on it."""
        if not self._has_features(cloud):
            xyz = self._tensor((cloud.points - cloud.centroid) / self.config.coord_scale)
            cloud.features = self.model.extract(xyz, cloud.knn)
            cloud.features_owner = id(self.model)
        return cloud.features

    # -- registration ------------------------------------------------------------------------
    def register(
        self,
        source: np.ndarray | PreparedCloud,
        target: np.ndarray | PreparedCloud,
        init: np.ndarray | None = None,
        candidates: int | None = None,
    ) -> RegistrationResult:
        """T with T @ source ~ target; `init` (4x4) is applied to the source first and composed in.

        `candidates`: guided matching, each source point matched among only its that many nearest
        target points once `init` is applied (RIENet.forward); None matches against every point.
        """
        if candidates is not None and candidates < 1:
            raise RegistrationError(f"candidates must be a positive number of points, got {candidates}")
        t0 = time.perf_counter()
        src = source if isinstance(source, PreparedCloud) else self.prepare(source, features=False)
        tgt = target if isinstance(target, PreparedCloud) else self.prepare(target, features=False)
        t1 = time.perf_counter()
        cached = self._has_features(tgt)
        phi_q = self.target_features(tgt)
        t2 = time.perf_counter()

        T0 = self._initial_guess(init)
        n_iters = self.config.n_iters if init is None else self.config.n_iters_with_init
        norm = Normalization(tgt.centroid, self.config.coord_scale)
        consensus = init is None and self.config.global_estimator == "ransac"
        consensus_inliers = None
        T_n, pseudo, w, maps = self._iterate(src, tgt, phi_q, T0, norm, n_iters, candidates, keep_maps=consensus)
        transform = norm.to_metric(orthonormalize(T_n)) @ T0  # both factors on SO(3)
        if consensus:
            cfg = self.config.global_ransac
            fit = best_consensus(maps, src.points, tgt.points, inlier_m=cfg.inlier_m, samples=cfg.samples,
                                 max_hypotheses=cfg.max_hypotheses, seed=self.config.seed)
            transform = transform if fit is None else fit.transform
            consensus_inliers = 0 if fit is None else int(fit.inliers.sum())
        t3 = time.perf_counter()

        fitness = Fitness(float(w.mean()), float((w > self.config.inlier_threshold).mean()))
        t4 = time.perf_counter()
        pre_ms = (t1 - t0) * 1e3
        timing = Timing(
            preprocess_ms=pre_ms,
            features_ms=0.0 if cached else (t2 - t1) * 1e3,
            network_ms=(t3 - t2) * 1e3,
            total_ms=(t4 - t0) * 1e3,
        )
        return RegistrationResult(transform, src.points.copy(), pseudo, w, fitness, timing, self._normals(src),
                                  self.config.sigma_floor, consensus_inliers)

    @staticmethod
    def _initial_guess(init: np.ndarray | None) -> np.ndarray:
        """`init` checked (finite 4x4) and put on SE(3); the identity for None."""
        T0 = np.eye(4) if init is None else np.asarray(init, dtype=np.float64)
        if T0.shape != (4, 4) or not np.isfinite(T0).all():
            raise RegistrationError(f"init must be a finite 4x4 matrix, got shape {T0.shape}")
        return orthonormalize(T0)

    def _iterate(
        self,
        src: PreparedCloud,
        tgt: PreparedCloud,
        phi_q: torch.Tensor,
        T0: np.ndarray,
        norm: Normalization,
        n_iters: int,
        candidates: int | None,
        keep_maps: bool = False,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[torch.Tensor]]:
        """The network on the source moved by T0, both in the target's normalisation: the (4, 4)
        normalised transform, the (n, 3) metric pseudo targets, the (n,) inlier weights and, with
        keep_maps (dense matching), each iteration's (n, m) matching map."""
        phi_p = None  # (1, n, d): the source's cached features, when the guess barely rotates it
        if self._has_features(src) and rotation_angle_deg(T0[:3, :3]) <= self.config.feature_reuse_max_deg:
            phi_p = src.features
        p0 = src.points @ T0[:3, :3].T + T0[:3, 3]
        with torch.inference_mode():
            out = self.model(
                self._tensor(norm.apply(p0)),
                self._tensor(norm.apply(tgt.points)),
                src.knn,
                tgt.knn,
                target_features=phi_q,
                n_iters=n_iters,
                candidates=candidates,
                source_features=phi_p,
            )
            last = out.iterations[-1]
            T_n = np.eye(4)
            T_n[:3, :3] = out.rotation[0].double().cpu().numpy()
            T_n[:3, 3] = out.translation[0].double().cpu().numpy()
            pseudo = norm.points_to_metric(last.pseudo_target[0].cpu().numpy())
            w = last.weights[0].double().cpu().numpy()
            maps = [it.matching[0] for it in out.iterations] if keep_maps and candidates is None else []
        return T_n, pseudo, w, maps

    def _normals(self, cloud: PreparedCloud) -> np.ndarray | None:
        if self.config.covariance_model != "point_to_plane":
            return None
        if cloud.normals is None:
            cloud.normals = estimate_normals(cloud.points, cloud.knn[0, :, :16].cpu().numpy())  # k <= 16 keeps it local
        return cloud.normals

    def fit_error(
        self, transforms: list[np.ndarray], source: PreparedCloud, target: PreparedCloud, max_distance_m: float = 1.0
    ) -> list[float]:
        """Point-to-plane fit of `source` moved by each transform to `target`'s voxels, in metres: the
        mean |n_i . (T p_i - v_i)| to the nearest voxel v_i, each term capped at max_distance_m (a
        point without a voxel that close scores the cap). Lower is better; compares guesses on one cloud."""
        normals = self._normals(source)  # None for the point-to-point covariance model: full distances
        p, n = source.points, None
        if normals is not None:
            scale = np.linalg.norm(normals, axis=1)
            plane = scale > 0.1  # points on a surface; edges and corners carry no normal direction
            if plane.sum() >= 6:
                p, n = p[plane], normals[plane] / scale[plane, None]
        out = []
        for T in transforms:
            moved, near, nearest = _nearest_voxels(p, T, target, max_distance_m)
            r = (moved - nearest)[near]
            resid = np.linalg.norm(r, axis=1) if n is None else np.abs(np.sum(r * (n[near] @ T[:3, :3].T), axis=1))
            out.append(float((np.minimum(resid, max_distance_m).sum() + max_distance_m * (~near).sum()) / len(p)))
        return out

    def covariance_at(
        self,
        result: RegistrationResult,
        transform: np.ndarray,
        source: PreparedCloud,
        target: PreparedCloud,
        max_distance_m: float = 1.0,
        trust_weights: bool = True,
    ) -> np.ndarray:
        """Covariance of a refined `transform` (e.g. after ICP) from the same inlier weights, with the
        residuals taken to the nearest target voxel points; pairs beyond max_distance_m are dropped."""
        weights = result.inlier_weights if trust_weights else None
        cov = self.fit_covariance(transform, source, target, weights, max_distance_m)
        return result.covariance if cov is None else cov

    def fit_covariance(self, transform: np.ndarray, source: PreparedCloud, target: PreparedCloud,
                       weights: np.ndarray | None = None, max_distance_m: float = 1.0) -> np.ndarray | None:
        """(6, 6) covariance of `transform` from the source's sampled points and their nearest
        target voxels, weighted by `weights` (n,) (None: all alike), without a network pass; None
        when fewer than 6 pairs lie within max_distance_m."""
        moved, close, nearest = _nearest_voxels(source.points, transform, target, max_distance_m)
        if close.sum() < 6:
            return None
        w = (np.ones(len(close)) if weights is None else weights) * close
        normals = self._normals(source)
        if normals is not None:
            # Point-to-plane: only the residual along the normal is error; the rest is sampling spacing.
            n_t = normals @ transform[:3, :3].T
            n_t /= np.maximum(np.linalg.norm(n_t, axis=1, keepdims=True), 1e-12)
            r = moved - nearest
            nearest = moved - np.sum(r * n_t, axis=1, keepdims=True) * n_t
        return registration_covariance(transform, source.points, nearest, w, self.config.sigma_floor, normals)


def _nearest_voxels(
    points: np.ndarray, T: np.ndarray, target: PreparedCloud, max_distance_m: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """points (n, 3) moved by T into the target frame, whether a target voxel lies within
    max_distance_m, and that nearest voxel (the moved point itself where none does)."""
    moved = points @ T[:3, :3].T + T[:3, 3]  # (n, 3)
    dist, idx = target.voxel_tree().query(moved, k=1, distance_upper_bound=max_distance_m)  # idx = V where none
    close = np.isfinite(dist)
    nearest = np.where(close[:, None], target.voxel_points[np.minimum(idx, len(target.voxel_points) - 1)], moved)
    return moved, close, nearest


def get_registrar(config: RIENetConfig, weights: str | Path | None = "default") -> Registrar:
    return Registrar(config, weights)


_REGISTRARS: dict[str, Registrar] = {}


def register(
    source_xyz: np.ndarray,
    target_xyz: np.ndarray,
    init: np.ndarray | None = None,
    config: RIENetConfig | None = None,
) -> RegistrationResult:
    """One-off registration with the shipped weights of `config` (default: the paper preset)."""
    config = config or RIENetConfig()
    key = config.model_dump_json()
    if key not in _REGISTRARS:
        _REGISTRARS[key] = get_registrar(config)
    return _REGISTRARS[key].register(source_xyz, target_xyz, init)
