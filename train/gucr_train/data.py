"""Training data: a gucr dataset folder and a map's whitening statistics turned
into a cache at the network's input/output resolution.

Reading goes through the ``gucr`` Python bindings (``gucr.Dataset``,
``gucr.Map``): the same readers as the engine, no second copy here.

The cache (``.npz``) holds, for ``N`` frames at input ``W x H`` and output
``w x h = W/s x H/s``:

* ``rgb`` ``(N, H, W, 3) uint8``: the panorama resized by area averaging (the
  contract's ``area`` filter, which is what gucr applies at test time);
* ``labels`` ``(N, h, w) int16``: the label under each output pixel's centre,
  ``-1`` (:data:`IGNORED`) where it carries no loss and no score: a label the
  table flags ``ignore`` (void) or a pixel the dataset's ``mask.png`` masks
  (docs/dataset.md); such pixels have no scene coordinate either;
* ``scene`` ``(N, h, w, 3) float32``: world scene coordinates there (NaN: none);
* ``local`` ``(N, h, w, 3) float32``: local whitened coordinates
  ``C = whitening_l (S - M_l)`` of instance pixels (NaN elsewhere);
* ``rotation`` ``(N, 3, 3)``, ``translation`` ``(N, 3)``: camera_from_world;
* ``bearings`` ``(h, w, 3)``: unit bearings of the output pixel centres;
* the map's ``instance_labels``, ``instance_mean``, ``instance_unwhitening``,
  ``instance_whitening`` and ``num_labels``, ``is_instance``.

"The truth under each output pixel's centre": the label and the depth (the
distance along the ray) of source pixel ``((2 i + 1) * n_src) // (2 n_out)``,
and the scene coordinate at that distance along the bearing of the output
pixel's own centre, ``S = C + d R^T b``. (Taking the source pixel's scene
coordinate instead would put every target half a source pixel off the
output pixel's centre when the stride is even -- 0.35 degrees at 512x256, a
bias the network learns and the pose inherits.)
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

#: Version of the cache layout (2: targets on the output pixel centres' bearings; 3: ignored pixels are -1).
CACHE_VERSION = 3
#: The cache's label of a pixel that carries no loss and is not scored (void label or masked).
IGNORED = -1


class DataError(ValueError):
    """A dataset, map or cache cannot be used; the message names it and the fix."""


# --------------------------------------------------------------------------
# Geometry helpers (numpy)


def equirect_bearings(width: int, height: int) -> np.ndarray:
    """Unit bearings ``(height, width, 3)`` of pixel centres (gucr's camera convention).

    ``lon = ((col + 0.5) / width - 0.5) * 2 pi``, ``lat = (0.5 - (row + 0.5) / height) * pi``,
    bearing ``(cos lat sin lon, -sin lat, cos lat cos lon)``: x right, y down, z forward.
    """
    lon = ((np.arange(width) + 0.5) / width - 0.5) * 2.0 * math.pi
    lat = (0.5 - (np.arange(height) + 0.5) / height) * math.pi
    lat, lon = np.meshgrid(lat, lon, indexing="ij")
    return np.stack([np.cos(lat) * np.sin(lon), -np.sin(lat), np.cos(lat) * np.cos(lon)], axis=-1).astype(np.float32)


def quaternion_to_matrix(wxyz: list[float]) -> np.ndarray:
    """Rotation matrix of a unit quaternion ``[w, x, y, z]``."""
    w, x, y, z = (float(v) for v in wxyz)
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if not math.isfinite(n) or n < 1e-9:
        raise DataError(f"quaternion {wxyz} is not a rotation")
    w, x, y, z = w / n, x / n, y / n, z / n
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def matrix_to_quaternion(r: np.ndarray) -> np.ndarray:
    """Unit quaternion ``[w, x, y, z]`` (w >= 0) of a rotation matrix."""
    r = np.asarray(r, dtype=np.float64)
    t = np.trace(r)
    if t > 0:
        s = math.sqrt(t + 1.0) * 2
        q = [0.25 * s, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s]
    elif r[0, 0] > r[1, 1] and r[0, 0] > r[2, 2]:
        s = math.sqrt(1.0 + r[0, 0] - r[1, 1] - r[2, 2]) * 2
        q = [(r[2, 1] - r[1, 2]) / s, 0.25 * s, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s]
    elif r[1, 1] > r[2, 2]:
        s = math.sqrt(1.0 + r[1, 1] - r[0, 0] - r[2, 2]) * 2
        q = [(r[0, 2] - r[2, 0]) / s, (r[0, 1] + r[1, 0]) / s, 0.25 * s, (r[1, 2] + r[2, 1]) / s]
    else:
        s = math.sqrt(1.0 + r[2, 2] - r[0, 0] - r[1, 1]) * 2
        q = [(r[1, 0] - r[0, 1]) / s, (r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, 0.25 * s]
    q = np.array(q)
    q /= np.linalg.norm(q)
    return q if q[0] >= 0 else -q


def area_resize(image: np.ndarray, width: int, height: int) -> np.ndarray:
    """Area-average resize of ``(H, W, C)`` to ``(height, width, C)`` float32.

    Exact box averaging when the size divides evenly (as cv2 ``INTER_AREA``);
    otherwise each output pixel averages the input pixels it covers, with
    fractional weights.
    """
    src_h, src_w = image.shape[:2]
    img = image.astype(np.float32)
    if src_h % height == 0 and src_w % width == 0:
        fy, fx = src_h // height, src_w // width
        return img.reshape(height, fy, width, fx, -1).mean(axis=(1, 3))

    def weights(n_src: int, n_out: int) -> np.ndarray:
        w = np.zeros((n_out, n_src), np.float32)
        scale = n_src / n_out
        for i in range(n_out):
            a, b = i * scale, (i + 1) * scale
            for j in range(int(math.floor(a)), min(int(math.ceil(b)), n_src)):
                w[i, j] = min(b, j + 1) - max(a, j)
        return w / w.sum(axis=1, keepdims=True)

    wy, wx = weights(src_h, height), weights(src_w, width)
    # Two matrix products (optimize=True): without it numpy runs one nested loop, 100x slower on images.
    return np.einsum("ij,jkc,lk->ilc", wy, img, wx, optimize=True).astype(np.float32)


def centre_indices(n_src: int, n_out: int) -> np.ndarray:
    """Source index under each output cell's centre, as gucr's ``truth_at_output``."""
    return np.minimum((2 * np.arange(n_out) + 1) * n_src // (2 * n_out), n_src - 1)


def holdout_mask(n: int, every: int) -> np.ndarray:
    """Which of ``n`` frames are held out for the per-epoch check: ``i % every == every // 2``.

    A dataset of fewer than ``2 * every`` frames would hold out at most one:
    it holds out every ``max(3, n // 2)``-th frame instead (1 or 2 frames), and
    none below 3 frames (``every <= 1``: none).
    """
    idx = np.arange(n)
    if every <= 1 or n < 3:
        return np.zeros(n, bool)
    if n < 2 * every:
        every = max(3, n // 2)
    return idx % every == every // 2


# --------------------------------------------------------------------------
# Readers


@dataclass
class MapStats:
    """What the trainer needs from a map."""

    num_labels: int
    is_instance: np.ndarray  # (L,) bool
    label_names: list[str]
    instance_labels: np.ndarray  # (K,) int64
    instance_mean: np.ndarray  # (K, 3) float64
    instance_unwhitening: np.ndarray  # (K, 3, 3)
    instance_whitening: np.ndarray  # (K, 3, 3)


def _gucr():
    """The gucr bindings: the one reader of datasets and maps the trainer uses."""
    try:
        import gucr  # noqa: PLC0415
    except ImportError as e:
        raise DataError(
            "the trainer reads datasets and maps through the gucr bindings: "
            "pip install ./crates/gucr-py (make test installs them into .venv)"
        ) from e
    return gucr


def read_map_stats(path: str | Path) -> MapStats:
    """The label table and instance whitening statistics of a ``.gmap`` map."""
    path = Path(path)
    if not path.is_file():
        raise DataError(f"map {path} does not exist: build it with `gucr map build DATASET --out {path}`")
    gucr = _gucr()
    try:
        m = gucr.Map.open(str(path))
    except gucr.GucrError as e:
        raise DataError(str(e)) from e
    labels = m.labels
    return MapStats(
        num_labels=len(labels),
        is_instance=np.asarray(labels.is_instance, dtype=bool),
        label_names=list(labels.names),
        instance_labels=np.asarray(m.instance_labels, dtype=np.int64),
        instance_mean=np.asarray(m.instance_mean, dtype=np.float64),
        instance_unwhitening=np.asarray(m.instance_unwhitening, dtype=np.float64),
        instance_whitening=np.asarray(m.instance_whitening, dtype=np.float64),
    )


def open_dataset(root: str | Path):
    """The dataset folder through the gucr bindings (``gucr.Dataset``)."""
    gucr = _gucr()
    try:
        return _BindingsDataset(gucr.Dataset(str(root)))
    except gucr.GucrError as e:
        raise DataError(str(e)) from e


class _BindingsDataset:
    """Adapts ``gucr.Dataset`` to the reader interface above."""

    def __init__(self, ds):
        self.ds = ds
        self.names = list(ds.names)
        self.width, self.height = int(ds.camera.width), int(ds.camera.height)
        self.camera_kind = ds.camera.kind
        self.label_names = list(ds.labels.names)
        self.is_instance = np.asarray(ds.labels.is_instance, dtype=bool)
        # Older bindings know neither ignore labels nor masks: nothing is ignored then.
        ignore = getattr(ds.labels, "is_ignore", None)
        self.is_ignore = np.zeros(len(self.label_names), bool) if ignore is None else np.asarray(ignore, dtype=bool)
        mask = ds.mask() if hasattr(ds, "mask") else None
        self.mask = None if mask is None else np.asarray(mask, dtype=bool)

    def __len__(self) -> int:
        return len(self.ds)

    def load_rgb(self, i):
        return np.asarray(self.ds.load_rgb(i))

    def load_labels(self, i):
        return np.asarray(self.ds.load_labels(i))

    def load_scene_coordinates(self, i):
        return np.asarray(self.ds.load_scene_coordinates(i), dtype=np.float32)

    def load_depth(self, i):
        return np.asarray(self.ds.load_depth(i), dtype=np.float32)

    def camera_from_world(self, i):
        p = self.ds.camera_from_world(i)
        return np.asarray(p.rotation, float), np.asarray(p.translation, float)


# --------------------------------------------------------------------------
# The cache


def local_coordinates(labels: np.ndarray, scene: np.ndarray, stats: MapStats) -> np.ndarray:
    """``C = whitening_l (S - M_l)`` for pixels whose label has statistics; NaN elsewhere."""
    index = np.full(stats.num_labels + 1, -1, np.int64)  # the last entry: ignored pixels (label -1)
    index[stats.instance_labels] = np.arange(len(stats.instance_labels))
    k = index[labels.astype(np.int64)]
    out = np.full(scene.shape, np.nan, np.float32)
    ok = (k >= 0) & np.isfinite(scene).all(axis=-1)
    kk = k[ok]
    d = scene[ok].astype(np.float64) - stats.instance_mean[kk]
    out[ok] = np.einsum("nij,nj->ni", stats.instance_whitening[kk], d).astype(np.float32)
    return out


def scene_at_output(depth: np.ndarray, rotation: np.ndarray, translation: np.ndarray, bearings: np.ndarray) -> np.ndarray:
    """World points ``S = C + d R^T b`` at distances ``depth (h, w)`` along ``bearings (h, w, 3)``; NaN where no depth."""
    centre = -rotation.T @ translation
    d = depth.astype(np.float64)
    ok = np.isfinite(d) & (d > 0)
    rays = np.einsum("ji,hwj->hwi", rotation, bearings.astype(np.float64))
    out = np.full(bearings.shape, np.nan, np.float32)
    out[ok] = (centre + d[ok, None] * rays[ok]).astype(np.float32)
    return out


def build_cache(
    dataset_root: str | Path,
    map_path: str | Path,
    out_path: str | Path,
    input_width: int,
    input_height: int,
    output_stride: int,
    progress: bool = True,
) -> Path:
    """Reads every frame once and writes the training cache (see the module docs)."""
    ds = open_dataset(dataset_root)
    stats = read_map_stats(map_path)
    if len(ds.label_names) != stats.num_labels or list(ds.label_names) != stats.label_names:
        raise DataError(
            f"the dataset {dataset_root} has {len(ds.label_names)} labels and the map {map_path} "
            f"{stats.num_labels} (or other names): train on the dataset the map was built from"
        )
    n = len(ds)
    if n == 0:
        raise DataError(f"the dataset {dataset_root} has no frames")
    w, h = input_width // output_stride, input_height // output_stride
    rgb = np.zeros((n, input_height, input_width, 3), np.uint8)
    labels = np.zeros((n, h, w), np.int16)
    scene = np.zeros((n, h, w, 3), np.float32)
    rot = np.zeros((n, 3, 3), np.float64)
    trans = np.zeros((n, 3), np.float64)
    rows, cols = centre_indices(ds.height, h), centre_indices(ds.width, w)
    bearings = equirect_bearings(w, h)
    is_ignore = getattr(ds, "is_ignore", np.zeros(stats.num_labels, bool))
    mask = getattr(ds, "mask", None)
    kept = np.ones((h, w), bool) if mask is None else mask[np.ix_(rows, cols)]
    if getattr(ds, "camera_kind", "equirectangular") != "equirectangular":
        raise DataError(
            f"the dataset {dataset_root} has a {ds.camera_kind} camera: the trainer learns from 360-degree "
            "equirectangular panoramas (gucr localise handles pinhole queries)"
        )
    it = range(n)
    if progress:
        from tqdm import tqdm  # noqa: PLC0415

        it = tqdm(it, desc=f"cache {Path(dataset_root).name}", unit="frame")
    for i in it:
        img = ds.load_rgb(i)
        rgb[i] = np.clip(np.rint(area_resize(img, input_width, input_height)), 0, 255).astype(np.uint8)
        lab = ds.load_labels(i)
        if lab.max(initial=0) >= stats.num_labels:
            raise DataError(f"{dataset_root} frame {ds.names[i]}: label {lab.max()} outside the map's {stats.num_labels} labels")
        out_lab = lab[np.ix_(rows, cols)].astype(np.int16)
        ignored = ~kept | is_ignore[out_lab]
        rot[i], trans[i] = ds.camera_from_world(i)
        scene[i] = scene_at_output(ds.load_depth(i)[np.ix_(rows, cols)], rot[i], trans[i], bearings)
        scene[i][ignored] = np.nan
        out_lab[ignored] = IGNORED
        labels[i] = out_lab
    local = local_coordinates(labels, scene, stats)
    out_path = Path(out_path)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    tmp = out_path.with_suffix(".tmp.npz")
    np.savez(
        tmp,
        rgb=rgb,
        labels=labels,
        scene=scene,
        local=local,
        rotation=rot,
        translation=trans,
        bearings=bearings,
        version=np.int64(CACHE_VERSION),
        names=np.array(ds.names),
        num_labels=np.int64(stats.num_labels),
        is_instance=stats.is_instance,
        instance_labels=stats.instance_labels,
        instance_mean=stats.instance_mean,
        instance_unwhitening=stats.instance_unwhitening,
        instance_whitening=stats.instance_whitening,
        geometry=np.array([input_width, input_height, output_stride]),
        source=np.array([str(Path(dataset_root).resolve()), str(Path(map_path).resolve())]),
    )
    tmp.replace(out_path)
    return out_path


def load_cache(path: str | Path, input_width: int, input_height: int, output_stride: int) -> dict[str, np.ndarray]:
    """Loads a cache and checks it was built for this geometry."""
    path = Path(path)
    try:
        with np.load(path) as z:
            cache = {k: z[k] for k in z.files}
    except (OSError, ValueError) as e:
        raise DataError(f"cannot read the training cache {path} ({e}): delete it to rebuild") from e
    if int(cache.get("version", 1)) != CACHE_VERSION:
        raise DataError(
            f"the cache {path} has layout version {int(cache.get('version', 1))}, this trainer writes "
            f"{CACHE_VERSION}: delete it to rebuild"
        )
    want = [input_width, input_height, output_stride]
    if list(cache["geometry"]) != want:
        raise DataError(
            f"the cache {path} is for input {cache['geometry'][0]}x{cache['geometry'][1]} stride "
            f"{cache['geometry'][2]}, not {want[0]}x{want[1]} stride {want[2]}: delete it or pass another --cache"
        )
    return cache
