"""The stage registry: one record per stage — its parameters, the artefacts it takes and
writes, its function and its summary line. The command line (:mod:`meshprep.cli`),
``meshprep run``'s options, cache keys and report (:mod:`meshprep.pipelines.run`) are
generated from :data:`REGISTRY`; docs/design.md says how to add a stage.

The pipeline's graph is the ``upstream`` of each record's inputs::

    scene.filler, scene.chunks ──> split ──filler──> lod <── scene, scene.chunks, scene.ground
                                     │                │
                                     │               mesh
                                     │                v
                                     │              cull <── scene ──> sky <── scene.probes
                                     │                │                 │
                                     │               mesh             lapse
                                     │                v                 │
                                     │             buffers              │
                                     │                │                 │
                                     │             buffers              │
                                     v                v                 v
          scene.chunks, scene.ground, filler ──────> bake <── cull's mesh
                                                      │
                                                   package
                                                      v
                                                    render
"""

import datetime as dt
from dataclasses import replace

from meshprep.cull.sampler import RAYS_PER_PIXEL
from meshprep.pipelines.bake import bake_stage, bake_summary
from meshprep.pipelines.buffers import buffers_stage, buffers_summary
from meshprep.pipelines.check import check_stage, check_summary
from meshprep.pipelines.cull import cull_stage, cull_summary
from meshprep.pipelines.export import export_stage, export_summary, parse_time
from meshprep.pipelines.lod import lod_stage, lod_summary
from meshprep.pipelines.refine import refine_stage, refine_summary
from meshprep.pipelines.registry import Param, Port, Stage
from meshprep.pipelines.render import (
    need_display,
    normal_eye,
    normal_size,
    normal_times,
    parse_eye,
    parse_size,
    parse_times,
    render_stage,
    render_summary,
    timelapse_stage,
    timelapse_summary,
    view_stage,
)
from meshprep.pipelines.sky import probe_stage, probe_summary, sky_stage, sky_summary
from meshprep.pipelines.split import split_stage, split_summary
from meshprep.pipelines.synth import synth_stage, synth_summary
from meshprep.pipelines.web import serve_stage, web_stage, web_summary
from meshprep.synthetic.scales import SCALES


def _parse_date(text):
    from meshprep.infra.errors import InputError

    try:
        return dt.date.fromisoformat(str(text))
    except ValueError:
        raise InputError(f"--date {text!r}: give the day as YYYY-MM-DD, e.g. 2026-06-21") from None


def _wxh(size):
    return f"{size[0]}x{size[1]}" if size[1] else f"{size[0]} wide, at the window's aspect"


def _check_date(value):
    if isinstance(value, dt.datetime):
        return value.date()
    if isinstance(value, dt.date):
        return value
    return _parse_date(value)


# -- parameters several stages share: one declaration each -----------------------------------

THREADS = Param("threads", int, None, "Worker threads (the ray casts, lod's tiles, libigl's distance queries: N threads are N cores); "
                "the result does not depend on it", low=1,
                short="-j", cache=False, derived="every core", high=1024)
SEED = Param("seed", int, 0, "Random seed: the same seed gives the same result", low=0, high=2**32 - 1)
COMPRESS = Param("compress", bool, False, "Write the GLB with EXT_meshopt_compression (meshoptimizer's codecs) and "
                 "KHR_mesh_quantization where within bounds (positions within 1 mm, normals within 0.4 deg); the "
                 "bake's attributes and the albedo decode bit for bit")
SCHEDULER = Param("scheduler", str, None, "Run the heavy loops (the sky's probes, lod's bands or tiles, cull's ray "
                  "batches, bake's shadow and transfer rays) as tasks on a Dask cluster: local, local:N (N worker "
                  "processes here) or a scheduler's address (tcp://host:8786); the result does not depend on it",
                  metavar="ADDRESS", cache=False)
ORDER = Param("order", int, 1, "SH order of the sky and the transfer: 1 (4 coefficients, the seed system's) or "
              "2 (9)", choices=(1, 2))
WINDOW = Param("window", str, None, "Draw only this window", derived="every window, side by side", metavar="NAME",
               run=False)
EYE = Param("eye", tuple, None, "Eye position in the room", unit="m", derived="the room's centre", metavar="X,Y,Z",
            parse=parse_eye, normalise=normal_eye, run=False)
