"""The stage registry: one record per stage generates the commands, ``meshprep run``'s
options, its cache keys and its report; parameters are checked in one place; artefacts are
handed on as stored; a run calls each stage once."""

import json

import numpy as np
import pytest
from click.testing import CliRunner

from meshprep.cli import build_cli
from meshprep.core.mesh import Mesh
from meshprep.infra.errors import InputError
from meshprep.pipelines import artefacts
from meshprep.pipelines.registry import Param, run_params, stage_key
from meshprep.pipelines.run import CODE_VERSION, run_pipeline, stage_params
from meshprep.pipelines.stages import REGISTRY

CHEAP = dict(random_rays=200_000, validate=2, pixel_stride=8, transfer_rays=16, bounces=1, times=("12:00",),
             size="128x96", timelapse=False)


def help_of(cli, *args):
    r = CliRunner().invoke(cli, [*args, "--help"])
    assert r.exit_code == 0, r.output
    return r.output


def test_a_new_parameter_reaches_the_help_the_run_options_and_the_cache_key(monkeypatch):
    knob = Param("frobnicate", int, 3, "How hard to frobnicate", unit="frobs", low=0)
    registry = dict(REGISTRY)
    registry["cull"] = REGISTRY["cull"].with_params(knob)
    cli = build_cli(registry)
    text = help_of(cli, "cull")
    assert "--frobnicate N" in text and "How hard to frobnicate [frobs; >= 0; default 3]" in text
    assert "--frobnicate" in help_of(cli, "run")
    assert "--frobnicate" not in help_of(build_cli(), "cull") + help_of(build_cli(), "run")
    # run's option reaches the run with the parameter's name
    seen = {}
    monkeypatch.setattr("meshprep.pipelines.run.run_pipeline", lambda *a, **kw: seen.update(kw) or
                        {"stages": [], "seconds": 0.0})
    r = CliRunner().invoke(cli, ["run", "scene.toml", "-o", "out", "--frobnicate", "7"])
    assert r.exit_code == 0, r.output
    assert seen["frobnicate"] == 7 and seen["registry"] is registry
    # the cache key covers it: another value, another key; every other stage's key unchanged
    base = stage_params(registry, {})
    other = stage_params(registry, {"frobnicate": 4})
    assert base["cull"]["frobnicate"] == 3 and other["cull"]["frobnicate"] == 4
    sources = {"mesh": "lod-key", "scene": "manifest-digest"}
    assert (stage_key(registry["cull"], base["cull"], sources, CODE_VERSION)
            != stage_key(registry["cull"], other["cull"], sources, CODE_VERSION))
    assert base["lod"] == other["lod"]
    # and it is checked as any other: from Python and from the command line
    with pytest.raises(InputError, match="--frobnicate must be >= 0 frobs, got -1"):
        stage_params(registry, {"frobnicate": -1})
    with pytest.raises(InputError, match="--frobnicate"):
        registry["cull"].resolve({"frobnicate": -2})


def test_the_thread_count_is_not_part_of_the_cache_key():
    stage = REGISTRY["bake"]
    a = stage_key(stage, stage.resolve({"threads": 1}), {"mesh": "k"}, CODE_VERSION)
    b = stage_key(stage, stage.resolve({"threads": 2}), {"mesh": "k"}, CODE_VERSION)
    c = stage_key(stage, stage.resolve({"bounces": 2}), {"mesh": "k"}, CODE_VERSION)
    d = stage_key(stage, stage.resolve({}), {"mesh": "another"}, CODE_VERSION)
    assert a == b and len({a, c, d}) == 3


