"""Benchmark library behind tools/bench_registration.py: speed (RIENet vs kiss-icp) and accuracy
(the paper's KITTI protocol, several methods on the same pairs)."""

from __future__ import annotations

import re
import resource
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Protocol

import numpy as np

from odom.config import OdometryConfig
from odom.errors import ConfigError, DatasetError
from odom.global_registration import FpfhRansac, FpfhSettings
from registration.api import Registrar, RegistrationResult
from registration.config import RIENetConfig, load_rienet_config
from registration.metrics import InlierMetrics, correspondence_right, inlier_metrics, registration_metrics
from registration.preprocess import clean_points
from registration.synthetic import synthetic_pair

# consecutive KITTI 01 frames (source j, target i = j - 1): the odometry case
SPEED_PAIRS = ((1, 0), (11, 10), (21, 20), (31, 30))


@dataclass
class SpeedResult:
    preset: str
    points: int
    ms_median: float  # register(raw source scan, prepared target with cached features, init guess)
    peak_rss_mb: float  # process peak RSS after the RIENet runs (ru_maxrss)
    kiss_icp_ms_median: float  # kiss-icp register_frame of the same source against the target's map
    ratio_to_kiss_icp: float
    prepared_source_ms_median: float  # register(prepared source, prepared target, init guess)
    no_init_ms_median: float  # register(raw source, prepared target) without a guess: n_iters iterations
    preprocess_ms_median: float  # of the raw source: voxels, sampling, kNN
    network_ms_median: float
    data: str  # which pairs were timed
    n_timings: int

    def as_dict(self) -> dict:
        return asdict(self)


def load_kitti_scan(data_root: Path, sequence: str, index: int) -> np.ndarray:
    path = Path(data_root) / "sequences" / sequence / "velodyne" / f"{index:06d}.bin"
    if not path.is_file():
        raise DatasetError(f"{path}: scan not found")
    scan = np.fromfile(path, dtype=np.float32)
    if scan.size % 4:
        raise DatasetError(f"{path}: size is not a multiple of 4 floats")
    return scan.reshape(-1, 4)[:, :3].astype(np.float64)


def speed_pairs(data_root: Path | None) -> tuple[list[tuple[np.ndarray, np.ndarray]], str]:
    """Real KITTI 01 pairs when the data is there, else synthetic street scans."""
    if data_root is not None and (Path(data_root) / "sequences" / "01" / "velodyne").is_dir():
        pairs = [(load_kitti_scan(data_root, "01", j), load_kitti_scan(data_root, "01", i)) for j, i in SPEED_PAIRS]
        return pairs, f"kitti 01 pairs {list(SPEED_PAIRS)}"
    rng = np.random.default_rng(0)
    pairs = []
    for _ in SPEED_PAIRS:
        src, tgt, _ = synthetic_pair(60000, rng, max_angle_deg=3.0, max_translation=1.5)
        pairs.append((src, tgt))
    return pairs, "synthetic street scans (60k points)"


def _peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux: KiB


def time_rienet(registrar: Registrar, pairs, repeats: int) -> dict[str, list[float]]:
    """Odometry use: the target is prepared once (features cached) and the caller has a guess
    (identity here; constant velocity in odometry), so n_iters_with_init iterations run."""
    out: dict[str, list[float]] = {"total": [], "prepared": [], "no_init": [], "preprocess": [], "network": []}
    guess = np.eye(4)
    for src, tgt in pairs:
        target = registrar.prepare(tgt)
        source = registrar.prepare(src, features=False)
        registrar.register(src, target, init=guess)  # warm-up
        for _ in range(repeats):
            t0 = time.perf_counter()
            res = registrar.register(src, target, init=guess)
            out["total"].append((time.perf_counter() - t0) * 1e3)
            out["preprocess"].append(res.timing.preprocess_ms)
            out["network"].append(res.timing.network_ms)
            t0 = time.perf_counter()
            registrar.register(source, target, init=guess)
            out["prepared"].append((time.perf_counter() - t0) * 1e3)
            t0 = time.perf_counter()
            registrar.register(src, target)
            out["no_init"].append((time.perf_counter() - t0) * 1e3)
    return out