EXPOSURE = Param("exposure", float, None, "Exposure", unit="stops", derived="each lapse entry's automatic one",
                 metavar="STOPS", run=False, low=-40.0, high=40.0)
STEREO = Param("stereo", bool, False, "A left | right pair per window (off-axis from each eye)", run=False)
EYE_SEPARATION = Param("eye_separation", float, 0.064, "Stereo eye separation", unit="m", above=0, run=False, high=1.0)
SHADOWS = Param("shadows", str, "map", "The sun's shadow: map (per pixel, from a depth map drawn from the sun and "
                "filtered to its 0.53 deg disc; the baked state where the map cannot tell) or baked (the bake's state "
                "per vertex, the seed's)", choices=("map", "baked"), metavar="map|baked")

# -- the artefacts stages hand on ------------------------------------------------------------

SCENE = Port("scene", "scene", "The scene manifest (room box, windows, site, sky)", cli="--scene",
             upstream="scene")
SCENE_ARG = Port("scene", "scene", "The scene manifest", cli="SCENE", upstream="scene")
#: the manifest as the geometry stages read it: the model's files and units, the room and its
#: windows (a change of [site], [sky] or [lapse] does not rerun lod or cull)
GEOMETRY = ("model", "room")
PACKAGE_SCENE = Port("scene", "scene", "The scene manifest, for its room box and windows; default: the ones the "
                     "package keeps (and its sky dome either way)", cli="--scene", required=False, upstream="scene")
CHUNKS = Port("chunks", "meshes", "The scanned chunks (full resolution)", upstream="scene.chunks")
GROUND = Port("ground", "mesh", "The ground", required=False, upstream="scene.ground")
REPAIRED_FILLER = Port("filler", "mesh", "The repaired CAD filler (`meshprep split`'s output); default: split "
                       "the manifest's filler first", cli="--filler", required=False, upstream="split.filler")
PACKAGE = Port("package", "package", "A baked package (the folder `meshprep bake` wrote)", cli="PACKAGE",
               upstream="bake.package")


SPLIT = Stage(
    name="split",
    help="Repair CAD filler: conforming split to a max edge, remove self-intersecting and redundant parts.",
    function=split_stage, summary=split_summary,
    params=(
        Param("max_edge", float, None, "Longest edge allowed", unit="m", above=0,
              derived="the scan's median edge length", metavar="M", high=1000.0),
        Param("tolerance", float, None, "Distance within which a filler face lies on the scan", unit="m",
              above=0, derived="half the scan's resolution", metavar="M", high=100.0),
        THREADS,
    ),
    takes=(
        Port("filler", "mesh", "The CAD filler mesh", cli="FILLER", upstream="scene.filler"),
        Port("scan", "meshes", "Scanned mesh(es) the filler must not duplicate", cli="--scan", required=False,
             multiple=True, upstream="scene.chunks"),
    ),
    writes=(
        Port("filler", "mesh64", "The repaired filler (PLY/OBJ)", cli="-o", file="filler_split.ply"),
        Port("picture", "picture", "A PNG of the filler coloured by what became of each face", cli="--picture",
             required=False, file="split.png"),
    ),
)

LOD = Stage(
    name="lod",
    help="Distance-banded static LOD: merge chunks, simplify per band, crack-free seams.",
    function=lod_stage, summary=lod_summary,
    params=(
        Param("budget", int, None, "Total triangle budget (one pixel error shared by every band) instead of "
              "--pixel-error", unit="triangles", low=1, high=2**31 - 1),
        Param("pixel_error", float, 1.0, "Geometric error allowed, in window pixels seen from the room point "
              "nearest to each band", unit="px", above=0, metavar="PX", high=1000.0),
        Param("first_band", float, 10.0, "Outer limit of the first band; the limits double", unit="m", above=0,
              metavar="M", run=False, high=1e6),
        Param("enforce", bool, True, "Keep every band's measured two-sided distance within its bound: lock the "
              "input vertices where it is exceeded and simplify again", run=False),
        Param("stream", bool, True, "Read the chunks one at a time into a spool on disk and simplify a tile at a "
              "time (enforced, without --budget): memory grows with the tile, not the model; --no-stream joins "
              "the scan's chunks in memory and reads them as one chunk (the same enforced lod, tiled by median "
              "planes instead of along the chunks)", run=False),
        THREADS,
        SCHEDULER,
    ),
    takes=(replace(SCENE_ARG, sections=GEOMETRY), CHUNKS, GROUND, REPAIRED_FILLER),
    writes=(
        Port("mesh", "mesh", "The simplified scene (PLY/OBJ)", cli="-o", file="lod.ply"),
        Port("picture", "picture", "A PNG of the bands", cli="--picture", required=False, file="lod.png",),
    ),
)

