"""gucr's equirectangular camera against its peers' on random pixels:
pycolmap's EQUIRECTANGULAR (any aspect ratio) and OpenSfM's spherical model
(its formulas, which agree with gucr's only at width = 2 x height, which is
why ``gucr import`` refuses other OpenSfM spherical cameras)."""

from __future__ import annotations

import numpy as np
import pytest

import gucr

pycolmap = pytest.importorskip("pycolmap")

SIZES = [(512, 256), (128, 64), (200, 70), (64, 64), (37, 91)]


def random_pixels(rng: np.random.Generator, width: int, height: int, n: int = 500) -> np.ndarray:
    # Continuous pixel coordinates, corner at (0, 0), kept off the poles and
    # the seam where the longitude is ambiguous.
    return np.stack([rng.uniform(0.01, width - 0.01, n), rng.uniform(0.01, height - 0.01, n)], axis=1)


@pytest.mark.parametrize("size", SIZES)
def test_equirectangular_matches_pycolmap(size: tuple[int, int]) -> None:
    width, height = size
    rng = np.random.default_rng(width * 1000 + height)
    ours = gucr.Camera.equirectangular(width, height)
    theirs = pycolmap.Camera(model="EQUIRECTANGULAR", width=width, height=height, params=[width, height])
    pixels = random_pixels(rng, width, height)
    bearings = ours.bearings(pixels)
    np.testing.assert_allclose(bearings, theirs.cam_ray_from_img(pixels), atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(bearings, axis=1), 1.0, atol=1e-12)
    # And back: random directions all around (also behind the camera).
    dirs = rng.normal(size=(500, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    np.testing.assert_allclose(ours.project(dirs), theirs.img_from_cam(dirs), atol=1e-9)
    np.testing.assert_allclose(ours.project(bearings), pixels, atol=1e-9)


def opensfm_spherical_bearings(pixels: np.ndarray, width: int, height: int) -> np.ndarray:
    """OpenSfM: normalised coordinates scaled by the larger side
    (features.normalized_image_coordinates, with gucr's pixel corner at 0), then
    SphericalProjection::Backward: lon = 2 pi x, lat = -2 pi y."""
    size = max(width, height)
    x = (pixels[:, 0] - width / 2.0) / size
    y = (pixels[:, 1] - height / 2.0) / size
    lon, lat = 2 * np.pi * x, -2 * np.pi * y
    return np.stack([np.cos(lat) * np.sin(lon), -np.sin(lat), np.cos(lat) * np.cos(lon)], axis=1)


@pytest.mark.parametrize("size", SIZES)
def test_opensfm_spherical_agrees_only_at_two_to_one(size: tuple[int, int]) -> None:
    width, height = size
    rng = np.random.default_rng(7 + width + height)
    pixels = random_pixels(rng, width, height)
    ours = gucr.Camera.equirectangular(width, height).bearings(pixels)
    # The chord between unit vectors: the angle in radians for small angles.
    gap = np.linalg.norm(ours - opensfm_spherical_bearings(pixels, width, height), axis=1)
    if width == 2 * height:
        assert gap.max() < 1e-12
    else:
        assert np.degrees(gap.max()) > 1.0
