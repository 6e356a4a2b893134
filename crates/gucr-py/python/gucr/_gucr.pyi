"""Type stubs of the native module ``gucr._gucr`` (re-exported by ``gucr``)."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Iterator, Literal, Optional, Union

import numpy as np
import numpy.typing as npt

_PathLike = Union[str, "os.PathLike[str]"]
_ArrayLike = npt.ArrayLike

__version__: str

class GucrError(Exception):
    """Base class of every error the gucr core reports; the message names the file and the fix."""

class MapError(GucrError):
    """A ``.gmap`` file is missing, truncated, corrupt or inconsistent, or map contents are invalid."""

class DatasetError(GucrError):
    """A dataset folder or one of its files is missing or invalid."""

class ModelError(GucrError):
    """The ONNX network or ONNX Runtime could not be loaded or run, or its contract is invalid."""

class GeometryError(GucrError):
    """Degenerate or inconsistent geometric input (too few correspondences, NaN, no consensus)."""

class Camera:
    """A camera model with its image size. Camera frame: x right, y down, z forward;
    the centre of pixel ``(col, row)`` is ``(col + 0.5, row + 0.5)``."""

    @staticmethod
    def equirectangular(width: int, height: int) -> Camera: ...
    @staticmethod
    def pinhole(width: int, height: int, fx: float, fy: float, cx: float, cy: float) -> Camera: ...
    @property
    def width(self) -> int: ...
    @property
    def height(self) -> int: ...
    @property
    def kind(self) -> Literal["equirectangular", "pinhole"]: ...
    @property
    def intrinsics(self) -> Optional[tuple[float, float, float, float]]:
        """``(fx, fy, cx, cy)`` of a pinhole camera, ``None`` for a panorama."""
    def resized(self, width: int, height: int) -> Camera: ...
    def bearings(self, pixels: _ArrayLike) -> npt.NDArray[np.float64]:
        """Unit bearings ``(N, 3)`` of continuous pixel coordinates ``(N, 2)``."""
    def bearing_image(self) -> npt.NDArray[np.float64]:
        """The bearing of every pixel centre, ``(H, W, 3)``."""
    def project(self, bearings: _ArrayLike) -> npt.NDArray[np.float64]:
        """Pixel coordinates ``(N, 2)`` of directions ``(N, 3)``; NaN where they do not project."""
    def to_dict(self) -> dict[str, Any]: ...
    def __eq__(self, other: object) -> bool: ...

class Pose:
    """``camera_from_world``: ``x_cam = R @ x_world + t``."""

    def __init__(self, rotation: _ArrayLike, translation: _ArrayLike) -> None: ...
    @staticmethod
    def identity() -> Pose: ...
    @staticmethod
    def from_quaternion(quaternion_wxyz: _ArrayLike, translation: _ArrayLike) -> Pose: ...
    @staticmethod
    def from_centre(rotation: _ArrayLike, centre: _ArrayLike) -> Pose: ...
    @property
    def rotation(self) -> npt.NDArray[np.float64]:
        """``R``, ``(3, 3)``."""
    @property
    def translation(self) -> npt.NDArray[np.float64]:
        """``t``, ``(3,)``."""
    @property
    def centre(self) -> npt.NDArray[np.float64]:
        """The camera centre in the world, ``-R.T @ t``, ``(3,)``."""
    @property
    def quaternion_wxyz(self) -> npt.NDArray[np.float64]: ...
    @property
    def matrix(self) -> npt.NDArray[np.float64]:
        """The homogeneous ``(4, 4)`` matrix."""
    def inverse(self) -> Pose: ...
    def compose(self, other: Pose) -> Pose:
        """``self ∘ other``: first ``other``, then ``self``."""
    def __matmul__(self, other: Pose) -> Pose: ...
    def transform(self, points: _ArrayLike) -> npt.NDArray[np.float64]:
        """Applies the transform to ``(N, 3)`` points or one ``(3,)`` point."""
    def position_error(self, other: Pose) -> float:
        """Distance between the camera centres."""
    def rotation_error_deg(self, other: Pose) -> float:
        """Angle of the relative rotation, degrees."""
    def to_dict(self) -> dict[str, Any]: ...

class Label:
    @property
    def id(self) -> int: ...
    @property
    def name(self) -> str: ...
    @property
    def class_name(self) -> str: ...
    @property
    def is_instance(self) -> bool: ...
    @property
    def ignore(self) -> bool:
        """Void label: no target, no loss, not scored."""
    def to_dict(self) -> dict[str, Any]:
        """``{"id", "name", "class", "is_instance"}`` (and ``"ignore": true``) as in ``labels.json``."""

class LabelTable:
    """Dense label ids: classes, then globally unique instances."""

    def __len__(self) -> int: ...
    def __getitem__(self, id: int) -> Label: ...
    def __iter__(self) -> Iterator[Label]: ...
    @property
    def labels(self) -> list[Label]: ...
    @property
    def names(self) -> list[str]: ...
    @property
    def classes(self) -> list[str]:
        """The class of each label, ``classes[id]``."""
    @property
    def is_instance(self) -> npt.NDArray[np.bool_]:
        """``(L,)``: whether each label id is an instance."""
    @property
    def is_ignore(self) -> npt.NDArray[np.bool_]:
        """``(L,)``: whether each label id is void (no target, no loss, not scored)."""
    @property
    def instance_ids(self) -> npt.NDArray[np.uint16]: ...
    @property
    def num_classes(self) -> int: ...
    @property
    def num_instances(self) -> int: ...
    def to_list(self) -> list[dict[str, Any]]: ...

class PointCloud:
    def __init__(
        self,
        positions: _ArrayLike,
        labels: npt.NDArray[np.uint16],
        colours: Optional[npt.NDArray[np.uint8]] = None,
    ) -> None: ...
    def __len__(self) -> int: ...
    @property
    def positions(self) -> npt.NDArray[np.float32]:
        """``(P, 3)`` world positions, metres."""
    @property
    def colours(self) -> npt.NDArray[np.uint8]:
        """``(P, 3)`` RGB."""
    @property
    def labels(self) -> npt.NDArray[np.uint16]:
        """``(P,)`` label ids."""

class Dataset:
    """A dataset folder (see docs/dataset.md); images are decoded on each call."""

    def __init__(self, root: _PathLike) -> None: ...
    def __len__(self) -> int: ...
    @property
    def root(self) -> Path: ...
    @property
    def names(self) -> list[str]: ...
    @property
    def camera(self) -> Camera: ...
    @property
    def labels(self) -> LabelTable: ...
    @property
    def info(self) -> dict[str, Any]: ...
    def index_of(self, name: str) -> Optional[int]: ...
    def load_rgb(self, i: int) -> npt.NDArray[np.uint8]:
        """``(H, W, 3)``."""
    def mask(self) -> Optional[npt.NDArray[np.bool_]]:
        """``(H, W)``: True where a pixel is kept, False where masked (no target, no loss, not scored); ``None`` without ``mask.png``."""
    def load_labels(self, i: int) -> npt.NDArray[np.uint16]:
        """``(H, W)`` label ids."""
    def load_depth(self, i: int) -> npt.NDArray[np.float32]:
        """``(H, W)`` metres along each ray; NaN where there is no surface."""
    def load_scene_coordinates(self, i: int) -> npt.NDArray[np.float32]:
        """``(H, W, 3)`` world coordinates; NaN where there is no surface."""
    def camera_from_world(self, i: int) -> Pose: ...
    def world_from_camera(self, i: int) -> Pose: ...
    def point_cloud(self) -> Optional[PointCloud]: ...

class Map:
    """A ``.gmap`` map read by the Rust reader."""

    @staticmethod
    def open(path: _PathLike) -> Map: ...
    @staticmethod
    def build(
        dataset_root: _PathLike,
        out_path: _PathLike,
        *,
        cuboids: bool = False,
        no_points: bool = False,
        min_std_m: float = 0.05,
        overwrite: bool = False,
    ) -> Map:
        """Builds and writes the map of a dataset, like ``gucr map build``."""
    @staticmethod
    def add_network(
        map_path: _PathLike,
        onnx_path: _PathLike,
        contract: dict[str, Any],
        out_path: _PathLike,
        overwrite: bool = False,
    ) -> None:
        """Writes ``map_path`` with the network to ``out_path`` (like ``gucr map add-network``)."""
    @staticmethod
    def set_ransac(
        map_path: _PathLike,
        out_path: _PathLike,
        options: dict[str, Any],
        overwrite: bool = False,
        note: Optional[dict[str, Any]] = None,
    ) -> None:
        """Writes ``map_path`` to ``out_path`` with some RANSAC defaults changed (like ``gucr map ransac``)."""
    @property
    def path(self) -> Path: ...
    @property
    def labels(self) -> LabelTable: ...
    @property
    def camera(self) -> Camera: ...
    @property
    def instance_labels(self) -> npt.NDArray[np.uint16]:
        """``(K,)``."""
    @property
    def instance_mean(self) -> npt.NDArray[np.float64]:
        """``M_l``, ``(K, 3)``."""
    @property
    def instance_unwhitening(self) -> npt.NDArray[np.float64]:
        """``W_l``, ``(K, 3, 3)``: ``S = W_l @ C + M_l``."""
    @property
    def instance_whitening(self) -> npt.NDArray[np.float64]:
        """``W_l⁻¹``, ``(K, 3, 3)``: ``C = W_l⁻¹ @ (S - M_l)``."""
    def point_cloud(self) -> Optional[PointCloud]: ...
    def cuboids(self) -> Optional[dict[str, npt.NDArray[Any]]]:
        """``label (C,)``, ``centre (C, 3)``, ``half_extents (C, 3)``, ``yaw (C,)``, or ``None``."""
    @property
    def has_network(self) -> bool: ...
    @property
    def network_contract(self) -> Optional[dict[str, Any]]: ...
    def network_onnx(self) -> Optional[bytes]: ...
    @property
    def ransac(self) -> dict[str, Any]: ...
    @property
    def provenance(self) -> dict[str, Any]: ...
    def info(self) -> dict[str, Any]: ...

class PoseResult:
    """The outcome of :func:`pnp_ransac`."""

    @property
    def pose(self) -> Pose:
        """``camera_from_world``."""
    @property
    def inliers(self) -> npt.NDArray[np.bool_]:
        """``(N,)``."""
    @property
    def num_inliers(self) -> int: ...
    @property
    def iterations(self) -> int: ...
    @property
    def refine_iterations(self) -> int: ...
    @property
    def quality(self) -> dict[str, float]:
        """``inlier_ratio``, ``mean_inlier_error_deg``, ``position_sigma_m``, ``rotation_sigma_deg``."""

class LocaliseResult:
    """The outcome of :meth:`Localiser.localise`."""

    @property
    def status(self) -> Literal["ok", "failed"]: ...
    @property
    def reason(self) -> Optional[str]: ...
    @property
    def result(self) -> Optional[PoseResult]: ...
    @property
    def pose(self) -> Optional[Pose]:
        """``camera_from_world``; for a ``pose_nc`` network its own (normalised) pose."""
    @property
    def layout(self) -> Literal["labels_then_xyz_nchw", "labels_then_xyz_world_nchw", "xyz_world_nchw", "pose_nc"]:
        """The network contract's output layout."""
    @property
    def labels(self) -> Optional[npt.NDArray[np.uint16]]:
        """``(h, w)`` at the network's output resolution; ``None`` without a label head."""
    @property
    def probability(self) -> Optional[npt.NDArray[np.float32]]:
        """``(h, w)``; ``None`` without a label head."""
    @property
    def scene_coordinates(self) -> npt.NDArray[np.float32]:
        """``(h, w, 3)`` world metres, NaN where the layout gives no point; ``(0, 0, 3)`` for ``pose_nc``."""
    @property
    def kept_pixels(self) -> int: ...
    @property
    def output_camera(self) -> Camera: ...
    @property
    def timings(self) -> dict[str, float]: ...
    @property
    def refined(self) -> Optional[bool]:
        """Whether the label refinement replaced RANSAC's pose; ``None`` when it did not run."""

