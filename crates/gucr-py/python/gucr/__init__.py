"""gucr: semantic re-localisation of 360° panoramas by globally unique
instance coordinate regression.

The classes and functions come from the Rust engine (the native module
``gucr._gucr``); :mod:`gucr.gmap` is a numpy-only reader of ``.gmap`` files.

Conventions: ``Pose`` is ``camera_from_world`` (``x_cam = R @ x_world + t``);
the camera frame is x right, y down, z forward; pixel ``(col, row)`` has its
centre at ``(col + 0.5, row + 0.5)``.
"""

from __future__ import annotations

import importlib.util as _importlib_util
import os as _os
from pathlib import Path as _Path


def _point_at_onnxruntime() -> None:
    """Lets the engine load ONNX Runtime from the ``onnxruntime`` package of
    this interpreter (``pip install gucr[onnx]``), without environment
    variables; an explicit ``ORT_DYLIB_PATH`` wins. The engine never searches
    the current directory."""
    if _os.environ.get("ORT_DYLIB_PATH"):
        return
    try:
        spec = _importlib_util.find_spec("onnxruntime")
    except (ImportError, ValueError):
        return
    for location in (spec.submodule_search_locations or []) if spec else []:
        capi = _Path(location) / "capi"
        if any(capi.glob("*onnxruntime*")):
            _os.environ["ORT_DYLIB_PATH"] = str(capi)
            return


_point_at_onnxruntime()

from . import gmap, metrics  # noqa: E402
from ._gucr import (  # noqa: E402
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
