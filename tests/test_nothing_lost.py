"""Nothing lost, as a careless user or a script would try it: the files a mesh names are
inputs, the files a writer adds are outputs, outputs never meet each other, only regular
files are read or written, a folder is replaced only by the command that wrote it and never
while a run writes it, the run's cache checks what it reuses, and no worker outlives its
parent. Each case names the harm it guards against; each ran against the code before
these checks and lost the file, blocked or left a process behind."""

import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from test_guard import refused

from meshprep.cli import main

TIMEOUT = 60  # a command that blocks on a FIFO fails here instead of stalling the suite


def digest(path):
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def tree(folder):
    """{relative path: digest} of every file under ``folder``."""
    folder = Path(folder)
    return {str(p.relative_to(folder)): digest(p) for p in sorted(folder.rglob("*")) if p.is_file()}


def refused_in_a_process(args, *names, cwd=None):
    """The same in a process of its own, with a time limit (a read from a FIFO would block)."""
    try:
        r = subprocess.run([sys.executable, "-m", "meshprep", *map(str, args)], capture_output=True, text=True,
                           timeout=TIMEOUT, cwd=cwd)
    except subprocess.TimeoutExpired:
        pytest.fail(f"meshprep {' '.join(map(str, args))} blocked for {TIMEOUT} s")
    lines = [x for x in r.stderr.splitlines() if x.strip()]
    assert r.returncode == 2 and len(lines) == 1, r.stderr
    for name in names:
        assert str(name) in lines[0], (name, lines[0])
    return lines[0]


def textured_obj(folder, stem="t", atlas="ok.png", mtl=None):
    """A textured quad as OBJ + MTL + PNG atlas (written here, as a scan's exporter would)."""
    import imagecodecs

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    mtl = mtl or stem
    (folder / atlas).write_bytes(imagecodecs.png_encode(np.full((4, 4, 3), 180, np.uint8)))
    (folder / f"{mtl}.mtl").write_text(f"newmtl a\nKd 1 1 1\nmap_Kd {atlas}\n")
    (folder / f"{stem}.obj").write_text(
        f"mtllib {mtl}.mtl\nv 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\n"
        "usemtl a\nf 1/1 2/2 3/3\nf 1/1 3/3 4/4\n")
    return folder / f"{stem}.obj"


# -- 1. the files a mesh names are inputs; the files a writer adds are outputs ----------------

def test_an_atlas_the_mesh_names_is_an_input(tmp_path, capfd):
    obj = textured_obj(tmp_path)
    before = tree(tmp_path)
    refused(capfd, ["split", "--max-edge", "1", obj, "-o", tmp_path / "q.ply", "--picture", tmp_path / "ok.png"], "ok.png",
            "is an input")
    refused(capfd, ["buffers", obj, "-o", tmp_path / "b", "--report", tmp_path / "t.mtl"], "t.mtl", "is an input")
    assert tree(tmp_path) == before


def test_the_atlases_a_writer_adds_never_replace_an_input(tmp_path, capfd):
    """The input's MTL names ``q_atlas0.png``; writing a textured ``q.ply`` (or ``q.obj``) beside
    it would write its atlas under that name."""
    obj = textured_obj(tmp_path, atlas="q_atlas0.png")
    before = tree(tmp_path)
    for out in ("q.ply", "q.obj"):
        refused(capfd, ["split", "--max-edge", "1", obj, "-o", tmp_path / out], "q_atlas0.png", "is an input")
    # the scan's MTL is shared.mtl: an OBJ written as shared.obj would write its MTL over it
    scan = textured_obj(tmp_path / "two", stem="scan", mtl="shared")
    two = tree(tmp_path / "two")
    refused(capfd, ["split", "--max-edge", "1", scan, "-o", tmp_path / "two" / "shared.obj"], "shared.mtl", "is an input")
    assert tree(tmp_path) == {**before, **{f"two/{k}": v for k, v in two.items()}}


# -- 4. outputs are checked against each other -----------------------------------------------

def test_two_outputs_that_are_one_file_are_refused(tmp_path, capfd, small_scene):
    mesh = small_scene[0] / "filler.ply"
    refused(capfd, ["split", "--max-edge", "1", mesh, "-o", tmp_path / "o.ply", "--report", tmp_path / "o.ply"], "o.ply", "one file")
    refused(capfd, ["split", "--max-edge", "1", mesh, "-o", tmp_path / "o.ply", "--picture", tmp_path / "o_atlas0.png"],
            "o_atlas0.png")
    assert not any(tmp_path.iterdir())


