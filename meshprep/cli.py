"""The ``meshprep`` command line. It parses arguments, runs one stage, writes its outputs
and a report; the work is in :mod:`pipelines`.

Exit status: 0 success, 2 bad input (one line on stderr), 1 internal failure.
"""

import json
import os
import sys
import traceback

import click

from . import __version__
from .atomic import write_text
from .errors import InputError

EXIT_OK, EXIT_INTERNAL, EXIT_INPUT = 0, 1, 2


def _write_report(path, report):
    if path:
        write_text(path, json.dumps(report, indent=2, default=str) + "\n")


report_option = click.option("--report", "report", type=click.Path(dir_okay=False),
                             help="Write the stage's JSON report here.")


class PipelineOrder(click.Group):
    """Lists commands in pipeline order (DESIGN.md), not alphabetically."""

    def list_commands(self, ctx):
        return list(self.commands)


@click.group(cls=PipelineOrder, context_settings={"help_option_names": ["-h", "--help"], "max_content_width": 110})
@click.version_option(__version__, prog_name="meshprep")
def cli():
    """Prepare a huge scanned model and a day of HDR skies for real-time, pre-lit display
    from a fixed viewing region (a VR room, a kiosk, a virtual window).

    Every stage reads the scene manifest or the previous stage's files, takes --report R.json,
    and exits 0 on success, 2 on bad input, 1 on an internal failure.
    """


@cli.command(short_help='Write a synthetic Parthenon-like scene with a day of HDR skies and its scene.toml.')
@click.argument("outdir", type=click.Path(file_okay=False))
@click.option("--scale", type=click.Choice(["small", "medium", "large"]), default="small", show_default=True,
              help="small ~150k scan triangles (tests), medium ~2M, large ~10M.")
@click.option("--seed", type=int, default=0, show_default=True, help="Random seed: same seed, same bytes.")
@click.option("--date", "date", type=click.DateTime(["%Y-%m-%d"]), default=None,
              help="Day of the sky probes (default 2026-06-21).")
@click.option("--minutes", type=int, default=None, help="Minutes between sky probes (default by scale: 20/10/5).")
@click.option("--force", is_flag=True, help="Replace OUTDIR if it exists (only once the new scene is complete).")
@report_option
def synth(outdir, scale, seed, date, minutes, force, report):
    """Write a synthetic Parthenon-like scene with a day of HDR skies and its scene.toml."""
    from meshprep.pipelines.synth import synth as run_synth

    from .progress import Bars

    with Bars() as bars:
        rep = run_synth(outdir, scale, seed, date.date() if date else None, minutes, force, bars)
    _write_report(report, rep)
    click.echo(f"wrote {outdir}/scene.toml: {rep['temple_triangles']:,} scan triangles in {rep['chunks']} chunks, "
               f"{rep['ground_triangles']:,} ground, {rep['filler_triangles']} filler, {rep['sky_images']} sky "
               f"probes ({rep['seconds']:.1f} s)")


@cli.command(short_help='Validate SCENE.toml and load every mesh it names; print what it holds.')
@click.argument("scene", type=click.Path(dir_okay=False))
@report_option
def check(scene, report):
    """Validate SCENE.toml and load every mesh it names; print what it holds."""
    from meshprep.pipelines.check import check_scene

    rep = check_scene(scene)
    _write_report(report, rep)
    for line in rep["summary"]:
        click.echo(line)