class Localiser:
    """A map with its network, ready to localise query images."""

    def __init__(
        self,
        map_path: _PathLike,
        *,
        intra_threads: Optional[int] = None,
        min_probability: Optional[float] = None,
        max_correspondences: Optional[int] = 20000,
        seed: Optional[int] = None,
        adaptive: Optional[bool] = None,
        refine: Optional[Literal["labels", "none"]] = None,
    ) -> None: ...
    @property
    def map_camera(self) -> Camera: ...
    @property
    def layout(self) -> Literal["labels_then_xyz_nchw", "labels_then_xyz_world_nchw", "xyz_world_nchw", "pose_nc"]:
        """The network contract's output layout (every layout runs)."""
    def localise(
        self,
        image: Union[_PathLike, bytes, npt.NDArray[np.uint8]],
        camera: Optional[Camera] = None,
        mask: Union[_PathLike, npt.NDArray[np.bool_], npt.NDArray[np.uint8], None] = None,
    ) -> LocaliseResult:
        """``mask``: pixels that give no correspondence (0 / ``False``), any size, as ``gucr localise --mask``."""

class Results:
    """A results folder of ``gucr localise --out``, one row per query in batch order."""

    def __init__(self, path: _PathLike) -> None: ...
    def __len__(self) -> int: ...
    @property
    def names(self) -> list[str]: ...
    @property
    def index(self) -> npt.NDArray[np.int64]:
        """Batch index of each query, ``(N,)``."""
    @property
    def ok(self) -> npt.NDArray[np.bool_]:
        """Whether each query localised, ``(N,)``."""
    @property
    def reasons(self) -> list[Optional[str]]:
        """Why each query failed (``None`` where it did not)."""
    @property
    def camera_from_world(self) -> npt.NDArray[np.float64]:
        """The estimates, ``(N, 4, 4)``; NaN for failed queries."""
    @property
    def camera_centre(self) -> npt.NDArray[np.float64]:
        """Estimated camera centres in the world, ``(N, 3)`` metres; NaN for failed queries."""
    @property
    def position_error_m(self) -> npt.NDArray[np.float64]:
        """Distance to the true centre, ``(N,)``; NaN where failed or without ground truth."""
    @property
    def rotation_error_deg(self) -> npt.NDArray[np.float64]:
        """Angle to the true rotation, ``(N,)``; NaN where failed or without ground truth."""
    @property
    def num_inliers(self) -> npt.NDArray[np.int64]:
        """RANSAC inliers per query, ``(N,)``."""
    @property
    def manifest(self) -> Optional[dict[str, Any]]:
        """``run.json`` (``None``: a folder from before run manifests)."""
    @property
    def metrics(self) -> Optional[dict[str, Any]]:
        """``metrics.json``, when present."""
    def records(self) -> list[dict[str, Any]]:
        """Each query's ``poses.jsonl`` record as a dict."""

