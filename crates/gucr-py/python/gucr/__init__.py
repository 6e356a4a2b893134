"""gucr: semantic re-localisation of 360° panoramas by globally unique
instance coordinate regression.

The classes and functions come from the Rust engine (the native module
``gucr._gucr``); :mod:`gucr.gmap` is a numpy-only reader of ``.gmap`` files.

Conventions: ``Pose`` is ``camera_from_world`` (``x_cam = R @ x_world + t``);
the camera frame is x right, y down, z forward; pixel ``(col, row)`` has its
centre at ``(col + 0.5, row + 0.5)``.
"""

from __future__ import annotations

from . import gmap, metrics
from ._gucr import (
    Camera,
    Dataset,
    DatasetError,
    GeometryError,
    GucrError,
    Label,
    LabelTable,
    Localiser,
    LocaliseResult,
    Map,
    MapError,
    ModelError,
    PointCloud,
    Pose,
    PoseResult,
    Results,
    __version__,
    cuboid_targets,
    fit_cuboids,
    instance_stats,
    pnp_ransac,
    project_targets,
    synth,
    unwhiten,
)

__all__ = [
    "Camera",
    "Dataset",
    "DatasetError",
    "GeometryError",
    "GucrError",
    "Label",
    "LabelTable",
    "LocaliseResult",
    "Localiser",
    "Map",
    "MapError",
    "ModelError",
    "PointCloud",
    "Pose",
    "PoseResult",
    "Results",
    "__version__",
    "cuboid_targets",
    "fit_cuboids",
    "gmap",
    "instance_stats",
    "metrics",
    "pnp_ransac",
    "project_targets",
    "synth",
    "unwhiten",
]
