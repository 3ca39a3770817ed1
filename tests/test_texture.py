"""Textured scans (meshprep/core/texture.py and the stages that carry atlases): read from OBJ + MTL,
glTF and PLY, kept through the stages, written into baked.glb, drawn per fragment — the
GLSL runtime against a CPU reference, the output's albedo against the full-resolution
scan's; bad texture input refused with one line."""

import json
import subprocess
import sys

import numpy as np
import pytest
from conftest import ROOT, shared

from meshprep.core.mesh import Mesh, check_mesh
from meshprep.core.texture import Texture, bilinear, mean_albedo, sample
from meshprep.formats.meshio import load_mesh, write_ply
from meshprep.infra.errors import MeshError

MASK = ("meshes", "textured", "bali_mask", "mask-gltf-2.0_separated-valid.gltf")


def linear(codes):
    """sRGB codes (0..255) to linear, by the formula (not meshprep's table)."""
    s = np.asarray(codes, np.float64) / 255.0
    return np.where(s <= 0.04045, s / 12.92, ((s + 0.055) / 1.055) ** 2.4)


def png(path, image):
    import imagecodecs

    path.write_bytes(imagecodecs.png_encode(np.ascontiguousarray(image, np.uint8)))


# -- sampling ---------------------------------------------------------------------------------

def test_bilinear_sampling_hits_texel_centres_wraps_and_decodes_before_filtering():
    rng = np.random.default_rng(3)
    image = rng.integers(0, 256, (4, 8, 3), dtype=np.uint8)
    tex = Texture("t", image, factor=[1.0, 0.5, 0.25])
    H, W = 4, 8
    rows, cols = np.meshgrid(np.arange(H), np.arange(W), indexing="ij")
    uv = np.stack([(cols.ravel() + 0.5) / W, 1.0 - (rows.ravel() + 0.5) / H], axis=1)  # texel centres, v up
    want = linear(image[rows.ravel(), cols.ravel()]) * [1.0, 0.5, 0.25]
    assert np.allclose(sample(tex, uv), want, atol=1e-6)
    assert np.allclose(sample(tex, uv + [3.0, -2.0]), want, atol=1e-5)  # outside [0, 1]: the atlas repeats
    # half-way between two texels: the mean of the decoded values, not the decoded mean code
    mid = np.array([[1.0 / W, 1.0 - 0.5 / H]])  # between columns 0 and 1 of row 0
    assert np.allclose(sample(tex, mid)[0], 0.5 * (linear(image[0, 0]) + linear(image[0, 1])) * [1, .5, .25],
                       atol=1e-6)


def test_the_mean_albedo_of_a_wide_footprint_is_the_atlas_mean():
    rng = np.random.default_rng(4)
    image = rng.integers(0, 256, (64, 64, 3), dtype=np.uint8)
    tex = Texture("t", image)
    whole = mean_albedo(tex, np.array([[0.5, 0.5]]), np.array([64.0]))[0]  # the 1x1 level
    assert np.allclose(whole, linear(image).reshape(-1, 3).mean(axis=0), atol=1e-5)
    # a 4-texel footprint at a 4x4 block's centre: the mean of that block, decoded
    block = mean_albedo(tex, np.array([[6 / 64, 1 - 6 / 64]]), np.array([4.0]))[0]
    assert np.allclose(block, linear(image[4:8, 4:8]).reshape(-1, 3).mean(axis=0), atol=1e-5)
    # under two texels the atlas itself, bilinearly
    assert np.allclose(mean_albedo(tex, np.array([[0.3, 0.6]]), np.array([1.0])), sample(tex, [[0.3, 0.6]]))


# -- reading ----------------------------------------------------------------------------------

def two_material_obj(folder, broken=None):
    """Two unit quads side by side, each with its own material and solid-colour atlas."""
    png(folder / "red.png", np.tile([200, 30, 20], (4, 4, 1)))
    png(folder / "blue.png", np.tile([10, 40, 220], (8, 8, 1)))
    (folder / "scan.mtl").write_text("newmtl red\nKd 1 1 1\nmap_Kd red.png\n\nnewmtl blue\nKd 1 1 1\nmap_Kd "
                                     f"{broken or 'blue.png'}\n")
    (folder / "scan.obj").write_text(
        "mtllib scan.mtl\n"
        "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv 2 0 0\nv 2 1 0\n"
        "vt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\n"
        "usemtl red\nf 1/1 2/2 3/3\nf 1/1 3/3 4/4\n"
        "usemtl blue\nf 2/1 5/2 6/3\nf 2/1 6/3 3/4\n")
    return folder / "scan.obj"


