"""The paper's accuracy figures, computed by the Rust core (the same code as
``gucr localise``'s ``metrics.json``).

* :func:`scene_coordinate_metrics`: % of pixels whose predicted scene
  coordinate is within 0.5 m, 1 m and 3 m of the truth, and the mean distance
  of those within 3 m.
* :func:`pose_metrics`: median and 95th-percentile position (m) and rotation
  (degrees) errors over queries, with failures counted.
"""

from __future__ import annotations

from ._gucr import pose_metrics, scene_coordinate_metrics

__all__ = ["pose_metrics", "scene_coordinate_metrics"]
