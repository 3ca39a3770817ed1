"""bake's shadow rays on a Dask cluster (meshprep/infra/cluster.py, meshprep/bake/tasks.py): the same bits as the single
process, a worker killed mid-stage changes nothing, an unreachable scheduler is one line."""

import os
import signal
import time

import numpy as np
import pytest
from distributed.diagnostics.plugin import SchedulerPlugin

from meshprep.bake import tasks as bake_tasks
from meshprep.infra.errors import InputError
from meshprep.lod.tasks import PieceTasks


@pytest.fixture(scope="module")
def occluders(small_scene):
    from meshprep.core.mesh import concatenate
    from meshprep.formats.manifest import load_scene
    from meshprep.formats.meshio import load_mesh

    folder, _ = small_scene
    scene = load_scene(folder / "scene.toml")
    chunks = concatenate([load_mesh(p) for p in scene.model.chunks], name="chunks")
    ground, filler = load_mesh(scene.model.ground), load_mesh(scene.model.filler)
    return chunks, ground, filler


def receivers(chunks):
    from meshprep.core.normals import vertex_normals

    N = vertex_normals(chunks.vertices, chunks.faces)
    rng = np.random.default_rng(2)
    pick = np.sort(rng.choice(chunks.n_verts, 30_000, replace=False))
    theta = np.linspace(0.1, np.pi - 0.1, 23)
    L = np.stack([np.cos(theta) * 0.3, np.cos(theta), np.sin(theta) - 0.05], axis=1)  # two below the horizon
    L /= np.linalg.norm(L, axis=1, keepdims=True)
    return chunks.vertices[pick], N[pick], L


def single(occluders, V, N, L):
    from meshprep.bake.shadows import shadow_bits
    from meshprep.core.rays import EmbreeRays

    rays = EmbreeRays(list(occluders), threads=1)
    try:
        return shadow_bits(V, N, L, rays)
    finally:
        rays.close()


# -- a worker killed while it runs the stage's tasks -----------------------------------------------

class _Runs(SchedulerPlugin):
    """A scheduler plugin: the transitions of each task of the named functions, as (state,
    worker): the worker it is sent to as it goes to processing, the one holding it as it goes
    to memory (else None)."""

    name = "meshprep-test-runs"

    def __init__(self, scheduler, names):
        self.scheduler, self.prefixes, self.runs = scheduler, tuple(f"{n}-" for n in names), {}

    def transition(self, key, start, finish, *args, **kwargs):
        if not str(key).startswith(self.prefixes):
            return
        ts = self.scheduler.tasks.get(key)
        worker = None
        if ts is not None and finish == "processing" and ts.processing_on is not None:
            worker = ts.processing_on.address
        elif ts is not None and finish == "memory" and ts.who_has:
            worker = next(iter(ts.who_has)).address
        self.runs.setdefault(key, []).append((finish, worker))


def _watch(names, dask_scheduler):
    dask_scheduler.add_plugin(_Runs(dask_scheduler, names), name=_Runs.name)


def _kill_a_busy_worker(names, dask_scheduler):
    """On the scheduler, between two of its events: the process of a worker that has tasks of the
    named functions in processing killed; (its address, those keys), or None where no worker has."""
    prefixes = tuple(f"{n}-" for n in names)
    for ws in dask_scheduler.workers.values():
        keys = sorted(str(ts.key) for ts in ws.processing if str(ts.key).startswith(prefixes))
        if keys:
            os.kill(ws.pid, signal.SIGKILL)
            return ws.address, keys
    return None


def _runs(dask_scheduler):
    return dask_scheduler.plugins[_Runs.name].runs


class KillABusyWorker:
    """A stage's progress callback: at the first call where a worker is processing tasks of the
    named functions (the stage's), that worker's process is killed and the keys it held kept
    (``lost``); :meth:`check` asserts that each of them ran again on another worker and completed
    there. ``calls``: how many times the stage called it."""

    def __init__(self, client, *names):
        self.client, self.names = client, names
        self.victim, self.lost, self.calls = None, [], 0
        client.run_on_scheduler(_watch, names)

    def __call__(self, *_):
        self.calls += 1
        if self.victim is None:
            hit = self.client.run_on_scheduler(_kill_a_busy_worker, self.names)
            if hit is not None:
                self.victim, self.lost = hit

    def check(self):
        assert self.lost, f"no worker was killed while it processed tasks of {self.names}"
        runs = self.client.run_on_scheduler(_runs)
        for key in self.lost:
            story = runs.get(key, [])
            assert ("processing", self.victim) in story, f"{key} never ran on {self.victim}: {story}"
            after = story[story.index(("processing", self.victim)) + 1:]
            done = [w for state, w in after if state == "memory" and w != self.victim]
            again = [w for state, w in after if state == "processing" and w != self.victim]
            assert done and done[-1] in again, f"{key}, lost with {self.victim}, did not run again elsewhere: {story}"


