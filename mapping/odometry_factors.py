"""The odometry factors as the graph weighs them, and odometry_factors.csv: each against the ground truth."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mapping.factor_errors import OdometryFactorErrors
from mapping.measurement import measurement_error
from mapping.noise import axis_sigmas
from registration.geometry import relative

ODOMETRY_CSV_HEADER = "frame,sigma_rot_deg,sigma_trans_m,startup,err_rot_deg,err_trans_m,mahalanobis2"


@dataclass(frozen=True)
class OdometryFactor:
    """The between factor X(j-1) -> X(j) of one frame."""

    j: int
    T_rel: np.ndarray  # (4, 4) measured T_{j-1, j}
    covariance: np.ndarray  # (6, 6) [rot, trans] after clamping and scaling: what the factor uses
    startup: bool = False  # its covariance carries the start-up term (odom.startup)


def write_odometry_factors(path: str | Path, factors: Sequence[OdometryFactor],
                           gt_poses: np.ndarray | None = None) -> OdometryFactorErrors | None:
    """odometry_factors.csv: one row per frame's odometry factor, its sigmas (RMS over the three axes
    of each block), whether it carries the start-up term, and with the ground truth (F, 4, 4) its
    errors. Returns their summary, or None without ground truth or factors."""
    rows = [ODOMETRY_CSV_HEADER]
    rot, trans, m2, var_rot, var_trans, startup = [], [], [], [], [], []
    for f in factors:
        C = f.covariance
        fields = [str(f.j), *(f"{v:.6g}" for v in axis_sigmas(C)), str(int(f.startup))]
        if gt_poses is not None:
            err = measurement_error(f.T_rel, relative(gt_poses[f.j - 1], gt_poses[f.j]), C)
            rot.append(np.radians(err.rot_deg))
            trans.append(err.trans_m)
            m2.append(err.mahalanobis2)
            var_rot.append(float(np.trace(C[:3, :3])))
            var_trans.append(float(np.trace(C[3:, 3:])))
            startup.append(f.startup)
            fields += [f"{err.rot_deg:.6g}", f"{err.trans_m:.6g}", f"{err.mahalanobis2:.6g}"]
        else:
            fields += ["", "", ""]
        rows.append(",".join(fields))
    Path(path).write_text("\n".join(rows) + "\n")
    return OdometryFactorErrors.from_errors(rot, trans, m2, var_rot, var_trans, startup) if rot else None
