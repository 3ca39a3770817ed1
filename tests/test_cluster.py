"""bake's shadow rays on a Dask cluster (meshprep/cluster.py): the same bits as the single
process, a worker killed mid-stage changes nothing, an unreachable scheduler is one line."""

import os
import signal
import threading
import time

import numpy as np
import pytest

from meshprep.errors import InputError


@pytest.fixture(scope="module")
def occluders(small_scene):
    from meshprep.manifest import load_scene
    from meshprep.mesh import concatenate
    from meshprep.meshio import load_mesh

    folder, _ = small_scene
    scene = load_scene(folder / "scene.toml")
    chunks = concatenate([load_mesh(p) for p in scene.model.chunks], name="chunks")
    ground, filler = load_mesh(scene.model.ground), load_mesh(scene.model.filler)
    return chunks, ground, filler


def receivers(chunks):
    from meshprep.normals import vertex_normals

    N = vertex_normals(chunks.vertices, chunks.faces)
    rng = np.random.default_rng(2)
    pick = np.sort(rng.choice(chunks.n_verts, 30_000, replace=False))
    theta = np.linspace(0.1, np.pi - 0.1, 23)
    L = np.stack([np.cos(theta) * 0.3, np.cos(theta), np.sin(theta) - 0.05], axis=1)  # two below the horizon
    L /= np.linalg.norm(L, axis=1, keepdims=True)
    return chunks.vertices[pick], N[pick], L


def single(occluders, V, N, L):
    from meshprep.rays import EmbreeRays
    from meshprep.shading.shadows import shadow_bits

    rays = EmbreeRays(list(occluders), threads=1)
    try:
        return shadow_bits(V, N, L, rays)
    finally:
        rays.close()


def test_a_local_cluster_gives_the_single_process_bits(occluders):
    from meshprep import cluster

    V, N, L = receivers(occluders[0])
    want, rep = single(occluders, V, N, L)
    with cluster.Cluster("local:2") as c:
        got, crep = cluster.shadow_bits(c, V, N, L, list(occluders), block=4000)
    assert np.array_equal(got, want)
    assert 0.05 < want.mean() < 0.95  # some lit, some shadowed: the comparison means something
    assert crep["shadow_rays"] == rep["shadow_rays"] and crep["ray_offset_m"] == rep["ray_offset_m"]
    info = crep["cluster"]
    assert info["workers"] == 2 and info["tasks"] == -(-len(V) // 4000)
    assert info["bytes_sent"] >= V.nbytes + N.nbytes and info["bytes_received"] >= want.size // 8


def test_a_worker_killed_mid_stage_changes_nothing(occluders):
    """One of two worker processes is killed while its tasks run: Dask runs them again on the
    worker the nanny restarts (or the other), and the bits are the same."""
    from meshprep import cluster

    V, N, L = receivers(occluders[0])
    want, _ = single(occluders, V, N, L)
    with cluster.Cluster("local:2") as c:
        pids = c.client.run(os.getpid)
        victim = sorted(pids.values())[0]
        killed = []

        def kill():
            time.sleep(1.5)  # the scene scattered, tasks running
            os.kill(victim, signal.SIGKILL)
            killed.append(time.perf_counter())

        t = threading.Thread(target=kill)
        t.start()
        got, _ = cluster.shadow_bits(c, V, N, L, list(occluders), block=1000)
        done = time.perf_counter()
        t.join()
        after = c.client.run(os.getpid)
    assert killed and killed[0] < done  # killed before the stage finished
    assert victim not in after.values()  # that process is gone (its tasks ran elsewhere or again)
    assert np.array_equal(got, want)


def test_an_unreachable_scheduler_is_one_line_naming_it():
    from meshprep import cluster

    t = time.perf_counter()
    with pytest.raises(InputError, match=r"--scheduler tcp://127\.0\.0\.1:9: cannot reach the scheduler"):
        cluster.Cluster("tcp://127.0.0.1:9", timeout=2)
    assert time.perf_counter() - t < 30
    with pytest.raises(InputError, match="local:N"):
        cluster.Cluster("local:0")
