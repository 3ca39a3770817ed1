import csv
import hashlib
import json

import numpy as np
import pytest

from meshprep.core.mesh import concatenate
from meshprep.formats.manifest import load_scene
from meshprep.formats.meshio import load_mesh
from meshprep.synthetic.scales import SCALES


def _digest(folder):
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def _sun_table(out):
    with open(out / "sky" / "sun_truth.csv") as fh:
        return list(csv.DictReader(fh))


def test_small_scene_triangle_counts_and_time(small_scene):
    out, report = small_scene
    target = SCALES["small"].temple_triangles
    assert 0.8 * target <= report["temple_triangles"] <= 1.2 * target
    assert report["seconds"] <= 20.0
    scene = load_scene(out / "scene.toml")
    total = sum(load_mesh(p).n_faces for p in scene.model.chunks)
    assert total == report["temple_triangles"]


def test_determinism_same_seed_same_bytes(small_scene, tmp_path):
    from meshprep.pipelines.command import synth

    out, _ = small_scene
    synth(tmp_path / "again", "small", 0)
    assert _digest(out) == _digest(tmp_path / "again")


def test_other_seed_other_scene(small_scene, tmp_path):
    from meshprep.pipelines.command import synth

    out, _ = small_scene
    synth(tmp_path / "seed1", "small", 1)
    a, b = _digest(out), _digest(tmp_path / "seed1")
    assert a.keys() - {"scene.toml"} and a["ground.ply"] != b["ground.ply"]


def test_chunks_partition_the_temple(small_scene):
    from meshprep.synthetic.scene import make_geometry

    out, _ = small_scene
    temple, *_ = make_geometry("small", 0)
    scene = load_scene(out / "scene.toml")
    chunks = [load_mesh(p) for p in scene.model.chunks]
    assert len(chunks) > 4

    def face_keys(mesh):
        tri = np.round(mesh.vertices[mesh.faces].astype(np.float32).astype(np.float64), 4)  # PLY float32
        return np.sort(tri.reshape(len(tri), -1).view([("", tri.dtype)] * 9).ravel())

    joined = np.concatenate([face_keys(c) for c in chunks])
    joined.sort()
    assert len(joined) == temple.n_faces  # none lost, none duplicated
    assert np.array_equal(joined, face_keys(temple))
    # each chunk lies in its own voxel (by face centroid)
    facts = json.loads((out / "truth" / "scene.json").read_text())
    size = facts["chunks"]["voxel_m"]
    cells = [{tuple(x) for x in np.floor((c.triangles().mean(1) - temple.bounds()[0] + 1e-3) / size).astype(int)}
             for c in chunks]
    assert all(len(c) == 1 for c in cells) and len({next(iter(c)) for c in cells}) == len(chunks)


def test_temple_has_parthenon_proportions(small_scene):
    out, _ = small_scene
    scene = load_scene(out / "scene.toml")
    temple = concatenate([load_mesh(p) for p in scene.model.chunks])
    lo, hi = temple.bounds()
    size = hi - lo
    # stylobate 69.5 x 30.9 plus two treads of 0.7 m each side; cornice overhang inside that
    assert size[0] == pytest.approx(69.5 + 2.8, abs=0.1) and size[1] == pytest.approx(30.9 + 2.8, abs=0.1)
    assert 18.0 < size[2] < 20.0  # pediment apex
    # facades have varied marble albedo; the long sides one plain colour
    east = temple.vertices[:, 0] > 33
    mid = np.abs(temple.vertices[:, 0]) < 20
    assert temple.albedo[east].std(0).max() > 0.02
    assert np.ptp(temple.albedo[mid], axis=0).max() == 0
    facts = json.loads((out / "truth" / "scene.json").read_text())
    assert len(facts["temple"]["holes"]) == SCALES["small"].holes
    assert all(h["faces_removed"] > 0 for h in facts["temple"]["holes"])


def test_filler_has_huge_triangles_and_defects(small_scene):
    out, _ = small_scene
    filler = load_mesh(out / "filler.ply")
    tri = filler.triangles()
    edges = np.linalg.norm(tri - np.roll(tri, 1, axis=1), axis=2)
    assert edges.max() > 3.0  # metres long
    facts = json.loads((out / "truth" / "scene.json").read_text())
    labels = np.array(facts["filler"]["face_label"])
    assert len(labels) == filler.n_faces
    names = facts["filler"]["labels"]
    assert {names[i] for i in np.unique(labels)} == set(names)
    # the two blocks intersect: an independent check with pymeshlab
    import pymeshlab

    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(filler.vertices, filler.faces))
    ms.compute_selection_by_self_intersections_per_face()
    assert ms.current_mesh().selected_face_number() > 0