def time_kiss_icp(pairs, repeats: int) -> list[float]:
    """kiss-icp 1.3 defaults: build the map from the target scan, time registering the source."""
    from kiss_icp.config import load_config
    from kiss_icp.kiss_icp import KissICP

    times = []
    for src, tgt in pairs:
        for _ in range(repeats + 1):
            kiss = KissICP(load_config(None))
            kiss.register_frame(tgt, np.zeros(0))
            t0 = time.perf_counter()
            kiss.register_frame(src, np.zeros(0))
            times.append((time.perf_counter() - t0) * 1e3)
        times.pop(-repeats - 1)  # drop each pair's first (warm-up) run
    return times


def run_speed(preset: str, data_root: Path | None, repeats: int = 5, weights: str | None = None) -> SpeedResult:
    """Median timings with random-init weights unless `weights` names a checkpoint (speed only)."""
    config = load_rienet_config(preset)
    registrar = Registrar(config, weights=weights)
    pairs, description = speed_pairs(data_root)
    rienet = time_rienet(registrar, pairs, repeats)
    rss = _peak_rss_mb()
    kiss = time_kiss_icp(pairs, repeats)
    ms = float(np.median(rienet["total"]))
    kiss_ms = float(np.median(kiss))
    return SpeedResult(
        preset=config.preset,
        points=config.num_points,
        ms_median=ms,
        peak_rss_mb=rss,
        kiss_icp_ms_median=kiss_ms,
        ratio_to_kiss_icp=ms / kiss_ms,
        prepared_source_ms_median=float(np.median(rienet["prepared"])),
        no_init_ms_median=float(np.median(rienet["no_init"])),
        preprocess_ms_median=float(np.median(rienet["preprocess"])),
        network_ms_median=float(np.median(rienet["network"])),
        data=description,
        n_timings=len(rienet["total"]),
    )


# ----------------------------------------------------------------------------- accuracy
# The paper's protocol: pairs (i, i + gap) of a sequence with ground truth, voxel 0.3 m,
# 2048 points for RIENet, no initial guess. Source = scan i + gap, target = scan i, so the
# estimate is T_i_{i+gap} = inv(T_w_i) @ T_w_{i+gap}.

DEFAULT_METHODS = ("rienet-fast", "rienet-paper", "rienet-fast+icp", "fpfh-ransac", "icp")


INITS = ("none", "constant-velocity")


class Method(Protocol):
    name: str

    def register(self, source: np.ndarray, target: np.ndarray, init: np.ndarray | None = None) -> np.ndarray:
        """(4, 4) T with T @ source ~ target, from raw (N, 3) scans; `init` a 4x4 guess or None."""
        ...


class GuessMethod:
    """The initial guess itself (identity without one): what a method must improve on."""

    def __init__(self, name: str = "init") -> None:
        self.name = name

    def register(self, source: np.ndarray, target: np.ndarray, init: np.ndarray | None = None) -> np.ndarray:
        return np.eye(4) if init is None else np.asarray(init, dtype=np.float64).copy()


class RIENetMethod:
    """RIENet from raw scans (voxels, sampling, kNN and both feature passes are timed)."""

    def __init__(self, name: str, config: RIENetConfig, weights: str | Path = "default",
                 candidates: int | None = None) -> None:
        self.name = name
        self.registrar = Registrar(config, weights=weights)
        self.candidates = candidates  # guided matching (Registrar.register)

    def register(self, source: np.ndarray, target: np.ndarray, init: np.ndarray | None = None) -> np.ndarray:
        return self.register_result(source, target, init).transform

    def register_result(self, source: np.ndarray, target: np.ndarray, init: np.ndarray | None = None) -> RegistrationResult:
        """The whole result: the transform with its correspondences and inlier weights."""
        return self.registrar.register(source, target, init=init, candidates=self.candidates)


