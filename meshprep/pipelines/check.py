"""``meshprep check``: validate a manifest and every mesh and probe it names."""

import time

import numpy as np

from meshprep.manifest import load_scene
from meshprep.mesh import concatenate
from meshprep.meshio import load_mesh
from meshprep.shading.probes import read_probe


def load_scene_meshes(scene, progress=None):
    """The scene's chunks (one Mesh), ground and filler (Mesh or None), checked."""
    units = scene.model.units
    parts = []
    for path in scene.model.chunks:
        parts.append(load_mesh(path, units))
        if progress:
            progress(1)
    chunks = concatenate(parts, name="chunks")
    ground = load_mesh(scene.model.ground, units) if scene.model.ground else None
    filler = load_mesh(scene.model.filler, units) if scene.model.filler else None
    return chunks, ground, filler


def check_scene(path):
    """Validate ``path`` (scene.toml) and its files; returns a report with a text summary."""
    t0 = time.perf_counter()
    scene = load_scene(path)
    chunks, ground, filler = load_scene_meshes(scene)
    scene.check_model_bounds(chunks.bounds())
    probes = 0
    if scene.sky:
        for p in scene.sky.probes:
            read_probe(p)
            probes += 1
    degenerate = int(chunks.degenerate_faces().sum())
    lo, hi = chunks.bounds()
    summary = [
        f"{scene.path}: valid",
        f"  site      {scene.site.name or '-'} ({scene.site.latitude_deg:.4f}, {scene.site.longitude_deg:.4f}), "
        f"{scene.site.date.isoformat()} {scene.site.timezone}",
        f"  chunks    {len(scene.model.chunks)} files, {chunks.n_faces:,} triangles, {degenerate} degenerate; "
        f"extent {np.round(hi - lo, 2).tolist()} m",
        f"  ground    {ground.n_faces:,} triangles" if ground else "  ground    none",
        f"  filler    {filler.n_faces:,} triangles" if filler else "  filler    none",
        f"  room      {np.round(scene.room.size, 2).tolist()} m, {len(scene.windows)} window(s): "
        + ", ".join(f"{w.name} {w.width:.2f}x{w.height:.2f} m @ {w.pixels[0]}x{w.pixels[1]}" for w in scene.windows),
        f"  sky       {probes} {scene.sky.mapping} probes {scene.sky.times[0]:%H:%M}-{scene.sky.times[-1]:%H:%M}"
        if scene.sky else "  sky       none (ephemeris only)",
    ]
    n_in = chunks.n_faces + (ground.n_faces if ground else 0) + (filler.n_faces if filler else 0)
    return {"stage": "check", "input_triangles": n_in, "output_triangles": n_in,
            "chunk_triangles": chunks.n_faces, "degenerate_faces": degenerate,
            "sky_probes": probes, "seconds": round(time.perf_counter() - t0, 3), "summary": summary}
