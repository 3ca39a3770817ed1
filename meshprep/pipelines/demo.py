"""``meshprep demo``: ``synth --scale small`` and ``run`` on it, with overview pictures."""

import json
import time
from pathlib import Path

from meshprep.formats.manifest import load_scene
from meshprep.formats.probes import read_probe
from meshprep.infra.errors import InputError
from meshprep.infra.progress import Silent
from meshprep.pipelines import pictures
from meshprep.pipelines.artefacts import load_scene_meshes
from meshprep.pipelines.command import synth

MARKER = ".meshprep-demo"

#: the demo's options of ``meshprep run``: fewer transfer rays and validation views than its defaults
DEMO_OPTIONS = {"transfer_rays": 64, "validate": 20}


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
    chunks, ground, filler = load_scene_meshes(scene, progress)
    scene.check_model_bounds(chunks.bounds())
    rows.append(("check", "done", f"manifest valid; {chunks.n_faces:,} chunk triangles loaded",
                 time.perf_counter() - t))

    from meshprep.pipelines.run import run_pipeline
    from meshprep.pipelines.stages import REGISTRY

    run_report = run_pipeline(scene.path, out, progress, force=True, **DEMO_OPTIONS)  # a demo folder (checked above)
    for st in run_report["stages"]:
        rows.append((st["stage"], "done" if st["ran"] else "done (cached)", REGISTRY[st["stage"]].summary(st["report"]),
                     st["seconds"]))
    t = time.perf_counter()
    pics = [str(out / "split" / "split.png"), str(out / "lod" / "lod.png"), str(out / "cull" / "cull.png"),
            str(out / "buffers" / "buffers.png"), str(out / "bake" / "baked_view.png")]
    times = run_report["options"]["render"]["times"]
    pics += [str(out / "render" / f"frame_{hhmm.replace(':', '')}.png") for hhmm in times]
    pics += [str(out / "render" / "day.mp4"), str(out / "report.md")]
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

    from rich.table import Table

    table = Table(title=f"meshprep demo -> {out}")
    for col in ("stage", "status", "result", "seconds"):
        table.add_column(col)
    for stage, status, result, seconds in rows:
        table.add_row(stage, status, result, f"{seconds:.1f}")
    truth = json.loads((out / "scene" / "truth" / "scene.json").read_text())
    return {"stage": "demo", "input_triangles": 0, "output_triangles": synth_report["output_triangles"],
            "seconds": round(time.perf_counter() - t0, 3), "synth": synth_report,
            "stages": [{"stage": r[0], "status": r[1], "result": r[2], "seconds": round(r[3], 3)} for r in rows],
            "sun_covered_images": synth_report["sun_covered_images"],
            "temple_edge_m": truth["temple"]["edge_m"], "pictures": pics, "table": table}