def test_obj_with_two_materials_reads_two_atlases_and_round_trips_through_ply(tmp_path):
    mesh = load_mesh(two_material_obj(tmp_path))
    assert mesh.textured and len(mesh.textures) == 2
    fm = mesh.face_material()
    x = mesh.triangles().mean(axis=1)[:, 0]
    red = [k for k, t in enumerate(mesh.textures) if t.image[0, 0, 0] == 200][0]
    assert (fm[x < 1] == red).all() and (fm[x > 1] == 1 - red).all()
    # the vertex albedo is its atlas's colour, linear
    left = mesh.material == red
    assert np.allclose(mesh.albedo[left], linear([200, 30, 20]), atol=1e-4)
    assert np.allclose(mesh.albedo[~left], linear([10, 40, 220]), atol=1e-4)
    # the seam between the quads: two vertices at x = 1 per corner (one per atlas), not welded
    assert (np.isclose(mesh.vertices[:, 0], 1.0)).sum() == 4
    write_ply(tmp_path / "out" / "m.ply", mesh) if (tmp_path / "out").mkdir() is None else None
    back = load_mesh(tmp_path / "out" / "m.ply")
    assert back.n_faces == mesh.n_faces and len(back.textures) == 2
    assert np.array_equal(back.uv, mesh.uv.astype(np.float32)) and np.array_equal(back.face_material(), fm)
    for a, b in zip(back.textures, mesh.textures):  # the atlases beside the PLY, their own bytes
        assert np.array_equal(a.image, b.image)
    assert (tmp_path / "out" / "m_atlas0.png").read_bytes() == (tmp_path / "red.png").read_bytes() or \
        (tmp_path / "out" / "m_atlas0.png").read_bytes() == (tmp_path / "blue.png").read_bytes()


def test_meshlab_ply_with_per_corner_texture_coordinates(tmp_path):
    png(tmp_path / "atlas.png", np.array([[[255, 0, 0], [0, 255, 0]], [[0, 0, 255], [255, 255, 255]]]))
    (tmp_path / "m.ply").write_text(
        "ply\nformat ascii 1.0\ncomment TextureFile atlas.png\nelement vertex 4\nproperty float x\n"
        "property float y\nproperty float z\nelement face 2\nproperty list uchar int vertex_indices\n"
        "property list uchar float texcoord\nend_header\n0 0 0\n1 0 0\n0 1 0\n1 1 0\n"
        "3 0 1 2 6 0.25 0.25 0.75 0.75 0.25 0.75\n"
        "3 1 3 2 6 0.75 0.25 0.75 0.75 0.25 0.75\n")
    mesh = load_mesh(tmp_path / "m.ply")
    assert mesh.textured
    at = np.flatnonzero(np.all(np.isclose(mesh.vertices, [1, 0, 0]), axis=1))
    # corner (1, 0, 0) has two texture coordinates: two vertices at one position (a UV seam)
    assert sorted(map(tuple, np.round(mesh.uv[at], 3).tolist())) == [(0.75, 0.25), (0.75, 0.75)]
    top_right = at[np.isclose(mesh.uv[at, 1], 0.75)]
    assert np.allclose(sample(mesh.textures[0], mesh.uv[top_right]), [0, 1, 0], atol=1e-6)  # green texel