class RefinedMethod:
    """A coarse method followed by kiss-icp point-to-point ICP against the target scan's voxel map
    (the ScanMatcher of the odometry front end), started from the coarse estimate."""

    def __init__(self, name: str, coarse: Method, max_distance_m: float = 1.5) -> None:
        from odom.config import KissIcpConfig
        from odom.kiss import KissOdometry

        self.name = name
        self.coarse = coarse
        self.max_distance_m = max_distance_m
        self._kiss_config = KissIcpConfig()
        self._kiss = KissOdometry(self._kiss_config)

    def register(self, source: np.ndarray, target: np.ndarray, init: np.ndarray | None = None) -> np.ndarray:
        from odom.kiss import ScanMatcher

        T0 = self.coarse.register(source, target, init)
        target_map = self._kiss.preprocess(target).map_points
        source_icp = self._kiss.preprocess(source).source
        return ScanMatcher(self._kiss, target_map).align(source_icp, T0, self.max_distance_m)


class FPFHRansacMethod:
    """open3d FPFH + RANSAC (global: no initial guess), odom.global_registration's settings."""

    def __init__(self, name: str = "fpfh-ransac", voxel: float = 0.5, feature_radius: float = 2.5,
                 max_iterations: int = 100000, confidence: float = 0.999, seed: int = 0) -> None:
        self.name = name
        self._fpfh = FpfhRansac(FpfhSettings(voxel_m=voxel, feature_radius_m=feature_radius,
                                             max_iterations=max_iterations, confidence=confidence, seed=seed))

    def register(self, source: np.ndarray, target: np.ndarray, init: np.ndarray | None = None) -> np.ndarray:
        """Global: `init` is not used."""
        return self._fpfh.register(source, target)


def _o3d_cloud(xyz: np.ndarray, voxel: float, normal_radius: float):
    import open3d as o3d

    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(clean_points(xyz)))
    pcd = pcd.voxel_down_sample(voxel)
    pcd.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=normal_radius, max_nn=30))
    return pcd


class ICPMethod:
    """open3d point-to-plane ICP on the 0.3 m voxel clouds, from `init` (default the identity)."""

    def __init__(self, name: str = "icp", voxel: float = 0.3, max_distance_m: float = 1.5, max_iterations: int = 60) -> None:
        self.name, self.voxel, self.max_distance_m, self.max_iterations = name, voxel, max_distance_m, max_iterations

    def register(self, source: np.ndarray, target: np.ndarray, init: np.ndarray | None = None) -> np.ndarray:
        import open3d as o3d

        reg = o3d.pipelines.registration
        src = _o3d_cloud(source, self.voxel, 3.0 * self.voxel)
        tgt = _o3d_cloud(target, self.voxel, 3.0 * self.voxel)
        start = np.eye(4) if init is None else np.asarray(init, dtype=np.float64)
        result = reg.registration_icp(src, tgt, self.max_distance_m, start, reg.TransformationEstimationPointToPlane(),
                                      reg.ICPConvergenceCriteria(max_iteration=self.max_iterations))
        return np.asarray(result.transformation, dtype=np.float64).copy()


def rienet_from_checkpoint(name: str, path: str | Path, candidates: int | None = None,
                           estimator: str = "svd") -> RIENetMethod:
    """RIENet with the config stored in a checkpoint (ablations, runs not shipped as a preset), its
    no-guess estimate from `estimator` (RIENetConfig.global_estimator)."""
    import torch

    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"{path}: checkpoint not found")
    data = torch.load(path, map_location="cpu", weights_only=True)
    if not isinstance(data, dict) or "config" not in data:
        raise ConfigError(f"{path}: not a RIENet checkpoint with a stored config")
    config = RIENetConfig(**{**data["config"], "device": "cpu", "global_estimator": estimator})
    return RIENetMethod(name, config, weights=path, candidates=candidates)


GUIDED_DEFAULT: int = OdometryConfig.model_fields["guided_candidates"].default  # as odometry uses it


def _guided(base: str) -> tuple[str, int | None]:
    """`X-guided[K]` -> (X, K or GUIDED_DEFAULT); anything else -> (base, None)."""
    m = re.fullmatch(r"(.+)-guided(\d*)", base)
    if m is None:
        return base, None
    k = int(m.group(2)) if m.group(2) else GUIDED_DEFAULT
    if k < 1:
        raise ConfigError(f"{base!r}: guided matching needs at least 1 candidate")
    return m.group(1), k