@cli.command(short_help='Repair CAD filler: conforming split to a max edge, remove self-intersecting and redundant parts.')
@click.argument("filler", type=click.Path(dir_okay=False))
@click.option("-o", "out", required=True, type=click.Path(dir_okay=False), help="Repaired filler mesh (PLY/OBJ).")
@click.option("--max-edge", type=float, default=None, help="Longest edge allowed [m] (default from the scan).")
@click.option("--scan", multiple=True, type=click.Path(dir_okay=False), help="Scanned mesh(es) the filler must not duplicate.")
@click.option("--tolerance", type=float, default=None, help="Distance [m] within which a filler face lies on the scan (default: half the scan resolution).")
@click.option("--picture", type=click.Path(dir_okay=False), default=None, help="Write a PNG of the filler coloured by what became of each face.")
@report_option
def split(filler, out, max_edge, scan, tolerance, picture, report):
    """Repair CAD filler: conforming split to a max edge, remove self-intersecting and redundant parts."""
    from meshprep.pipelines.split import split_stage

    rep = split_stage(filler, out, max_edge, scan, tolerance, picture)
    _write_report(report, rep)
    click.echo(f"wrote {out}: {rep['input_triangles']:,} -> {rep['output_triangles']:,} triangles (max edge "
               f"{rep['max_edge_m']:.3g} m); removed {rep['duplicate_faces_removed']} duplicate, "
               f"{rep.get('on_scan_removed', 0)} on-scan, {rep.get('inside_scan_removed', 0)} buried, "
               f"{rep['intersection_faces_removed']} intersecting faces ({rep['intersection_area_m2']:.3g} m²); "
               f"{rep['intersecting_pairs_after']} intersecting pairs left")


@cli.command(short_help='Distance-banded static LOD: merge chunks, simplify per band, crack-free seams.')
@click.argument("scene", type=click.Path(dir_okay=False))
@click.option("-o", "out", required=True, type=click.Path(dir_okay=False))
@click.option("--budget", type=int, default=None, help="Total triangle budget (error spent evenly across bands).")
@click.option("--pixel-error", type=float, default=1.0, show_default=True,
              help="Geometric error allowed, in window pixels seen from the room point nearest to each band.")
@click.option("--first-band", type=float, default=10.0, show_default=True, help="Outer limit of the first band [m]; limits double.")
@click.option("--picture", type=click.Path(dir_okay=False), default=None, help="Write a PNG of the bands.")
@click.option("--enforce/--no-enforce", default=True, show_default=True,
              help="Tighten meshoptimizer's error per band until the measured Hausdorff distance fits the pixel error.")
@report_option
def lod(scene, out, budget, pixel_error, first_band, picture, enforce, report):
    """Distance-banded static LOD: merge chunks, simplify per band, crack-free seams."""
    from meshprep.pipelines.lod import lod_stage

    from .progress import Bars

    with Bars() as bars:
        rep = lod_stage(scene, out, budget, pixel_error, first_band, picture, bars, enforce)
    _write_report(report, rep)
    worst = max((b.get("hausdorff_px") or 0.0 for b in rep["bands"]), default=0.0)
    click.echo(f"wrote {out}: {rep['input_triangles']:,} -> {rep['output_triangles']:,} triangles in "
               f"{len(rep['bands'])} bands at {rep['pixel_error']:.3g} px; worst band Hausdorff {worst:.2f} px; "
               f"{rep['new_boundary_edges']} new boundary edges")


@cli.command(short_help='Remove every face no point of the room can see through its windows; measure the error.')
@click.argument("mesh", type=click.Path(dir_okay=False))
@click.option("--scene", required=True, type=click.Path(dir_okay=False), help="The scene manifest (room box, windows).")
@click.option("-o", "out", required=True, type=click.Path(dir_okay=False), help="The culled mesh (.ply or .obj).")
@click.option("--occluders", multiple=True, type=click.Path(dir_okay=False),
              help="Meshes that block the view but are not culled or written (several allowed).")
@click.option("--validate", type=int, default=0, show_default=True,
              help="Measure missing pixels from N random eye points (independent of the sampler's).")
@click.option("--pixel-stride", "stride", type=int, default=1, show_default=True,
              help="Validate every S-th pixel in each direction (counts scaled by S*S).")
@click.option("--seed", type=int, default=0, show_default=True, help="Same seed, same result.")
@click.option("--rays", type=int, default=None, help="Rays of the random sampling phase (default 40 per window pixel).")
@click.option("--ring", type=int, default=1, show_default=True, help="Rings of adjacent faces kept around the faces seen.")
@click.option("--min-new", type=int, default=None,
              help="Stop the adaptive phases when one finds fewer new faces (default 1: when one finds none).")
@click.option("--double-sided", is_flag=True, help="Faces are seen from both sides (thin or two-sided geometry): "
              "no back-face pass, and hits from behind count.")