def test_parameters_are_checked_for_python_calls_too():
    cull = REGISTRY["cull"]
    with pytest.raises(InputError, match="--random-rays .or --rays. must be >= 0 rays, got -5"):
        cull({"mesh": Mesh(np.eye(3), [[0, 1, 2]]), "scene": object()}, random_rays=-5)
    with pytest.raises(TypeError, match="unexpected parameter"):
        cull.resolve({"rayz": 5})
    with pytest.raises(InputError, match="--order must be one of 1, 2, got 3"):
        REGISTRY["sky"].resolve({"order": 3})
    with pytest.raises(InputError, match="--ring must be a whole number"):
        cull.resolve({"ring": 1.5})
    with pytest.raises(InputError, match="--ring must be finite"):
        cull.resolve({"ring": float("nan")})
    with pytest.raises(InputError, match="--pixel-error must be finite"):
        REGISTRY["lod"].resolve({"pixel_error": float("inf")})
    assert cull.resolve({"ring": "2"})["ring"] == 2  # text, as the command line gives it
    assert REGISTRY["render"].resolve({"times": "07:30, 12:00"})["times"] == ("07:30", "12:00")
    with pytest.raises(InputError, match="HH:MM"):
        REGISTRY["render"].resolve({"times": ("25:00",)})
    with pytest.raises(TypeError, match="unexpected option"):
        stage_params(REGISTRY, {"cull_rays": 5})  # run's options go by parameter name


def test_the_registry_is_consistent():
    table = run_params(REGISTRY)  # raises on two parameters with one spelling
    flags = [flag for flag, _, _ in table]
    assert len(flags) == len(set(flags))
    shared = {flag: stages for flag, _, stages in table if len(stages) > 1}
    assert shared["--seed"] == ["cull", "bake"] and shared["--threads"] == ["split", "lod", "cull", "refine", "bake"]
    names = list(REGISTRY)
    for stage in REGISTRY.values():
        assert len({p.name for p in stage.params}) == len(stage.params), stage.name
        for port in stage.takes + stage.writes:
            assert port.kind in artefacts.KINDS, (stage.name, port.name)
        for port in stage.takes:
            if port.upstream_stage:
                up = REGISTRY[port.upstream_stage]
                made = artefacts.KINDS[up.output(port.upstream.split(".")[1]).kind]
                assert made.load is artefacts.KINDS[port.kind].load, (stage.name, port.name)  # read alike
                if stage.in_run:  # a run stage's inputs come from earlier run stages
                    assert up.in_run and names.index(up.name) < names.index(stage.name), (stage.name, port.name)
            elif port.upstream and port.upstream != "scene":
                assert port.upstream.split(".")[1] in artefacts.SCENE_PARTS
            for name in port.expose:
                REGISTRY[port.upstream_stage].param(name)
        if stage.in_run:
            for port in stage.writes:
                assert port.file is not None, (stage.name, port.name)


@pytest.mark.parametrize("double", [None, True])
@pytest.mark.parametrize("offset", [0.0, 4.2e6])
def test_a_stored_mesh_is_what_reading_its_file_gives(tmp_path, rng, double, offset):
    V = rng.random((50, 3)) * 10 + offset
    F = rng.integers(0, 50, (60, 3))
    mesh = Mesh(V, F, rng.random((50, 3)).astype(np.float32))
    kind = "mesh64" if double else "mesh"
    stored = artefacts.KINDS[kind].save(mesh, tmp_path / "m.ply")
    back = artefacts.KINDS[kind].load(tmp_path / "m.ply")
    assert np.array_equal(stored.vertices, back.vertices) and np.array_equal(stored.faces, back.faces)
    assert np.array_equal(stored.albedo, back.albedo)
    assert np.array_equal(artefacts.KINDS[kind].as_stored(mesh).vertices, back.vertices)
    # float32 rounding is what the file does, not the stored form's invention
    exact = double or offset > 1e4
    assert np.array_equal(back.vertices, V) == bool(exact)


