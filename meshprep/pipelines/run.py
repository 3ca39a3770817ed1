"""``meshprep run``: every stage in order, each cached under a content hash of its inputs
and parameters.

Stages and what each one's key covers (a key also covers the keys of the stages it reads):

    split    the filler file, the chunks, max edge              -> split/filler_split.ply
    lod      the manifest and every mesh it names, lod options  -> lod/lod.ply
    cull     lod's key, the manifest, cull options              -> cull/cull.ply
    buffers  cull's key, the triangle limit                      -> buffers/
    sky      the manifest and every probe                        -> sky/lapse.json
    bake     cull's and sky's keys, every mesh, bake options     -> baked/
    render   bake's key, the frame times and size                -> frames/

A stage's folder is complete when its ``.key`` file (written last) holds the key; a rerun
skips it, an interrupted run reruns only the stages without a matching key, and a changed
parameter reruns the stage that takes it and the stages downstream. Files are hashed by
content (BLAKE2b), remembered by (size, mtime) in ``.meshprep-hashes.json`` so that an
unchanged file is not read twice.
"""

import hashlib
import json
import shutil
import time
from dataclasses import asdict, dataclass
from pathlib import Path

from meshprep.atomic import write_text
from meshprep.errors import InputError
from meshprep.manifest import load_scene
from meshprep.progress import Silent

#: bump when a stage's code changes what it writes, so that old caches are not reused
CODE_VERSION = "1"


@dataclass
class RunOptions:
    pixel_error: float = 1.0
    budget: int | None = None
    cull_rays: int | None = None
    validate: int = 100
    validate_stride: int = 4
    ring: int = 1
    seed: int = 0
    bake_rays: int = 256
    bounces: int = 4
    order: int = 1
    max_triangles: int = 20000
    frames: tuple = ("07:30", "13:15", "19:00")
    frame_size: str = "512x384"
    timelapse: bool = True


class FileHashes:
    """Content digests of files, remembered by (size, mtime) between runs."""

    def __init__(self, path):
        self.path = Path(path)
        try:
            self.known = json.loads(self.path.read_text())
        except (FileNotFoundError, ValueError):
            self.known = {}

    def __call__(self, p):
        p = Path(p).resolve()
        st = p.stat()
        stamp = [st.st_size, st.st_mtime_ns]
        hit = self.known.get(str(p))
        if hit and hit[0] == stamp:
            return hit[1]
        h = hashlib.blake2b(digest_size=20)
        with open(p, "rb") as fh:
            for block in iter(lambda: fh.read(1 << 23), b""):
                h.update(block)
        self.known[str(p)] = [stamp, h.hexdigest()]
        return h.hexdigest()

    def save(self):
        write_text(self.path, json.dumps(self.known, indent=0) + "\n")


def _key(*parts):
    return hashlib.blake2b(json.dumps(parts, sort_keys=True, default=str).encode(), digest_size=16).hexdigest()


class Stage:
    """One cached stage: ``run(folder)`` writes into a fresh folder and returns a report."""

    def __init__(self, name, key, run):
        self.name, self.key, self.run = name, key, run


def _complete(folder, key):
    try:
        return (folder / ".key").read_text().strip() == key
    except FileNotFoundError:
        return False


def run_stage(out, stage, progress):
    """Run ``stage`` into ``out/<name>`` unless its key is already there; returns (report,
    ran: bool)."""
    folder = out / stage.name
    if _complete(folder, stage.key):
        return json.loads((folder / "report.json").read_text()), False
    tmp = out / f".{stage.name}.partial"
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir(parents=True)
    report = stage.run(tmp, progress)
    (tmp / "report.json").write_text(json.dumps(report, indent=2, default=str) + "\n")
    (tmp / ".key").write_text(stage.key + "\n")  # last: the folder is complete
    if folder.exists():
        shutil.rmtree(folder)
    tmp.rename(folder)
    return report, True


def _relocate(report, tmp, final):
    """Paths in a report written in the partial folder, as they will be after the rename."""
    text = json.dumps(report, default=str).replace(str(tmp), str(final))
    return json.loads(text)