def test_the_real_scan_keeps_its_uvs_and_atlas():
    """The Bali mask (glTF, one 4096² JPEG atlas): its texture coordinates are trimesh's
    (v up), its atlas the JPEG decoded independently here, its vertex albedo near the texel
    under each vertex (the mean over a footprint of a few texels)."""
    import imagecodecs
    import trimesh

    path = shared(*MASK)
    mesh = load_mesh(path)
    image = imagecodecs.jpeg8_decode((path.parent / "Image_0.jpg").read_bytes())
    assert np.array_equal(mesh.textures[0].image, image[..., :3])
    assert mesh.textures[0].mime == "image/jpeg" and mesh.textures[0].encoded == (path.parent / "Image_0.jpg").read_bytes()
    uv = trimesh.load(str(path), force="mesh", process=False).visual.uv
    assert np.allclose(mesh.uv, uv, atol=1e-6)
    H, W = image.shape[:2]
    x = np.clip((uv[:, 0] % 1.0 * W).astype(int), 0, W - 1)
    y = np.clip(((1.0 - uv[:, 1] % 1.0) * H).astype(int), 0, H - 1)
    assert np.median(np.abs(mesh.albedo - linear(image[y, x, :3]))) < 4 / 255
    assert mesh.albedo.std(axis=0).min() > 0.02  # a coloured scan, not a flat grey


# -- bad input --------------------------------------------------------------------------------

def cli(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "meshprep", *map(str, args)], capture_output=True, text=True,
                          cwd=cwd, timeout=300)


def one_line_exit_2(r, *words):
    assert r.returncode == 2, (r.returncode, r.stderr)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    for w in words:
        assert w in lines[0], lines[0]


def test_missing_or_broken_atlases_exit_2_naming_the_file_and_write_nothing(tmp_path):
    # an MTL naming a missing image
    a = tmp_path / "a"
    a.mkdir()
    r = cli("buffers", two_material_obj(a, broken="gone.png"), "-o", tmp_path / "out_a")
    one_line_exit_2(r, "scan.mtl", "gone.png", "does not exist")
    # an OBJ naming a missing MTL: the geometry is read, the lost colour said in a warning
    b = tmp_path / "b"
    b.mkdir()
    two_material_obj(b).with_suffix(".mtl").unlink()
    r = cli("buffers", b / "scan.obj", "-o", tmp_path / "b_out")
    assert r.returncode == 0 and "scan.mtl does not exist" in r.stderr and "lost" in r.stderr, r.stderr
    # an atlas that is not an image
    c = tmp_path / "c"
    c.mkdir()
    two_material_obj(c)
    (c / "blue.png").write_bytes(b"\x89PNG\r\n\x1a\n this is not a png")
    one_line_exit_2(cli("buffers", c / "scan.obj", "-o", tmp_path / "out_c"), "blue.png", "does not decode")
    # a glTF whose base-colour image is missing
    folder = shared(*MASK).parent
    d = tmp_path / "d"
    d.mkdir()
    for name in (MASK[-1], MASK[-1].replace(".gltf", ".bin")):
        (d / name).write_bytes((folder / name).read_bytes())
    one_line_exit_2(cli("buffers", d / MASK[-1], "-o", tmp_path / "out_d"), MASK[-1], "Image_0.jpg")
    assert not any((tmp_path / f"out_{k}").exists() for k in "acd")


def test_nan_texture_coordinates_exit_2(tmp_path):
    two_material_obj(tmp_path)
    text = (tmp_path / "scan.obj").read_text().replace("vt 1 1\n", "vt nan 1\n")
    (tmp_path / "scan.obj").write_text(text)
    one_line_exit_2(cli("buffers", tmp_path / "scan.obj", "-o", tmp_path / "out"), "scan.obj", "NaN or infinite",
                    "texture coordinates")
    assert not (tmp_path / "out").exists()


def test_faces_mixing_textured_and_untextured_corners_are_refused():
    tex = Texture("t", np.zeros((2, 2, 3), np.uint8))
    V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]], float)
    F = np.array([[0, 1, 2], [1, 3, 2]])
    ok = Mesh(V, F, uv=np.zeros((4, 2)), material=[0, 0, 0, 0], textures=[tex])
    check_mesh(ok)
    with pytest.raises(MeshError, match="mix corners"):
        check_mesh(Mesh(V, F, uv=np.zeros((4, 2)), material=[0, 0, 0, -1], textures=[tex]))
    with pytest.raises(MeshError, match="NaN"):
        check_mesh(Mesh(V, F, uv=[[0, 0], [np.inf, 0], [0, 0], [0, 0]], material=[0] * 4, textures=[tex]))
    # coordinates outside [0, 1] are data (the atlas repeats)
    check_mesh(Mesh(V, F, uv=[[-3, 0], [7.5, 2], [0, 0], [0, 0]], material=[0] * 4, textures=[tex]))


