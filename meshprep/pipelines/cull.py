"""The cull stage: every face no point of the room can see through its windows removed, and
the error measured (:mod:`meshprep.cull`)."""

import time

from meshprep.cull import cull
from meshprep.cull.exact import room_inside_model
from meshprep.infra.errors import InputError
from meshprep.pipelines.artefacts import Picture


def cull_stage(inputs, params, progress):
    """inputs: ``mesh``, ``scene``, ``occluders`` (list of Mesh or None); outputs: ``mesh``
    (the faces kept), ``result`` (:class:`~meshprep.cull.CullResult`), ``picture``."""
    t0 = time.perf_counter()
    scene, mesh = inputs["scene"], inputs["mesh"]
    occluders = list(inputs.get("occluders") or [])
    scene.check_model_bounds(mesh.bounds(), name=mesh.name)
    if not params["double_sided"] and room_inside_model(mesh, scene.room, params["threads"]):
        raise InputError(f"{mesh.name}: the room box's centre {scene.room.center.tolist()} lies inside the model "
                         f"(rays from it meet faces from behind in nearly every direction); move [room] in "
                         f"{scene.path} into open space")
    import contextlib

    with contextlib.ExitStack() as stack:
        label, c = "culling (passes, phases)", None
        if params.get("scheduler"):
            from meshprep.infra import cluster

            c = stack.enter_context(cluster.connect(params["scheduler"]))
            label = f"culling on {c.workers} workers (tasks)"
        advance = stack.enter_context(progress.task(label, total=None))
        result = cull(mesh, scene.room, scene.windows, occluders, progress=advance, cluster=c,
                      **{k: params[k] for k in ("double_sided", "random_rays", "min_new", "ring", "seed", "validate",
                                                "pixel_stride", "threads", "curve")})
    out_mesh, _, _ = mesh.submesh(result.kept, name=f"{mesh.name} (culled)")
    report = result.report
    report["input"] = mesh.name
    report["occluders"] = [o.name for o in occluders]
    if mesh.textured:
        report["textures"] = {"in": mesh.texture_summary(), "out": out_mesh.texture_summary()}
    report["seconds"] = round(time.perf_counter() - t0, 3)
    from meshprep.pipelines.pictures import cull_picture

    return {"mesh": out_mesh, "result": result, "picture": Picture(cull_picture, (scene, mesh, result))}, report


def cull_summary(r):
    passes = ", ".join(f"{p['pass']} -{p['removed']:,}" for p in r["passes"])
    s = r["sampling"]
    line = (f"{r['input_triangles']:,} -> {r['output_triangles']:,} triangles ({100 * r['removed_fraction']:.1f} % "
            f"removed: {passes}; ring +{r['ring']['added']:,}); {s['rays']:,} rays at "
            f"{s['rays_per_second'] / 1e6:.2f} M/s on {s['threads']} threads (Embree {100 * s['embree_share']:.0f} % "
            "of the workers' time)")
    v = r.get("validation")
    if v and v.get("views"):
        line += (f"; missing pixels per view mean {v['mean_missing_px']:.2f}, max {v['max_missing_px']:.0f} "
                 f"over {v['views']} views (stride {v['pixel_stride']})")
    elif not v:
        line += "; the error not measured (--validate N measures it, as meshprep run does by default)"
    return line