def run_pipeline(scene_path, outdir, options=None, progress=None, only=None):
    """Every stage of the scene into ``outdir``; returns the run's report (and writes
    ``report.md`` and ``run_report.json`` there)."""
    from .bake import bake_stage
    from .buffers import buffers_stage
    from .cull import cull_stage
    from .lod import lod_stage
    from .render import render_stage, timelapse_stage
    from .sky import sky_stage
    from .split import split_stage

    t0 = time.perf_counter()
    opt = options or RunOptions()
    progress = progress or Silent()
    scene = load_scene(scene_path)
    out = Path(outdir)
    if out.exists() and not out.is_dir():
        raise InputError(f"{out}: exists and is not a folder")
    out.mkdir(parents=True, exist_ok=True)
    hashes = FileHashes(out / ".meshprep-hashes.json")
    manifest = hashes(scene.path)
    meshes = {"chunks": [hashes(p) for p in scene.model.chunks],
              "ground": hashes(scene.model.ground) if scene.model.ground else None,
              "filler": hashes(scene.model.filler) if scene.model.filler else None}
    probes = [hashes(p) for p in scene.sky.probes] if scene.sky else []
    o = asdict(opt)
    keys = {}
    keys["split"] = _key("split", CODE_VERSION, meshes)
    keys["lod"] = _key("lod", CODE_VERSION, manifest, meshes, o["pixel_error"], o["budget"])
    keys["cull"] = _key("cull", CODE_VERSION, keys["lod"], manifest, o["cull_rays"], o["validate"],
                        o["validate_stride"], o["ring"], o["seed"])
    keys["buffers"] = _key("buffers", CODE_VERSION, keys["cull"], o["max_triangles"])
    keys["sky"] = _key("sky", CODE_VERSION, manifest, probes, o["order"])
    keys["bake"] = _key("bake", CODE_VERSION, keys["cull"], keys["sky"], meshes, o["bake_rays"], o["bounces"],
                        o["order"], o["seed"], o["max_triangles"])
    keys["render"] = _key("render", CODE_VERSION, keys["bake"], list(o["frames"]), o["frame_size"], o["timelapse"])

    def split(tmp, progress):
        if scene.model.filler is None:
            return {"stage": "split", "input_triangles": 0, "output_triangles": 0, "seconds": 0.0,
                    "note": "the scene has no filler"}
        rep = split_stage(scene.model.filler, tmp / "filler_split.ply", None, scene.model.chunks,
                          picture=tmp / "split.png")
        return _relocate(rep, tmp, out / "split")

    def lod(tmp, progress):
        rep = lod_stage(scene.path, tmp / "lod.ply", opt.budget, opt.pixel_error, picture=tmp / "lod.png",
                        progress=progress)
        return _relocate(rep, tmp, out / "lod")

    def cull(tmp, progress):
        rep = cull_stage(out / "lod" / "lod.ply", scene.path, tmp / "cull.ply", validate=opt.validate,
                         stride=opt.validate_stride, seed=opt.seed, rays=opt.cull_rays, ring=opt.ring,
                         picture=tmp / "cull.png", progress=progress)
        return _relocate(rep, tmp, out / "cull")

    def buffers(tmp, progress):
        rep = buffers_stage(out / "cull" / "cull.ply", tmp, opt.max_triangles, progress=progress)
        return _relocate(rep, tmp, out / "buffers")

    def sky(tmp, progress):
        rep = sky_stage(scene.path, tmp / "lapse.json", opt.order, progress)
        return _relocate(rep, tmp, out / "sky")

    def bake(tmp, progress):
        rep = bake_stage(out / "cull" / "cull.ply", scene.path, tmp, opt.bake_rays, opt.bounces, opt.order,
                         opt.max_triangles, seed=opt.seed, progress=progress)
        return _relocate(rep, tmp, out / "bake")

    def render(tmp, progress):
        frames = [render_stage(out / "bake", scene.path, t, tmp / f"frame_{t.replace(':', '')}.png",
                               size=opt.frame_size) for t in opt.frames]
        rep = {"stage": "render", "input_triangles": frames[0]["input_triangles"] if frames else 0,
               "output_triangles": frames[0]["output_triangles"] if frames else 0,
               "frames": [f["output"] for f in frames], "seconds": sum(f["seconds"] for f in frames)}
        if opt.timelapse:
            t = timelapse_stage(out / "bake", scene.path, tmp / "day.mp4", size="256x192", every=2, progress=progress)
            rep["timelapse"] = {k: t[k] for k in ("frames", "frames_per_second", "output")}
            rep["seconds"] += t["seconds"]
        return _relocate(rep, tmp, out / "render")

    stages = [Stage("split", keys["split"], split), Stage("lod", keys["lod"], lod), Stage("cull", keys["cull"], cull),
              Stage("buffers", keys["buffers"], buffers), Stage("sky", keys["sky"], sky),
              Stage("bake", keys["bake"], bake), Stage("render", keys["render"], render)]
    if only is not None:
        stages = stages[:[s.name for s in stages].index(only) + 1]
    results = []
    try:
        for stage in stages:
            t = time.perf_counter()
            report, ran = run_stage(out, stage, progress)
            results.append({"stage": stage.name, "ran": ran, "key": stage.key,
                            "seconds": round(time.perf_counter() - t, 3), "report": report})
    finally:
        hashes.save()
    run_report = {"stage": "run", "scene": str(scene.path), "options": o, "stages": results,
                  "input_triangles": results[0]["report"].get("input_triangles", 0),
                  "output_triangles": results[-1]["report"].get("output_triangles", 0),
                  "seconds": round(time.perf_counter() - t0, 3)}
    write_text(out / "run_report.json", json.dumps(run_report, indent=2, default=str) + "\n")
    write_text(out / "report.md", markdown_report(run_report, out))
    return run_report


