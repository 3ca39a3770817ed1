"""Compressed, quantised and transformed glTF in: a real textured scan (the Bali mask, a
photogrammetry model of 100,000 triangles) written plain, then compressed by independent
encoders — Google's Draco (DracoPy) and meshoptimizer's gltfpack — reads as the same surface
with the same texture; an extension meshprep cannot decode is refused by name."""

import json
import shutil
import struct
import subprocess
import sys

import numpy as np
import pytest
from conftest import ROOT, shared
from test_guard import refused

from meshprep.formats.meshio import load_mesh
from meshprep.infra.errors import MeshError

MASK = ("meshes", "textured", "bali_mask", "mask-gltf-2.0_separated-valid.gltf")
GLTFPACK = ROOT / "tools" / "gltf" / "node_modules" / "gltfpack" / "cli.js"


def split(data):
    """(JSON, BIN) of GLB bytes (the test's own reading of the container)."""
    assert data[:4] == b"glTF"
    n = struct.unpack_from("<I", data, 12)[0]
    doc = json.loads(data[20:20 + n])
    at = 20 + n
    blob = data[at + 8:at + 8 + struct.unpack_from("<I", data, at)[0]] if at < len(data) else b""
    return doc, blob


def join(doc, blob):
    text = json.dumps(doc).encode()
    text += b" " * (-len(text) % 4)
    blob = blob + bytes(-len(blob) % 4)
    return (struct.pack("<4sII", b"glTF", 2, 28 + len(text) + len(blob)) + struct.pack("<I4s", len(text), b"JSON")
            + text + struct.pack("<I4s", len(blob), b"BIN\x00") + blob)


def accessor(doc, blob, i):
    acc = doc["accessors"][i]
    view = doc["bufferViews"][acc["bufferView"]]
    k = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4}[acc["type"]]
    dtype = {5126: np.float32, 5125: np.uint32, 5123: np.uint16, 5121: np.uint8}[acc["componentType"]]
    a = np.frombuffer(blob, dtype, acc["count"] * k, view.get("byteOffset", 0) + acc.get("byteOffset", 0))
    return a.reshape(acc["count"], k)


def draco(data, bits=14):
    """A plain GLB with each primitive compressed by Draco (KHR_draco_mesh_compression), as
    museum collections publish their scans: the accessors keep their counts and lose their
    data, which lives in one Draco bufferView per primitive."""
    import DracoPy

    doc, blob = split(data)
    # the views the meshes do not use (the images) are kept, the rest dropped
    meshes = {doc["accessors"][i].get("bufferView") for m in doc["meshes"] for p in m["primitives"]
              for i in list(p["attributes"].values()) + [p["indices"]]}
    out, views, moved = bytearray(), [], {}
    for v, view in enumerate(doc["bufferViews"]):
        if v in meshes:
            continue
        out += bytes(-len(out) % 4)
        start = view.get("byteOffset", 0)
        moved[v] = len(views)
        views.append(dict(view, byteOffset=len(out)))
        out += blob[start:start + view["byteLength"]]
    for image in doc.get("images", []):
        if "bufferView" in image:
            image["bufferView"] = moved[image["bufferView"]]
    for acc in doc["accessors"]:
        acc.pop("bufferView", None), acc.pop("byteOffset", None)
    doc["bufferViews"] = views
    plain, _ = split(data)  # the accessors' data, read from the plain file
    for mesh in doc["meshes"]:
        for prim in mesh["primitives"]:
            a = prim["attributes"]
            V = accessor(plain, blob, a["POSITION"]).astype(np.float64)
            F = accessor(plain, blob, prim["indices"]).reshape(-1, 3).astype(np.uint32)
            kw = {}
            if "TEXCOORD_0" in a:
                kw["tex_coord"] = accessor(plain, blob, a["TEXCOORD_0"]).astype(np.float64)
            if "NORMAL" in a:
                kw["normals"] = accessor(plain, blob, a["NORMAL"]).astype(np.float64)
            encoded = DracoPy.encode(V, F, quantization_bits=bits, **kw)
            decoded = DracoPy.decode(encoded)  # which unique id holds which attribute
            ids = {}
            for attr in decoded.attributes:
                ids[{0: "POSITION", 1: "NORMAL", 3: "TEXCOORD_0"}[attr["attribute_type"]]] = attr["unique_id"]
            out += bytes(-len(out) % 4)
            doc["bufferViews"].append({"buffer": 0, "byteOffset": len(out), "byteLength": len(encoded)})
            out += encoded
            prim["extensions"] = {"KHR_draco_mesh_compression": {"bufferView": len(doc["bufferViews"]) - 1,
                                                                 "attributes": {k: ids[k] for k in a if k in ids}}}
    for key in ("extensionsUsed", "extensionsRequired"):
        doc[key] = doc.get(key, []) + ["KHR_draco_mesh_compression"]
    doc["buffers"] = [{"byteLength": len(out) + (-len(out) % 4)}]
    return join(doc, bytes(out))


