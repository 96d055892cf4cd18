"""Per-frame visualisation contract: the data the run loop hands over, and a no-op default.

This module must stay free of a rerun import: a run without visualisation flags never loads
the rerun SDK. ``get_visualizer`` imports ``odom.rerun_viz`` only when a mode is asked for.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Literal, Protocol, runtime_checkable

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from odom.errors import ConfigError

if TYPE_CHECKING:  # odom.frontend imports odom.config, which imports this module
    from odom.frontend import FrameEstimate

VisualizationMode = Literal["none", "spawn", "save", "connect", "web"]


class VisualizationConfig(BaseModel):
    """Where the live view goes and how much of each frame is sent."""

    model_config = ConfigDict(extra="forbid")

    mode: VisualizationMode = "none"
    save_path: Path | None = None  # .rrd file, required for mode 'save' (run_sequence.py --rerun-save)
    connect_url: str = "rerun+http://127.0.0.1:9876/proxy"  # mode 'connect'
    grpc_port: int | None = None  # mode 'web' (rerun default 9876)
    web_port: int | None = None  # mode 'web' (rerun default 9090)
    open_browser: bool = True  # mode 'web'
    application_id: str = "lidar-rienet-odom"
    scan_max_points: int = Field(20000, ge=1)  # scans are strided down to this before sending
    map_max_points: int = Field(200000, ge=1)
    map_every_n_keyframes: int = Field(5, ge=1)  # map refresh throttle (a loop closure also refreshes it)
    top_correspondences: int = Field(200, ge=0)  # segments drawn to the pseudo-targets
    trajectory_every_n: int = Field(10, ge=1)  # full strip re-sent every n frames; a short tail in between
    point_radius: float = Field(0.05, gt=0)  # metres, scan and map points

    @model_validator(mode="after")
    def _check_save_path(self) -> VisualizationConfig:
        if self.save_path is not None and self.save_path.suffix != ".rrd":
            raise ConfigError(f"visualization.save_path must end in .rrd, got {self.save_path}")
        return self


@dataclass(kw_only=True)
class FrameView:
    """One processed frame as the viewer shows it: the front end's estimate and what the run loop
    adds to it (keyword-only fields).

    The estimate's points are in its sensor frame; the visualizer maps them with ``estimate.pose``.
    Its ``pseudo_targets`` are in the frame whose world pose is ``pseudo_target_pose`` (RIENet's
    target scan: the previous frame, or a keyframe); None means the current frame.
    """

    estimate: FrameEstimate
    gt_pose: np.ndarray | None = None  # (4, 4) T_world_sensor
    pseudo_target_pose: np.ndarray | None = None  # (4, 4) world pose of the pseudo-target frame
    trans_err_m: float | None = None  # of the motion from the previous frame, against ground truth
    rot_err_deg: float | None = None


@runtime_checkable
class Visualizer(Protocol):
    def log_frame(self, view: FrameView) -> None: ...

    def log_keyframes(self, poses: np.ndarray) -> None:  # (K, 4, 4), all keyframes, optimised
        ...

    def log_loop_closures(self, poses_a: np.ndarray, poses_b: np.ndarray) -> None:
        """Every active loop closure, (K, 4, 4) each end: replaces the ones drawn before."""
        ...

    def map_due(self) -> bool:
        """Whether the next log_map would send: lets the caller skip building the map."""
        ...

    def log_map(self, points_world: np.ndarray, force: bool = False) -> None:  # (M, 3)
        ...

    def close(self) -> None: ...


class NoopVisualizer:
    """The default: every call returns at once."""

    def log_frame(self, view: FrameView) -> None:
        pass

    def log_keyframes(self, poses: np.ndarray) -> None:
        pass

    def log_loop_closures(self, poses_a: np.ndarray, poses_b: np.ndarray) -> None:
        pass

    def map_due(self) -> bool:
        return False

    def log_map(self, points_world: np.ndarray, force: bool = False) -> None:
        pass

    def close(self) -> None:
        pass


def get_visualizer(config: VisualizationConfig) -> Visualizer:
    """NoopVisualizer for mode 'none'; otherwise the rerun one (rerun is imported only then)."""
    if config.mode == "none":
        return NoopVisualizer()
    if config.mode == "save" and config.save_path is None:
        raise ConfigError("visualization.mode 'save' needs visualization.save_path")
    from odom.rerun_viz import RerunVisualizer

    return RerunVisualizer(config)