CULL = Stage(
    name="cull",
    help="Remove every face no point of the room can see through its windows; measure the error.",
    doc="""Remove every face that no point of the room box can see through a window.

    Exact passes first (faces back-facing from all 8 box corners; faces outside every shaft
    from the box through a window), then from-region visibility sampling with Embree (box
    corners, random rays, adaptive phases around new finds and their silhouettes) and a
    safety ring. --validate N renders N random eye points through every window (first hit
    per pixel against the full model) and reports the missing pixels.""",
    function=cull_stage, summary=cull_summary,
    params=(
        Param("validate", int, 0, "Measure missing pixels from N random eye points (independent of the sampler's)",
              unit="eye points", low=0, run_default=100, high=10_000),
        Param("pixel_stride", int, 1, "Validate every S-th pixel in each direction (counts scaled by S*S)", low=1,
              run_default=4, high=1024),
        SEED,
        Param("random_rays", int, None, "Rays of the random sampling phase", unit="rays", low=0,
              derived=f"{RAYS_PER_PIXEL} per window pixel", aliases=("--rays",), run_aliases=("--cull-rays",), high=10**10),
        Param("ring", int, 1, "Rings of adjacent faces kept around the faces seen", low=0, high=64),
        Param("min_new", int, None, "Stop the adaptive phases when one finds fewer new faces", unit="faces",
              low=1, derived="1, when one finds none", high=2**31 - 1),
        Param("double_sided", bool, False, "Faces are seen from both sides (thin or two-sided geometry): no "
              "back-face pass, and hits from behind count"),
        Param("curve", bool, False, "With --validate: also measure the result after each sampling phase",
              run=False),
        THREADS,
        SCHEDULER,
    ),
    takes=(
        Port("mesh", "mesh", "The mesh to cull (lod's output)", cli="MESH", upstream="lod.mesh"),
        replace(SCENE, sections=GEOMETRY),
        Port("occluders", "meshes", "Meshes that block the view but are not culled or written", cli="--occluders",
             required=False, multiple=True),
    ),
    writes=(
        Port("mesh", "mesh", "The culled mesh (PLY/OBJ)", cli="-o", file="cull.ply"),
        Port("picture", "picture", "A PNG of the kept and removed faces by pass, and the hit heat map",
             cli="--picture", required=False, file="cull.png"),
    ),
)

REFINE = Stage(
    name="refine",
    help="Refine the culled mesh where its direct light changes over the day, before its buffers are cut.",
    doc="""Split the edges across which the direct light differs most over the day (shadow edges,
    sunlit and shaded sides), conformingly (no T-junction, no vertex moved), within a triangle
    budget: per-vertex shading then follows the shadows' edges. Shadow rays toward the lapse
    table's sun against the full-resolution scene. `meshprep run` runs it with --refine (between
    cull and buffers; buffers and bake then take the refined mesh).""",
    function=refine_stage, summary=refine_summary, when="refine", passes=(("mesh", "mesh"),),
    params=(
        Param("refine", bool, True, "Refine the culled mesh where the light changes before its buffers are cut "
              "(buffers and bake take the refined mesh)", cli=False, run_default=False),
        Param("refine_budget", float, 0.2, "The triangles that may be added, as a share of the mesh's (0.2: +20 %)",
              above=0, high=4.0),
        THREADS,
    ),
    takes=(
        Port("mesh", "mesh", "The runtime mesh (cull's output)", cli="MESH", upstream="cull.mesh"),
        SCENE,
        Port("lapse", "lapse", "The lapse table (`meshprep sky`'s lapse.json); default: run the sky stage first",
             cli="--lapse", required=False, upstream="sky.lapse", expose=("order",)),
        CHUNKS, GROUND, REPAIRED_FILLER,
    ),
    writes=(Port("mesh", "mesh64", "The refined mesh (.ply: its new vertices in full)", cli="-o", file="refine.ply"),),
)