# -- through every stage ----------------------------------------------------------------------

#: the real scan's scene: the mask read as a 220 m relief, a room 400 m south of it
SCENE = ROOT / "tests" / "data" / "textured_scan.toml"


def test_a_textured_scan_runs_through_every_stage_in_colour(mask_run):
    import imagecodecs

    from meshprep.formats.manifest import load_scene
    from meshprep.runtime.raster import render_albedo

    scene_path, run = mask_run
    scene = load_scene(scene_path)
    for stage in ("lod", "cull"):  # textured PLY between stages, the atlas beside it
        mesh = load_mesh(run / stage / f"{stage}.ply")
        assert mesh.textured and (run / stage / f"{stage}_atlas0.jpg").is_file()
    frame = imagecodecs.png_decode((run / "render" / "frame_1300.png").read_bytes())[..., :3].astype(float)
    albedo, cover = render_albedo(load_mesh(shared(*MASK), units="km"), scene.windows[0], scene.room.center,
                                  (1024, 768))
    # the frame's colours follow the atlas's: per pixel chroma (rgb / sum) correlates
    f = frame[cover] / np.maximum(frame[cover].sum(axis=1, keepdims=True), 1)
    a = albedo[cover].astype(float) / np.maximum(albedo[cover].sum(axis=1, keepdims=True), 1)
    lit = frame[cover].sum(axis=1) > 60
    for ch in range(3):
        assert np.corrcoef(f[lit, ch], a[lit, ch])[0, 1] > 0.8
    saturation = frame[cover].max(axis=1) - frame[cover].min(axis=1)
    assert saturation.mean() > 15, saturation.mean()  # a coloured picture, not a grey one (0 where grey)


def test_the_atlas_is_embedded_in_baked_glb_with_texcoords(mask_run):
    from meshprep.formats.gltf import read_glb

    _, run = mask_run
    data = (run / "bake" / "baked.glb").read_bytes()
    n = int.from_bytes(data[12:16], "little")
    doc = json.loads(data[20:20 + n])
    assert len(doc["images"]) == 1 and doc["images"][0]["mimeType"] == "image/jpeg"
    assert all("material" in p and "TEXCOORD_0" in p["attributes"] for m in doc["meshes"] for p in m["primitives"])
    # glTF multiplies COLOR_0 into the base-colour texture (the specification's "base color"):
    # a textured primitive carries none, or three.js, Blender and model-viewer apply the albedo twice
    assert not any("COLOR_0" in p["attributes"] for m in doc["meshes"] for p in m["primitives"])
    meshes = read_glb(run / "bake" / "baked.glb")
    jpeg = (shared(*MASK).parent / "Image_0.jpg").read_bytes()
    view = doc["bufferViews"][doc["images"][0]["bufferView"]]
    body = data[20 + n + 8:]
    assert body[view["byteOffset"]:view["byteOffset"] + view["byteLength"]] == jpeg  # the JPEG's own bytes
    assert all(m["texture"] is meshes[0]["texture"] for m in meshes)  # one atlas, decoded once
    from test_gltf import validate

    issues = validate(run / "bake" / "baked.glb")
    assert issues["numErrors"] == 0 and issues["numWarnings"] == 0, issues


def test_a_run_keeps_one_copy_of_an_atlas_on_disk(mask_run):
    """lod, cull and buffers each carry the scan's atlas beside their PLY or OBJ files: one
    file on disk (hard links to the first stage's copy), the later stages' reports say so;
    baked.glb embeds its own (the package stands alone)."""
    scene_path, run = mask_run
    atlases = [p for stage in ("lod", "cull", "buffers") for p in (run / stage).iterdir()
               if p.suffix in (".jpg", ".png") and "_atlas" in p.name]
    assert len(atlases) >= 3, atlases
    assert len({(p.stat().st_dev, p.stat().st_ino) for p in atlases}) == 1 and atlases[0].stat().st_nlink >= 3
    for stage in ("cull", "buffers"):
        linked = json.loads((run / stage / "report.json").read_text())["linked_files"]
        assert linked["files"] >= 1 and linked["bytes"] == atlases[0].stat().st_size