@click.option("--curve", is_flag=True, help="With --validate: also measure the result after each sampling phase.")
@click.option("--picture", type=click.Path(dir_okay=False), help="PNG: kept and removed faces by pass, and the hit heat map.")
@report_option
def cull(mesh, scene, out, occluders, validate, stride, seed, rays, ring, min_new, double_sided, curve, picture, report):
    """Remove every face that no point of the room box can see through a window.

    Exact passes first (faces back-facing from all 8 box corners; faces outside every shaft
    from the box through a window), then from-region visibility sampling with Embree (box
    corners, random rays, adaptive phases around new finds and their silhouettes) and a
    safety ring. --validate N renders N random eye points through every window (first hit
    per pixel against the full model) and reports the missing pixels.
    """
    from meshprep.pipelines.cull import cull_stage

    from .progress import Bars

    with Bars() as bars:
        rep = cull_stage(mesh, scene, out, occluders, validate, stride, seed, rays, ring, double_sided, min_new,
                         picture, bars, curve)
    _write_report(report, rep)
    passes = ", ".join(f"{p['pass']} -{p['removed']:,}" for p in rep["passes"])
    line = (f"wrote {out}: {rep['input_triangles']:,} -> {rep['output_triangles']:,} triangles "
            f"({100 * rep['removed_fraction']:.1f} % removed: {passes}; ring +{rep['ring']['added']:,}); "
            f"{rep['sampling']['rays']:,} rays at {rep['sampling']['rays_per_second'] / 1e6:.2f} M/s "
            f"(Embree {100 * rep['sampling']['embree_share']:.0f} % of the workers' time)")
    v = rep.get("validation")
    if v and v.get("views"):
        line += (f"; missing pixels per view mean {v['mean_missing_px']:.2f}, max {v['max_missing_px']:.0f} "
                 f"over {v['views']} views (stride {v['pixel_stride']})")
    click.echo(line)


@cli.command(short_help='Cut into spatially compact, vertex-cache-optimised buffers (numbered OBJ + one glTF).')
@click.argument("mesh", type=click.Path(dir_okay=False))
@click.option("-o", "outdir", required=True, type=click.Path(file_okay=False))
@click.option("--max-triangles", type=int, default=20000, show_default=True)
@report_option
def buffers(mesh, outdir, max_triangles, report):
    """Cut into spatially compact, vertex-cache-optimised buffers (numbered OBJ + one glTF)."""
    from meshprep.pipelines.buffers import buffers_stage

    from .progress import Bars

    with Bars() as bars:
        rep = buffers_stage(mesh, outdir, max_triangles, progress=bars)
    _write_report(report, rep)
    click.echo(f"wrote {rep['buffers']} buffers to {outdir} (largest {rep['largest_buffer_triangles']:,} triangles, "
               f"{rep['largest_buffer_vertices']:,} vertices; vertex duplication {100 * rep['vertex_duplication']:.2f} %)")


@cli.command(short_help="Sun direction/colour and sky SH per time step (lapse.json), or one probe's SH.")
@click.argument("scene", required=False, type=click.Path(dir_okay=False))
@click.option("-o", "out", required=True, type=click.Path(dir_okay=False))
@click.option("--probe", type=click.Path(dir_okay=False), help="One HDR probe instead of a scene's day.")
@click.option("--mapping", type=click.Choice(["equirect", "angular"]), default="equirect", show_default=True)
@click.option("--order", type=click.Choice(["1", "2"]), default="1", show_default=True)
@click.option("--keep-sun", is_flag=True, help="Do not mask the sun out of the SH projection.")
@report_option
def sky(scene, out, probe, mapping, order, keep_sun, report):
    """Sun direction/colour and sky SH per time step (lapse.json), or one probe's SH."""
    from meshprep.pipelines.sky import probe_stage, sky_stage

    from .progress import Bars

    if probe and scene:
        raise click.UsageError("give SCENE.toml or --probe FILE, not both")
    if probe:
        rep = probe_stage(probe, out, mapping, int(order), keep_sun)
        click.echo(f"wrote {out}: order-{order} SH of {probe}; sun "
                   + ("found" if rep["sun_found"] else "not found") + (" and masked" if rep["masked_sr"] else ""))
    elif scene:
        with Bars() as bars:
            rep = sky_stage(scene, out, int(order), bars)
        truth = rep["fitted_vs_truth_deg"]
        click.echo(f"wrote {out}: {rep['entries']} lapse entries from {rep['probes']} probes "
                   f"({rep['probes_with_sun']} with a visible sun, {rep['fit_outliers']} rejected by the path fit); "
                   f"fitted sun vs SPA max {rep['fitted_vs_spa_deg']['max']:.3f} deg"
                   + (f", vs truth max {truth['max']:.3f} deg" if truth else ""))
    else:
        raise click.UsageError("give SCENE.toml (a day of probes) or --probe FILE (one probe)")
    _write_report(report, rep)