@pytest.fixture(scope="module")
def mask(tmp_path_factory):
    """The Bali mask as one plain GLB (trimesh's export), and meshprep's reading of it."""
    import trimesh

    folder = tmp_path_factory.mktemp("mask")
    scene = trimesh.load(str(shared(*MASK)), process=False)
    path = folder / "mask.glb"
    scene.export(str(path))
    return path, load_mesh(path)


def same_surface(a, b, tol):
    """Two readings of one scan: as many triangles, the same area and bounds (within ``tol``
    of the extent), the same texture, and the same albedo where it is sampled."""
    assert a.n_faces == b.n_faces
    assert a.textured and b.textured and a.textures[0].image.shape == b.textures[0].image.shape
    assert np.array_equal(a.textures[0].image, b.textures[0].image)
    extent = float(np.ptp(a.vertices, axis=0).max())
    assert np.allclose(a.vertices.min(0), b.vertices.min(0), atol=tol * extent)
    assert np.allclose(a.vertices.max(0), b.vertices.max(0), atol=tol * extent)

    def area(m):
        v = m.vertices[m.faces]
        return 0.5 * np.linalg.norm(np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0]), axis=1).sum()

    assert abs(area(a) - area(b)) <= 1e-3 * area(a)
    # the mean albedo: the texture sampled at every vertex's coordinates (misplaced UVs differ)
    assert np.abs(a.albedo.mean(0) - b.albedo.mean(0)).max() <= 1.0 / 255


def test_a_draco_scan_reads_as_the_plain_one(mask, tmp_path):
    """Before, trimesh read the placeholder accessors: 'every one of its 100000 faces is
    degenerate'. Draco quantises positions to 14 bits: within 1/8192 of the extent."""
    path, plain = mask
    compressed = tmp_path / "mask_draco.glb"
    compressed.write_bytes(draco(path.read_bytes()))
    assert compressed.stat().st_size < 0.7 * path.stat().st_size  # compressed indeed (2.3 MB are the image)
    same_surface(plain, load_mesh(compressed), 2.0 ** -13)