def test_a_run_calls_each_stage_once_and_hands_its_artefacts_on(small_scene, tmp_path, monkeypatch):
    """``meshprep run`` on the small scene: each stage function once; split, the sky's probe
    analysis and the buffer cutting once each too (lod used to split again, bake to run the
    sky and the buffers again)."""
    from dataclasses import replace

    import meshprep.lod.stream as stream_mod
    import meshprep.pipelines.bake as bake_mod
    import meshprep.pipelines.buffers as buffers_mod
    import meshprep.pipelines.lod as lod_mod
    import meshprep.pipelines.sky as sky_mod
    import meshprep.pipelines.split as split_mod

    calls = {}

    def counted(name, fn):
        def wrapper(*args, **kwargs):
            calls[name] = calls.get(name, 0) + 1
            return fn(*args, **kwargs)
        return wrapper

    registry = {name: replace(s, function=counted(name, s.function)) for name, s in REGISTRY.items()}
    for mod, attr in [(split_mod, "repair_filler"), (sky_mod, "analyse_probes"), (buffers_mod, "make_buffers"),
                      (lod_mod, "lod"), (stream_mod, "lod_streamed"), (bake_mod, "shadow_bits")]:
        monkeypatch.setattr(mod, attr, counted(f"{attr}()", getattr(mod, attr)))
    folder, _ = small_scene
    rep = run_pipeline(folder / "scene.toml", tmp_path / "run", registry=registry, **CHEAP)
    run_stages = [s.name for s in REGISTRY.values() if s.in_run and s.when is None]  # refine: with --refine
    assert [s["stage"] for s in rep["stages"]] == run_stages and not (tmp_path / "run" / "refine").exists()
    assert calls == {**{name: 1 for name in run_stages}, "repair_filler()": 1, "analyse_probes()": 1,
                     "make_buffers()": 1, "lod_streamed()": 1, "shadow_bits()": 1}, calls  # lod streams by default
    # bake laid its vertices out in the buffers stage's buffers, and took the sky stage's table
    out = tmp_path / "run"
    # (the sky stage's table, each entry given the weights of the bounced sunlight, bake's default)
    baked, sky = (json.loads((out / d / "lapse.json").read_text()) for d in ("bake", "sky"))
    assert all(len(e.pop("sun_bounce_weights")) == 4 for e in baked["entries"]) and baked == sky
    from meshprep.formats.gltf import read_glb

    ours = read_glb(out / "bake" / "baked.glb")
    theirs = read_glb(out / "buffers" / "buffers.glb")
    assert [m["name"] for m in ours] == [m["name"] for m in theirs]
    for a, b in zip(ours, theirs):
        assert np.array_equal(a["indices"], b["indices"])
        assert np.array_equal(a["attributes"]["POSITION"], b["attributes"]["POSITION"])
    # the report lists every stage's options, as the run used them
    saved = json.loads((out / "run_report.json").read_text())
    assert saved["options"]["cull"]["random_rays"] == 200_000 and saved["options"]["bake"]["bounces"] == 1
    # a second run from the cache calls nothing
    calls.clear()
    rep = run_pipeline(folder / "scene.toml", out, registry=registry, **CHEAP)
    assert calls == {} and not any(s["ran"] for s in rep["stages"])
    # a bake option: bake and render run again, on artefacts read from the cached folders
    run_pipeline(folder / "scene.toml", out, registry=registry, **{**CHEAP, "bounces": 2})
    assert calls == {"bake": 1, "render": 1, "shadow_bits()": 1}, calls
    # ... and they write what a fresh run handing everything on from memory writes
    fresh = tmp_path / "fresh"
    run_pipeline(folder / "scene.toml", fresh, **{**CHEAP, "bounces": 2})
    for name in ("bake/baked.glb", "bake/shadow_uint32.npz", "bake/baked_view.png", "render/frame_1200.png"):
        assert (out / name).read_bytes() == (fresh / name).read_bytes(), name
    # --refine: refine runs between cull and buffers; buffers cut its mesh, bake bakes those buffers
    calls.clear()
    rep = run_pipeline(folder / "scene.toml", out, registry=registry, **{**CHEAP, "bounces": 2, "refine": True})
    assert [s["stage"] for s in rep["stages"] if s["ran"]] == ["refine", "buffers", "bake", "render"]
    assert calls == {"refine": 1, "buffers": 1, "bake": 1, "render": 1, "make_buffers()": 1, "shadow_bits()": 1}, calls
    refined = {s["stage"]: s["report"] for s in rep["stages"]}
    assert refined["refine"]["triangles_added"] > 0
    assert refined["buffers"]["input_triangles"] == refined["refine"]["output_triangles"] \
        == refined["bake"]["input_triangles"] > refined["cull"]["output_triangles"]
    ours, theirs = read_glb(out / "bake" / "baked.glb"), read_glb(out / "buffers" / "buffers.glb")
    assert [len(m["indices"]) for m in ours] == [len(m["indices"]) for m in theirs]  # bake cut nothing again
    # and without it again: refine's folder goes, buffers and bake take cull's mesh as before
    rep = run_pipeline(folder / "scene.toml", out, registry=registry, **{**CHEAP, "bounces": 2})
    assert not (out / "refine").exists() and "refine" not in [s["stage"] for s in rep["stages"]]
    for name in ("bake/baked.glb", "render/frame_1200.png"):
        assert (out / name).read_bytes() == (fresh / name).read_bytes(), name