@cli.command(short_help="Per-vertex shadow bits per sun step and SH transfer with interreflections (baked.glb + lapse.json).")
@click.argument("mesh", type=click.Path(dir_okay=False))
@click.option("--scene", required=True, type=click.Path(dir_okay=False))
@click.option("-o", "outdir", required=True, type=click.Path(file_okay=False))
@click.option("--rays", "n_rays", type=int, default=256, show_default=True, help="Transfer rays per vertex (stratified, cosine-weighted).")
@click.option("--bounces", type=int, default=4, show_default=True, help="Interreflection bounces.")
@click.option("--order", type=click.Choice(["1", "2"]), default="1", show_default=True, help="SH order of transfer and sky.")
@click.option("--seed", type=int, default=0, show_default=True)
@report_option
def bake(mesh, scene, outdir, n_rays, bounces, order, seed, report):
    """Per-vertex shadow bits per sun step and SH transfer with interreflections (baked.glb + lapse.json)."""
    from meshprep.pipelines.bake import bake_stage

    from .progress import Bars

    with Bars() as bars:
        rep = bake_stage(mesh, scene, outdir, n_rays, bounces, int(order), seed=seed, progress=bars)
    _write_report(report, rep)
    click.echo(f"wrote {outdir}/baked.glb and lapse.json: {rep['vertices']:,} vertices, {rep['shadow_steps']} shadow "
               f"steps ({rep['shadow_rays']:,} shadow rays, {rep['skipped_sun_down'] + rep['skipped_facing_away']:,} "
               f"skipped), {rep['transfer_rays']:,} transfer rays, {rep['bounces']} bounces; "
               f"{rep['rays_per_second'] / 1e6:.2f} M rays/s overall")


@cli.command(short_help="Render a baked package through the windows at a time of day (PNG; stereo pairs).")
@click.argument("outdir", type=click.Path(file_okay=False))
@click.option("--scene", required=True, type=click.Path(dir_okay=False), help="The scene manifest (windows, room, sky).")
@click.option("--time", "time_", required=True, help="Local time HH:MM (the nearest lapse entry is drawn).")
@click.option("-o", "out", required=True, type=click.Path(dir_okay=False), help="The frame (.png).")
@click.option("--exposure", type=float, default=None, help="Exposure in stops (default: the entry's automatic one).")
@click.option("--eye", default=None, help="Eye position X,Y,Z [m] in the room (default: the room's centre).")
@click.option("--stereo", is_flag=True, help="A left | right pair per window (off-axis from each eye).")
@click.option("--eye-separation", type=float, default=0.064, show_default=True, help="Stereo eye separation [m].")
@click.option("--window", default=None, help="Draw only this window (default: every window, side by side).")
@click.option("--size", default=None, help="WIDTHxHEIGHT per view (default: the window's pixels).")
@report_option
def render(outdir, scene, time_, out, exposure, eye, stereo, eye_separation, window, size, report):
    """Render a baked package (the folder `meshprep bake` wrote) through the scene's windows:
    the seed system's vertex shader (shadow bit x Lambert + SH dot product, x albedo,
    exposure, sRGB) in OpenGL, headless, with the sky probe on a dome."""
    from meshprep.pipelines.render import render_stage

    rep = render_stage(outdir, scene, time_, out, exposure, eye, stereo, eye_separation, window, size)
    _write_report(report, rep)
    click.echo(f"wrote {out}: {rep['time_local']} (entry {rep['entry']}, shadow step {rep['shadow_step']}), "
               f"{len(rep['windows'])} window(s){' in stereo' if stereo else ''}, exposure {rep['exposure_stops']:+.2f} "
               f"stops, {rep['frame_seconds'] * 1000:.0f} ms to draw")


