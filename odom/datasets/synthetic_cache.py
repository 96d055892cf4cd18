"""Where a synthetic sequence is cached: one folder per name and generation settings, generated
under a lock. Two runs of one name with different settings (a 400-scan benchmark beside a full
run) each get their own folder, so neither regenerates the scans the other is reading, and two
runs of the same settings generate them once."""

from __future__ import annotations

import fcntl
import hashlib
import json
import shutil
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

from odom.datasets.synthetic import SyntheticConfig, ensure_synthetic, generation_key, is_fresh
from odom.errors import DatasetError


def _root_of(cache_root: Path, name: str, expected: dict) -> Path:
    """CACHE/NAME-KEY, KEY 12 hex digits of the generation key's digest (as JSON)."""
    digest = hashlib.sha1(json.dumps(expected, sort_keys=True).encode()).hexdigest()[:12]
    return Path(cache_root) / f"{name}-{digest}"


def synthetic_root(cache_root: Path, name: str, config: SyntheticConfig, path_from: Path | None = None) -> Path:
    """The KITTI-layout root that holds synthetic/NAME with these settings: CACHE/NAME-KEY."""
    return _root_of(cache_root, name, generation_key(name, config, path_from))


@contextmanager
def _locked(path: Path) -> Iterator[None]:
    """An exclusive advisory lock on `path` (created) for the duration of the block."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fh = path.open("a")
    except OSError as exc:
        raise DatasetError(f"{path}: cannot lock the synthetic cache ({exc})") from exc
    with fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def _adopt_legacy(cache_root: Path, root: Path, name: str, expected: dict) -> None:
    """Move a fresh cache of these settings from the flat layout (CACHE/sequences/NAME, one folder
    per name) into its own folder instead of generating it again."""
    legacy = Path(cache_root)
    if not is_fresh(legacy, name, expected) or is_fresh(root, name, expected):
        return
    try:
        (root / "sequences").mkdir(parents=True, exist_ok=True)
        (root / "poses").mkdir(parents=True, exist_ok=True)
        target = root / "sequences" / name
        if target.exists():
            shutil.rmtree(target)
        shutil.move(str(legacy / "poses" / f"{name}.txt"), str(root / "poses" / f"{name}.txt"))
        shutil.move(str(legacy / "sequences" / name), str(target))
    except OSError as exc:
        raise DatasetError(f"{legacy / 'sequences' / name}: cannot move the cached sequence to {root} ({exc})") from exc


def cached_synthetic(cache_root: Path, name: str, config: SyntheticConfig, path_from: Path | None = None,
                     progress: Callable[[int, int], None] | None = None) -> Path:
    """The root of synthetic/NAME with these settings under cache_root, generated unless cached."""
    expected = generation_key(name, config, path_from)
    root = _root_of(cache_root, name, expected)
    with _locked(root / ".lock"):
        _adopt_legacy(Path(cache_root), root, name, expected)
        return ensure_synthetic(root, name, config, path_from=path_from, progress=progress)
