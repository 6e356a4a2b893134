"""gucr: semantic re-localisation of 360° panoramas by globally unique
instance coordinate regression.

The classes and functions come from the Rust engine (the native module
``gucr._gucr``); :mod:`gucr.gmap` is a numpy-only reader of ``.gmap`` files.

Conventions: ``Pose`` is ``camera_from_world`` (``x_cam = R @ x_world + t``);
the camera frame is x right, y down, z forward; pixel ``(col, row)`` has its
centre at ``(col + 0.5, row + 0.5)``.
"""

from __future__ import annotations

from . import gmap
from ._gucr import (
    Camera,
    Dataset,
    DatasetError,
    GeometryError,
    GucrError,
    Label,
    LabelTable,
    Map,
    MapError,
    ModelError,
    PointCloud,
    Pose,
    __version__,
)

__all__ = [
    "Camera",
    "Dataset",
    "DatasetError",
    "GeometryError",
    "GucrError",
    "Label",
    "LabelTable",
    "Map",
    "MapError",
    "ModelError",
    "PointCloud",
    "Pose",
    "__version__",
    "gmap",
]