def test_a_gltfpack_scan_reads_as_the_plain_one(mask, tmp_path):
    """meshoptimizer's own compressor: EXT_meshopt_compression with its filters, and
    KHR_mesh_quantization (14-bit positions by default, normalised 12-bit texture coordinates)."""
    if shutil.which("node") is None or not GLTFPACK.is_file():
        pytest.skip(f"gltfpack is not installed: npm install --prefix {ROOT / 'tools' / 'gltf'}")
    path, plain = mask
    packed = tmp_path / "mask_packed.glb"
    r = subprocess.run(["node", str(GLTFPACK), "-i", str(path), "-o", str(packed), "-cc"],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr + r.stdout
    doc, _ = split(packed.read_bytes())
    assert {"EXT_meshopt_compression", "KHR_mesh_quantization"} <= set(doc.get("extensionsRequired", []))
    same_surface(plain, load_mesh(packed), 2.0 ** -12)


def test_a_texture_transform_is_applied(mask, tmp_path):
    """KHR_texture_transform on the base colour: coordinates stored halved and offset, the
    transform undoing it — the same albedo as the plain file (before: refused)."""
    path, plain = mask
    doc, blob = split(path.read_bytes())
    prim = doc["meshes"][0]["primitives"][0]
    i = prim["attributes"]["TEXCOORD_0"]
    uv = accessor(doc, blob, i).astype(np.float64)
    # stored uv' with uv = offset + R(rot) S uv' (the extension's matrix), rotation 90°
    rot, scale, offset = np.pi / 2, np.array([2.0, 4.0]), np.array([0.25, -0.5])
    c, s = np.cos(rot), np.sin(rot)
    M = np.array([[c, s], [-s, c]]) @ np.diag(scale)
    stored = np.linalg.solve(M, (uv - offset).T).T.astype(np.float32)
    blob = bytearray(blob)
    start = doc["bufferViews"][doc["accessors"][i]["bufferView"]].get("byteOffset", 0) + \
        doc["accessors"][i].get("byteOffset", 0)
    blob[start:start + stored.nbytes] = stored.tobytes()
    doc["accessors"][i].pop("min", None), doc["accessors"][i].pop("max", None)
    ref = doc["materials"][prim["material"]]["pbrMetallicRoughness"]["baseColorTexture"]
    ref["extensions"] = {"KHR_texture_transform": {"offset": offset.tolist(), "rotation": rot,
                                                   "scale": scale.tolist()}}
    doc["extensionsUsed"] = doc.get("extensionsUsed", []) + ["KHR_texture_transform"]
    moved = tmp_path / "moved.glb"
    moved.write_bytes(join(doc, bytes(blob)))
    read = load_mesh(moved)
    same_surface(plain, read, 1e-9)
    assert np.allclose(read.uv, plain.uv, atol=1e-5)
    assert np.abs(read.albedo - plain.albedo).max() <= 2 / 255  # vertex for vertex (float32 coordinates)
    # and without the transform applied each vertex samples another texel
    del ref["extensions"]
    doc["extensionsUsed"].remove("KHR_texture_transform")
    moved.write_bytes(join(doc, bytes(blob)))
    assert np.abs(load_mesh(moved).albedo - plain.albedo).mean() > 10 / 255


def test_an_extension_meshprep_cannot_decode_is_named(mask, tmp_path, capfd):
    path, _ = mask
    doc, blob = split(path.read_bytes())
    doc["extensionsUsed"] = doc["extensionsRequired"] = ["KHR_texture_basisu"]
    odd = tmp_path / "basis.glb"
    odd.write_bytes(join(doc, blob))
    with pytest.raises(MeshError, match="requires the glTF extension KHR_texture_basisu"):
        load_mesh(odd)
    refused(capfd, ["buffers", odd, "-o", tmp_path / "out"], "KHR_texture_basisu")


def test_a_corrupt_draco_primitive_is_one_line(mask, tmp_path, capfd):
    path, _ = mask
    data = bytearray(draco(path.read_bytes()))
    doc, _ = split(bytes(data))
    view = doc["bufferViews"][doc["meshes"][0]["primitives"][0]["extensions"]["KHR_draco_mesh_compression"]["bufferView"]]
    at = 28 + len(json.dumps(doc).encode()) + (-len(json.dumps(doc).encode()) % 4) + view["byteOffset"]
    data[at + 16:at + 4096] = bytes(4080)  # the Draco header kept, its data zeroed
    broken = tmp_path / "broken.glb"
    broken.write_bytes(bytes(data))
    refused(capfd, ["buffers", broken, "-o", tmp_path / "out"], "broken.glb")


def test_a_warning_names_the_user_s_paths_once(mask, tmp_path, capfd):
    """An atlas with a base-colour factor, cut into buffers: the OBJ files keep the factor only
    as Kd, said once for the folder, never naming the temporary folder the files are staged in."""
    import subprocess
    import sys

    path, _ = mask
    doc, blob = split(path.read_bytes())
    doc["materials"][0]["pbrMetallicRoughness"]["baseColorFactor"] = [0.8, 0.7, 0.6, 1.0]
    tinted = tmp_path / "tinted.glb"
    tinted.write_bytes(join(doc, blob))
    r = subprocess.run([sys.executable, "-m", "meshprep", "buffers", str(tinted), "-o", str(tmp_path / "b")],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    warnings = [x for x in r.stderr.splitlines() if "WARNING" in x]
    assert len([x for x in warnings if "Kd" in x]) == 1, r.stderr
    assert ".tmp" not in r.stderr and "partial" not in r.stderr, r.stderr


def test_a_metallic_material_is_said_to_be_drawn_diffuse(mask, tmp_path, caplog):
    """glTF's metallicFactor (1 where unset) is not drawn: meshprep's light is diffuse. Said,
    naming the material; a material with metallicFactor 0 says nothing."""
    path, _ = mask
    with caplog.at_level("WARNING", logger="meshprep"):
        load_mesh(path)
    assert not [r for r in caplog.records if "diffuse" in r.getMessage()]
    doc, blob = split(path.read_bytes())
    doc["materials"][0]["name"] = "brass"
    doc["materials"][0]["pbrMetallicRoughness"].pop("metallicFactor", None)  # glTF's default: 1
    metal = tmp_path / "metal.glb"
    metal.write_bytes(join(doc, blob))
    caplog.clear()
    with caplog.at_level("WARNING", logger="meshprep"):
        load_mesh(metal)
    [record] = [r for r in caplog.records if "diffuse" in r.getMessage()]
    assert "'brass' (metallicFactor 1, glTF's default)" in record.getMessage()


@pytest.mark.parametrize("damage", ["negative stride", "mesh not an object", "material not an object",
                                    "material extensions a number", "meshopt filter on indices"])
def test_malformed_extension_data_is_one_line(mask, tmp_path, capfd, damage):
    """What a damaged or hostile file holds where the decoders look: one line and exit 2, never
    a crash in native code (a negative stride read memory before the buffer; a meshopt filter
    on a 2-byte index stream wrote past it) or an internal error."""
    path, _ = mask
    doc, blob = split(path.read_bytes())
    doc["extensionsUsed"] = ["KHR_mesh_quantization"]  # through the rewrite
    if damage == "negative stride":
        doc["bufferViews"][doc["accessors"][0]["bufferView"]]["byteStride"] = -100_000_000
    elif damage == "mesh not an object":
        doc["meshes"] = [1]
    elif damage == "material not an object":
        doc["materials"] = ["x"]
    elif damage == "material extensions a number":
        doc["materials"][0]["extensions"] = 5
        del doc["extensionsUsed"]  # a plain file: the material check alone
    elif damage == "meshopt filter on indices":
        prim = doc["meshes"][0]["primitives"][0]
        v = doc["accessors"][prim["indices"]]["bufferView"]
        view = doc["bufferViews"][v]
        view["extensions"] = {"EXT_meshopt_compression": {"buffer": 0, "byteOffset": view.get("byteOffset", 0),
                                                          "byteLength": view["byteLength"], "byteStride": 2,
                                                          "mode": "TRIANGLES", "filter": "OCTAHEDRAL",
                                                          "count": doc["accessors"][prim["indices"]]["count"]}}
        doc["extensionsUsed"] = ["EXT_meshopt_compression"]
    odd = tmp_path / "odd.glb"
    odd.write_bytes(join(doc, blob))
    r = subprocess.run([sys.executable, "-m", "meshprep", "buffers", str(odd), "-o", str(tmp_path / "out")],
                       capture_output=True, text=True, timeout=300)
    lines = [x for x in r.stderr.splitlines() if x.strip()]
    if damage == "material extensions a number":
        assert r.returncode in (0, 2) and all("internal error" not in x for x in lines), r.stderr
    else:
        assert r.returncode == 2 and len(lines) == 1 and "odd.glb" in lines[0], (r.returncode, r.stderr)
