"""A scan's RIENet input, prepared when first needed.

On the every-frame schedule each scan is prepared (voxels, sampling, kNN graph, features) as it
arrives. On the triggers schedule most frames never meet the network: a scan is prepared only
when it is re-initialised, becomes a keyframe, or is the previous scan of such a frame, so that
frames where ICP suffices pay nothing for RIENet's input."""

from __future__ import annotations

import numpy as np

from odom.stages import StageClock
from registration.api import PreparedCloud, Registrar


class ScanInput:
    """The scan `xyz` (n, 3), sensor frame, and its PreparedCloud once asked for."""

    def __init__(self, registrar: Registrar, xyz: np.ndarray, clock: StageClock, eager: bool) -> None:
        """eager: prepare now, with the target features (every frame will be a target); else on
        first use, the features left to the first registration that needs them."""
        self.registrar = registrar
        self.clock = clock
        self.eager = eager
        self._xyz: np.ndarray | None = xyz
        self._cloud: PreparedCloud | None = None
        if eager:
            self.get()

    @property
    def ready(self) -> bool:
        """Whether the scan has been prepared."""
        return self._cloud is not None

    def get(self) -> PreparedCloud:
        """The prepared cloud, preparing it on the first call (timed as the prepare stage)."""
        if self._cloud is None:
            with self.clock.timed("prepare_ms"):
                self._cloud = self.registrar.prepare(self._xyz, features=self.eager)
            self._xyz = None  # the prepared cloud is all that is needed from here on
        return self._cloud
