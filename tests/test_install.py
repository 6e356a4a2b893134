"""The Python package as a user installs it: the built wheel into a clean venv.

`make test` builds the wheel (dev profile) into target/wheels and runs this
against it; `make wheel` runs it against the release wheel in dist/
(`GUCR_WHEEL_DIR`). The venv gets the wheel and its declared dependencies
with `pip install --no-index --find-links`, from a wheelhouse that `pip
download` fills from the package index (cached in target/wheelhouse), so
that a missing dependency declaration fails here and not on a user's
machine. The README's example then runs from a folder outside the source
tree, with no PYTHONPATH and no ORT_DYLIB_PATH.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
WHEEL_DIR = Path(os.environ.get("GUCR_WHEEL_DIR", ROOT / "target" / "wheels"))
if not WHEEL_DIR.is_absolute():
    WHEEL_DIR = ROOT / WHEEL_DIR
WHEELHOUSE = ROOT / "target" / "wheelhouse"


def _wheel() -> Path:
    wheels = sorted(WHEEL_DIR.glob("gucr-*.whl"), key=lambda p: p.stat().st_mtime)
    if not wheels:
        pytest.fail(f"no gucr wheel in {WHEEL_DIR}: run `make py-wheel` (or `make wheel` for dist/)")
    return wheels[-1]


def _run(cmd: list[str], cwd: Path, env: dict[str, str] | None = None) -> subprocess.CompletedProcess:
    proc = subprocess.run([str(c) for c in cmd], cwd=cwd, env=env, capture_output=True, text=True)
    assert proc.returncode == 0, (
        f"{' '.join(map(str, cmd))} exited {proc.returncode}\nstdout:\n{proc.stdout}\nstderr:\n{proc.stderr}"
    )
    return proc


def _clean_env() -> dict[str, str]:
    """The environment of a user's shell: nothing pointing into this tree."""
    env = {k: v for k, v in os.environ.items() if not k.startswith(("GUCR_", "ORT_", "PYTHON", "VIRTUAL_ENV"))}
    env["PATH"] = os.pathsep.join(p for p in env.get("PATH", "").split(os.pathsep) if ".venv" not in p)
    return env


def _readme_block(title_line: str) -> str:
    """The first ```python block after `title_line` in crates/gucr-py/README.md."""
    text = (ROOT / "crates" / "gucr-py" / "README.md").read_text()
    at = text.index(title_line)
    match = re.search(r"```python\n(.*?)```", text[at:], re.S)
    assert match, f"no python block after {title_line!r}"
    return match.group(1)


@pytest.fixture(scope="module")
def venv(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A clean venv with `gucr[onnx]` installed from the wheel and the wheelhouse only."""
    wheel = _wheel()
    root = tmp_path_factory.mktemp("venv")
    base = getattr(sys, "_base_executable", None) or sys.executable
    _run([base, "-m", "venv", root / "venv"], cwd=root, env=_clean_env())
    python = root / "venv" / "bin" / "python"
    WHEELHOUSE.mkdir(parents=True, exist_ok=True)
    # The declared dependencies, resolved from the wheel's own metadata.
    _run(
        [python, "-m", "pip", "download", "--quiet", "--only-binary", ":all:", "--dest", WHEELHOUSE,
         "--find-links", wheel.parent, f"gucr[onnx] @ {wheel.as_uri()}"],
        cwd=root, env=_clean_env(),
    )
    _run(
        [python, "-m", "pip", "install", "--quiet", "--no-index", "--find-links", wheel.parent,
         "--find-links", WHEELHOUSE, f"gucr[onnx] @ {wheel.as_uri()}"],
        cwd=root, env=_clean_env(),
    )
    return python


def test_the_wheel_declares_what_it_needs(venv: Path, tmp_path: Path) -> None:
    script = (
        "import importlib.metadata as m, json, gucr, onnxruntime\n"
        "print(json.dumps({'version': gucr.__version__, 'requires': m.requires('gucr'),\n"
        "  'file': gucr.__file__, 'ort': onnxruntime.__version__}))\n"
    )
    out = _run([venv, "-c", script], cwd=tmp_path, env=_clean_env()).stdout
    import json

    info = json.loads(out)
    assert str(ROOT) not in info["file"], f"gucr was imported from the source tree: {info['file']}"
    requires = " ".join(info["requires"])
    assert "numpy" in requires, requires
    assert re.search(r"onnxruntime\S* ; extra == ['\"]onnx['\"]", requires), requires
    want = re.search(r'\[workspace\.package\][^\[]*?version = "([^"]+)"', (ROOT / "Cargo.toml").read_text(), re.S)
    assert want and info["version"] == want.group(1)


def test_the_readme_example_localises_against_the_default_map(venv: Path, tmp_path: Path) -> None:
    (tmp_path / "maps").symlink_to(ROOT / "maps", target_is_directory=True)
    example = tmp_path / "example.py"
    example.write_text(_readme_block("## Example"))
    out = _run([venv, example], cwd=tmp_path, env=_clean_env()).stdout
    lines = [ln for ln in out.splitlines() if ln.strip()]
    assert len(lines) == 3, out
    errors = [re.search(r": ([0-9.]+) m, ([0-9.]+) deg from the truth", ln) for ln in lines]
    localised = [(float(m.group(1)), float(m.group(2))) for m in errors if m]
    # The default map puts the median track query 0.6 m / 1.1 deg off; three
    # queries, at least two within 3 m and 5 deg, is a margin no working
    # install misses and no broken one (wrong map, wrong library) passes.
    assert sum(1 for p, r in localised if p < 3.0 and r < 5.0) >= 2, out
    # The second block reads data without the network.
    reader = tmp_path / "reader.py"
    reader.write_text("import gucr\n" + _readme_block("Reading data without a network"))
    _run([venv, reader], cwd=tmp_path, env=_clean_env())


def test_the_trainer_installs_beside_the_wheel_and_depends_on_it(venv: Path, tmp_path: Path) -> None:
    # torch is too large for this test's wheelhouse: the trainer is installed
    # without its dependencies, and its metadata must name the engine's wheel.
    # A copy: setuptools builds in the project folder (build/, *.egg-info).
    source = tmp_path / "train"
    shutil.copytree(ROOT / "train", source, ignore=shutil.ignore_patterns("build", "*.egg-info", "__pycache__"))
    _run(
        [sys.executable, "-m", "pip", "wheel", "--quiet", "--no-deps", "--no-build-isolation", "--wheel-dir",
         tmp_path / "w", source],
        cwd=tmp_path, env=None,
    )
    (trainer,) = (tmp_path / "w").glob("gucr_train-*.whl")
    _run([venv, "-m", "pip", "install", "--quiet", "--no-index", "--no-deps", trainer], cwd=tmp_path, env=_clean_env())
    script = "import importlib.metadata as m; print('\\n'.join(m.requires('gucr-train')))"
    requires = _run([venv, "-c", script], cwd=tmp_path, env=_clean_env()).stdout.split("\n")
    assert any(r.startswith("gucr[onnx]") or r.startswith("gucr") and "onnx" in r for r in requires), requires
    assert (venv.parent / "gucr-train").is_file(), "the gucr-train command was not installed"
    # The one-time encoder that every per-city mapping run starts from ships inside the package.
    script = "import importlib.resources as r; print((r.files('gucr_train') / 'encoders' / 'fast-6cities.pt').is_file())"
    assert _run([venv, "-c", script], cwd=tmp_path, env=_clean_env()).stdout.strip() == "True"
