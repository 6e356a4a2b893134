"""Read gucr ``.gmap`` map files with numpy and the standard library only.

The byte layout is specified in ``docs/gmap.md``. Every check the Rust reader
makes is made here too: magic, format version, header and manifest CRC-32s,
each section's CRC-32, alignment, zero padding, dtypes and shapes. Arrays are
read-only views into the (memory-mapped) file, made with ``np.frombuffer``.

>>> m = read_gmap("city.gmap")                                # doctest: +SKIP
>>> m.points["position"].shape, m.instances["whitening"].shape  # doctest: +SKIP
((120000, 3), (53, 3, 3))

Matrices are row-major: ``m.instances["unwhitening"][i]`` is ``W_l`` of
instance ``m.instances["label"][i]``, and scene coordinates are
``S = W_l @ C + M_l``.
"""

from __future__ import annotations

import json
import mmap
import struct
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "FORMAT_VERSION",
    "MAGIC",
    "GMap",
    "GMapError",
    "CorruptError",
    "TruncatedError",
    "UnsupportedVersionError",
    "Section",
    "read_gmap",
    "from_bytes",
]

#: The newest format version this reader understands.
FORMAT_VERSION = 1
#: The first eight bytes of every ``.gmap`` file.
MAGIC = b"\x89GMAP\r\n\x1a"
HEADER_LEN = 64
ALIGNMENT = 64
FORMAT_NAME = "gucr.gmap"
_REBUILD = "copy the file again or rebuild it with `gucr map build`"
_DTYPES = {"u8": "<u1", "u16": "<u2", "u32": "<u4", "f32": "<f4", "f64": "<f8"}
_SIZES = {"u8": 1, "u16": 2, "u32": 4, "f32": 4, "f64": 8, "json": 1}


class GMapError(ValueError):
    """A file is not a readable ``.gmap``; the message names the file and what to do."""


class UnsupportedVersionError(GMapError):
    """The file was written in a newer format version than this reader's."""


class TruncatedError(GMapError):
    """The file is shorter than its header says (``section`` is the first cut off)."""

    def __init__(self, message: str, section: str):
        super().__init__(message)
        self.section = section


class CorruptError(GMapError):
    """A checksum or the structure does not match (``section`` is the damaged part)."""

    def __init__(self, message: str, section: str):
        super().__init__(message)
        self.section = section


@dataclass(frozen=True)
class Section:
    """One section as the manifest describes it."""

    name: str
    dtype: str
    shape: tuple[int, ...]
    offset: int
    length: int
    crc32: int


@dataclass
class GMap:
    """The contents of a ``.gmap`` file.

    ``instances`` maps ``label`` (u16 [N]), ``mean`` (f64 [N, 3]),
    ``unwhitening`` and ``whitening`` (f64 [N, 3, 3], row-major) to arrays.
    ``points`` (``position`` f32 [P, 3], ``colour`` u8 [P, 3], ``label`` u16 [P])
    and ``cuboids`` (``label`` u16 [K], ``centre`` and ``half_extents`` f64
    [K, 3], ``yaw`` f64 [K]) are ``None`` when the map has none.
    """

    path: str
    format_version: int
    writer: str
    sections: dict[str, Section]
    labels: list[dict[str, Any]]
    camera: dict[str, Any]
    input: dict[str, Any]
    ransac: dict[str, Any]
    provenance: dict[str, Any]
    instances: dict[str, np.ndarray]
    points: dict[str, np.ndarray] | None
    cuboids: dict[str, np.ndarray] | None
    network_onnx: memoryview | None
    _data: Any

    def array(self, name: str) -> np.ndarray:
        """Any numeric section (unknown ones too) as a read-only array."""
        s = self.sections[name]
        if s.dtype == "json":
            raise GMapError(f"{self.path}: section `{name}` is JSON, not an array")
        return np.frombuffer(
            self._data, dtype=_DTYPES[s.dtype], count=s.length // _SIZES[s.dtype], offset=s.offset
        ).reshape(s.shape)

    def json(self, name: str) -> Any:
        """Any JSON section, decoded."""
        s = self.sections[name]
        return json.loads(bytes(self._data[s.offset : s.offset + s.length]).decode("utf-8"))


def read_gmap(path: str | Path) -> GMap:
    """Reads and checks a ``.gmap`` file (memory-mapped: arrays are views)."""
    path = Path(path)
    try:
        with path.open("rb") as f:
            size = path.stat().st_size
            data: Any = mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) if size else b""
    except OSError as e:
        raise GMapError(f"cannot open {path}: {e}") from e
    return _parse(data, str(path))


def from_bytes(data: bytes, name: str = "<memory>") -> GMap:
    """Reads and checks a ``.gmap`` held in memory (arrays are views into ``data``)."""
    return _parse(data, name)