def _figures(name, r):
    """The one line of measured figures a stage's report gives."""
    if name == "split":
        return (f"{r.get('input_triangles', 0):,} -> {r.get('output_triangles', 0):,} triangles; "
                f"{r.get('intersecting_pairs_after', 0)} intersecting pairs left")
    if name == "lod":
        worst = max((b.get("hausdorff_px") or 0.0 for b in r.get("bands", [])), default=0.0)
        return (f"{r['input_triangles']:,} -> {r['output_triangles']:,} triangles in {len(r['bands'])} bands; "
                f"worst band Hausdorff {worst:.2f} px; {r.get('new_boundary_edges', 0)} new boundary edges")
    if name == "cull":
        v = r.get("validation", {})
        return (f"{r['input_triangles']:,} -> {r['output_triangles']:,} triangles "
                f"({100 * r['removed_fraction']:.1f} % removed); missing pixels per view mean "
                f"{v.get('mean_missing_px', float('nan')):.2f}, max {v.get('max_missing_px', float('nan')):.0f} "
                f"over {v.get('views', 0)} views (stride {v.get('pixel_stride', '-')})")
    if name == "buffers":
        return (f"{r['buffers']} buffers, largest {r['largest_buffer_triangles']:,} triangles; "
                f"vertex duplication {100 * r['vertex_duplication']:.2f} %")
    if name == "sky":
        truth = r.get("fitted_vs_truth_deg")
        return (f"{r['entries']} lapse entries from {r['probes']} probes ({r['probes_with_sun']} with a sun); "
                f"fitted sun vs SPA max {r['fitted_vs_spa_deg']['max']:.3f} deg"
                + (f", vs truth max {truth['max']:.3f} deg" if truth else ""))
    if name == "bake":
        return (f"{r['vertices']:,} vertices x {r['shadow_steps']} steps; {r['shadow_rays']:,} shadow rays "
                f"({r['skipped_facing_away'] + r['skipped_sun_down']:,} skipped), {r['transfer_rays']:,} transfer rays; "
                f"{r['rays_per_second'] / 1e6:.2f} M rays/s")
    if name == "render":
        t = r.get("timelapse")
        return f"{len(r['frames'])} frames" + (f"; time-lapse {t['frames']} frames at {t['frames_per_second']:.1f} frames/s"
                                               if t else "")
    return ""


def markdown_report(run_report, out):
    lines = [f"# meshprep run: {run_report['scene']}", "",
             f"{len(run_report['stages'])} stages in {run_report['seconds']:.1f} s "
             f"({sum(1 for s in run_report['stages'] if not s['ran'])} from the cache).", "",
             "| stage | status | seconds | measured |", "|---|---|---|---|"]
    for s in run_report["stages"]:
        r = s["report"]
        lines.append(f"| {s['stage']} | {'ran' if s['ran'] else 'cached'} | {r.get('seconds', 0):.1f} | "
                     f"{_figures(s['stage'], r)} |")
    lines += [""]
    for s in run_report["stages"]:
        folder = out / s["stage"]
        pics = sorted(p.name for p in folder.glob("*.png")) if folder.exists() else []
        for name in pics:
            lines.append(f"![{s['stage']}: {name}]({s['stage']}/{name})")
            lines.append("")
    return "\n".join(lines) + "\n"
