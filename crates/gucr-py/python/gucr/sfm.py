"""Structure from motion on a folder of frames with COLMAP (pycolmap).

``python -m gucr.sfm FRAMES --out OUT`` (also ``gucr sfm``, which runs this
module) extracts SIFT features from every image in ``FRAMES`` (equirectangular
panoramas by default, or pinhole frames), matches them (sequentially, as for
frames from a video, or exhaustively), runs COLMAP's incremental mapper and
writes ``OUT/sparse/0/{cameras,images,points3D}.bin``, a COLMAP model that
``gucr import OUT --labels LABELS`` reads (the largest model; further ones go
to ``OUT/sparse/1``, ...). ``OUT/images`` is a link to ``FRAMES`` so that the
import finds the images, and ``OUT/sfm.json`` records the options and the
result.

It needs ``pycolmap`` (``pip install 'gucr[sfm]'``). Nothing here writes
images: importing PIL beside pycolmap once crashed while saving a PNG, so the
module reads image sizes from the file headers itself.

A mask (``--mask``) is one single-channel PNG of the frame size for every
frame: 0 marks pixels to ignore (the ego vehicle), anything else is kept. It
is COLMAP's ``camera_mask_path`` convention.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import struct
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")

#: Camera models this module asks COLMAP for; gucr imports both.
CAMERA_MODELS = {"equirectangular": "EQUIRECTANGULAR", "pinhole": "SIMPLE_PINHOLE"}


class SfmError(Exception):
    """A problem with the input or the run, with what to do about it."""


@dataclass
class SfmOptions:
    """What ``run_sfm`` does; the command-line flags map one to one."""

    camera: str = "equirectangular"
    focal_px: float | None = None
    mask: Path | None = None
    matching: str = "sequential"
    overlap: int = 10
    max_features: int = 8192
    threads: int = -1
    seed: int = 0
    max_error_px: float | None = None
    peak_threshold: float | None = None
    min_inliers: int | None = None


@dataclass
class SfmResult:
    """What ``run_sfm`` found, also written to ``OUT/sfm.json``."""

    images: int
    registered: int
    points: int
    mean_reprojection_error_px: float
    models: int
    seconds: dict = field(default_factory=dict)
    model_path: str = ""


def _say(quiet: bool, message: str) -> None:
    if not quiet:
        print(f"[sfm] {message}", flush=True)


def image_size(path: Path) -> tuple[int, int, int]:
    """(width, height, channels) from a PNG or JPEG header, without decoding."""
    with open(path, "rb") as f:
        head = f.read(32)
        if head[:8] == b"\x89PNG\r\n\x1a\n":
            width, height = struct.unpack(">II", head[16:24])
            colour = head[25]
            channels = {0: 1, 2: 3, 3: 3, 4: 2, 6: 4}.get(colour, 0)
            return width, height, channels
        if head[:2] == b"\xff\xd8":
            f.seek(2)
            while True:
                marker = f.read(2)
                if len(marker) < 2 or marker[0] != 0xFF:
                    break
                if marker[1] in (0xD8, 0x01) or 0xD0 <= marker[1] <= 0xD7:
                    continue
                (length,) = struct.unpack(">H", f.read(2))
                if 0xC0 <= marker[1] <= 0xCF and marker[1] not in (0xC4, 0xC8, 0xCC):
                    data = f.read(6)
                    height, width = struct.unpack(">HH", data[1:5])
                    return width, height, data[5]
                f.seek(length - 2, os.SEEK_CUR)
    raise SfmError(f"{path}: not a PNG or JPEG image (or truncated); convert it to PNG or JPEG")


def list_frames(frames: Path) -> list[str]:
    """The image names in ``frames`` (PNG/JPEG, sorted: the video order)."""
    if not frames.is_dir():
        raise SfmError(
            f"{frames}: no such folder; pass the folder of frames (e.g. what "
            "`ffmpeg -i video.mp4 -vf fps=2 FRAMES/%05d.jpg` writes)"
        )
    names = sorted(
        p.name for p in frames.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES
    )
    if len(names) < 2:
        raise SfmError(
            f"{frames}: {len(names)} PNG/JPEG image(s) found; SfM needs at least two overlapping frames"
        )
    return names


def check_inputs(frames: Path, names: list[str], options: SfmOptions) -> tuple[int, int]:
    """Checks sizes, aspect ratio and the mask; returns the frame size."""
    sizes = {}
    for name in names:
        w, h, _ = image_size(frames / name)
        sizes.setdefault((w, h), name)
    if len(sizes) > 1:
        (a, na), (b, nb) = list(sizes.items())[:2]
        raise SfmError(
            f"{frames}: frames of different sizes ({na} is {a[0]}x{a[1]}, {nb} is {b[0]}x{b[1]}); "
            "one camera is assumed: resize them to one size (ffmpeg -vf scale=W:H)"
        )
    (width, height) = next(iter(sizes))
    if options.camera == "equirectangular" and width != 2 * height:
        raise SfmError(
            f"{frames / names[0]}: {width}x{height} is not a 2:1 equirectangular panorama; "
            "pass --camera pinhole for perspective frames, or export 2:1 panoramas"
        )
    if options.mask is not None:
        if not options.mask.is_file():
            raise SfmError(f"{options.mask}: mask not found; pass a PNG of the frame size (0 = ignore)")
        mw, mh, channels = image_size(options.mask)
        if options.mask.suffix.lower() != ".png" or channels != 1:
            raise SfmError(
                f"{options.mask}: the mask must be a single-channel (greyscale) PNG, 0 = ignore; "
                "convert it, e.g. `convert mask.png -colorspace Gray -depth 8 mask.png`"
            )
        if (mw, mh) != (width, height):
            raise SfmError(
                f"{options.mask}: the mask is {mw}x{mh} but the frames are {width}x{height}; "
                "resize it with nearest-neighbour sampling"
            )
    if options.camera not in CAMERA_MODELS:
        raise SfmError(f"--camera {options.camera}: choose one of {', '.join(CAMERA_MODELS)}")
    if options.matching not in ("sequential", "exhaustive"):
        raise SfmError(f"--matching {options.matching}: choose sequential or exhaustive")
    return width, height


def _camera_params(options: SfmOptions, width: int, height: int) -> str:
    if options.camera == "equirectangular":
        return f"{width},{height}"
    if options.focal_px is not None:
        return f"{options.focal_px},{width / 2},{height / 2}"
    return ""


def _prepare_out(out: Path, overwrite: bool) -> None:
    if out.exists():
        marker = out / "sfm.json"
        if not overwrite:
            raise SfmError(f"{out} exists; pass --overwrite to replace it, or choose another --out")
        if not marker.is_file():
            raise SfmError(
                f"{out} exists and holds no sfm.json (not a gucr sfm output); --overwrite only "
                "replaces those: remove it yourself or choose another --out"
            )
        shutil.rmtree(out)
    out.mkdir(parents=True)


def run_sfm(frames: Path, out: Path, options: SfmOptions, *, overwrite: bool = False,
            quiet: bool = False) -> SfmResult:
    """Runs feature extraction, matching and incremental mapping (module docs)."""
    try:
        import pycolmap
    except ImportError as e:  # pragma: no cover - depends on the environment
        raise SfmError(
            f"pycolmap is not installed ({e}); install it with `pip install 'gucr[sfm]'` "
            "(or `pip install pycolmap==4.2.1`)"
        ) from None

    frames = frames.resolve()
    names = list_frames(frames)
    width, height = check_inputs(frames, names, options)
    _prepare_out(out, overwrite)
    options_record = {k: str(v) if isinstance(v, Path) else v for k, v in asdict(options).items()}
    # Written first (result null), so that --overwrite can replace a failed run.
    (out / "sfm.json").write_text(json.dumps({"frames": str(frames), "options": options_record,
                                              "result": None}, indent=2) + "\n")
    database = out / "database.db"
    seconds: dict[str, float] = {}
    _say(quiet, f"{len(names)} frames of {width}x{height} in {frames}, camera {options.camera}"
         + (f", mask {options.mask}" if options.mask else ""))

    t = time.monotonic()
    reader = pycolmap.ImageReaderOptions()
    reader.camera_model = CAMERA_MODELS[options.camera]
    reader.camera_params = _camera_params(options, width, height)
    if options.mask is not None:
        reader.camera_mask_path = str(options.mask.resolve())
    extraction = pycolmap.FeatureExtractionOptions()
    extraction.num_threads = options.threads
    extraction.sift.max_num_features = options.max_features
    extraction.max_image_size = max(width, height)
    if options.peak_threshold is not None:
        extraction.sift.peak_threshold = options.peak_threshold
    _say(quiet, f"1/3 extracting SIFT features (up to {options.max_features} per frame)")
    pycolmap.extract_features(
        database, frames, image_names=names, camera_mode=pycolmap.CameraMode.SINGLE,
        reader_options=reader, extraction_options=extraction, device=pycolmap.Device.cpu,
    )
    seconds["features"] = time.monotonic() - t

    t = time.monotonic()
    matching = pycolmap.FeatureMatchingOptions()
    matching.num_threads = options.threads
    if options.matching == "sequential":
        pairing = pycolmap.SequentialPairingOptions()
        pairing.overlap = options.overlap
        pairing.quadratic_overlap = True
        _say(quiet, f"2/3 matching each frame with its {options.overlap} successors (sequential, quadratic)")
        pycolmap.match_sequential(database, matching_options=matching, pairing_options=pairing,
                                  device=pycolmap.Device.cpu)
    else:
        _say(quiet, f"2/3 matching every pair of the {len(names)} frames (exhaustive)")
        pycolmap.match_exhaustive(database, matching_options=matching, device=pycolmap.Device.cpu)
    seconds["matching"] = time.monotonic() - t

    t = time.monotonic()
    mapper = pycolmap.IncrementalPipelineOptions()
    mapper.num_threads = options.threads
    mapper.random_seed = options.seed
    mapper.mapper.random_seed = options.seed
    if options.camera == "pinhole" and options.focal_px is not None:
        mapper.ba_refine_focal_length = False
    mapper.ba_refine_extra_params = False
    mapper.ba_refine_principal_point = False
    if options.min_inliers is not None:
        # Sparse texture (synthetic frames, night): register with fewer
        # inliers than COLMAP's 30 per image and 100 for the first pair.
        n = options.min_inliers
        mapper.min_num_matches = min(15, n)
        mapper.mapper.abs_pose_min_num_inliers = n
        mapper.mapper.abs_pose_min_inlier_ratio = 0.15
        mapper.mapper.init_min_num_inliers = max(n, round(2.5 * n))
    if options.max_error_px is not None:
        mapper.mapper.filter_max_reproj_error = options.max_error_px
    registered = [0]

    def next_image() -> None:
        registered[0] += 1
        if not quiet and registered[0] % 10 == 0:
            _say(quiet, f"    {registered[0]} registrations so far, all models ({time.monotonic() - t:.0f} s)")

    _say(quiet, "3/3 incremental mapping")
    scratch = out / "mapper"
    scratch.mkdir()
    models = pycolmap.incremental_mapping(database, frames, scratch, options=mapper,
                                          next_image_callback=next_image)
    seconds["mapping"] = time.monotonic() - t
    if not models:
        raise SfmError(
            f"{frames}: COLMAP registered no model (too few matches between frames). Check that "
            "consecutive frames overlap (extract more frames per second), mask the ego vehicle "
            "(--mask), or try --matching exhaustive"
        )
    ordered = sorted(models.values(), key=lambda r: r.num_reg_images(), reverse=True)
    sparse = out / "sparse"
    for i, rec in enumerate(ordered):
        path = sparse / str(i)
        path.mkdir(parents=True)
        rec.write_binary(str(path))
    shutil.rmtree(scratch)
    link = out / "images"
    try:
        link.symlink_to(frames, target_is_directory=True)
    except OSError:  # pragma: no cover - file systems without links
        _say(quiet, f"could not link {link} to {frames}: pass --images {frames} to gucr import")
    best = ordered[0]
    error = best.compute_mean_reprojection_error()
    result = SfmResult(
        images=len(names),
        registered=best.num_reg_images(),
        points=best.num_points3D(),
        mean_reprojection_error_px=float(error) if math.isfinite(error) else float("nan"),
        models=len(ordered),
        seconds={k: round(v, 2) for k, v in seconds.items()},
        model_path=str(sparse / "0"),
    )
    record = {"frames": str(frames), "options": options_record, "result": asdict(result)}
    (out / "sfm.json").write_text(json.dumps(record, indent=2) + "\n")
    _say(quiet, f"registered {result.registered} of {result.images} frames, {result.points} points, "
         f"mean reprojection error {result.mean_reprojection_error_px:.2f} px, "
         f"{sum(seconds.values()):.0f} s; model {result.model_path}"
         + (f" ({result.models - 1} smaller model(s) beside it)" if result.models > 1 else ""))
    return result


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="gucr sfm",
        description="Structure from motion (COLMAP via pycolmap) on a folder of frames; writes "
        "OUT/sparse/0, which `gucr import OUT --labels LABELS` reads.",
    )
    p.add_argument("frames", type=Path, help="folder of PNG/JPEG frames, sorted by name in video order")
    p.add_argument("--out", type=Path, required=True, help="output folder (database.db, sparse/0, sfm.json)")
    p.add_argument("--camera", choices=sorted(CAMERA_MODELS), default="equirectangular",
                   help="equirectangular 2:1 panoramas (default) or pinhole frames (SIMPLE_PINHOLE, no distortion)")
    p.add_argument("--focal-px", type=float, help="pinhole: the focal length in pixels, kept fixed (default: estimated)")
    p.add_argument("--mask", type=Path,
                   help="single-channel PNG of the frame size, 0 = ignore (the ego vehicle), for every frame")
    p.add_argument("--matching", choices=["sequential", "exhaustive"], default="sequential",
                   help="sequential (video: each frame with its --overlap successors) or exhaustive")
    p.add_argument("--overlap", type=int, default=10, help="sequential matching: successors per frame (default 10)")
    p.add_argument("--max-features", type=int, default=8192, help="SIFT features per frame (default 8192)")
    p.add_argument("--peak-threshold", type=float,
                   help="SIFT peak threshold (COLMAP default 0.0067); lower finds more features on low-contrast frames")
    p.add_argument("--min-inliers", type=int,
                   help="register an image with this many inliers (COLMAP: 30; the first pair needs 2.5x); "
                   "lower it for frames with little texture")
    p.add_argument("--threads", type=int, default=-1, help="threads (default: all cores)")
    p.add_argument("--seed", type=int, default=0, help="random seed of the mapper (default 0)")
    p.add_argument("--max-error-px", type=float, help="drop observations with a larger reprojection error (COLMAP default 4)")
    p.add_argument("--overwrite", action="store_true", help="replace an earlier gucr sfm output in OUT")
    p.add_argument("--quiet", action="store_true", help="no progress output")
    return p


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    options = SfmOptions(
        camera=args.camera, focal_px=args.focal_px, mask=args.mask, matching=args.matching,
        overlap=args.overlap, max_features=args.max_features, threads=args.threads, seed=args.seed,
        max_error_px=args.max_error_px, peak_threshold=args.peak_threshold,
        min_inliers=args.min_inliers,
    )
    try:
        run_sfm(args.frames, args.out, options, overwrite=args.overwrite, quiet=args.quiet)
    except SfmError as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