def test_a_report_inside_a_folder_the_run_writes_is_refused(tmp_path, capfd, small_scene):
    run = tmp_path / "run"
    refused(capfd, ["run", small_scene[0] / "scene.toml", "-o", run, "--report", run / "lod" / "lod.ply"],
            "lod.ply", "written whole")
    assert not run.exists()


# -- 3. regular files only -------------------------------------------------------------------

def test_a_fifo_is_never_replaced_by_a_report(tmp_path, capfd, small_scene):
    fifo = tmp_path / "report.fifo"
    os.mkfifo(fifo)
    refused(capfd, ["split", "--max-edge", "1", small_scene[0] / "filler.ply", "-o", tmp_path / "o.ply", "--report", fifo],
            "report.fifo", "FIFO")
    assert Path(fifo).is_fifo() and not (tmp_path / "o.ply").exists()


def test_a_device_is_never_an_output(tmp_path, capfd, small_scene):
    """/dev/null as --report: refused before anything is written (as root the atomic rename would
    have made the device a regular file). Without --max-edge: were the check gone, the command
    would stop there, before writing (the FIFO case above shows the replacement itself)."""
    before = os.stat("/dev/null")
    refused(capfd, ["split", small_scene[0] / "filler.ply", "-o", tmp_path / "o.ply", "--report", "/dev/null"],
            "/dev/null", "character device")
    after = os.stat("/dev/null")
    assert (after.st_ino, after.st_mode) == (before.st_ino, before.st_mode)