def get_method(spec: str) -> Method:
    """`rienet-PRESET`, `rienet-PRESET+icp`, `[LABEL=]rienet@CHECKPOINT[+icp]`, `fpfh-ransac`, `icp`,
    `init` (the initial guess unchanged). A RIENet base ending in `-guided[K]` matches each point
    among its K (default 8) nearest target points once the guess is applied (`--init`); one ending
    in `-ransac` estimates from no guess by RANSAC over its mutual best matches (`global_estimator`)."""
    label, _, body = spec.rpartition("=") if "=" in spec else ("", "", spec)
    refine = body.endswith("+icp")
    base = body.removesuffix("+icp")
    estimator = "ransac" if base.startswith("rienet") and base.endswith("-ransac") else "svd"
    base = base.removesuffix("-ransac") if estimator == "ransac" else base
    base, candidates = _guided(base) if base.startswith("rienet") else (base, None)
    if base.startswith("rienet@"):
        path = Path(base.split("@", 1)[1])
        name = label or f"rienet-{path.parent.name if path.stem in ('best', 'last') else path.stem}" + (
            f"-guided{candidates}" if candidates else "") + ("-ransac" if estimator == "ransac" else "") + (
            "+icp" if refine else "")
        coarse: Method = rienet_from_checkpoint(name.removesuffix("+icp"), path, candidates, estimator)
    elif base.startswith("rienet-"):
        name = label or body
        config = load_rienet_config(base.removeprefix("rienet-")).model_copy(
            update={"device": "cpu", "global_estimator": estimator})
        coarse = RIENetMethod(name.removesuffix("+icp"), config, candidates=candidates)
    elif base == "fpfh-ransac" and not refine:
        return FPFHRansacMethod(label or base)
    elif base == "icp" and not refine:
        return ICPMethod(label or base)
    elif base == "init" and not refine:
        return GuessMethod(label or base)
    else:
        raise ConfigError(f"unknown method {spec!r} (known: {', '.join(DEFAULT_METHODS)}, rienet@CHECKPOINT)")
    return RefinedMethod(name, coarse) if refine else coarse


@dataclass
class AccuracyResult:
    method: str
    mae_r_deg: float
    mae_t_m: float
    mie_r_deg: float
    mie_t_m: float
    ms_per_pair: float  # median wall time of one registration from raw scans
    pairs: int
    gap: int
    data: str
    init: str = "none"  # the initial guess every method started from (INITS)
    # Over all correspondences (p_i, q'_i) of all pairs, RIENet methods only (None for the others, and
    # for +icp, whose estimate is ICP's): the ROC AUC of the inlier weights for right vs wrong
    # correspondences (q'_i within RIGHT_RADIUS_M of T_gt p_i; None when every one is right or every
    # one wrong) and the share that is right.
    inlier_auc: float | None = None
    right_fraction: float | None = None

    def as_dict(self) -> dict:
        return asdict(self)


def benchmark_pairs(n_frames: int, gap: int, max_pairs: int | None = None) -> list[tuple[int, int]]:
    """(target i, source i + gap) for every i, or `max_pairs` of them spread evenly."""
    if gap < 1 or n_frames <= gap:
        raise DatasetError(f"gap {gap} needs more than {gap} frames, the sequence has {n_frames}")
    starts = np.arange(n_frames - gap)
    if max_pairs is not None and max_pairs < len(starts):
        starts = starts[np.linspace(0, len(starts) - 1, max_pairs).round().astype(int)]
    return [(int(i), int(i) + gap) for i in starts]


