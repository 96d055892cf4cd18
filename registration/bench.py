"""Benchmark library behind tools/bench_registration.py (speed now; accuracy to be added)."""

from __future__ import annotations

import resource
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from odom.errors import DatasetError
from registration.api import Registrar
from registration.config import load_rienet_config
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
