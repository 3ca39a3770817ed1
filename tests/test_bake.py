import json
import struct
import subprocess
import sys

import numpy as np

from meshprep.bake.shadows import decode_float23
from meshprep.formats.meshio import load_mesh


def read_glb(path):
    data = path.read_bytes()
    magic, version, total = struct.unpack("<4sII", data[:12])
    assert magic == b"glTF" and version == 2 and total == len(data)
    n_json = struct.unpack("<I", data[12:16])[0]
    doc = json.loads(data[20:20 + n_json])
    blob = data[20 + n_json + 8:]
    return doc, blob


def accessor(doc, blob, k):
    acc = doc["accessors"][k]
    view = doc["bufferViews"][acc["bufferView"]]
    dtype = {5126: np.float32, 5125: np.uint32, 5123: np.uint16}[acc["componentType"]]
    width = {"SCALAR": 1, "VEC3": 3, "VEC4": 4}[acc["type"]]
    raw = np.frombuffer(blob, dtype, count=acc["count"] * width, offset=view["byteOffset"])
    return raw.reshape(acc["count"], width) if width > 1 else raw


def test_bake_writes_the_package(small_scene, tmp_path):
    out, _ = small_scene
    chunk = max((out / "temple").glob("*.ply"), key=lambda p: p.stat().st_size)
    r = subprocess.run([sys.executable, "-m", "meshprep", "bake", str(chunk), "--scene", str(out / "scene.toml"),
                        "-o", str(tmp_path / "baked"), "--rays", "16", "--report", str(tmp_path / "r.json")],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    rep = json.loads((tmp_path / "r.json").read_text())
    mesh = load_mesh(chunk)
    assert rep["shadow_steps"] == 92 and rep["vertices"] == mesh.n_verts
    assert rep["shadow_rays"] + rep["skipped_facing_away"] + rep["skipped_sun_down"] == 92 * mesh.n_verts
    assert rep["skipped_facing_away"] > 0 and 0 < rep["lit_share"] < 1
    doc, blob = read_glb(tmp_path / "baked" / "baked.glb")
    prim = doc["meshes"][0]["primitives"][0]["attributes"]
    assert {"POSITION", "NORMAL", "COLOR_0", "_SHADOWMASK", "_SHTRANSFER"} <= set(prim)
    assert doc["accessors"][prim["_SHADOWMASK"]]["type"] == "VEC4"
    masks = np.concatenate([accessor(doc, blob, m["primitives"][0]["attributes"]["_SHADOWMASK"]) for m in doc["meshes"]])
    assert masks.max() <= 2**23 - 1 and np.all(masks == np.floor(masks))
    lit_noon = decode_float23(masks, 46)
    assert 0 < lit_noon.mean() < 1
    T = np.concatenate([accessor(doc, blob, m["primitives"][0]["attributes"]["_SHTRANSFER"]) for m in doc["meshes"]])
    assert np.all(T[:, 0] >= 0) and np.all(T[:, 0] <= np.pi * 0.2821 * 1.6)  # sky term plus bounces
    lapse = json.loads((tmp_path / "baked" / "lapse.json").read_text())
    assert len(lapse["entries"]) == 184
    import imagecodecs

    view = imagecodecs.imread(tmp_path / "baked" / "baked_view.png")
    assert view.shape[1] == 2 * 512 and view.std() > 5  # one view per window, not blank
    words = np.load(tmp_path / "baked" / "shadow_uint32.npz")
    assert len(words.files) == len(doc["meshes"])