@cli.command(short_help="The whole day through the windows as a video (.mp4 or .gif); reports frames per second.")
@click.argument("outdir", type=click.Path(file_okay=False))
@click.option("--scene", required=True, type=click.Path(dir_okay=False))
@click.option("-o", "out", required=True, type=click.Path(dir_okay=False), help="DAY.mp4 (H.264) or DAY.gif.")
@click.option("--fps", type=float, default=24, show_default=True, help="Frames per second of the video.")
@click.option("--size", default="512x384", show_default=True, help="WIDTHxHEIGHT per view.")
@click.option("--every", type=int, default=1, show_default=True, help="Use every N-th lapse entry.")
@click.option("--window", default=None, help="Only this window (default: every window, side by side).")
@click.option("--eye", default=None, help="Eye position X,Y,Z [m] (default: the room's centre).")
@click.option("--heads", default=None, help="Head positions, one 'x y z' line per frame (a file, or - for stdin).")
@click.option("--exposure", type=float, default=None, help="Fixed exposure in stops (default: automatic per entry).")
@click.option("--stereo", is_flag=True)
@click.option("--eye-separation", type=float, default=0.064, show_default=True)
@report_option
def timelapse(outdir, scene, out, fps, size, every, window, eye, heads, exposure, stereo, eye_separation, report):
    """The whole day through every window, one frame per lapse entry (two sky images per
    shadow step, as the seed system played it)."""
    from meshprep.pipelines.render import timelapse_stage

    from .progress import Bars

    with Bars() as bars:
        rep = timelapse_stage(outdir, scene, out, fps, size, window, eye, exposure, every, heads, stereo,
                              eye_separation, bars)
    _write_report(report, rep)
    click.echo(f"wrote {out}: {rep['frames']} frames of {rep['views_per_frame']} view(s) at {rep['size'][0]}x"
               f"{rep['size'][1]}; rendered at {rep['frames_per_second']:.1f} frames/s "
               f"({rep['views_per_second']:.1f} views/s, {rep['gl_renderer'] or 'OpenGL'}), encoded in "
               f"{rep['encode_seconds']:.1f} s")


@cli.command(short_help="Open an interactive viewer (time slider, play/pause, exposure) where a display exists.")
@click.argument("outdir", type=click.Path(file_okay=False))
@click.option("--scene", required=True, type=click.Path(dir_okay=False))
def view(outdir, scene):
    """Interactive pyvista window on a baked package: a time slider, space to play or pause,
    + and - for exposure. Needs a display; headless, use render or timelapse."""
    from meshprep.pipelines.render import view_stage

    view_stage(outdir, scene)


@cli.command(short_help="Every stage in order (split, lod, cull, buffers, sky, bake, render), cached; a report.")
@click.argument("scene", type=click.Path(dir_okay=False))
@click.option("-o", "outdir", required=True, type=click.Path(file_okay=False))
@click.option("--pixel-error", type=float, default=1.0, show_default=True, help="lod: error bound [px].")
@click.option("--budget", type=int, default=None, help="lod: total triangle budget instead.")
@click.option("--cull-rays", type=int, default=None, help="cull: random-phase rays (default 40 per window pixel).")
@click.option("--validate", type=int, default=100, show_default=True, help="cull: validation eye points.")
@click.option("--pixel-stride", "validate_stride", type=int, default=4, show_default=True, help="cull: validation stride.")
@click.option("--ring", type=int, default=1, show_default=True, help="cull: safety ring.")
@click.option("--bake-rays", type=int, default=256, show_default=True, help="bake: transfer rays per vertex.")
@click.option("--bounces", type=int, default=4, show_default=True)
@click.option("--order", type=click.Choice(["1", "2"]), default="1", show_default=True)
@click.option("--frames", default="07:30,13:15,19:00", show_default=True, help="render: local times, comma-separated.")
@click.option("--frame-size", default="512x384", show_default=True, help="render: WIDTHxHEIGHT per view.")
@click.option("--no-timelapse", is_flag=True, help="render: skip the day's video.")
@click.option("--seed", type=int, default=0, show_default=True)
@report_option
def run(scene, outdir, pixel_error, budget, cull_rays, validate, validate_stride, ring, bake_rays, bounces, order,
        frames, frame_size, no_timelapse, seed, report):
    """Run every stage into OUTDIR/<stage>/, each cached under a content hash of its inputs
    and parameters: a rerun skips what did not change, a changed option reruns only the
    stages that depend on it, and an interrupted run resumes. Writes OUTDIR/report.md."""
    from meshprep.pipelines.run import RunOptions, run_pipeline

    from .progress import Bars

    times = tuple(t.strip() for t in frames.split(",") if t.strip())
    opt = RunOptions(pixel_error=pixel_error, budget=budget, cull_rays=cull_rays, validate=validate,
                     validate_stride=validate_stride, ring=ring, seed=seed, bake_rays=bake_rays, bounces=bounces,
                     order=int(order), frames=times, frame_size=frame_size, timelapse=not no_timelapse)
    with Bars() as bars:
        rep = run_pipeline(scene, outdir, opt, bars)
    _write_report(report, rep)
    ran = [s["stage"] for s in rep["stages"] if s["ran"]]
    click.echo(f"wrote {outdir}/report.md: {len(rep['stages'])} stages in {rep['seconds']:.1f} s; ran "
               f"{', '.join(ran) if ran else 'none'}; cached {len(rep['stages']) - len(ran)}")