def test_a_local_cluster_gives_the_single_process_bits(occluders):
    from meshprep.infra import cluster

    V, N, L = receivers(occluders[0])
    want, rep = single(occluders, V, N, L)
    with cluster.Cluster("local:2") as c:
        got, crep = bake_tasks.shadow_bits(c, V, N, L, list(occluders), block=4000)
    assert np.array_equal(got, want)
    assert 0.05 < want.mean() < 0.95  # some lit, some shadowed: the comparison means something
    assert crep["shadow_rays"] == rep["shadow_rays"] and crep["ray_offset_m"] == rep["ray_offset_m"]
    info = crep["shadow_cluster"]
    assert info["workers"] == 2 and info["tasks"] == -(-len(V) // 4000)
    assert info["bytes_sent"] >= V.nbytes + N.nbytes and info["bytes_received"] >= want.size // 8


def test_a_worker_killed_mid_stage_changes_nothing(occluders):
    """One of two worker processes is killed while it runs the stage's tasks (at the first
    result): Dask runs the tasks it held again on the other worker (or the one the nanny
    restarts), and the bits are the same."""
    from meshprep.infra import cluster

    V, N, L = receivers(occluders[0])
    want, _ = single(occluders, V, N, L)
    with cluster.Cluster("local:2") as c:
        kill = KillABusyWorker(c.client, "_shadow_task")  # at the first result: the other tasks still to come
        got, _ = bake_tasks.shadow_bits(c, V, N, L, list(occluders), progress=kill, block=1000)
        kill.check()  # the tasks the killed worker held ran again on another and completed
    assert np.array_equal(got, want)


def test_an_unreachable_scheduler_is_one_line_naming_it():
    from meshprep.infra import cluster

    t = time.perf_counter()
    with pytest.raises(InputError, match=r"--scheduler tcp://127\.0\.0\.1:9: cannot reach the scheduler"):
        cluster.Cluster("tcp://127.0.0.1:9", timeout=2)
    assert time.perf_counter() - t < 30
    with pytest.raises(InputError, match="local:N"):
        cluster.Cluster("local:0")


def test_the_transfer_on_a_cluster_is_the_single_process_one(occluders):
    """sh_transfer's first pass as cluster tasks (the random turns drawn on the client in block
    order): the same transfer, bit for bit, bounces included."""
    from meshprep.bake.transfer import sh_transfer
    from meshprep.core.normals import vertex_normals
    from meshprep.core.rays import EmbreeRays
    from meshprep.infra import cluster

    chunks = occluders[0]
    sub = chunks.submesh(np.arange(chunks.n_faces) < 20_000)[0]
    N = vertex_normals(sub.vertices, sub.faces)
    rays = EmbreeRays([sub], threads=2)
    try:
        want, rep = sh_transfer(sub.vertices, N, sub.faces, sub.albedo, rays, 1, 16, 2, seed=5, block=1500)
        # the adaptive estimate's second pass (chosen vertices, not a range) too
        want_a, _ = sh_transfer(sub.vertices, N, sub.faces, sub.albedo, rays, 1, 16, 2, seed=5, block=1500,
                                adaptive=0.5)
        with cluster.Cluster("local:2") as c:
            runner = bake_tasks.transfer_blocks(c)
            got, crep = sh_transfer(sub.vertices, N, sub.faces, sub.albedo, rays, 1, 16, 2, seed=5, block=1500,
                                    map_blocks=runner)
            got_a, arep = sh_transfer(sub.vertices, N, sub.faces, sub.albedo, rays, 1, 16, 2, seed=5, block=1500,
                                      map_blocks=bake_tasks.transfer_blocks(c), adaptive=0.5)
    finally:
        rays.close()
    assert np.array_equal(got, want)
    assert np.array_equal(got_a, want_a) and arep["noise"]["adaptive"]["vertices_refined"] > 0
    assert np.array_equal(rep["noise_per_vertex"], crep["noise_per_vertex"])
    assert np.abs(want).max() > 0 and rep["bounce_matrix_nonzeros"] == crep["bounce_matrix_nonzeros"] > 0
    assert runner.report["tasks"] == -(-sub.n_verts // 1500) and runner.report["workers"] == 2


@pytest.mark.parametrize("options", [(), ("--sun-samples", "2", "--continuous-shadows", "--bounced-sun")],
                         ids=["seed", "every-lighting-option"])
def test_meshprep_bake_with_a_scheduler_writes_the_same_package(small_scene, tmp_path, options):
    """The command: `bake --scheduler local:2` writes baked.glb, shadow_uint32.npz and
    lapse.json byte for byte as the single-process bake does, with the seed's lighting and
    with every option beyond it; the report says what the cluster did."""
    import json
    import subprocess
    import sys

    folder, _ = small_scene

    def cli(*args):
        return subprocess.run([sys.executable, "-m", "meshprep", *map(str, args)], capture_output=True, text=True,
                              timeout=600)

    mesh = tmp_path / "ground.ply"  # a runtime mesh of its own: the ground, cut to the room's side
    from meshprep.formats.meshio import load_mesh, write_ply

    ground = load_mesh(folder / "ground.ply")
    near = np.linalg.norm(ground.triangles().mean(axis=1)[:, :2] - [-55, 52], axis=1) < 60
    write_ply(mesh, ground.submesh(near)[0])
    assert cli("buffers", mesh, "-o", tmp_path / "buf").returncode == 0
    common = ["bake", mesh, "--scene", folder / "scene.toml", "--buffers", tmp_path / "buf", "--transfer-rays", "16",
              *options]
    r1 = cli(*common, "-o", tmp_path / "one", "--report", tmp_path / "one.json")
    r2 = cli(*common, "-o", tmp_path / "two", "--scheduler", "local:2", "--report", tmp_path / "two.json")
    assert r1.returncode == 0 and r2.returncode == 0, (r1.stderr, r2.stderr)
    for name in ("baked.glb", "shadow_uint32.npz", "lapse.json"):
        assert (tmp_path / "one" / name).read_bytes() == (tmp_path / "two" / name).read_bytes(), name
    rep = json.loads((tmp_path / "two.json").read_text())
    assert rep["shadow_cluster"]["workers"] == 2 and rep["transfer_cluster"]["tasks"] >= 1
    if options:  # every option ran
        assert {"soft_sun", "continuous_shadows", "bounced_sun"} <= set(rep)
        assert rep["continuous_shadows"]["changes"] > 0


def test_a_scheduler_without_workers_is_refused():
    from distributed import LocalCluster

    from meshprep.infra import cluster

    empty = LocalCluster(n_workers=0, dashboard_address=None)
    try:
        with pytest.raises(InputError, match="has no workers"):
            cluster.Cluster(empty.scheduler_address, worker_timeout=2)
    finally:
        empty.close()


# -- cull, lod and the sky on a cluster ------------------------------------------------------------

@pytest.fixture(scope="module")
def cull_case(occluders, small_scene):
    """The small scene's scan culled on one process (cheap settings): the reference."""
    from meshprep.cull import cull
    from meshprep.formats.manifest import load_scene

    folder, _ = small_scene
    scene = load_scene(folder / "scene.toml")
    chunks, ground, filler = occluders
    kw = dict(random_rays=300_000, seed=3, threads=2)
    return scene, chunks, [ground, filler], kw, cull(chunks, scene.room, scene.windows, [ground, filler], **kw)


def test_cull_on_a_cluster_keeps_the_single_process_faces(cull_case):
    """The sampler's batches as tasks on two worker processes: the same kept faces, the same
    hit count on every face, the same phases (rays and new faces each); the report says what
    the cluster did."""
    from meshprep.cull import cull
    from meshprep.infra import cluster

    scene, mesh, occ, kw, want = cull_case
    with cluster.Cluster("local:2") as c:
        got = cull(mesh, scene.room, scene.windows, occ, cluster=c, **kw)
    assert 0.05 < want.kept.mean() < 0.95  # some kept, some removed: the comparison means something
    assert np.array_equal(got.kept, want.kept) and np.array_equal(got.removed_by, want.removed_by)
    assert np.array_equal(got.hits, want.hits) and want.hits.sum() > 0
    strip = [{k: v for k, v in h.items() if k != "seconds"} for h in want.report["sampling"]["phases"]]
    assert [{k: v for k, v in h.items() if k != "seconds"} for h in got.report["sampling"]["phases"]] == strip
    assert len(strip) >= 3 and any(h["kind"] == "adaptive" and h["new_faces"] > 0 for h in strip)
    s = got.report["sampling"]
    assert s["rays"] == want.report["sampling"]["rays"]
    assert s["rays_through_back_faces"] == want.report["sampling"]["rays_through_back_faces"]
    info = s["cluster"]
    assert info["workers"] == 2 and info["tasks"] >= len(strip) and info["bytes_received"] > 0


def test_a_worker_killed_mid_cull_changes_nothing(cull_case):
    """A worker process killed while it runs sampling batches (at the first task result where
    one does): the batches it held run again on another worker, and the kept faces and hit
    counts are those of the single process."""
    from meshprep.cull import cull
    from meshprep.infra import cluster

    scene, mesh, occ, kw, want = cull_case
    with cluster.Cluster("local:2") as c:
        kill = KillABusyWorker(c.client, "_cull_task")
        got = cull(mesh, scene.room, scene.windows, occ, cluster=c, progress=kill, **kw)
        kill.check()
    assert np.array_equal(got.kept, want.kept) and np.array_equal(got.hits, want.hits)


def test_lod_tiles_on_a_cluster_are_the_threads_tiles(rng):
    """A band cut into many tiles, enforced as cluster tasks (a task a tile, then a task a
    piece of the second pass over their seams, the measure on the workers): the faces the
    worker processes give; a worker killed while it runs tiles (after the first task): the
    tiles it held run again on another worker, the same faces. Not enforced: a task a tile,
    the same faces as the threads'."""
    from test_lod import BOX, WINDOW, grid

    from meshprep.infra import cluster
    from meshprep.lod.model import lod

    wall = grid(60, 40.0, 100.0, noise=0.01, rng=rng)  # rough enough to need several rounds
    want, _, _, rep = lod(wall, BOX, [WINDOW], threads=2, max_faces=600)
    plain, _, _, _ = lod(wall, BOX, [WINDOW], enforce=False, threads=2, max_faces=600)
    band = rep["bands"][-1]
    assert band["tiles"] >= 8 and want.n_faces < 0.5 * wall.n_faces
    assert band["rounds"] >= 2 and band["seam_pass"]["pieces"] >= 2
    with cluster.Cluster("local:2") as c:
        runner = PieceTasks(c)
        got, _, _, _ = lod(wall, BOX, [WINDOW], threads=1, max_faces=600, tasks=runner)
        report = runner.report()
        assert report["tasks"] == band["tiles"] + band["seam_pass"]["pieces"]
        kill = KillABusyWorker(c.client, "_enforce_task")
        again, _, _, _ = lod(wall, BOX, [WINDOW], threads=1, max_faces=600, tasks=PieceTasks(c, kill))
        kill.check()
        tiled, _, _, _ = lod(wall, BOX, [WINDOW], enforce=False, threads=1, max_faces=600, tasks=PieceTasks(c))
    for out, ref in ((got, want), (again, want), (tiled, plain)):
        assert np.array_equal(out.faces, ref.faces) and np.array_equal(out.vertices, ref.vertices)
    assert kill.calls == report["tasks"]


def test_the_sky_probes_on_a_cluster(small_scene, tmp_path):
    """A task a probe: the same probes' SH and suns; a corrupt probe is the one-line error naming
    the client's file, not the worker's copy."""
    import shutil

    from meshprep.formats.manifest import load_scene
    from meshprep.infra import cluster
    from meshprep.pipelines.sky import analyse_probes

    folder, _ = small_scene
    scene = load_scene(folder / "scene.toml")
    want = analyse_probes(scene, 1)
    figures = {}
    with cluster.Cluster("local:2") as c:
        got = analyse_probes(scene, 1, cluster=c, figures=figures)
        assert figures["tasks"] == len(want) > 3
        for a, b in zip(got, want):
            assert a["file"] == b["file"] and a["sun_found"] == b["sun_found"]
            assert np.array_equal(a["sh"], b["sh"]) and np.array_equal(a["irradiance"], b["irradiance"])
        copy = tmp_path / "scene"
        shutil.copytree(folder, copy)
        bad = sorted((copy / "sky").glob("sky_*.hdr"))[2]
        bad.write_bytes(bad.read_bytes()[:200])
        with pytest.raises(InputError, match=str(bad).replace(".", r"\.")):
            analyse_probes(load_scene(copy / "scene.toml"), 1, cluster=c)


def test_meshprep_run_on_a_local_cluster_writes_the_same_files(small_scene, tmp_path):
    """`meshprep run --scheduler local:2` (one cluster for every stage): every output file byte
    for byte as the single-process run's — kept faces, shadow bits, transfer, pictures."""
    from test_run import CHEAP, outputs

    from meshprep.pipelines.run import run_pipeline

    folder, _ = small_scene
    one = run_pipeline(folder / "scene.toml", tmp_path / "one", **CHEAP)
    two = run_pipeline(folder / "scene.toml", tmp_path / "two", scheduler="local:2", **CHEAP)
    a, b = outputs(tmp_path / "one"), outputs(tmp_path / "two")
    assert a.keys() == b.keys() and len(a) > 10
    assert [k for k in a if a[k] != b[k]] == []
    stages = {s["stage"]: s["report"] for s in two["stages"]}
    assert stages["cull"]["sampling"]["cluster"]["workers"] == 2
    assert stages["lod"]["cluster"]["tasks"] > 0 and stages["bake"]["shadow_cluster"]["tasks"] > 0
    assert stages["sky"]["probe_cluster"]["tasks"] > 0
    assert one["stages"][0]["report"].get("probe_cluster") is None