@pytest.mark.parametrize("what", ["mtllib", "gltf buffer", "gltf image", "the mesh itself"])
def test_a_fifo_named_by_a_mesh_is_refused_at_once(tmp_path, what):
    """An OBJ's MTL, a .gltf's buffer or image, or the mesh given, naming a FIFO: one line, exit 2,
    within the time limit (a reader opening it would wait for a writer forever)."""
    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    if what == "mtllib":
        mesh = tmp_path / "m.obj"
        mesh.write_text("mtllib pipe\nv 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    elif what == "the mesh itself":
        mesh = tmp_path / "m.obj"
        os.mkfifo(mesh)
    else:
        mesh = tmp_path / "m.gltf"
        doc = {"asset": {"version": "2.0"}, "buffers": [{"uri": "pipe" if what == "gltf buffer" else "b.bin",
                                                          "byteLength": 36}]}
        if what == "gltf image":
            (tmp_path / "b.bin").write_bytes(np.zeros(9, np.float32).tobytes())
            doc["images"] = [{"uri": "pipe"}]
        mesh.write_text(json.dumps(doc))
    refused_in_a_process(["split", "--max-edge", "1", mesh, "-o", tmp_path / "o.ply"], "FIFO")
    assert fifo.is_fifo() and not (tmp_path / "o.ply").exists()


# -- 2. folders owned by kind; a run's lock honoured -----------------------------------------

def test_a_folder_is_replaced_only_by_the_command_that_wrote_it(tmp_path, capfd, small_scene, small_run):
    scene = tmp_path / "scene"
    shutil.copytree(small_scene[0], scene)
    run = tmp_path / "run"
    shutil.copytree(small_run, run)
    scene_before, run_before = tree(scene), tree(run)
    mesh = tmp_path / "filler.ply"
    shutil.copy(scene / "filler.ply", mesh)
    refused(capfd, ["buffers", mesh, "-o", scene], "meshprep synth")  # the scene, not a buffers folder
    refused(capfd, ["synth", run, "--force"], "meshprep run")  # a run is no scene, even with --force
    pkg = tmp_path / "pkg"
    shutil.copytree(run / "bake", pkg)
    refused(capfd, ["web", pkg, "-o", run], "meshprep run")  # a run, not a site
    refused(capfd, ["buffers", mesh, "-o", run / "bake"], "stage of a meshprep run")
    assert tree(scene) == scene_before and tree(run) == run_before
    # its own kind is replaced as before
    assert main(["buffers", str(mesh), "-o", str(tmp_path / "b")]) == 0
    assert main(["buffers", str(mesh), "-o", str(tmp_path / "b"), "--max-triangles", "500"]) == 0
    assert (tmp_path / "b" / ".meshprep").read_text().startswith("written by meshprep buffers;")


def test_nothing_is_written_inside_a_folder_a_run_is_writing(tmp_path, capfd, small_scene):
    """A run holds its folder's lock (here held by this test, as a running run holds it): a
    command writing inside that folder is refused, whatever it writes there."""
    from meshprep.infra.guard import RUN_MARKER, RunLock

    run = tmp_path / "r2"
    run.mkdir()
    (run / RUN_MARKER).write_text("written by meshprep\n")
    mesh = small_scene[0] / "filler.ply"
    with RunLock(run):
        refused(capfd, ["buffers", mesh, "-o", run / "buffers"], "a meshprep run is writing now", f"pid {os.getpid()}")
        refused(capfd, ["split", "--max-edge", "1", mesh, "-o", tmp_path / "o.ply", "--report", run / "split.json"], "is writing now")
    assert sorted(p.name for p in run.iterdir()) == sorted([RUN_MARKER, ".meshprep-run.lock"])
    assert main(["split", str(mesh), "-o", str(tmp_path / "o.ply"), "--max-edge", "1", "--report",
                 str(run / "split.json")]) == 0


# -- 6. a cache that checks what it reuses ---------------------------------------------------

def test_a_changed_or_missing_cached_file_reruns_its_stage(tmp_path, small_run):
    """Truncate lod's mesh, garble bake's lapse table, delete a frame: the next run reruns
    exactly those stages, says why, and writes the files as they were."""
    from meshprep.pipelines.run import run_pipeline

    run = tmp_path / "run"
    shutil.copytree(small_run, run)
    scene = json.loads((run / "run_report.json").read_text())["scene"]
    before = tree(run)
    with open(run / "lod" / "lod.ply", "r+b") as fh:
        fh.truncate(1000)
    lapse = run / "bake" / "lapse.json"
    text = lapse.read_text()
    lapse.write_text(text.replace("sun", "sum", 1))  # the same size: only the digest tells
    frame = next((run / "render").glob("*.png"))
    frame.unlink()
    rep = run_pipeline(scene, run, times=("13:00",), timelapse=False, validate=0)
    reran = {s["stage"]: s.get("cache_not_reused") for s in rep["stages"] if s["ran"]}
    assert set(reran) == {"lod", "bake", "render"}, reran
    assert "lod.ply is 1,000 bytes" in reran["lod"] and "lapse.json changed" in reran["bake"]
    assert f"{frame.name} is missing" in reran["render"]
    after = tree(run)
    data = [k for k in before if not k.endswith(("report.json", "report.md", ".meshprep-hashes.json", ".files.json"))]
    assert {k: after[k] for k in data} == {k: before[k] for k in data}
    assert "changed since it was written" in (run / "report.md").read_text()


# -- 11. workers die with their parent -------------------------------------------------------

def _descendants(pid):
    """Every live process whose parent chain reaches ``pid`` (from /proc)."""
    parents = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                fields = (d / "stat").read_text().rsplit(")", 1)[1].split()
                parents[int(d.name)] = int(fields[1])
            except (OSError, IndexError, ValueError):
                continue
    out, todo = set(), [pid]
    while todo:
        p = todo.pop()
        kids = [c for c, pp in parents.items() if pp == p]
        out.update(kids)
        todo += kids
    return out


def _alive(pid):
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def test_a_run_killed_during_lod_leaves_no_process_behind(tmp_path, small_scene):
    """``kill -9`` of a run while lod's worker processes simplify the tiles: 10 s later none of
    them is left (they would wait on the dead parent's queue forever, a few hundred MB each)."""
    run = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-m", "meshprep", "-q", "run", str(small_scene[0] / "scene.toml"),
                             "-o", str(run), "--threads", "2", "--no-timelapse", "--validate", "0"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    workers = set()
    t0 = time.monotonic()
    try:
        while time.monotonic() - t0 < 300 and proc.poll() is None:  # until lod's pool is up
            if (run / ".lod.partial").exists():
                workers = _descendants(proc.pid)
                if len(workers) >= 2:
                    break
            time.sleep(0.05)
        assert len(workers) >= 2, "lod's worker processes were never seen"
        time.sleep(0.5)
        workers = _descendants(proc.pid)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline and any(_alive(p) for p in workers):
        time.sleep(0.2)
    left = [p for p in workers if _alive(p)]
    for p in left:
        os.kill(p, signal.SIGKILL)
    assert not left, f"{len(left)} of {len(workers)} worker processes outlived the killed run"


# -- 5. a mesh and its atlases are written as a set ------------------------------------------

def textured_grid(folder, n, grey):
    """A textured n x n grid as OBJ + MTL + atlas (``grey``: the atlas's value)."""
    import imagecodecs

    folder = Path(folder)
    s = np.linspace(0.0, 1.0, n + 1)
    X, Y = np.meshgrid(s, s, indexing="ij")
    idx = np.arange((n + 1) ** 2).reshape(n + 1, n + 1) + 1
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    lines = ["mtllib g.mtl"] + [f"v {x:.6f} {y:.6f} 0" for x, y in zip(X.ravel(), Y.ravel())]
    lines += [f"vt {x:.6f} {y:.6f}" for x, y in zip(X.ravel(), Y.ravel())] + ["usemtl a"]
    lines += [f"f {i}/{i} {j}/{j} {k}/{k}" for i, j, k in zip(a, b, c)]
    lines += [f"f {i}/{i} {j}/{j} {k}/{k}" for i, j, k in zip(a, c, d)]
    (folder / "g.obj").write_text("\n".join(lines) + "\n")
    (folder / "g.mtl").write_text("newmtl a\nKd 1 1 1\nmap_Kd g.png\n")
    (folder / "g.png").write_bytes(imagecodecs.png_encode(np.full((8, 8, 3), grey, np.uint8)))
    return folder / "g.obj"


@pytest.mark.parametrize("suffix", [".ply", ".obj"])
def test_a_textured_write_cut_short_replaces_none_of_its_files(tmp_path, suffix):
    """The file-size limit of the process below the mesh's size, above its atlas's: before, the
    new atlas replaced the old and the old mesh stayed (a mesh and an atlas that no longer
    belong together), and the message said nothing was replaced."""
    import resource

    src = tmp_path / "src"
    src.mkdir()
    out = tmp_path / "out"
    out.mkdir()
    target = out / f"q{suffix}"
    write = ("import sys; from meshprep.formats.meshio import load_mesh, write_mesh; "
             "from meshprep.infra.errors import WriteError\n"
             "try:\n    write_mesh(sys.argv[2], load_mesh(sys.argv[1]))\n"
             "except WriteError as exc:\n    print(exc, file=sys.stderr); sys.exit(2)")

    def run(limit):
        def cap():
            resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
        return subprocess.run([sys.executable, "-c", write, str(src / "g.obj"), str(target)], capture_output=True,
                              text=True, timeout=TIMEOUT, preexec_fn=cap)

    textured_grid(src, 40, 180)
    assert run(1 << 30).returncode == 0
    before = tree(out)
    assert len(before) >= 2 and target.stat().st_size > 16_384  # the mesh and its atlas
    textured_grid(src, 40, 60)  # another atlas: a replaced one would show
    r = run(16_384)
    assert r.returncode == 2, r.stderr
    assert "could not be written (File too large)" in r.stderr and "files was replaced" in r.stderr, r.stderr
    assert tree(out) == before  # none replaced, no temporary file left


# -- 7, 8. claims bounded before allocating --------------------------------------------------

def test_a_small_hdr_claiming_a_huge_image_is_refused_before_decoding(tmp_path):
    """12 bytes a scanline of old-style runs can claim 8192 pixels: a 49 KB file decoded to a
    4096 x 8192 image (4.2 GB at its peak). Refused: more pixels than run-length encoding
    packs into its bytes."""
    from meshprep.formats.probes import read_probe
    from meshprep.infra.errors import InputError

    pixel = bytes([128, 128, 128, 129])
    runs = bytes([1, 1, 1, 255]) + bytes([1, 1, 1, 31])  # 255 + (31 << 8) = 8191 more pixels
    path = tmp_path / "bomb.hdr"
    path.write_bytes(b"#?RADIANCE\nFORMAT=32-bit_rle_rgbe\n\n-Y 4096 +X 8192\n" + (pixel + runs) * 4096)
    assert path.stat().st_size < 50_000
    with pytest.raises(InputError, match="more than run-length encoding packs"):
        read_probe(path)


def test_a_glb_accessor_without_data_cannot_claim_gigabytes(tmp_path, capfd):
    """A 560-byte GLB whose POSITION accessor has no bufferView and a count of 2^27: zeros that
    trimesh allocates (7.5 GB). Refused before reading, one line."""
    import struct

    doc = {"asset": {"version": "2.0"}, "scenes": [{"nodes": [0]}], "nodes": [{"mesh": 0}],
           "meshes": [{"primitives": [{"attributes": {"POSITION": 0}}]}],
           "accessors": [{"componentType": 5126, "count": 134_217_728, "type": "VEC3",
                          "min": [0, 0, 0], "max": [0, 0, 0]}]}
    text = json.dumps(doc).encode()
    text += b" " * (-len(text) % 4)
    glb = struct.pack("<4sII", b"glTF", 2, 12 + 8 + len(text)) + struct.pack("<I4s", len(text), b"JSON") + text
    path = tmp_path / "zeros.glb"
    path.write_bytes(glb)
    line = refused(capfd, ["split", "--max-edge", "1", path, "-o", tmp_path / "o.ply"], "without a bufferView")
    assert "zeros.glb" in line


def test_a_validation_view_of_a_large_window_takes_memory_bounded_by_a_batch(monkeypatch):
    """Case 9: a window of 16384 x 16384 pixels (within MESHPREP_MAX_PIXELS) made cull's
    validation build every ray of a view at once, 8.6 GB of rows. A view is now cast a batch
    at a time: a 2048 x 2048 view (134 MB of rows at once before) stays under 40 MB at its
    peak, and counts the same pixels as a one-shot cast and as a batch that splits rows."""
    import tracemalloc

    from test_cull import slit_scene

    from meshprep.cull import validation
    from meshprep.cull.caster import VisibilityCaster, window_in_frame
    from meshprep.core.room import Window

    mesh, is_target, small = slit_scene()
    window = Window(small.origin, small.u, small.v, (2048, 2048), "front")
    frame = window_in_frame(window, np.zeros(3))
    eye = np.array([[-1.0, 0.25, 0.75]])  # the corner that sees the target through the slit
    caster = VisibilityCaster(mesh.vertices, mesh.faces, mesh.n_faces, 20.0, threads=1)
    try:
        validation.validate(caster, [~is_target], [window_in_frame(small, np.zeros(3))], eye)  # compile first
        tracemalloc.start()
        res = validation.validate(caster, [~is_target], [frame], eye)
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        assert peak < 40e6, f"a validation view took {peak / 1e6:.0f} MB at its peak"
        monkeypatch.setattr(validation, "VIEW_BATCH", 2048 * 2048)
        whole = validation.validate(caster, [~is_target], [frame], eye)
        monkeypatch.setattr(validation, "VIEW_BATCH", 1000)  # not a whole number of rows
        split = validation.validate(caster, [~is_target], [frame], eye)
    finally:
        caster.close()
    assert res["missing"][0][0] > 0  # the target is seen: the counts mean something
    for other in (whole, split):
        assert other["missing"][0][0] == res["missing"][0][0] and other["covered"][0] == res["covered"][0]
    assert res["covered"][0] == 2048 * 2048  # the walls fill the view: every pixel meets the model


# -- 12. bad input exits 2 -------------------------------------------------------------------

@pytest.mark.parametrize("fmt", ["toml", "gltf", "cityjson"])
def test_arrays_nested_50000_deep_are_bad_input(tmp_path, small_scene, fmt, capfd):
    deep = "[" * 50_000 + "]" * 50_000
    if fmt == "toml":
        path = tmp_path / "scene.toml"
        path.write_text((small_scene[0] / "scene.toml").read_text() + f"\n[extra]\nx = {deep}\n")
        args = ["check", path]
    else:
        path = tmp_path / ("deep.gltf" if fmt == "gltf" else "deep.json")
        head = '{"asset": {"version": "2.0"}, "x": ' if fmt == "gltf" else '{"type": "CityJSON", "x": '
        path.write_text(head + deep + "}")
        args = ["split", "--max-edge", "1", path, "-o", tmp_path / "o.ply"]
    line = refused(capfd, args, path.name)
    assert "deep" in line or "nest" in line, line


@pytest.mark.parametrize("args, option", [
    (["cull", "MESH", "--scene", "SCENE", "-o", "OUT.ply", "--seed", "-1"], "--seed"),
    (["cull", "MESH", "--scene", "SCENE", "-o", "OUT.ply", "--validate", "1000000000000"], "--validate"),
    (["cull", "MESH", "--scene", "SCENE", "-o", "OUT.ply", "--random-rays", "100000000000000"], "--random-rays"),
    (["buffers", "MESH", "-o", "OUT", "--max-triangles", "1"], "--max-triangles"),
    (["render", "PACKAGE", "-o", "OUT.png", "--time", "13:00", "--exposure", "1e308"], "--exposure"),
])
def test_a_parameter_beyond_its_bounds_is_bad_input(tmp_path, capfd, small_scene, small_run, args, option):
    """Before: a ValueError, a MemoryError (21.8 TiB), an OverflowError: exit 1; 37k files."""
    subst = {"MESH": small_scene[0] / "filler.ply", "SCENE": small_scene[0] / "scene.toml",
             "OUT.ply": tmp_path / "o.ply", "OUT": tmp_path / "b", "OUT.png": tmp_path / "f.png",
             "PACKAGE": small_run / "bake"}
    line = refused(capfd, [subst.get(a, a) for a in args], option)
    assert "must be" in line
    assert not any(tmp_path.iterdir())


# -- 14. a file named twice ------------------------------------------------------------------

@pytest.mark.parametrize("where", ["chunks", "probes", "ground"])
def test_a_file_named_twice_in_the_manifest_is_refused(tmp_path, small_scene, where, capfd):
    import re

    text = (small_scene[0] / "scene.toml").read_text()
    scene = tmp_path / "scene.toml"
    for name in ("temple", "ground.ply", "filler.ply", "sky"):
        (tmp_path / name).symlink_to(small_scene[0] / name)
    if where == "chunks":
        text = re.sub(r"chunks = (.*)", r"chunks = [\1, \1]", text, count=1)
    elif where == "probes":
        first = sorted((small_scene[0] / "sky").glob("*.hdr"))[0].name
        times = re.search(r"times = \[(.*?)\]", text, re.S).group(1).split(",")
        text = re.sub(r'probes = ".*"', f'probes = ["sky/*.hdr", "sky/{first}"]', text, count=1)
        text = re.sub(r"times = \[.*?\]", "times = [" + ",".join(times + times[:1]) + "]", text, count=1, flags=re.S)
    else:
        text = re.sub(r'ground = ".*"', 'ground = "filler.ply"', text, count=1)
    scene.write_text(text)
    line = refused(capfd, ["check", scene], "twice")
    assert ("model" if where != "probes" else "sky.probes") in line


# -- 13. serve -------------------------------------------------------------------------------

@pytest.fixture
def server(tmp_path, small_run):
    """``meshprep web`` of the small run's package, served here; a symbolic link in the site
    leading out of it and a dot-file in it."""
    import threading

    from meshprep.pipelines.web import make_server

    site = tmp_path / "site"
    assert main(["web", str(small_run / "bake"), "-o", str(site)]) == 0
    secret = tmp_path / "secret.txt"
    secret.write_text("not the site's")
    (site / "out.txt").symlink_to(secret)
    srv = make_server(site, 0)
    threading.Thread(target=srv.serve_forever, daemon=True).start()
    yield srv.server_address[1], site
    srv.shutdown()
    srv.server_close()


def _get(port, path, host=None):
    import http.client

    c = http.client.HTTPConnection("127.0.0.1", port, timeout=10)
    c.putrequest("GET", path, skip_host=host is not None)
    if host is not None:
        c.putheader("Host", host)
    c.endheaders()
    r = c.getresponse()
    body = r.read()
    c.close()
    return r.status, body


def test_serve_answers_only_what_the_site_holds(server, capfd):
    port, site = server
    assert _get(port, "/index.html")[0] == 200 and _get(port, "/")[0] == 200
    assert _get(port, "/%00")[0] == 400  # before: a traceback
    assert _get(port, "/index.html", host="evil.example:80")[0] == 403  # DNS rebinding
    assert _get(port, "/index.html", host=f"localhost:{port}")[0] == 200
    assert _get(port, "/sky/")[0] == 404  # no listing
    assert _get(port, "/.meshprep")[0] == 404  # no dot-file
    status, body = _get(port, "/out.txt")  # a link out of the site
    assert status == 404 and b"not the site's" not in body
    assert _get(port, "/%2e%2e/secret.txt")[0] == 404
    assert "Traceback" not in capfd.readouterr().err


def test_serve_heads_from_stdin_reach_every_client(tmp_path, small_run, monkeypatch, capfd):
    """Two pages on ``--heads -``: each gets every line (before, they split the stream, every
    other line each); a line that is not x y z ends the stream with one line, no traceback."""
    import http.client
    import re
    import threading

    from meshprep.pipelines.web import make_server

    site = tmp_path / "site"
    assert main(["web", str(small_run / "bake"), "-o", str(site)]) == 0
    r, w = os.pipe()
    monkeypatch.setattr(sys, "stdin", os.fdopen(r, "r"))
    srv = make_server(site, 0, heads="-")
    threading.Thread(target=srv.serve_forever, daemon=True).start()
    port = srv.server_address[1]
    got, errors = [[], []], [[], []]

    def client(k):
        c = http.client.HTTPConnection("127.0.0.1", port, timeout=30)
        c.request("GET", "/heads")
        resp = c.getresponse()
        for raw in resp:
            line = raw.decode().strip()
            if line.startswith("data:"):
                (got[k] if re.fullmatch(r"data: [-\d.]+ [-\d.]+ [-\d.]+", line) else errors[k]).append(line)
        c.close()

    threads = [threading.Thread(target=client, args=(k,)) for k in (0, 1)]
    writer = os.fdopen(w, "w")
    writer.write("1.0 2.0 1.5\n")
    writer.flush()
    for t in threads:
        t.start()
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline and not all(got):  # both connected: each has the latest position
        time.sleep(0.05)
    for k in range(10):
        writer.write(f"{k * 0.1:.1f} 2.0 1.5\n")
        writer.flush()
        time.sleep(0.02)
    writer.write("not a position\n")
    writer.close()
    for t in threads:
        t.join(30)
    srv.shutdown()
    srv.server_close()
    for lines, error in zip(got, errors):
        assert len(lines) == 11 and lines[-1] == "data: 0.900000 2.000000 1.500000", lines
        assert len(error) == 1 and "not three numbers" in error[0], error  # the stream's end, said
    assert got[0] == got[1]
    err = capfd.readouterr().err
    assert "Traceback" not in err and "--heads -" in err


# -- 15. lines that say what is wrong --------------------------------------------------------

def test_a_binary_stl_whose_count_is_too_low_says_so(tmp_path, capfd):
    """Before: "holds no triangle mesh (a scene of 0 other geometries)"."""
    import struct

    tri = struct.pack("<12fH", 0, 0, 1, 0, 0, 0, 1, 0, 0, 0, 1, 0, 0)
    path = tmp_path / "low.stl"
    path.write_bytes(b"\0" * 80 + struct.pack("<I", 5) + tri * 12)
    line = refused(capfd, ["split", "--max-edge", "1", path, "-o", tmp_path / "o.ply"], "low.stl", "counts 5",
                   "hold 12")
    assert "0 other geometries" not in line


@pytest.mark.parametrize("what, words", [("folder", "is a folder"), ("fifo", "FIFO"), ("loop", "leads nowhere"),
                                         ("empty", "empty (0 bytes)")])
def test_a_texture_that_is_not_an_image_file_is_named_as_what_it_is(tmp_path, what, words, capfd):
    """Before: a folder, a FIFO or a symlink loop "does not exist"; a 0-byte JPEG gave a line
    holding ``<_io.BytesIO object at 0x...>``."""
    obj = textured_obj(tmp_path, atlas="tex.jpg")
    atlas = tmp_path / "tex.jpg"
    atlas.unlink()
    if what == "folder":
        atlas.mkdir()
    elif what == "fifo":
        os.mkfifo(atlas)
    elif what == "loop":
        atlas.symlink_to(tmp_path / "tex.jpg")
    else:
        atlas.write_bytes(b"")
    args = ["split", "--max-edge", "1", obj, "-o", tmp_path / "o.ply"]
    # a FIFO in a process of its own, with a time limit (a regression would block the reader)
    line = refused_in_a_process(args, "tex.jpg", words) if what == "fifo" else refused(capfd, args, "tex.jpg", words)
    assert "BytesIO" not in line and "0x" not in line
