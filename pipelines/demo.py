"""``meshprep demo``: the small synthetic scene through every stage built so far."""

import json
import time
from pathlib import Path


from meshprep.errors import InputError
from meshprep.manifest import load_scene
from meshprep.progress import Silent
from shading.probes import read_probe

from . import pictures
from .check import load_scene_meshes
from .synth import synth

MARKER = ".meshprep-demo"
#: stages of DESIGN.md's pipeline that are not built yet, in order
PENDING = ()


def demo(outdir, progress=None):
    """Run the demo into ``outdir``; returns a report with a rich table and picture paths."""
    progress = progress or Silent()
    out = Path(outdir)
    if out.exists() and any(out.iterdir()) and not (out / MARKER).exists():
        raise InputError(f"{out} exists and is not a meshprep demo folder; choose another -o OUTDIR")
    out.mkdir(parents=True, exist_ok=True)
    (out / MARKER).write_text("meshprep demo output; safe to delete\n")
    t0 = time.perf_counter()
    rows = []
    synth_report = synth(out / "scene", "small", 0, force=True, progress=progress)
    rows.append(("synth", "done", f"{synth_report['temple_triangles']:,} scan + {synth_report['ground_triangles']:,} "
                 f"ground + {synth_report['filler_triangles']} filler triangles, {synth_report['chunks']} chunks, "
                 f"{synth_report['sky_images']} sky probes", synth_report["seconds"]))

    t = time.perf_counter()
    scene = load_scene(out / "scene" / "scene.toml")
    with progress.task("loading meshes", total=len(scene.model.chunks)) as advance:
        chunks, ground, filler = load_scene_meshes(scene, advance)
    scene.check_model_bounds(chunks.bounds())
    rows.append(("check", "done", f"manifest valid; {chunks.n_faces:,} chunk triangles loaded",
                 time.perf_counter() - t))

    from .buffers import buffers_stage
    from .lod import lod_stage
    from .split import split_stage

    t = time.perf_counter()
    split_report = split_stage(scene.model.filler, out / "filler_split.ply", None, scene.model.chunks,
                               picture=out / "split.png")
    rows.append(("split", "done", f"filler {split_report['input_triangles']} -> {split_report['output_triangles']:,} "
                 f"triangles (edges <= {split_report['max_edge_m']:.2f} m); removed "
                 f"{split_report['on_scan_removed'] + split_report['inside_scan_removed']:,} redundant, "
                 f"{split_report['intersection_faces_removed']} intersecting; "
                 f"{split_report['intersecting_pairs_after']} intersections left", time.perf_counter() - t))
    t = time.perf_counter()
    lod_report = lod_stage(scene.path, out / "lod.ply", picture=out / "lod.png", progress=progress)
    worst = max((b.get("hausdorff_px") or 0.0 for b in lod_report["bands"]), default=0.0)
    rows.append(("lod", "done", f"{lod_report['input_triangles']:,} -> {lod_report['output_triangles']:,} triangles "
                 f"in {len(lod_report['bands'])} bands; worst Hausdorff {worst:.2f} px; "
                 f"{lod_report['new_boundary_edges']} new boundary edges", time.perf_counter() - t))
    from .cull import cull_stage

    t = time.perf_counter()
    cull_report = cull_stage(out / "lod.ply", scene.path, out / "cull.ply", validate=20, stride=4,
                             picture=out / "cull.png", progress=progress)
    v = cull_report["validation"]
    rows.append(("cull", "done", f"{cull_report['input_triangles']:,} -> {cull_report['output_triangles']:,} triangles "
                 f"({100 * cull_report['removed_fraction']:.1f} % removed); missing pixels per view mean "
                 f"{v['mean_missing_px']:.2f}, max {v['max_missing_px']:.0f} ({v['views']} views, stride 4)",
                 time.perf_counter() - t))
    t = time.perf_counter()
    buf_report = buffers_stage(out / "cull.ply", out / "buffers", progress=progress)
    rows.append(("buffers", "done", f"{buf_report['buffers']} buffers <= {buf_report['largest_buffer_triangles']:,} "
                 f"triangles; vertex duplication {100 * buf_report['vertex_duplication']:.2f} %",
                 time.perf_counter() - t))
    from .sky import sky_stage

    t = time.perf_counter()
    sky_report = sky_stage(scene.path, out / "lapse.json", progress=progress)
    rows.append(("sky", "done", f"{sky_report['entries']} lapse entries; sun seen in {sky_report['probes_with_sun']}"
                 f"/{sky_report['probes']} probes; fitted sun vs SPA max {sky_report['fitted_vs_spa_deg']['max']:.3f} deg",
                 time.perf_counter() - t))
    from .bake import bake_stage

    t = time.perf_counter()
    bake_report = bake_stage(out / "cull.ply", scene.path, out / "baked", n_rays=64, progress=progress)
    rows.append(("bake", "done", f"{bake_report['vertices']:,} vertices x {bake_report['shadow_steps']} sun steps "
                 f"({bake_report['shadow_rays']:,} shadow rays, "
                 f"{bake_report['skipped_facing_away'] + bake_report['skipped_sun_down']:,} skipped); "
                 f"SH transfer 64 rays, {bake_report['bounces']} bounces", time.perf_counter() - t))
    from .render import render_stage, timelapse_stage

    t = time.perf_counter()
    frames = []
    for hhmm in ("07:30", "13:15", "19:00"):
        path = out / f"frame_{hhmm.replace(':', '')}.png"
        frames.append(render_stage(out / "baked", scene.path, hhmm, path, size="512x384"))
    lapse_report = timelapse_stage(out / "baked", scene.path, out / "day.mp4", size="256x192", every=2,
                                   progress=progress)
    rows.append(("render", "done", f"3 frames (07:30, 13:15, 19:00) through {len(scene.windows)} windows; day.mp4 "
                 f"{lapse_report['frames']} frames at {lapse_report['frames_per_second']:.1f} frames/s",
                 time.perf_counter() - t))
    for name, rep in (("split", split_report), ("lod", lod_report), ("cull", cull_report), ("buffers", buf_report),
                      ("sky", sky_report),
                      ("bake", bake_report)):
        (out / f"{name}_report.json").write_text(json.dumps(rep, indent=2, default=str) + "\n")

    t = time.perf_counter()
    pics = [str(out / "split.png"), str(out / "lod.png"), str(out / "cull.png"), str(out / "buffers" / "buffers.png"),
            str(out / "baked" / "baked_view.png")] + [f["output"] for f in frames] + [str(out / "day.mp4")]
    with progress.task("pictures", total=4) as advance:
        pics.append(str(pictures.scene_overview(out / "overview.png", scene, [chunks, ground],
                                                title="meshprep demo: synthetic temple, room and windows")))
        advance()
        for i, w in enumerate(scene.windows):
            pics.append(str(pictures.window_view(out / f"window_{w.name}.png", scene, [chunks, ground], i)))
            advance()
        images = [read_probe(p) for p in scene.sky.probes]
        pics.append(str(pictures.sky_contact_sheet(out / "sky_day.png", images,
                                                   [f"{t:%H:%M}" for t in scene.sky.times])))
        advance()
    rows.append(("pictures", "done", ", ".join(Path(p).name for p in pics), time.perf_counter() - t))
    for stage in PENDING:
        rows.append((stage, "not built yet", "", 0.0))

    from rich.table import Table

    table = Table(title=f"meshprep demo -> {out}")
    for col in ("stage", "status", "result", "seconds"):
        table.add_column(col)
    for stage, status, result, seconds in rows:
        table.add_row(stage, status, result, f"{seconds:.1f}" if status == "done" else "")
    truth = json.loads((out / "scene" / "truth" / "scene.json").read_text())
    return {"stage": "demo", "input_triangles": 0, "output_triangles": synth_report["output_triangles"],
            "seconds": round(time.perf_counter() - t0, 3), "synth": synth_report,
            "stages": [{"stage": r[0], "status": r[1], "result": r[2], "seconds": round(r[3], 3)} for r in rows],
            "sun_covered_images": synth_report["sun_covered_images"],
            "temple_edge_m": truth["temple"]["edge_m"], "pictures": pics, "table": table}
