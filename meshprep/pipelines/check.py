"""The check stage: a manifest and every mesh and probe it names, validated."""

import time

import numpy as np

from meshprep.core.mesh import concatenate


def check_stage(inputs, params, progress):
    """inputs: ``scene`` and its ``chunks``, ``ground``, ``filler`` and ``probes`` (each read
    here, so a bad file is reported); no outputs. The report's ``summary`` lists what the
    scene holds."""
    t0 = time.perf_counter()
    scene = inputs["scene"]
    chunks = concatenate(inputs["chunks"], name="chunks")
    ground, filler = inputs["ground"], inputs["filler"]
    scene.check_model_bounds(chunks.bounds())
    probes = inputs["probes"] or []
    # everything the sky stage needs, checked by running it (it reads every probe)
    from meshprep.pipelines.sky import sky_stage, sky_summary

    _, sky_report = sky_stage({"scene": scene}, {"order": 1}, progress)
    degenerate = int(chunks.degenerate_faces().sum())
    lo, hi = chunks.bounds()
    summary = [
        f"{scene.path}: valid",
        f"  site      {scene.site.name or '-'} ({scene.site.latitude_deg:.4f}, {scene.site.longitude_deg:.4f}), "
        f"{scene.site.date.isoformat()} {scene.site.timezone}",
        f"  chunks    {len(scene.model.chunks)} files, {chunks.n_faces:,} triangles, {degenerate} degenerate; "
        f"extent {np.round(hi - lo, 2).tolist()} m",
        *_textures_line(chunks),
        f"  ground    {ground.n_faces:,} triangles" + (", textured" if ground.textured else "") if ground
        else "  ground    none",
        f"  filler    {filler.n_faces:,} triangles" if filler else "  filler    none",
        f"  room      {np.round(scene.room.size, 2).tolist()} m, {len(scene.windows)} window(s): "
        + ", ".join(f"{w.name} {w.width:.2f}x{w.height:.2f} m @ {w.pixels[0]}x{w.pixels[1]}" for w in scene.windows),
        (f"  sky       {len(probes)} {scene.sky.mapping} probes {scene.sky.times[0]:%H:%M}-{scene.sky.times[-1]:%H:%M}"
         if scene.sky else "  sky       no probes: the ephemeris and the clear-sky model"),
        f"  day       {scene.day.isoformat()}: {sky_summary(sky_report)}",
    ]
    n_in = chunks.n_faces + (ground.n_faces if ground else 0) + (filler.n_faces if filler else 0)
    return {}, {"stage": "check", "input_triangles": n_in, "output_triangles": n_in,
                "chunk_triangles": chunks.n_faces, "degenerate_faces": degenerate,
                "sky_probes": len(probes), "seconds": round(time.perf_counter() - t0, 3), "summary": summary}


def _textures_line(mesh):
    t = mesh.texture_summary()
    if t is None:
        return []
    return [f"  textures  {t['atlases']} atlas(es), {t['atlas_texels'] / 1e6:.1f} M texels, on "
            f"{t['textured_triangles']:,} of the chunks' triangles"]


def check_summary(r):
    return "\n".join(r["summary"])
