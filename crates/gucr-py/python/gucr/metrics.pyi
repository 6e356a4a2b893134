from typing import Any, Optional, Sequence

import numpy as np
import numpy.typing as npt

from ._gucr import Pose

def scene_coordinate_metrics(
    pred: npt.ArrayLike, truth: npt.ArrayLike, mask: Optional[npt.NDArray[np.bool_]] = None
) -> dict[str, Any]:
    """Keys ``n_pixels``, ``pct_within_0_5m``, ``pct_within_1m``, ``pct_within_3m``,
    ``mean_dist_within_3m``; pixels without finite truth (or masked out) are left out,
    a non-finite prediction counts as wrong."""

def pose_metrics(estimates: Sequence[Optional[Pose]], truths: Sequence[Pose]) -> dict[str, Any]:
    """Keys ``n_queries``, ``n_failed``, ``median_position_error_m``,
    ``median_rotation_error_deg``, ``p95_position_error_m``, ``p95_rotation_error_deg``."""