def test_glsl_and_the_cpu_reference_agree_on_a_textured_model(mask_run):
    """The GLSL runtime (vertex light, atlas in the fragment shader, an sRGB8 texture read
    trilinearly from its mip chain) against the CPU reference (numpy evaluator, the atlas's
    box-filtered levels read by numpy between the two levels the pixel's footprint gives),
    per pixel, at the automatic exposure and 2 stops over it. A GPU's level of detail is the
    GL specification's approximation of log2 of the footprint (section 8.14: "rho may be
    approximated"), and its filter weights have a few bits: the two agree on average and at
    the 99th percentile, not pixel for pixel (light above 1 magnifies the difference). Read
    without mipmaps, the GPU's picture misses these bounds (mean 1.8/255, p99 42/255)."""
    from meshprep.formats.manifest import load_scene
    from meshprep.runtime.evaluate import step_constants
    from meshprep.runtime.raster import render_package
    from meshprep.runtime.renderer import BakedPackage, Renderer

    scene_path, run = mask_run
    scene = load_scene(scene_path)
    pkg = BakedPackage.load(run / "bake")
    assert all(b["texture"] is not None for b in pkg.buffers)
    r = Renderer(pkg, (1024, 768), shadows="baked")  # the CPU reference's light is per vertex
    try:
        for hhmm, over, mean, p99 in (("13:00", 0.0, 0.75, 3), ("07:30", 2.0, 1.5, 6)):
            e = pkg.lapse["entries"][pkg.entry_at(hhmm)]
            c = step_constants(e, stops=e["exposure_stops"] + over)
            gl = r.frame(scene.windows[0], scene.room.center, c).astype(int)
            cpu, cover = render_package(pkg, c, scene.windows[0], scene.room.center, (1024, 768))
            d = np.abs(gl - cpu.astype(int))[cover]
            assert cover.mean() > 0.3
            assert d.mean() <= mean and np.percentile(d.max(axis=1), 99) <= p99, \
                (hhmm, d.mean(), np.percentile(d.max(axis=1), [99, 99.9]))
    finally:
        r.release()


def test_the_albedo_error_of_lod_and_cull_through_the_window(mask_run):
    """The full-resolution textured scan against the culled output, both drawn as albedo at
    1024x768 from the room's centre: mean absolute difference per channel <= 2/255, 99th
    percentile <= 16/255, over the pixels both cover; and seams stay welded (no crack:
    boundary edges by position, recomputed here)."""
    from meshprep.core.geometry import boundary_edges
    from meshprep.core.mesh import weld_arrays
    from meshprep.formats.manifest import load_scene
    from meshprep.runtime.raster import render_albedo

    scene_path, run = mask_run
    scene = load_scene(scene_path)
    full = load_mesh(shared(*MASK), units="km")
    out = load_mesh(run / "cull" / "cull.ply")
    a, ca = render_albedo(full, scene.windows[0], scene.room.center, (1024, 768))
    b, cb = render_albedo(out, scene.windows[0], scene.room.center, (1024, 768))
    both = ca & cb
    d = np.abs(a.astype(int) - b.astype(int))[both]
    assert both.sum() > 0.3 * both.size and (ca ^ cb).sum() < 1e-3 * both.sum()
    assert d.mean(axis=0).max() <= 2 and np.percentile(d, 99, axis=0).max() <= 16, (d.mean(axis=0), d.max())
    lod = load_mesh(run / "lod" / "lod.ply")
    assert lod.n_faces < full.n_faces

    def border(mesh):
        V, F, _ = weld_arrays(mesh.vertices.astype(np.float32), mesh.faces)
        return {tuple(sorted(map(tuple, V[e].tolist()))) for e in boundary_edges(F)}

    assert border(lod) <= border(full)  # every boundary of the output was one of the input


# -- synthetic atlases ------------------------------------------------------------------------