def test_sun_agrees_with_pvlib_and_astronomy(small_scene):
    import pandas as pd
    import pvlib

    out, _ = small_scene
    rows = _sun_table(out)
    times = pd.DatetimeIndex([r["time"] for r in rows])
    # refraction for the site's standard pressure, as the manifest's elevation implies
    ref = pvlib.solarposition.spa_python(times, 37.9715, 23.7267, altitude=150.0,
                                         pressure=pvlib.atmosphere.alt2pres(150.0))
    az = np.array([float(r["azimuth_deg"]) for r in rows])
    el = np.array([float(r["elevation_deg"]) for r in rows])
    assert np.allclose(az, ref["azimuth"].to_numpy(), atol=1e-4)
    assert np.allclose(el, ref["apparent_elevation"].to_numpy(), atol=1e-4)
    d = np.array([[float(r[k]) for k in ("dir_x", "dir_y", "dir_z")] for r in rows])
    assert np.allclose(np.linalg.norm(d, axis=1), 1)
    # the sun rises in the north-east and sets in the north-west at the June solstice
    up = el > 0
    assert d[up][0, 0] > 0 and d[up][0, 1] > 0 and d[up][-1, 0] < 0 and d[up][-1, 1] > 0
    # noon elevation: 90 - latitude + declination (23.44 deg at the solstice)
    fine = pd.date_range("2026-06-21 12:30", "2026-06-21 14:30", freq="1min", tz="Europe/Athens")
    noon = pvlib.solarposition.spa_python(fine, 37.9715, 23.7267)["elevation"].max()
    assert noon == pytest.approx(90 - 37.9715 + 23.44, abs=0.05)
    assert el.max() <= noon + 0.02
    assert el[0] < -3 and el[-1] < -3  # from before sunrise to after sunset


def test_sun_in_images_where_the_table_says(small_scene):
    from meshprep.formats.probes import (
        equirect_directions,
        equirect_solid_angles,
        read_hdr,
    )

    out, _ = small_scene
    rows = _sun_table(out)
    checked = 0
    for r in rows:
        if float(r["elevation_deg"]) < 3 or float(r["cloud_transmittance"]) < 0.5:
            continue
        image = read_hdr(out / "sky" / r["file"])
        H, W = image.shape[:2]
        d, omega = equirect_directions(W, H), equirect_solid_angles(W, H)
        lum = image @ np.array([0.2126, 0.7152, 0.0722])
        sun = lum > 0.05 * lum.max()
        centroid = (d[sun] * (lum[sun] * omega[sun])[:, None]).sum(0)
        centroid /= np.linalg.norm(centroid)
        truth = np.array([float(r[k]) for k in ("dir_x", "dir_y", "dir_z")])
        assert np.degrees(np.arccos(np.clip(centroid @ truth, -1, 1))) < 360.0 / W
        # the disc's pixels, less the sky behind them (median of a ring around the sun)
        cos_t = d @ truth
        near = cos_t > np.cos(np.radians(1.5 * 360.0 / W))
        ring = (cos_t < np.cos(np.radians(2.5 * 360.0 / W))) & (cos_t > np.cos(np.radians(4 * 360.0 / W)))
        sky = np.median(image[ring], axis=0)
        e = ((image[near] - sky) * omega[near][:, None]).sum(0)
        irr = np.array([float(r[k]) for k in ("irradiance_r", "irradiance_g", "irradiance_b")])
        # RGBE shares one exponent per pixel: weak channels are quantised relative to the strongest
        assert np.all(np.abs(e - irr) <= 0.03 * irr.max()), (r["file"], e, irr)
        checked += 1
    assert checked > 20


def test_clouds_sometimes_cover_the_sun(small_scene):
    out, report = small_scene
    rows = _sun_table(out)
    day = [r for r in rows if float(r["elevation_deg"]) > 10]
    covered = [r for r in day if float(r["cloud_transmittance"]) < 0.5]
    assert 1 <= len(covered) <= len(day) // 2
    for r in covered:
        clear = float(r["clear_irradiance_g"])
        assert float(r["irradiance_g"]) == pytest.approx(clear * float(r["cloud_transmittance"]), rel=1e-6)