BUFFERS = Stage(
    name="buffers",
    help="Cut into spatially compact, vertex-cache-optimised buffers (numbered OBJ + one glTF).",
    function=buffers_stage, summary=buffers_summary,
    params=(
        Param("max_triangles", int, 20000, "Triangles per buffer at most", unit="triangles", low=100, high=1_000_000),
        Param("max_vertices", int, 65535, "Vertices per buffer at most (16-bit indices)", unit="vertices", low=3,
              high=65535, cli=False, run=False),
        COMPRESS,
    ),
    takes=(Port("mesh", "mesh", "The mesh to cut (cull's output, or refine's where it ran)", cli="MESH",
                upstream="refine.mesh"),),
    writes=(Port("buffers", "buffers", "The folder of buffers: buffer_NNNN.obj, buffers.glb, index_maps.npz, "
                 "buffers.png", cli="-o", file=""),),
)

SKY = Stage(
    name="sky",
    help="Sun direction/colour and sky SH per time step (lapse.json), or one probe's SH.",
    doc="""Sun direction and colour and the sky's SH per time step (SCENE -o lapse.json: the
    lapse table), from a scene's probes where it has them and from the sun's ephemeris and a
    clear-sky model (Preetham, [sky] turbidity) between, beyond or instead of them; or one
    probe's SH coefficients and sun (--probe FILE -o sh.json).""",
    function=sky_stage, summary=sky_summary,
    params=(ORDER, SCHEDULER),
    takes=(Port("scene", "scene", "The scene manifest (its probes, if any)", cli="SCENE", upstream="scene"),
           Port("probes", "probes", "The day's probes", upstream="scene.probes")),
    writes=(Port("lapse", "lapse", "The lapse table (lapse.json)", cli="-o", file="lapse.json"),),
)

PROBE = Stage(
    name="probe",
    help="One HDR probe's SH coefficients and sun.",
    function=probe_stage, summary=probe_summary, in_run=False, command=False,
    params=(
        Param("mapping", str, "equirect", "The probe's mapping", choices=("equirect", "angular")),
        ORDER,
        Param("keep_sun", bool, False, "Do not mask the sun out of the SH projection"),
    ),
    takes=(Port("probe", "path", "One HDR probe instead of a scene's day", cli="--probe"),),
    writes=(Port("sh", "sh", "with --probe, the probe's SH coefficients and sun (sh.json)", cli="-o"),),
)

BAKE = Stage(
    name="bake",
    help="Per-vertex shadow bits per sun step and SH transfer with interreflections (baked.glb + lapse.json).",
    function=bake_stage, summary=bake_summary,
    params=(
        Param("transfer_rays", int, 256, "Transfer rays per vertex (stratified, cosine-weighted)", unit="rays",
              low=1, aliases=("--rays",), run_aliases=("--bake-rays",), high=65_536),
        Param("bounces", int, 4, "Interreflection bounces", low=0, high=64),
        Param("adaptive_transfer", float, 0.0, "Share of the transfer rays held back from the first pass and cast "
              "again where the estimated noise of a vertex's sky light is largest (three times its first-pass rays "
              "there; no more rays in all); 0: the same rays at every vertex", low=0, high=0.75),
        Param("continuous_shadows", bool, False, "Shadows that sweep between steps: the time of every change of a "
              "vertex's shadow state, found by bisection with extra rays, as one more VEC4 attribute (_SHADOWTIME); "
              "the seed's mask alone by default"),
        Param("bounced_sun", bool, True, "Sunlight after the interreflection bounces, per shadow step, fitted by "
              "four basis functions of the day per vertex (one more VEC4 attribute, _SUNBOUNCE; their weights per "
              "lapse entry in lapse.json): closer to a full path tracer on every scene measured; --no-bounced-sun: "
              "the seed's equation, which has none"),
        Param("sun_samples", int, 1, "Shadow rays per vertex and step toward points of the sun's disc (0.53 deg): "
              "above 1, a soft sun — the visible share in four levels (a second bit-plane, _SHADOWSOFT) instead of "
              "the centre's one bit", unit="rays", low=1, high=256),
        SEED,
        THREADS,
        COMPRESS,
        SCHEDULER,
    ),
    takes=(
        Port("mesh", "mesh", "The runtime mesh (cull's output, or refine's where it ran)", cli="MESH",
             upstream="refine.mesh"),
        SCENE,
        Port("lapse", "lapse", "The lapse table (`meshprep sky`'s lapse.json); default: run the sky stage first",
             cli="--lapse", required=False, upstream="sky.lapse", expose=("order",)),
        Port("buffers", "buffers", "The mesh's buffers (the folder `meshprep buffers` wrote for it); default: cut "
             "them first", cli="--buffers", required=False, upstream="buffers.buffers", expose=("max_triangles",)),
        CHUNKS, GROUND, REPAIRED_FILLER,
    ),
    writes=(Port("package", "package", "The baked package: baked.glb, lapse.json, shadow_uint32.npz, "
                 "transfer_noise.npz, baked_view.png", cli="-o", file=""),),
)

