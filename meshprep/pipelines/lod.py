"""The lod stage: the scene's chunks, ground and repaired filler, banded and simplified
(enforced: :mod:`meshprep.lod.stream`; raw, under ``--budget`` or ``--no-enforce``:
:mod:`meshprep.lod.model`)."""

import time

import numpy as np

from meshprep.core.colour import FILLER_ALBEDO
from meshprep.core.mesh import concatenate, weld
from meshprep.lod.bands import new_boundary_edges
from meshprep.lod.model import lod
from meshprep.lod.tasks import PieceTasks
from meshprep.pipelines.artefacts import Picture


def scene_model(scene, chunks, ground, filler):
    """The scene's geometry as one mesh: the chunks welded across their borders (chunk
    files duplicate their border vertices: identical coordinates), the repaired filler
    and the ground, in that order. Returns (mesh, part names, part label per face)."""
    joined = concatenate(chunks, name="chunks")
    scene.check_model_bounds(joined.bounds())
    scan, _ = weld(joined)
    parts = [("scan", scan)]
    if filler is not None:
        parts.append(("filler", filler))
    if ground is not None:
        parts.append(("ground", ground))
    meshes = [m for _, m in parts]
    mesh = concatenate(meshes, name="scene", default_albedo=FILLER_ALBEDO)
    labels = np.concatenate([np.full(m.n_faces, k, np.int8) for k, m in enumerate(meshes)])
    return mesh, [name for name, _ in parts], labels


def lod_stage(inputs, params, progress):
    """inputs: ``scene``, ``chunks`` (a sequence of Mesh), ``ground`` and ``filler`` (the
    repaired filler; Mesh or None); outputs: ``mesh``, ``picture``. Enforced without a
    budget (the default), the chunks are read one at a time into a spool and simplified a
    tile at a time (:mod:`meshprep.lod.stream`); without ``stream`` the scan's chunks are
    joined in memory first and read as one chunk. Otherwise (a budget, or not enforced) the
    model is joined in memory and simplified by meshoptimizer alone
    (:func:`meshprep.lod.model.lod`)."""
    t0 = time.perf_counter()
    scene = inputs["scene"]
    import contextlib

    params = dict(params)
    stream = params.pop("stream", True)
    enforced = params.get("enforce", True) and params.get("budget") is None
    streamed = stream and enforced
    with contextlib.ExitStack() as stack:
        label, c = "simplifying bands", None
        scheduler = params.pop("scheduler", None)
        if scheduler:
            from meshprep.infra import cluster

            c = stack.enter_context(cluster.connect(scheduler))
            label = f"simplifying bands on {c.workers} workers (tasks)"
        if enforced:
            out_mesh, report = _streamed(scene, inputs, params, c, label, progress, stack, joined=not stream)
        else:
            mesh, names, labels = scene_model(scene, inputs["chunks"], inputs["ground"], inputs["filler"])
            advance = stack.enter_context(progress.task(label, total=None if c else 1))
            out_mesh, face_src, _, report = lod(mesh, scene.room, scene.windows,
                                                tasks=PieceTasks(c, advance) if c else None, **params)
            if c is None:
                advance()
            report["new_boundary_edges"] = int(len(new_boundary_edges(mesh, out_mesh)))
            report["parts"] = {n: int((labels == k).sum()) for k, n in enumerate(names)}
            report["parts_out"] = {n: int((labels[face_src] == k).sum()) for k, n in enumerate(names)}
            if mesh.textured:
                report["textures"] = {"in": mesh.texture_summary(), "out": out_mesh.texture_summary()}
    report["streamed"] = bool(streamed)
    report["seconds"] = round(time.perf_counter() - t0, 3)
    from meshprep.pipelines.pictures import lod_picture

    return {"mesh": out_mesh, "picture": Picture(lod_picture, (scene, out_mesh, report))}, report


def _streamed(scene, inputs, params, c, label, progress, stack, joined=False):
    """The enforced lod (:mod:`meshprep.lod.stream`): the chunks read one at a time into a
    spool next to nothing else (``joined``: the scan's chunks joined and welded here first,
    one chunk), then simplified a tile at a time. Returns (mesh, report)."""
    from meshprep.core.rays import resolve_threads
    from meshprep.lod.stream import lod_streamed, read_model, worker_processes

    threads = resolve_threads(params.get("threads"))
    workers = stack.enter_context(worker_processes(1 if c is not None else threads))
    chunks = inputs["chunks"]
    if joined:
        scan, _ = weld(concatenate(list(chunks), name="chunks"))
        chunks = [scan]
    store = stack.enter_context(read_model(
        scene.room, chunks, inputs["filler"], inputs["ground"], params.get("first_band", 10.0),
        check_scan=lambda bounds: scene.check_model_bounds(bounds), workers=workers))
    advance = stack.enter_context(progress.task(label, total=None if c else 1))
    out_mesh, part, _, report = lod_streamed(store, scene.windows, params.get("pixel_error", 1.0), threads,
                                             tasks=PieceTasks(c, advance) if c else None, workers=workers)
    if c is None:
        advance()
    names = [name for name, _, _ in store.parts]
    report["parts"] = {n: int(store.part_faces.get(k, 0)) for k, n in enumerate(names)}
    report["parts_out"] = {n: int((part == k).sum()) for k, n in enumerate(names)}
    if store.textured:
        report["textures"] = {"in": store.texture_summary(), "out": out_mesh.texture_summary()}
    return out_mesh, report


def lod_summary(r):
    worst = max((b.get("hausdorff_px") or 0.0 for b in r["bands"]), default=0.0)
    return (f"{r['input_triangles']:,} -> {r['output_triangles']:,} triangles in {len(r['bands'])} bands at "
            f"{r['pixel_error']:.3g} px; worst band Hausdorff {worst:.2f} px; {r['new_boundary_edges']} new "
            "boundary edges")