def test_windows_see_the_temple(small_scene):
    """Rays from the room's centre through each window's centre hit the temple first."""
    from embreex import rtcore_scene
    from embreex.mesh_construction import TriangleMesh

    out, _ = small_scene
    scene = load_scene(out / "scene.toml")
    temple = concatenate([load_mesh(p) for p in scene.model.chunks])
    ground = load_mesh(scene.model.ground)
    centre = scene.room.center
    rt = rtcore_scene.EmbreeScene()
    TriangleMesh(rt, (temple.vertices - centre).astype(np.float32), temple.faces.astype(np.int32))
    TriangleMesh(rt, (ground.vertices - centre).astype(np.float32), ground.faces.astype(np.int32))
    dirs = np.array([w.center - centre for w in scene.windows])
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    hit = rt.run(np.zeros_like(dirs, dtype=np.float32), dirs.astype(np.float32), query="INTERSECT", output=1)
    assert list(hit["geomID"]) == [0] * len(scene.windows)
    assert np.all(hit["tfar"] > 40) and np.all(hit["tfar"] < 150)  # at a distance that conveys its size
    scene.check_windows_face(temple.bounds())


def test_manifest_of_synthetic_scene(small_scene):
    out, report = small_scene
    scene = load_scene(out / "scene.toml")
    assert len(scene.sky.probes) == report["sky_images"] == len(scene.sky.times)
    assert scene.site.timezone == "Europe/Athens"
    assert len(scene.windows) == 2 and all(w.pixels == (1024, 768) for w in scene.windows)
    assert scene.room.size.prod() < 60  # a few cubic metres
    assert scene.room.center[0] < -36 and scene.room.center[1] > 17  # west of the temple, offset north


def _numpy_value_noise(points, seed=0):
    """The numpy value noise the compiled one replaced (a reference: splitmix64 hash of the
    lattice corners, quintic fade, trilinear blend)."""
    m1, m2, m3 = np.uint64(0x9E3779B97F4A7C15), np.uint64(0xBF58476D1CE4E5B9), np.uint64(0x94D049BB133111EB)

    def hash_(ix, iy, iz):
        with np.errstate(over="ignore"):
            h = (ix.astype(np.int64).astype(np.uint64) * m1 ^ iy.astype(np.int64).astype(np.uint64) * m2
                 ^ iz.astype(np.int64).astype(np.uint64) * m3 ^ np.uint64(seed) * np.uint64(0xD6E8FEB86659FD93))
            h ^= h >> np.uint64(30)
            h *= m2
            h ^= h >> np.uint64(27)
            h *= m3
            h ^= h >> np.uint64(31)
        return (h >> np.uint64(11)).astype(np.float64) / float(1 << 53)

    p = np.asarray(points, dtype=np.float64)
    if p.shape[-1] == 2:
        p = np.concatenate([p, np.zeros(p.shape[:-1] + (1,))], axis=-1)
    i0 = np.floor(p)
    f = p - i0
    w = f * f * f * (f * (f * 6 - 15) + 10)
    i0 = i0.astype(np.int64)
    out = np.zeros(p.shape[:-1])
    for dx in (0, 1):
        wx = w[..., 0] if dx else 1 - w[..., 0]
        for dy in (0, 1):
            wy = w[..., 1] if dy else 1 - w[..., 1]
            for dz in (0, 1):
                wz = w[..., 2] if dz else 1 - w[..., 2]
                out += wx * wy * wz * hash_(i0[..., 0] + dx, i0[..., 1] + dy, i0[..., 2] + dz)
    return out * 2.0 - 1.0


def test_the_compiled_noise_is_the_numpy_noise_to_the_bit():
    """The synthetic scene's noise, compiled, gives the bits the numpy expression gave (so the
    scene's files do not change): 2-D and 3-D points, negative and large coordinates, seeds."""
    from meshprep.synthetic.noise import value_noise

    rng = np.random.default_rng(3)
    for shape, scale in (((5000, 2), 100.0), ((2000, 3), 1e4), ((7, 11, 3), 3.0)):
        p = (rng.random(shape) - 0.5) * scale
        for seed in (0, 31, 7919 * 4 + 101):
            assert np.array_equal(value_noise(p, seed), _numpy_value_noise(p, seed))