RENDER = Stage(
    name="render",
    help="Render a baked package through the windows at a time of day (PNG; stereo pairs).",
    doc="""Render a baked package (the folder `meshprep bake` wrote) through the scene's windows:
    the seed system's shading equation (shadow x Lambert + SH dot product, x albedo,
    exposure, sRGB) in OpenGL, headless, with the sky probe on a dome; the sun's shadow per
    pixel from a depth map drawn from the sun (--shadows baked: the bake's bit per vertex).""",
    function=render_stage, summary=render_summary,
    params=(
        Param("times", tuple, None, "Local time HH:MM (the nearest lapse entry is drawn; with continuous "
              "shadows the time itself; meshprep run takes several, comma-separated)",
              metavar="HH:MM", parse=parse_times,
              normalise=normal_times, required=True, flag="--time", run_flag="--frames",
              run_default=("07:30", "13:15", "19:00")),
        Param("size", tuple, None, "Pixels per view (W alone: the height from the window's aspect)",
              derived="the window's", metavar="WxH", parse=parse_size, normalise=normal_size, format=_wxh,
              run_flag="--frame-size", run_default=(512, 0)),
        EXPOSURE, EYE, STEREO, EYE_SEPARATION, WINDOW, SHADOWS,
        Param("timelapse", bool, False, "Also write the day's video (day.mp4)", cli=False, run_default=True),
    ),
    takes=(PACKAGE, PACKAGE_SCENE),
    writes=(Port("frames", "frames", "The frame (.png)", cli="-o", file=""),
            Port("video", "video", "The day's video", file="day.mp4")),
)

TIMELAPSE = Stage(
    name="timelapse",
    help="The whole day through the windows as a video (.mp4 or .gif); reports frames per second.",
    doc="""The whole day through every window, one frame per lapse entry (two sky images per
    shadow step, as the seed system played it).""",
    function=timelapse_stage, summary=timelapse_summary, in_run=False,
    params=(
        Param("fps", float, 24.0, "Frames per second of the video", above=0, high=240.0),
        Param("size", tuple, (512, 0), "Pixels per view (W alone: the height from the window's aspect)",
              metavar="WxH", parse=parse_size, normalise=normal_size, format=_wxh),
        Param("every", int, 1, "Use every N-th lapse entry", low=1, high=1_000_000),
        WINDOW, EYE,
        Param("heads", str, None, "Head positions, one 'x y z' line per frame (a file, or - for stdin)", metavar="FILE"),
        EXPOSURE, STEREO, EYE_SEPARATION, SHADOWS,
    ),
    takes=(PACKAGE, PACKAGE_SCENE),
    writes=(Port("video", "video", "DAY.mp4 (H.264) or DAY.gif", cli="-o"),),
)

VIEW = Stage(
    name="view",
    help="Open an interactive viewer (time slider, play/pause, exposure) where a display exists.",
    doc="""Interactive pyvista window on a baked package: a time slider, space to play or pause,
    + and - for exposure. Needs a display; headless, use render or timelapse.""",
    function=view_stage, in_run=False, precheck=need_display,
    takes=(PACKAGE, PACKAGE_SCENE),
)

WEB = Stage(
    name="web",
    help="Write a static web site that shows a baked package through the windows in a browser (WebGL 2).",
    doc="""The virtual window in a browser: index.html, the viewer's JavaScript (plain WebGL 2, the
    same shading equation as render), the package's baked.glb, lapse.json and the scene's room
    and windows. Nothing is fetched from the internet; open it with `meshprep serve SITE`.""",
    function=web_stage, summary=web_summary, in_run=False,
    params=(Param("period", float, 30.0, "Seconds the whole day takes to play", unit="s", above=0, high=86_400.0),),
    takes=(PACKAGE, PACKAGE_SCENE),
    writes=(Port("site", "folder", "The site's folder", cli="-o"),),
)