@cli.command(short_help='Synthesise the small scene and run every stage on it (meshprep run); pictures and a summary.')
@click.option("-o", "outdir", default="meshprep-demo", show_default=True, type=click.Path(file_okay=False))
@report_option
def demo(outdir, report):
    """Synthesise the small scene and run every stage on it (meshprep run); pictures and a summary."""
    from meshprep.pipelines.demo import demo as run_demo

    from .progress import Bars

    with Bars() as bars:
        rep = run_demo(outdir, bars)
    table = rep.pop("table")
    _write_report(report or os.path.join(outdir, "demo_report.json"), rep)
    from rich.console import Console

    Console().print(table)
    click.echo(f"pictures: {', '.join(rep['pictures'])}")


def _fail(message, code):
    sys.stderr.write(message.rstrip().replace("\n", " ") + "\n")
    return code


#: options that take several values, as in ``--scan a.ply b.ply`` (DESIGN.md's ``--scan MESH ...``)
GREEDY_OPTIONS = ("--scan", "--occluders")


def expand_greedy(argv):
    """Rewrite ``--scan a b c`` as ``--scan a --scan b --scan c`` (up to the next option)."""
    out, current = [], None
    for arg in argv:
        if arg in GREEDY_OPTIONS:
            current = arg
            continue
        if current and not arg.startswith("-"):
            out += [current, arg]
            continue
        current = None
        out.append(arg)
    return out


def main(argv=None):
    """Entry point: run the command line and map failures to exit statuses."""
    argv = expand_greedy(sys.argv[1:] if argv is None else list(argv))
    try:
        cli.main(args=argv, prog_name="meshprep", standalone_mode=False)
    except click.exceptions.Exit as exc:
        return exc.exit_code
    except click.exceptions.Abort:
        return _fail("meshprep: aborted", EXIT_INTERNAL)
    except click.exceptions.UsageError as exc:
        cmd = exc.ctx.command_path if exc.ctx else "meshprep"
        return _fail(f"{cmd}: error: {exc.format_message()} (see '{cmd} --help')", EXIT_INPUT)
    except click.exceptions.ClickException as exc:
        return _fail(f"meshprep: error: {exc.format_message()}", EXIT_INPUT)
    except InputError as exc:
        return _fail(f"meshprep: error: {exc}", EXIT_INPUT)
    except KeyboardInterrupt:
        return _fail("meshprep: interrupted", EXIT_INTERNAL)
    except Exception as exc:  # internal failure: one line, traceback on request
        if os.environ.get("MESHPREP_DEBUG"):
            traceback.print_exc()
        return _fail(f"meshprep: internal error: {type(exc).__name__}: {exc} "
                     "(set MESHPREP_DEBUG=1 for the traceback)", EXIT_INTERNAL)
    return EXIT_OK


def entry():
    """Console-script entry: exit with :func:`main`'s status."""
    sys.exit(main())


if __name__ == "__main__":
    entry()