def test_threads_change_nothing_but_the_time(small_scene):
    """cull with 1 and 2 threads keeps the same faces (and counts the same hits); bake's
    shadow bits and transfer are the same bits."""
    from meshprep.bake.shadows import shadow_bits
    from meshprep.bake.transfer import sh_transfer
    from meshprep.core.mesh import concatenate
    from meshprep.core.normals import vertex_normals
    from meshprep.core.rays import EmbreeRays
    from meshprep.cull import cull
    from meshprep.formats.manifest import load_scene

    folder, _ = small_scene
    scene = load_scene(folder / "scene.toml")
    chunks, ground, _ = artefacts.load_scene_meshes(scene)
    mesh = concatenate([chunks, ground])
    one = cull(mesh, scene.room, scene.windows, random_rays=1_000_000, seed=5, threads=1)
    two = cull(mesh, scene.room, scene.windows, random_rays=1_000_000, seed=5, threads=2)
    assert one.report["sampling"]["threads"] == 1 and two.report["sampling"]["threads"] == 2
    assert np.array_equal(one.kept, two.kept) and np.array_equal(one.hits, two.hits)
    assert one.report["sampling"]["rays"] == two.report["sampling"]["rays"]
    runtime, _, _ = mesh.submesh(two.kept)
    N = vertex_normals(runtime.vertices, runtime.faces)
    lapse = json.loads(json.dumps(artefacts.KINDS["lapse"].as_stored(
        REGISTRY["sky"]({"scene": scene, "probes": artefacts.scene_part(scene, "probes")})[0]["lapse"])))
    steps = np.array([e["sun_direction_enu"] for e in lapse["entries"][::2]])
    results = []
    for threads in (1, 2):
        occ = EmbreeRays([chunks, ground], threads)
        rec = EmbreeRays([runtime], threads)
        bits, rep = shadow_bits(runtime.vertices, N, steps, occ)
        T, _ = sh_transfer(runtime.vertices, N, runtime.faces, runtime.albedo, rec, 1, 16, 2, seed=3)
        results.append((np.packbits(bits), T, rep["shadow_rays"]))
        occ.close()
        rec.close()
    assert np.array_equal(results[0][0], results[1][0]) and np.array_equal(results[0][1], results[1][1])
    assert results[0][2] == results[1][2] > 0


def test_peak_memory_sees_an_allocation_that_is_gone_by_the_end():
    import time

    from meshprep.infra.memory import PeakMemory, resident_bytes

    if resident_bytes() is None:
        pytest.skip("no /proc/self/statm on this system")
    with PeakMemory(interval=0.01) as quiet:
        time.sleep(0.05)
    with PeakMemory(interval=0.01) as busy:
        big = np.ones(200_000_000 // 8)  # 200 MB, touched
        time.sleep(0.1)
        del big
    assert busy.mb - quiet.mb > 150, (busy.mb, quiet.mb)
    assert resident_bytes() / 1e6 < busy.mb - 150  # gone again: only the sampler saw it