def unwhiten(
    labels: npt.NDArray[np.uint16],
    coords: npt.NDArray[np.float32],
    stats: Union[Map, tuple[npt.NDArray[np.uint16], npt.ArrayLike, npt.ArrayLike]],
) -> npt.NDArray[np.float32]:
    """``S = W_l @ C + M_l`` per pixel, ``(H, W, 3)``; NaN off instances."""

def pnp_ransac(
    bearings: Optional[_ArrayLike] = None,
    pixels: Optional[_ArrayLike] = None,
    camera: Optional[Camera] = None,
    points: Optional[_ArrayLike] = None,
    *,
    threshold_deg: float = 0.22,
    max_iterations: int = 1000,
    min_iterations: int = 0,
    adaptive: bool = True,
    confidence: float = 0.9999,
    local_optimisation: bool = True,
    refine: bool = True,
    min_inliers: int = 6,
    solver: Literal["p3p", "epnp"] = "p3p",
    seed: int = 0,
    parallel: bool = True,
) -> PoseResult: ...
def instance_stats(
    positions: _ArrayLike,
    labels: npt.NDArray[np.uint16],
    label_table: LabelTable,
    *,
    min_std_m: float = 0.05,
    max_condition: float = 100.0,
) -> dict[str, npt.NDArray[Any]]:
    """``label``, ``mean``, ``unwhitening``, ``whitening``, ``point_count``, ``std_devs_m``,
    ``without_points``."""