EXPORT = Stage(
    name="export",
    help="Write a baked package as a standard glTF with a time's light in its colours (unlit), for any viewer.",
    doc="""A baked package as a plain glTF 2.0 file (GLB) that Blender, three.js, model-viewer or
    Sketchfab show as `meshprep render` draws it: the light of --time HH:MM (or the day's mean,
    --day-mean) baked into the vertex colours, every material KHR_materials_unlit, no custom
    attributes. A textured buffer keeps its atlas, brightened where the light exceeds what a
    vertex colour holds; the report measures how far the colours are from render's.""",
    function=export_stage, summary=export_summary, in_run=False,
    params=(
        Param("time", str, None, "Local time HH:MM whose light is baked (the time render draws for it)",
              metavar="HH:MM", parse=parse_time, normalise=parse_time),
        Param("day_mean", bool, False, "Bake the day's mean light instead (every lapse entry at its own exposure)"),
        EXPOSURE,
    ),
    takes=(PACKAGE,),
    writes=(Port("model", "glb", "The model (.glb)", cli="-o"),),
)

SERVE = Stage(
    name="serve",
    help="Serve a site `meshprep web` wrote on localhost (and a head tracker's positions with --heads).",
    doc="""Serves SITE on http://127.0.0.1:PORT/ until Ctrl-C. With --heads FILE (or - for standard
    input, one `x y z` line per frame) the page opened with ?heads=1 takes its eye from them.""",
    function=serve_stage, in_run=False,
    params=(Param("port", int, 8000, "Port on 127.0.0.1", low=1, high=65535, cache=False),
            Param("heads", str, None, "Head positions: a file of `x y z` lines, or - for standard input",
                  metavar="FILE", cache=False)),
    takes=(Port("site", "site", "The site's folder (`meshprep web` wrote it)", cli="SITE"),),
)

SYNTH = Stage(
    name="synth",
    help="Write a synthetic Parthenon-like scene with a day of HDR skies and its scene.toml.",
    doc="""Write a synthetic Parthenon-like scene with a day of HDR skies and its scene.toml.

    OUTDIR may also be given as -o/--output OUTDIR, as every command that writes takes it.""",
    function=synth_stage, summary=synth_summary, in_run=False,
    params=(
        Param("scale", str, "small", "small ~150k scan triangles (tests), medium ~2M, large ~10M",
              choices=tuple(SCALES)),
        SEED,
        Param("date", dt.date, None, "Day of the sky probes", derived="2026-06-21", metavar="YYYY-MM-DD", parse=_parse_date,
              normalise=_check_date),
        Param("minutes", int, None, "Minutes between sky probes", low=1, high=180, derived="by scale: 20/10/5"),
        Param("textures", bool, False, "Texture atlases, as the seed's data had: marble on the east and west "
              "facades (one atlas per chunk) and one on the ground; vertex colour elsewhere"),
        Param("texel_mm", float, None, "Facade texel size with --textures", unit="mm", above=0,
              derived="by scale: 20/10/5", high=1000.0),
        Param("force", bool, False, "Replace OUTDIR if it exists (only once the new scene is complete)",
              cache=False),
    ),
    writes=(Port("scene", "folder", "The scene's folder", cli="OUTDIR"),),
)

CHECK = Stage(
    name="check",
    help="Validate SCENE.toml and load every mesh it names; print what it holds.",
    function=check_stage, summary=check_summary, in_run=False,
    takes=(SCENE_ARG, CHUNKS, GROUND, Port("filler", "mesh", "The CAD filler", required=False,
                                           upstream="scene.filler"),
           Port("probes", "probes", "The day's probes", required=False, upstream="scene.probes")),
)

#: every stage, in pipeline order (the order of ``meshprep --help`` and ``meshprep run``): the sky
#: stage first, as it needs no geometry, so that a run that would fail there fails before lod
REGISTRY = {s.name: s for s in (SYNTH, CHECK, SKY, PROBE, SPLIT, LOD, CULL, REFINE, BUFFERS, BAKE, RENDER, TIMELAPSE, VIEW,
                                WEB, EXPORT, SERVE)}

#: commands made of several records: the first whose required inputs are given runs
VARIANTS = {"sky": ("probe", "sky")}