def _corrupt(path: str, section: str, reason: str) -> CorruptError:
    return CorruptError(f"{path} is corrupt in section `{section}`: {reason}; {_REBUILD}", section)


def _invalid(path: str, section: str, reason: str) -> GMapError:
    return GMapError(f"{path} has an invalid section `{section}`: {reason}; {_REBUILD}")


def _parse(data: Any, path: str) -> GMap:
    view = memoryview(data)
    actual = len(view)
    prefix = bytes(view[:8])
    if not prefix or prefix != MAGIC[: len(prefix)]:
        found = prefix.hex(" ") if prefix else "nothing: it is empty"
        raise GMapError(
            f"{path} is not a .gmap map file (it starts with {found}); "
            "pass a map written by `gucr map build`"
        )
    if actual < HEADER_LEN:
        raise TruncatedError(
            f"{path} is truncated: section `header` needs bytes up to {HEADER_LEN} "
            f"but the file has {actual}; {_REBUILD}",
            "header",
        )
    header = bytes(view[:HEADER_LEN])
    (version, flags, manifest_offset, manifest_len, file_len, manifest_crc, header_crc) = (
        struct.unpack_from("<IIQQQII", header, 8)
    )
    if version > FORMAT_VERSION:
        raise UnsupportedVersionError(
            f"{path} has .gmap format version {version} but this reader reads versions up to "
            f"{FORMAT_VERSION}; update gucr or rebuild the map with this version's `gucr map build`"
        )
    computed = zlib.crc32(header[:44])
    if computed != header_crc:
        raise _corrupt(
            path, "header", f"checksum mismatch (stored {header_crc:08x}, computed {computed:08x})"
        )
    if version == 0:
        raise _corrupt(path, "header", "format version 0 does not exist")
    if flags != 0:
        raise _corrupt(path, "header", f"unknown flags {flags:#x}")
    if any(header[48:64]):
        raise _corrupt(path, "header", "reserved bytes 48..64 are not zero")
    if manifest_offset != HEADER_LEN:
        raise _corrupt(path, "header", f"manifest offset {manifest_offset} is not {HEADER_LEN}")
    manifest_end = HEADER_LEN + manifest_len
    if manifest_end > file_len:
        raise _corrupt(path, "header", "the manifest ends after the end of the file")
    if actual < manifest_end:
        raise TruncatedError(
            f"{path} is truncated: section `manifest` needs bytes up to {manifest_end} "
            f"but the file has {actual}; {_REBUILD}",
            "manifest",
        )
    manifest_bytes = view[HEADER_LEN:manifest_end]
    computed = zlib.crc32(manifest_bytes)
    if computed != manifest_crc:
        raise _corrupt(
            path,
            "manifest",
            f"checksum mismatch (stored {manifest_crc:08x}, computed {computed:08x})",
        )
    try:
        manifest = json.loads(bytes(manifest_bytes).decode("utf-8"))
        sections = [
            Section(
                name=str(s["name"]),
                dtype=str(s["dtype"]),
                shape=tuple(int(d) for d in s["shape"]),
                offset=int(s["offset"]),
                length=int(s["length"]),
                crc32=int(s["crc32"]),
            )
            for s in manifest["sections"]
        ]
        writer = str(manifest["writer"])
    except (ValueError, KeyError, TypeError) as e:
        raise _invalid(path, "manifest", f"not a valid manifest: {e}") from e
    if manifest.get("format") != FORMAT_NAME:
        raise _invalid(
            path, "manifest", f"format is {manifest.get('format')!r}, not {FORMAT_NAME!r}"
        )
    if manifest.get("format_version") != version:
        raise _invalid(path, "manifest", "format version differs from the header's")
    if manifest.get("alignment") != ALIGNMENT:
        raise _invalid(path, "manifest", f"alignment is not {ALIGNMENT}")

    if actual < file_len:
        cut = next((s for s in sections if s.offset + s.length > actual), None)
        name = cut.name if cut else "end of file"
        needed = cut.offset + cut.length if cut else file_len
        raise TruncatedError(
            f"{path} is truncated: section `{name}` needs bytes up to {needed} "
            f"but the file has {actual}; {_REBUILD}",
            name,
        )
    if actual > file_len:
        raise _corrupt(
            path,
            "end of file",
            f"{actual - file_len} bytes follow the end recorded in the header ({file_len})",
        )

    previous_end, previous_name = manifest_end, "manifest"
    by_name: dict[str, Section] = {}
    for s in sections:
        if s.name in by_name:
            raise _invalid(path, "manifest", f"section `{s.name}` appears twice")
        if s.offset % ALIGNMENT or s.offset < previous_end:
            raise _invalid(
                path, "manifest", f"section `{s.name}` is not aligned after `{previous_name}`"
            )
        end = s.offset + s.length
        if end > file_len:
            raise _invalid(path, "manifest", f"section `{s.name}` ends after the end of the file")
        if s.dtype not in _SIZES:
            raise _invalid(path, s.name, f"unknown dtype {s.dtype!r}")
        expected = (
            s.length
            if s.dtype == "json"
            else int(np.prod(s.shape, dtype=np.int64)) * _SIZES[s.dtype]
        )
        if (s.dtype == "json" and s.shape != (s.length,)) or expected != s.length:
            raise _invalid(
                path, s.name, f"shape {list(s.shape)} of {s.dtype} does not make {s.length} bytes"
            )
        if any(bytes(view[previous_end : s.offset])):
            raise _corrupt(path, f"padding after {previous_name}", "padding bytes are not zero")
        computed = zlib.crc32(view[s.offset : end])
        if computed != s.crc32:
            raise _corrupt(
                path, s.name, f"checksum mismatch (stored {s.crc32:08x}, computed {computed:08x})"
            )
        by_name[s.name] = s
        previous_end, previous_name = end, s.name
    if any(bytes(view[previous_end:])):
        raise _corrupt(path, f"padding after {previous_name}", "padding bytes are not zero")

    def array(name: str, dtype: str, shape: tuple[int | None, ...]) -> np.ndarray:
        s = by_name[name]
        ok = s.dtype == dtype and len(s.shape) == len(shape)
        ok = ok and all(
            want is None or want == got for want, got in zip(shape, s.shape, strict=True)
        )
        if not ok:
            want = ", ".join("n" if d is None else str(d) for d in shape)
            raise _invalid(
                path, name, f"expected {dtype} [{want}], found {s.dtype} {list(s.shape)}"
            )
        return np.frombuffer(
            data, dtype=_DTYPES[dtype], count=s.length // _SIZES[dtype], offset=s.offset
        ).reshape(s.shape)

    def required(name: str) -> Section:
        if name not in by_name:
            raise GMapError(f"{path} lacks the required section `{name}`; {_REBUILD}")
        return by_name[name]

    def json_section(name: str, kind: type) -> Any:
        s = required(name)
        if s.dtype != "json":
            raise _invalid(path, name, f"expected json, found {s.dtype}")
        try:
            value = json.loads(bytes(view[s.offset : s.offset + s.length]).decode("utf-8"))
        except ValueError as e:
            raise _invalid(path, name, str(e)) from e
        if not isinstance(value, kind):
            raise _invalid(path, name, f"expected a JSON {kind.__name__}")
        return value

    def group(names: list[str]) -> bool:
        present = [n in by_name for n in names]
        if any(present) and not all(present):
            missing = names[present.index(False)]
            raise GMapError(f"{path} lacks the required section `{missing}`; {_REBUILD}")
        return all(present)

    labels = json_section("labels", dict).get("labels")
    if not isinstance(labels, list):
        raise _invalid(path, "labels", "expected an object with a `labels` list")
    for name in (
        "instances.label",
        "instances.mean",
        "instances.unwhitening",
        "instances.whitening",
    ):
        required(name)
    n = by_name["instances.label"].shape[0] if by_name["instances.label"].shape else 0
    instances = {
        "label": array("instances.label", "u16", (None,)),
        "mean": array("instances.mean", "f64", (n, 3)),
        "unwhitening": array("instances.unwhitening", "f64", (n, 3, 3)),
        "whitening": array("instances.whitening", "f64", (n, 3, 3)),
    }
    points = None
    if group(["points.position", "points.colour", "points.label"]):
        position = array("points.position", "f32", (None, 3))
        p = position.shape[0]
        points = {
            "position": position,
            "colour": array("points.colour", "u8", (p, 3)),
            "label": array("points.label", "u16", (p,)),
        }
    cuboids = None
    if group(["cuboids.label", "cuboids.centre", "cuboids.half_extents", "cuboids.yaw"]):
        label = array("cuboids.label", "u16", (None,))
        k = label.shape[0]
        cuboids = {
            "label": label,
            "centre": array("cuboids.centre", "f64", (k, 3)),
            "half_extents": array("cuboids.half_extents", "f64", (k, 3)),
            "yaw": array("cuboids.yaw", "f64", (k,)),
        }
    network = None
    if "network.onnx" in by_name:
        s = by_name["network.onnx"]
        array("network.onnx", "u8", (None,))
        network = view[s.offset : s.offset + s.length]
    return GMap(
        path=path,
        format_version=version,
        writer=writer,
        sections=by_name,
        labels=labels,
        camera=json_section("camera", dict),
        input=json_section("input", dict),
        ransac=json_section("ransac", dict),
        provenance=json_section("provenance", dict),
        instances=instances,
        points=points,
        cuboids=cuboids,
        network_onnx=network,
        _data=data,
    )