def fit_cuboids(
    positions: _ArrayLike,
    labels: npt.NDArray[np.uint16],
    label_table: LabelTable,
    *,
    outlier_fraction: float = 0.0,
) -> dict[str, npt.NDArray[Any]]:
    """``label``, ``centre``, ``half_extents``, ``yaw``."""

def cuboid_targets(
    camera: Camera,
    pose: Pose,
    label_image: npt.NDArray[np.uint16],
    cuboids: Union[Map, dict[str, npt.NDArray[Any]]],
) -> dict[str, Any]:
    """``coords (H, W, 3)`` float32 and ``depth (H, W)`` float32 (NaN without target),
    ``pixels_with_cuboid``, ``hits``: rays cut with the cuboid of each pixel's instance."""

def project_targets(
    camera: Camera,
    pose: Pose,
    label_image: npt.NDArray[np.uint16],
    points: _ArrayLike,
    point_labels: npt.NDArray[np.uint16],
    is_instance: Union[LabelTable, npt.NDArray[np.bool_]],
    *,
    splat_radius: int = 0,
) -> dict[str, Any]:
    """``coords (H, W, 3)`` float32 (NaN without target), ``point_index (H, W)`` int64
    (-1 without), ``counts`` dict."""

def scene_coordinate_metrics(
    pred: _ArrayLike, truth: _ArrayLike, mask: Optional[npt.NDArray[np.bool_]] = None
) -> dict[str, Any]: ...
def pose_metrics(estimates: Any, truths: Any) -> dict[str, Any]: ...
def synth(
    out: _PathLike,
    *,
    preset: Literal["tiny", "small", "large", "xlarge"] = "small",
    seed: int = 0,
    width: Optional[int] = None,
    height: Optional[int] = None,
    database_frames: Optional[int] = None,
    query_frames: Optional[int] = None,
    point_density: Optional[float] = None,
    jpeg: Optional[int] = None,
    overwrite: bool = False,
) -> dict[str, Any]:
    """Writes ``out/database`` and ``out/queries/{track,missing,othercam}`` like ``gucr synth``."""
