"""The package itself: version, exports, stubs."""

from __future__ import annotations

import re
from pathlib import Path

import gucr

REPO = Path(__file__).resolve().parents[3]


def test_version_is_the_cargo_version() -> None:
    text = (REPO / "Cargo.toml").read_text()
    want = re.search(r'\[workspace\.package\][^\[]*?version = "([^"]+)"', text, re.S)
    assert want is not None
    assert gucr.__version__ == want.group(1)


def test_exceptions_form_a_hierarchy() -> None:
    for sub in (gucr.MapError, gucr.DatasetError, gucr.ModelError, gucr.GeometryError):
        assert issubclass(sub, gucr.GucrError) and sub.__module__ == "gucr"
    assert issubclass(gucr.GucrError, Exception)


def test_every_export_has_a_stub() -> None:
    stub = (Path(gucr.__file__).parent / "_gucr.pyi").read_text()
    assert (Path(gucr.__file__).parent / "py.typed").exists()
    for name in gucr.__all__:
        if name in ("gmap", "metrics", "__version__"):
            continue
        assert re.search(rf"^class {name}\b|^def {name}\b", stub, re.M), name
