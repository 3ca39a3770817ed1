"""The GLB files meshprep writes (meshprep/formats/gltf.py): upright as glTF requires, georeferenced
without loss, valid for the Khronos validator, no index 65535; glTF input turned to z-up."""

import json
import shutil
import struct
import subprocess
from pathlib import Path

import numpy as np
import pytest
from conftest import ROOT, shared

from meshprep.formats.gltf import read_glb, write_glb

VALIDATOR = ROOT / "tools" / "gltf"


def node_tool(script, package, path):
    """Run ``tools/gltf/<script>`` on ``path`` with node; its first JSON line (skips where node
    or the npm package is absent)."""
    if shutil.which("node") is None:
        pytest.skip("node is not installed (the glTF tools run on it)")
    if not (VALIDATOR / "node_modules" / package).is_dir():
        pytest.skip(f"{package} is not installed: npm install --prefix {VALIDATOR}")
    r = subprocess.run(["node", str(VALIDATOR / script), str(path)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout.splitlines()[0])


def validate(path):
    """The Khronos validator's issues for ``path``."""
    return node_tool("validate.mjs", "gltf-validator", path)["issues"]


def box(lo, hi):
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    corners = np.array([[x, y, z] for z in (0, 1) for y in (0, 1) for x in (0, 1)], float)
    V = lo + corners * (hi - lo)
    F = np.array([[0, 2, 1], [1, 2, 3], [4, 5, 6], [5, 7, 6], [0, 1, 4], [1, 5, 4], [2, 6, 3], [3, 6, 7],
                  [0, 4, 2], [2, 4, 6], [1, 3, 5], [3, 7, 5]])
    return V, F


def glb_json(path):
    data = Path(path).read_bytes()
    (n,) = struct.unpack_from("<I", data, 12)
    return json.loads(data[20:20 + n])


def test_meshprep_s_glb_is_y_up_and_reads_back_in_its_frame(tmp_path):
    import trimesh

    V, F = box([10, 20, 0], [12, 21, 30])  # a tower: 30 m up (z), 1 m north, 2 m east
    path = tmp_path / "tower.glb"
    stored = write_glb(path, [{"name": "tower", "indices": F, "attributes": {"POSITION": V}}])
    # what any glTF viewer sees (trimesh applies the node tree): the tower stands on +y
    seen = trimesh.load(str(path), force="mesh", process=False)
    ext = seen.vertices.max(axis=0) - seen.vertices.min(axis=0)
    np.testing.assert_allclose(ext, [2, 30, 1], atol=1e-5)
    assert seen.vertices[:, 1].min() == pytest.approx(0.0, abs=1e-5)  # on the ground
    assert seen.vertices[:, 2].max() == pytest.approx(-20.0, abs=1e-5)  # north is -z
    # meshprep's reader and the mesh reader give the ENU coordinates back
    np.testing.assert_allclose(read_glb(path)[0]["attributes"]["POSITION"], V, atol=1e-5)
    np.testing.assert_allclose(stored[0]["attributes"]["POSITION"], V, atol=1e-5)
    from meshprep.formats.meshio import load_mesh

    np.testing.assert_allclose(np.sort(load_mesh(path).vertices, axis=0), np.sort(V, axis=0), atol=1e-5)


def test_georeferenced_positions_keep_sub_millimetre_precision(small_scene, tmp_path):
    from meshprep.formats.meshio import load_mesh

    ground = load_mesh(small_scene[0] / "ground.ply")
    shift = np.array([4.2e6, 4.5e5, 0.0])  # UTM-sized: float32's step there is 0.5 m
    V = ground.vertices + shift
    path = tmp_path / "geo.glb"
    write_glb(path, [{"name": "ground", "indices": ground.faces, "attributes": {"POSITION": V}}])
    back = read_glb(path)[0]["attributes"]["POSITION"]
    assert np.abs(back - V).max() < 1e-3
    doc = glb_json(path)
    origin = next(n for n in doc["nodes"] if n["name"] == "origin_enu")["translation"]
    assert abs(origin[0] - 4.2e6) < 100 and doc["asset"]["extras"]["meshprep"]["origin_enu"] == origin
    assert np.abs(V.astype(np.float32).astype(np.float64) - V).max() > 0.01  # what float32 alone would lose


def test_index_65535_is_never_a_16_bit_index(tmp_path):
    for top, component in ((65534, 5123), (65535, 5125)):
        n = top + 1
        V = np.zeros((n, 3))
        V[:, 0] = np.arange(n) % 300
        V[:, 1] = np.arange(n) // 300
        F = np.array([[top - 2, top - 1, top], [0, 1, 301]])
        path = tmp_path / f"i{top}.glb"
        write_glb(path, [{"name": "strip", "indices": F, "attributes": {"POSITION": V}}])
        doc = glb_json(path)
        acc = doc["accessors"][doc["meshes"][0]["primitives"][0]["indices"]]
        assert acc["componentType"] == component, top
        np.testing.assert_array_equal(read_glb(path)[0]["indices"], F)


def test_gltf_input_is_turned_to_z_up():
    """A glTF written by another tool (trimesh's sample building; the Bali mask, a Blender
    export) is read with glTF's +y as up."""
    import trimesh

    from meshprep.formats.meshio import load_mesh

    for path in (shared("meshes", "no_indices_3storybuilding.glb"),
                 shared("meshes", "textured", "bali_mask", "mask-gltf-2.0_separated-valid.gltf")):
        raw = trimesh.load(str(path), force="mesh", process=False).vertices
        ours = load_mesh(path).vertices
        np.testing.assert_allclose(ours[:, 2], raw[:, 1], atol=1e-9)  # glTF up is z
        np.testing.assert_allclose(ours[:, 1], -raw[:, 2], atol=1e-9)  # glTF -z is north
        np.testing.assert_allclose(ours[:, 0], raw[:, 0], atol=1e-9)


def test_every_glb_meshprep_writes_passes_the_khronos_validator(small_scene, tmp_path):
    from meshprep.pipelines.run import run_pipeline

    out = tmp_path / "run"
    run_pipeline(small_scene[0] / "scene.toml", out, only="bake", validate=0, transfer_rays=16)
    files = [out / "buffers" / "buffers.glb", out / "bake" / "baked.glb"]
    # and one whose largest index needs 32 bits
    n = 70_000
    V = np.stack([np.arange(n) % 300, np.arange(n) // 300, np.zeros(n)], 1).astype(float)
    F = np.array([[0, 1, 300], [n - 301, n - 2, n - 1], [65533, 65534, 65535]])
    write_glb(tmp_path / "big.glb", [{"name": "big", "indices": F, "attributes": {"POSITION": V}}])
    files.append(tmp_path / "big.glb")
    for path in files:
        issues = validate(path)
        assert issues["numErrors"] == 0 and issues["numWarnings"] == 0, (path.name, issues["messages"])
    # the run's package reads back in the scene's frame: the same positions as the culled mesh
    from meshprep.formats.meshio import load_mesh

    cull = load_mesh(out / "cull" / "cull.ply")
    baked = np.concatenate([m["attributes"]["POSITION"] for m in read_glb(out / "bake" / "baked.glb")])
    lo, hi = cull.bounds()
    assert (baked.min(axis=0) >= lo - 1e-4).all() and (baked.max(axis=0) <= hi + 1e-4).all()


def test_compressed_glb_keeps_the_bake_and_three_js_decodes_it(small_scene, tmp_path):
    """--compress: EXT_meshopt_compression and KHR_mesh_quantization — the bake's attributes and
    the albedo decoding bit for bit (our reader) and to the same values in three.js's
    GLTFLoader with its MeshoptDecoder, positions within 1 mm, normals within 0.4°; each
    triangle the same corners in the same winding; valid (the validator does not know the
    meshopt extension: no error, no warning)."""
    from meshprep.pipelines.command import run_files
    from meshprep.pipelines.run import run_pipeline

    out = tmp_path / "run"
    run_pipeline(small_scene[0] / "scene.toml", out, only="bake", validate=0, transfer_rays=16)
    plain = out / "bake"
    packed = tmp_path / "packed"
    # the same scene with its reference system named: it goes into the asset's extras
    folder = tmp_path / "scene"
    folder.mkdir()
    for name in ("temple", "ground.ply", "filler.ply", "sky"):
        (folder / name).symlink_to(small_scene[0] / name)
    text = (small_scene[0] / "scene.toml").read_text().replace("[site]\n", '[site]\ncrs = "EPSG:2100"\n', 1)
    (folder / "scene.toml").write_text(text)
    run_files("bake", {"mesh": out / "cull" / "cull.ply", "scene": folder / "scene.toml",
                       "lapse": out / "sky" / "lapse.json", "buffers": out / "buffers"}, {"package": packed},
              transfer_rays=16, compress=True)
    a, b = read_glb(plain / "baked.glb"), read_glb(packed / "baked.glb")
    assert glb_json(packed / "baked.glb")["extensionsRequired"][0] == "EXT_meshopt_compression"
    assert glb_json(packed / "baked.glb")["asset"]["extras"]["meshprep"]["crs"] == "EPSG:2100"
    assert "crs" not in glb_json(plain / "baked.glb")["asset"]["extras"]["meshprep"]
    size_plain, size_packed = (plain / "baked.glb").stat().st_size, (packed / "baked.glb").stat().st_size
    assert size_packed < 0.8 * size_plain, (size_plain, size_packed)
    assert "KHR_mesh_quantization" in glb_json(packed / "baked.glb")["extensionsRequired"]
    for x, y in zip(a, b):
        assert x["attributes"].keys() == y["attributes"].keys()
        for k in x["attributes"]:
            if k == "POSITION":  # int16 over the buffer's box: within the stated millimetre
                assert np.abs(x["attributes"][k] - y["attributes"][k]).max() <= 1e-3
            elif k == "NORMAL":  # int8: within 0.4 degrees
                n = y["attributes"][k] / np.linalg.norm(y["attributes"][k], axis=1, keepdims=True)
                cos = np.einsum("ij,ij->i", n, x["attributes"][k].astype(np.float64))
                assert np.degrees(np.arccos(np.clip(cos, -1, 1))).max() <= 0.4
            else:  # the bake, the albedo: bit for bit
                np.testing.assert_array_equal(x["attributes"][k], y["attributes"][k], err_msg=k)

        def canon(t):
            r = np.argmin(t, axis=1)
            return np.stack([t[np.arange(len(t)), (r + j) % 3] for j in range(3)], 1)

        np.testing.assert_array_equal(canon(x["indices"]), canon(y["indices"]))
    issues = validate(packed / "baked.glb")
    assert issues["numErrors"] == 0 and issues["numWarnings"] == 0, issues["messages"]
    # three.js, as a web viewer loads it: the same counts and values (sums) per attribute
    seen = {m["name"]: m for m in node_tool("decode.mjs", "three", packed / "baked.glb")}
    for m in b:
        got = seen[m["name"]]
        assert got["index"] == m["indices"].size
        for k, v in m["attributes"].items():
            g = got["attrs"][k.lower() if k.startswith("_") else {"POSITION": "position", "NORMAL": "normal",
                                                                   "COLOR_0": "color"}[k]]
            assert g["count"] == len(v) and g["itemSize"] == v.shape[1]
            if k not in ("POSITION", "NORMAL"):  # three keeps quantised ones as integers: their sums differ
                assert g["sum"] == pytest.approx(float(np.asarray(v, np.float64).sum()), rel=1e-6, abs=1e-3), k


def test_a_georeferenced_package_renders_as_the_local_one(small_scene, tmp_path):
    """The small scene's package and its room moved to UTM-sized coordinates (4.2e6, 4.5e5, 0):
    baked.glb keeps every position within 1 mm and the frame rendered through the windows is
    the same picture (float32 world positions would put the model on a 0.5 m grid)."""
    import re

    import imagecodecs

    from meshprep.pipelines.command import run_files
    from meshprep.pipelines.run import run_pipeline

    shift = np.array([4.2e6, 4.5e5, 0.0])
    out = tmp_path / "run"
    run_pipeline(small_scene[0] / "scene.toml", out, only="bake", validate=0, transfer_rays=16)
    moved = tmp_path / "moved"
    moved.mkdir()
    for name in ("lapse.json", "shadow_uint32.npz"):
        shutil.copy(out / "bake" / name, moved / name)
    meshes = read_glb(out / "bake" / "baked.glb")
    for m in meshes:
        m["attributes"]["POSITION"] = m["attributes"]["POSITION"] + shift
    back = write_glb(moved / "baked.glb", meshes)
    for m, b in zip(read_glb(out / "bake" / "baked.glb"), back):
        assert np.abs(b["attributes"]["POSITION"] - shift - m["attributes"]["POSITION"]).max() < 1e-3
    # the manifest with its room and windows moved by the same shift
    folder = tmp_path / "scene"
    folder.mkdir()
    for name in ("temple", "ground.ply", "filler.ply", "sky"):
        (folder / name).symlink_to(small_scene[0] / name)

    def move(m):
        x, y, z = (float(v) for v in m.group(2).split(","))
        return f"{m.group(1)} = [{float(x + shift[0])!r}, {float(y + shift[1])!r}, {float(z + shift[2])!r}]"

    text = (small_scene[0] / "scene.toml").read_text()
    text = re.sub(r"^(min|max|origin) = \[([^\]]*)\]", move, text, flags=re.M)
    (folder / "scene.toml").write_text(text)
    frames = {}
    for name, package, scene in (("local", out / "bake", small_scene[0] / "scene.toml"),
                                 ("moved", moved, folder / "scene.toml")):
        png = tmp_path / f"{name}.png"
        run_files("render", {"package": package, "scene": scene}, {"frames": png}, times=("12:00",), size=(256, 192))
        frames[name] = imagecodecs.png_decode(png.read_bytes()).astype(np.int16)
    diff = np.abs(frames["local"] - frames["moved"])
    assert diff.mean() < 0.05 and (diff > 8).mean() < 1e-3, (diff.mean(), (diff > 8).mean())


def test_the_reference_system_comes_from_the_manifest_or_the_cityjson(small_scene):
    from meshprep.formats.manifest import load_scene
    from meshprep.formats.meshio import load_mesh
    from meshprep.pipelines.bake import reference_system

    zurich = load_mesh(shared("meshes", "zurich_subset_lod2.json"))
    scene = load_scene(small_scene[0] / "scene.toml")  # names none
    assert reference_system(scene, [zurich, zurich]).endswith("EPSG/0/2056")
    assert reference_system(scene, [load_mesh(small_scene[0] / "ground.ply")]) == ""
    import dataclasses

    named = dataclasses.replace(scene, site=dataclasses.replace(scene.site, crs="EPSG:2100"))
    assert reference_system(named, [zurich]) == "EPSG:2100"  # the manifest's wins