def test_synth_textures_the_facades_per_chunk_and_the_ground(tmp_path):
    """``synth --textures``: every chunk holding facade faces has one marble atlas (its texels
    the marble function on the facade plane, recomputed here), planar UVs in [0, 1], its
    facade faces on their own vertex copies at the very same positions (no crack); other
    faces keep their vertex colour; the ground has one atlas."""
    from meshprep.core.mesh import weld_arrays
    from meshprep.synthetic.temple import DEFAULT_ALBEDO, facade_mask, marble_colour

    r = cli("synth", tmp_path / "s", "--scale", "small", "--minutes", "180", "--textures", "--texel-mm", "40")
    assert r.returncode == 0, r.stderr
    facts = json.loads((tmp_path / "s" / "truth" / "scene.json").read_text())
    assert facts["textures"]["facade_texel_m"] == 0.04 and facts["textures"]["chunk_atlases"] > 0
    plain = tmp_path / "p"
    assert cli("synth", plain, "--scale", "small", "--minutes", "180").returncode == 0
    seen = 0
    for path in sorted((tmp_path / "s" / "temple").glob("chunk_*.ply")):
        mesh = load_mesh(path)
        ref = load_mesh(plain / "temple" / path.name)
        assert mesh.n_faces == ref.n_faces
        # the same surface: every position of the textured chunk is one of the plain chunk's
        assert len(weld_arrays(mesh.vertices, mesh.faces)[0]) == len(weld_arrays(ref.vertices, ref.faces)[0])
        on = facade_mask(ref.vertices)[ref.faces].all(axis=1)
        fm = mesh.face_material()
        assert np.array_equal(fm >= 0, on)
        if not on.any():
            assert not mesh.textured
            continue
        seen += 1
        assert len(mesh.textures) == 1
        tv = np.unique(mesh.faces[on])
        uv = mesh.uv[tv]
        assert uv.min() >= 0 and uv.max() <= 1
        P = mesh.vertices[tv].copy()
        P[:, 0] = mesh.vertices[tv, 0].mean()
        want = marble_colour(P)
        got = sample(mesh.textures[0], uv)
        assert np.median(np.abs(got - want)) < 0.03  # the 3 % texel noise, bilinear
        off = np.setdiff1d(np.unique(mesh.faces[~on]), tv) if (~on).any() else []
        if len(off):
            plain_colour = np.all(np.isclose(mesh.albedo[off], DEFAULT_ALBEDO, atol=1 / 255), axis=1)
            assert plain_colour.mean() > 0.5  # vertex colour kept off the facades (plain sides)
    assert seen == facts["textures"]["chunk_atlases"]
    ground = load_mesh(tmp_path / "s" / "ground.ply")
    assert ground.textured and len(ground.textures) == 1 and (tmp_path / "s" / "ground_atlas0.png").is_file()


def test_what_meshprep_does_not_apply_is_said(tmp_path, caplog):
    """A glTF base-colour texture with KHR_texture_transform is refused (the atlas would be
    misplaced); vertex colours that multiply a texture are dropped with a warning."""
    folder = shared(*MASK).parent
    doc = json.loads((folder / MASK[-1]).read_text())
    for name in (MASK[-1].replace(".gltf", ".bin"), "Image_0.jpg"):
        (tmp_path / name).write_bytes((folder / name).read_bytes())
    moved = json.loads(json.dumps(doc))
    moved["materials"][0]["pbrMetallicRoughness"]["baseColorTexture"]["extensions"] = {
        "KHR_texture_transform": {"offset": [0.5, 0.0]}}
    moved["extensionsUsed"] = moved.get("extensionsUsed", []) + ["KHR_texture_transform"]
    (tmp_path / "moved.gltf").write_text(json.dumps(moved))
    with pytest.raises(MeshError, match="KHR_texture_transform"):
        load_mesh(tmp_path / "moved.gltf")
    import trimesh

    mesh = trimesh.load(str(folder / MASK[-1]), force="mesh", process=False)
    mesh.visual.vertex_attributes["color"] = np.tile([255, 0, 0, 255], (len(mesh.vertices), 1)).astype(np.uint8)
    mesh.export(str(tmp_path / "tinted.glb"))
    with caplog.at_level("WARNING", logger="meshprep"):
        tinted = load_mesh(tmp_path / "tinted.glb")
    assert tinted.textured
    assert any("drops the vertex colours" in r.getMessage() for r in caplog.records), [r.getMessage() for r in caplog.records]