def run_accuracy(
    spec: str,
    data_root: Path | None,
    methods: list[str],
    gap: int = 10,
    max_pairs: int | None = None,
    progress=None,
    init: str = "none",
) -> list[AccuracyResult]:
    """Every method on the same pairs of `spec`; the sequence must have ground truth.

    init "constant-velocity": each pair starts from the previous pair's true motion, as odometry's
    motion model would predict it (pairs whose target i < gap have no previous pair and are left out).
    """
    if init not in INITS:
        raise ConfigError(f"unknown init {init!r} (known: {', '.join(INITS)})")
    from odom.datasets import get_sequence

    seq = get_sequence(spec, data_root)
    gt = seq.gt_poses
    if gt is None:
        raise DatasetError(f"{spec}: no ground-truth poses; the accuracy benchmark needs them")
    pairs = benchmark_pairs(len(seq), gap, max_pairs)
    if init == "constant-velocity":
        pairs = [(i, j) for i, j in pairs if i >= gap]
        if not pairs:
            raise DatasetError(f"{spec}: no pair (i, i+{gap}) with a previous pair for the constant-velocity guess")
    guesses = [np.linalg.inv(gt[i - gap]) @ gt[i] if init == "constant-velocity" else None for i, _ in pairs]
    scans: dict[int, np.ndarray] = {}
    for i, j in pairs:
        for k in (i, j):
            if k not in scans:
                scans[k] = seq[k].points
    T_gt = np.stack([np.linalg.inv(gt[i]) @ gt[j] for i, j in pairs])  # (P, 4, 4) T_target_source
    scan_pairs = [(scans[j], scans[i]) for i, j in pairs]
    data = f"{spec}, pairs (i, i+{gap})"
    return [score_method(get_method(m), scan_pairs, T_gt, guesses, gap, data, init, progress) for m in methods]


def score_method(
    method: Method,
    pairs: list[tuple[np.ndarray, np.ndarray]],
    T_gt: np.ndarray,
    guesses: list[np.ndarray | None],
    gap: int,
    data: str,
    init: str = "none",
    progress=None,
) -> AccuracyResult:
    """`method` on (source, target) raw scans with ground truth T_gt (P, 4, 4) = T_target_source,
    each pair started from its guess (a 4x4 or None). A RIENetMethod's correspondences are scored
    too: its source points are the sampled source in the source frame (the guess is composed into
    the transform, not applied to them) and its pseudo targets are in the target frame, so T_gt is
    the reference that correspondence_right needs."""
    estimates, times = [], []
    weights: list[np.ndarray] = []  # (n,) per pair
    right: list[np.ndarray] = []  # (n,) bool per pair
    for n, (source, target) in enumerate(pairs):
        t0 = time.perf_counter()
        res = method.register_result(source, target, guesses[n]) if isinstance(method, RIENetMethod) else None
        estimates.append(method.register(source, target, guesses[n]) if res is None else res.transform)
        times.append((time.perf_counter() - t0) * 1e3)
        if res is not None:
            weights.append(res.inlier_weights)
            right.append(correspondence_right(res.source_points, res.pseudo_targets, T_gt[n]))
        if progress is not None:
            progress(method.name, n + 1, len(pairs))
    m = registration_metrics(np.stack(estimates), T_gt)
    inliers: InlierMetrics | None = inlier_metrics(np.concatenate(weights), np.concatenate(right)) if weights else None
    auc = None if inliers is None or np.isnan(inliers.inlier_auc) else inliers.inlier_auc
    return AccuracyResult(method.name, m.mae_r_deg, m.mae_t_m, m.mie_r_deg, m.mie_t_m, float(np.median(times)),
                          len(pairs), gap, data, init, auc, None if inliers is None else inliers.right_fraction)


def _cell(value: float | None, digits: int) -> str:
    return "-" if value is None else f"{value:.{digits}f}"


def markdown_table(results: list[AccuracyResult]) -> str:
    """One row per method; "-" where a method has no inlier weights (or the AUC is undefined)."""
    head = ("| method | MAE(R) deg | MAE(t) m | MIE(R) deg | MIE(t) m | inlier AUC | right | ms/pair | pairs | gap |\n"
            "|---|---|---|---|---|---|---|---|---|---|\n")
    rows = [f"| {r.method} | {r.mae_r_deg:.4f} | {r.mae_t_m:.4f} | {r.mie_r_deg:.4f} | {r.mie_t_m:.4f} | "
            f"{_cell(r.inlier_auc, 3)} | {_cell(r.right_fraction, 3)} | {r.ms_per_pair:.0f} | {r.pairs} | {r.gap} |"
            for r in results]
    return head + "\n".join(rows) + "\n"
