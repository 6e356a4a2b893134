"""Training on an approximate (cuboid) map: ``gucr targets`` writes a dataset whose
targets are ray cast from the cuboid map, the trainer caches and trains on it
unchanged, and the export packs a map that ``gucr map info`` reads."""

import json
import subprocess

import numpy as np

from gucr_train.data import build_cache, load_cache
from gucr_train.export import export_checkpoint
from gucr_train.train import train

from .common import tiny_config


def test_two_steps_on_cuboid_targets_export_a_map(tiny_city, tiny_cache, tmp_path, gucr):
    cuboids = tmp_path / "cuboids.gmap"
    subprocess.run([str(gucr), "map", "build", str(tiny_city / "database"), "--cuboids", "--out", str(cuboids)], check=True, capture_output=True)
    data = tmp_path / "database_cuboids"
    subprocess.run([str(gucr), "targets", str(tiny_city / "database"), "--map", str(cuboids), "--out", str(data), "--quiet"], check=True, capture_output=True)
    assert json.loads((data / "dataset.json").read_text())["generator"]["targets"]["from"] == "cuboids"

    cache = build_cache(data, cuboids, tmp_path / "cache.npz", 64, 32, 4, progress=False)
    c = load_cache(cache, 64, 32, 4)
    pc = load_cache(tiny_cache, 64, 32, 4)
    np.testing.assert_array_equal(c["labels"], pc["labels"])
    np.testing.assert_array_equal(c["rgb"], pc["rgb"])
    inst = c["is_instance"][c["labels"]]
    has = np.isfinite(c["scene"]).all(-1)
    # Cuboid targets on (nearly) every instance pixel, none on class pixels.
    assert has[inst].mean() > 0.9 and not has[~inst].any()
    # They are not the rendered surfaces (which the point-cloud cache holds).
    both = has & np.isfinite(pc["scene"]).all(-1)
    gap = np.linalg.norm(c["scene"][both] - pc["scene"][both], axis=-1)
    assert (gap > 0.05).mean() > 0.01

    config = tiny_config(tiny_city, cache, tmp_path / "run", data=str(data), map=str(cuboids), max_steps=2)
    result = train(config)
    gmap = tmp_path / "net.gmap"
    info = export_checkpoint(result["checkpoint"], cuboids, gmap, str(gucr))
    assert info["max_abs_diff"] < 1e-4
    shown = subprocess.run([str(gucr), "map", "info", str(gmap), "--json"], check=True, capture_output=True, text=True)
    m = json.loads(shown.stdout)
    assert m["provenance"]["map_kind"] == "cuboids"
    assert m["network_bytes"] > 0 and m["network_contract"] is not None
    assert m["cuboids"] == m["instances_with_stats"] > 0