def test_factor_and_obj_output_survive_the_round_trip(tmp_path):
    """A textured mesh written as PLY keeps its atlases' base-colour factors (what the next
    stage reads is what it would get in memory); written as OBJ it is OBJ + MTL + atlases,
    read back textured with the same texture coordinates."""
    from meshprep.formats.meshio import ply_stored, write_mesh

    mesh = load_mesh(two_material_obj(tmp_path))
    mesh.textures[0].factor = np.array([0.5, 0.25, 1.0], np.float32)
    (tmp_path / "out").mkdir()
    write_mesh(tmp_path / "out" / "m.ply", mesh)
    back = load_mesh(tmp_path / "out" / "m.ply")
    assert [t.factor.tolist() for t in back.textures] == [t.factor.tolist() for t in ply_stored(mesh).textures]
    mesh.textures[0].factor = np.ones(3, np.float32)
    write_mesh(tmp_path / "out" / "m.obj", mesh)
    obj = load_mesh(tmp_path / "out" / "m.obj")
    assert obj.textured and len(obj.textures) == 2 and obj.n_faces == mesh.n_faces
    key = lambda m: sorted(map(tuple, np.round(np.hstack([m.vertices, m.uv]), 6).tolist()))  # noqa: E731
    assert key(obj) == key(mesh)
    assert {t.image.tobytes() for t in obj.textures} == {t.image.tobytes() for t in mesh.textures}


def test_metallic_and_roughness_are_kept_from_the_scan_into_the_package(tmp_path):
    """The mask's glTF material (metallicFactor 0, roughnessFactor 0.5, typed here from the
    file) read in; a PLY between stages keeps a material's factors per atlas; baked.glb's
    material writes them and reads them back."""
    from meshprep.formats.gltf import read_glb, write_glb
    from meshprep.formats.meshio import write_mesh

    mesh = load_mesh(shared(*MASK))
    assert [(t.metallic, t.roughness) for t in mesh.textures] == [(0.0, 0.5)]
    mesh.textures[0].metallic, mesh.textures[0].roughness = 0.75, 0.25
    write_mesh(tmp_path / "m.ply", mesh)
    back = load_mesh(tmp_path / "m.ply")
    assert [(t.metallic, t.roughness) for t in back.textures] == [(0.75, 0.25)]
    uv = np.stack([back.uv[:, 0], 1.0 - back.uv[:, 1]], axis=1).astype(np.float32)
    write_glb(tmp_path / "m.glb", [{"name": "m", "indices": back.faces, "texture": back.textures[0],
                                    "attributes": {"POSITION": back.vertices, "TEXCOORD_0": uv}}])
    glb = read_glb(tmp_path / "m.glb")
    assert (glb[0]["texture"].metallic, glb[0]["texture"].roughness) == (0.75, 0.25)


def test_the_run_cache_and_the_overlap_check_see_the_atlases():
    """A scene's files include what its meshes name (atlases, MTL libraries, glTF buffers):
    an edited atlas is a new input to the run's cache."""
    from meshprep.formats.manifest import load_scene
    from meshprep.pipelines.artefacts import scene_files

    shared(*MASK)
    files = {p.name for p in scene_files(load_scene(SCENE), "chunks")}
    assert {MASK[-1], MASK[-1].replace(".gltf", ".bin"), "Image_0.jpg"} <= files


def test_buffers_write_an_atlas_once_for_the_folder(tmp_path):
    """The mask cut into buffers: one atlas file in the folder (its JPEG's own bytes) that every
    buffer's MTL names, not a copy per buffer; each buffer OBJ reads back textured."""
    out = tmp_path / "b"
    r = cli("buffers", shared(*MASK), "-o", out)
    assert r.returncode == 0, r.stderr
    objs = sorted(out.glob("buffer_*.obj"))
    assert len(objs) > 1
    images = sorted(p.name for p in out.iterdir() if p.suffix in (".jpg", ".png") and p.name != "buffers.png")
    assert images == ["buffers_atlas0.jpg"]
    assert (out / images[0]).read_bytes() == (shared(*MASK).parent / "Image_0.jpg").read_bytes()
    for obj in objs:
        assert "map_Kd buffers_atlas0.jpg" in obj.with_suffix(".mtl").read_text()
        assert load_mesh(obj).textured
