"""Property-based fuzzing of every reader: a mutated file gives a clean InputError (exit 2,
one line) or a correct result — never another exception, a hang or a memory blow-up.

Each reader starts from a small valid file (a cube as PLY ASCII and binary, OBJ, STL ASCII
and binary, OFF, GLB and glTF; a CityJSON building; a Radiance HDR with run-length
scanlines; an OpenEXR image; the small scene's manifest; a lapse table; a head-position
stream) and hypothesis mutates it: bytes flipped, ranges deleted or duplicated, bytes
inserted, the file truncated, numbers in its text replaced by huge, negative or non-finite
ones — a stream of mutations of its own for each reader. Every case runs in a process of its
own (:mod:`fuzz_sandbox`): forked with an address-space limit of :data:`MEMORY_BOUND` above
what it starts with (native allocations included) and killed past :data:`TIME_BOUND` of wall
clock, so a hang or a blow-up fails the case in seconds. A result that reads is checked field
by field against what its format promises (a mesh's faces index its vertices, a lapse
table's sun directions are unit vectors at their elevations, a scene's windows are planar
rectangles within the pixel limit ...). The runs are deterministic (the same cases in every
CI run); cases found once are kept as files in ``tests/fuzz_corpus/<reader>/`` and replayed
by :func:`test_corpus`.
"""

import contextlib
import datetime as dt
import json
import math
import os
import re
import shutil
import signal
import zlib
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, seed, settings
from hypothesis import strategies as st


CORPUS = Path(__file__).parent / "fuzz_corpus"
MEMORY_BOUND = 256 * 2**20  # bytes a case may add to its address space (the seeds are a few kB)
TIME_BOUND = 5.0  # seconds a case may take
EXAMPLES = int(os.environ.get("MESHPREP_FUZZ_EXAMPLES", 60))  # cases per reader (CI: 60)

CUBE_V = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1]], float)
CUBE_F = np.array([[0, 2, 1], [0, 3, 2], [4, 5, 6], [4, 6, 7], [0, 1, 5], [0, 5, 4], [1, 2, 6], [1, 6, 5],
                   [2, 3, 7], [2, 7, 6], [3, 0, 4], [3, 4, 7]])


def _cube(file_type, **kw):
    import trimesh

    return trimesh.Trimesh(CUBE_V, CUBE_F, process=False).export(file_type=file_type, **kw)


def _gltf():
    import trimesh

    files = trimesh.Trimesh(CUBE_V, CUBE_F, process=False).export(file_type="gltf", embed_buffers=True)
    return files["model.gltf"]


def _cityjson():
    doc = {"type": "CityJSON", "version": "2.0", "transform": {"scale": [0.001, 0.001, 0.001], "translate": [0, 0, 0]},
           "vertices": (CUBE_V * 1000).astype(int).tolist(),
           "CityObjects": {"b1": {"type": "Building", "geometry": [
               {"type": "Solid", "lod": "2", "boundaries": [[[list(map(int, f))] for f in CUBE_F]]}]}}}
    return json.dumps(doc).encode()


def _hdr():
    from meshprep.formats.probes import write_hdr

    rng = np.random.default_rng(0)
    image = (rng.random((8, 16, 3)) * 4).astype(np.float32)
    image[:, :8] = 1.0  # runs for the run-length coder
    import tempfile

    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "s.hdr"
        write_hdr(p, image)
        return p.read_bytes()


def _exr():
    import tempfile

    import OpenEXR

    image = np.full((4, 8, 3), 0.5, np.float32)
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "s.exr"
        with OpenEXR.File({"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage},
                          {"RGB": image}) as f:
            f.write(str(p))
        return p.read_bytes()


def _lapse():
    """Two shadow steps of one entry each, as `meshprep sky` writes them (docs/design.md)."""
    entries = []
    for k, (hour, elevation) in enumerate([(12, 72.0), (13, 60.0)]):
        e = math.radians(elevation)
        entries.append({"index": k, "time_local": f"2026-06-21T{hour}:00:00+03:00", "shadow_step": k,
                        "sun_direction_enu": [0.0, round(math.cos(e), 7), round(math.sin(e), 7)],
                        "sun_elevation_deg": elevation, "sun_irradiance_rgb": [800.0, 780.0, 700.0],
                        "sky_sh_rgb": [[40.0, 41.0, 33.0], [9.0, 6.0, 2.0], [15.0, 17.0, 16.0], [14.0, 10.0, 3.0]],
                        "exposure_stops": -4.0, "sky_image": "sky_1200.hdr", "sky_image_index": 0})
    doc = {"format": "meshprep lapse 1", "site": {"latitude_deg": 37.97, "longitude_deg": 23.73},
           "units": "W/m2", "sh_order": 1, "sh_coefficients": 4, "shadow_steps": 2, "sky_per_step": 1,
           "sunlit_from": 0, "sunlit_to": 0, "entries": entries, "probes": [{"file": "sky_1200.hdr"}],
           "sun_path": {}}
    return json.dumps(doc, indent=1).encode()


# -- readers: (name, suffix, seed, call) -------------------------------------------------------

def _read_mesh(path):
    from meshprep.formats.meshio import load_mesh

    mesh = load_mesh(path)
    # a correct result: finite float64 vertices, faces indexing them
    assert mesh.vertices.dtype == np.float64 and np.isfinite(mesh.vertices).all()
    assert mesh.faces.ndim == 2 and mesh.faces.shape[1] == 3
    assert mesh.faces.min() >= 0 and mesh.faces.max() < len(mesh.vertices)
    return mesh


def _read_probe(path):
    from meshprep.formats.probes import read_probe

    image = read_probe(path)
    assert image.ndim == 3 and image.shape[2] == 3 and np.isfinite(image).all() and (image >= 0).all()
    return image


def _finite_array(value, shape):
    a = np.asarray(value, np.float64)
    assert a.shape == shape and np.isfinite(a).all(), (value, shape)
    return a


def _read_lapse(path):
    """A lapse table that reads holds what docs/design.md promises, field by field."""
    from meshprep.pipelines.artefacts import KINDS

    doc = KINDS["lapse"].load(path)
    assert doc["format"] == "meshprep lapse 1"
    order, steps, per = doc["sh_order"], doc["shadow_steps"], doc["sky_per_step"]
    assert order in (1, 2) and all(isinstance(x, int) and x >= 1 for x in (steps, per))
    entries = doc["entries"]
    assert len(entries) == steps * per  # shadow_steps x sky_per_step entries
    n_probes = len(doc["probes"]) if isinstance(doc.get("probes"), list) else 0
    previous = None
    for k, e in enumerate(entries):
        assert e["index"] == k and e["shadow_step"] == k // per  # each step starts at its first entry
        d = _finite_array(e["sun_direction_enu"], (3,))
        assert abs(np.linalg.norm(d) - 1) < 1e-3  # a unit vector
        assert abs(e["sun_elevation_deg"] - math.degrees(math.asin(np.clip(d[2], -1, 1)))) < 0.05  # its elevation
        assert (_finite_array(e["sun_irradiance_rgb"], (3,)) >= 0).all()  # zero where clouds hide the sun
        assert (_finite_array(e["sky_sh_rgb"], ((order + 1) ** 2, 3))[0] >= 0).all()  # a sky's mean is not negative
        assert math.isfinite(_finite_array(e["exposure_stops"], ()))
        if "sky_image_index" in e:
            assert isinstance(e["sky_image_index"], int) and 0 <= e["sky_image_index"] < n_probes
        stamp = dt.datetime.fromisoformat(e["time_local"])
        assert stamp.tzinfo is not None and (previous is None or stamp >= previous)  # in order of time
        previous = stamp
    return doc


def _read_heads(path):
    from meshprep.pipelines.render import read_heads

    track = read_heads(path)
    assert all(np.isfinite(p).all() and p.shape == (3,) for p in track)
    return track


def _read_manifest(path):
    """A scene that reads holds what the manifest's contract promises, field by field."""
    from zoneinfo import ZoneInfo

    from meshprep.formats.manifest import MAPPINGS, MAX_SHADOW_STEPS, TURBIDITY_RANGE, load_scene
    from meshprep.formats.meshio import UNITS
    from meshprep.infra.claims import max_pixels

    scene = load_scene(path)
    site = scene.site
    assert -90 <= site.latitude_deg <= 90 and -180 <= site.longitude_deg <= 180 and math.isfinite(site.elevation_m)
    assert isinstance(site.date, dt.date) and ZoneInfo(site.timezone)
    model = scene.model
    files = list(model.chunks) + [p for p in (model.ground, model.filler) if p is not None]
    assert model.chunks and all(Path(p).is_file() for p in files)
    assert len({Path(p).resolve() for p in files}) == len(files)  # no file twice
    assert model.units in UNITS
    lo, hi = np.asarray(scene.room.min, np.float64), np.asarray(scene.room.max, np.float64)
    assert lo.shape == hi.shape == (3,) and np.isfinite([lo, hi]).all() and (lo < hi).all()
    assert scene.windows and len({w.name for w in scene.windows}) == len(scene.windows)  # names pick a window
    for w in scene.windows:
        u, v = _finite_array(w.u, (3,)), _finite_array(w.v, (3,))
        _finite_array(w.origin, (3,))
        assert np.linalg.norm(u) > 0 and np.linalg.norm(v) > 0
        assert abs(u @ v) <= 1e-3 * np.linalg.norm(u) * np.linalg.norm(v)  # a rectangle
        assert all(isinstance(p, int) and p >= 1 for p in w.pixels) and w.pixels[0] * w.pixels[1] <= max_pixels()
        assert (scene.room.center - w.center) @ w.normal > 0  # it faces the room
    if scene.sky is not None:
        probes = [Path(p) for p in scene.sky.probes]
        assert probes and all(p.is_file() for p in probes) and len(set(probes)) == len(probes)
        assert scene.sky.mapping in MAPPINGS and len(scene.sky.times) == len(probes)
        assert all(t.tzinfo is not None for t in scene.sky.times)
        assert all(b > a for a, b in zip(scene.sky.times, scene.sky.times[1:]))
    assert 1 <= scene.lapse.shadow_steps <= MAX_SHADOW_STEPS and 1 <= scene.lapse.sky_per_step <= 64
    assert TURBIDITY_RANGE[0] <= scene.clear_sky.turbidity <= TURBIDITY_RANGE[1]
    return scene


READERS = {
    "ply_ascii": (".ply", lambda: _cube("ply", encoding="ascii"), _read_mesh),
    "ply_binary": (".ply", lambda: _cube("ply"), _read_mesh),
    "obj": (".obj", lambda: _cube("obj"), _read_mesh),
    "stl_ascii": (".stl", lambda: _cube("stl_ascii"), _read_mesh),
    "stl_binary": (".stl", lambda: _cube("stl"), _read_mesh),
    "off": (".off", lambda: _cube("off"), _read_mesh),
    "glb": (".glb", lambda: _cube("glb"), _read_mesh),
    "gltf": (".gltf", _gltf, _read_mesh),
    "cityjson": (".json", _cityjson, _read_mesh),
    "hdr": (".hdr", _hdr, _read_probe),
    "exr": (".exr", _exr, _read_probe),
    "lapse": (".json", _lapse, _read_lapse),
    "heads": (".txt", lambda: b"-55 52 1.6\n-55.1 52 1.6 # a comment\n\n-55.2, 52.1, 1.7\n", _read_heads),
}


def _sleeps(path):
    import time

    time.sleep(60)


def _mallocs(path):
    """A gigabyte from C (libc's malloc, touched): invisible to tracemalloc."""
    import ctypes

    libc = ctypes.CDLL(None)
    libc.malloc.restype = ctypes.c_void_p
    libc.malloc.argtypes = [ctypes.c_size_t]
    n = 1 << 30
    block = libc.malloc(n)
    if not block:
        raise MemoryError(f"malloc({n}) failed")
    ctypes.memset(block, 1, n)


def _aborts(path):
    os.abort()


#: readers that misbehave on purpose, for the sandbox's own test
MISBEHAVING = {"sleeps": _sleeps, "mallocs": _mallocs, "aborts": _aborts}


def _as_bytes(seed):
    return seed.encode() if isinstance(seed, str) else bytes(seed)


_SEEDS = {}


def seed_bytes(name):
    if name not in _SEEDS:
        _SEEDS[name] = _as_bytes(READERS[name][1]())
    return _SEEDS[name]


NUMBER = re.compile(rb"-?\d+(?:\.\d+)?(?:e[+-]?\d+)?")
HUGE = [b"1000000000000", b"4294967295", b"-1", b"2000000", b"nan", b"inf", b"-inf", b"1e308", b"0",
        b"99999999999999999999"]

mutation = st.one_of(
    st.tuples(st.just("flip"), st.integers(0, 1 << 20), st.integers(1, 255)),
    st.tuples(st.just("delete"), st.integers(0, 1 << 20), st.integers(1, 64)),
    st.tuples(st.just("insert"), st.integers(0, 1 << 20), st.binary(min_size=1, max_size=16)),
    st.tuples(st.just("duplicate"), st.integers(0, 1 << 20), st.integers(1, 64)),
    st.tuples(st.just("truncate"), st.integers(0, 1 << 20), st.just(0)),
    st.tuples(st.just("number"), st.integers(0, 1 << 20), st.sampled_from(HUGE)),
)


def mutate(data, ops):
    data = bytearray(data)
    for op, pos, arg in ops:
        if not data:
            break
        pos %= len(data)
        if op == "flip":
            data[pos] ^= arg
        elif op == "delete":
            del data[pos:pos + arg]
        elif op == "insert":
            data[pos:pos] = arg
        elif op == "duplicate":
            data[pos:pos] = data[pos:pos + arg]
        elif op == "truncate":
            del data[pos:]
        elif op == "number":
            numbers = list(NUMBER.finditer(bytes(data)))
            if numbers:
                m = numbers[pos % len(numbers)]
                data[m.start():m.end()] = arg
    return bytes(data)


def outcome(box, reader, path, match=None):
    """Run one case in the sandbox: "ok" or "refused" (one line, matching ``match`` if given);
    any other exception, a crash, too much memory or too much time fails."""
    r = box.run(reader, path)
    what = {"error": lambda: r["error"] + "\n" + r["traceback"], "memory": lambda: "MemoryError: past the limit",
            "hang": lambda: f"no answer in {TIME_BOUND} s (killed)",
            "crash": lambda: f"the process died ({r.get('signal') or r.get('status')})"}
    assert r["outcome"] in ("ok", "refused"), f"{path.name} ({reader}): {what[r['outcome']]()}"
    assert r["seconds"] <= TIME_BOUND, f"{path.name}: {r['seconds']:.1f} s"
    assert r["peak_bytes"] <= MEMORY_BOUND, f"{path.name}: {r['peak_bytes'] / 2**20:.0f} MB resident"
    if r["outcome"] == "refused":
        text = r["message"]
        assert text and "\n" not in text.strip(), f"an InputError must be one line: {text!r}"
        if match:
            assert re.search(match, text), (match, text)
    return r["outcome"]


@pytest.fixture(scope="module")
def box():
    from fuzz_sandbox import Sandbox

    with Sandbox(MEMORY_BOUND, TIME_BOUND) as sandbox:
        yield sandbox


def test_the_sandbox_fails_a_hang_a_native_allocation_and_a_crash(tmp_path, box):
    """The limits hold while a case runs: a reader that sleeps is killed at TIME_BOUND, a
    gigabyte from C fails at the address-space limit, a reader that aborts is reported."""
    path = tmp_path / "any.bin"
    path.write_bytes(b"x")
    r = box.run("sleeps", path)
    assert r["outcome"] == "hang" and TIME_BOUND <= r["seconds"] < TIME_BOUND + 2, r
    r = box.run("mallocs", path)
    assert r["outcome"] == "memory" and r["peak_bytes"] < MEMORY_BOUND, r
    assert box.run("aborts", path)["outcome"] == "crash"
    assert box.run("ply_ascii", path)["outcome"] == "refused"  # the server goes on after each


def _stream(name):
    """The seed of a reader's own stream of mutations (the same in every run)."""
    return zlib.crc32(name.encode())


@pytest.fixture(scope="module")
def manifest_seed(small_scene):
    """The small scene's manifest with its paths made absolute (the mutated copy lives elsewhere)."""
    folder = small_scene[0]
    text = (folder / "scene.toml").read_text()
    text = re.sub(r'= "((?:temple|sky)/[^"]+|ground\.ply|filler\.ply)"', lambda m: f'= "{folder / m.group(1)}"', text)
    return text.encode()


@pytest.mark.parametrize("name", sorted(READERS))
def test_the_seed_file_reads(name, tmp_path, box):
    suffix, _, call = READERS[name]
    path = tmp_path / f"seed{suffix}"
    path.write_bytes(seed_bytes(name))
    assert outcome(box, name, path) == "ok"


def test_the_manifest_seed_reads(manifest_seed, tmp_path, box):
    path = tmp_path / "scene.toml"
    path.write_bytes(manifest_seed)
    assert outcome(box, "manifest", path) == "ok"


def _fuzz(box, reader, seed_data, path):
    @seed(_stream(reader))
    @settings(max_examples=EXAMPLES, deadline=None, database=None, suppress_health_check=list(HealthCheck))
    @given(st.lists(mutation, min_size=1, max_size=4))
    def case(ops):
        path.write_bytes(mutate(seed_data, ops))
        outcome(box, reader, path)

    case()


@pytest.mark.parametrize("name", sorted(READERS))
def test_fuzzed_reader(name, tmp_path, box):
    suffix = READERS[name][0]
    _fuzz(box, name, seed_bytes(name), tmp_path / f"case{suffix}")


def test_fuzzed_manifest(manifest_seed, tmp_path, box):
    _fuzz(box, "manifest", manifest_seed, tmp_path / "scene.toml")


def _exr_claiming(width, height):
    """The seed EXR with its dataWindow (and displayWindow) stretched to ``width`` x ``height``."""
    import struct

    data = bytearray(seed_bytes("exr"))
    for name in (b"dataWindow\0box2i\0", b"displayWindow\0box2i\0"):
        at = data.index(name) + len(name) + 4  # after the attribute's size
        data[at:at + 16] = struct.pack("<4i", 0, 0, width - 1, height - 1)
    return bytes(data)


BOMBS = {  # headers that claim what the file does not hold: refused before allocating
    "ply_vertices": ("ply_ascii", ".ply", lambda: seed_bytes("ply_binary").replace(b"element vertex 8",
                                                                                  b"element vertex 1000000000000")),
    "ply_faces": ("ply_binary", ".ply", lambda: seed_bytes("ply_binary").replace(b"element face 12",
                                                                                b"element face 2000000000")),
    "off": ("off", ".off", lambda: b"OFF\n1000000000 2000000000 0\n0 0 0\n"),
    "stl": ("stl_binary", ".stl", lambda: b"\0" * 80 + (4_000_000_000).to_bytes(4, "little") + b"\0" * 50),
    "hdr": ("hdr", ".hdr", lambda: b"#?RADIANCE\nFORMAT=32-bit_rle_rgbe\n\n-Y 60000 +X 60000\n" + b"\2\2\xea\x60" * 64),
    "hdr_2m": ("hdr", ".hdr", lambda: b"#?RADIANCE\nFORMAT=32-bit_rle_rgbe\n\n-Y 2000000 +X 2000000\n" + b"\0" * 64),
    "exr": ("exr", ".exr", lambda: _exr_claiming(2_000_000, 2_000_000)),
    # within the pixel limit, but more than a 400-byte file can hold at any compression (420 MB
    # allocated by libOpenEXR when fuzzing found it)
    "exr_in_limit": ("exr", ".exr", lambda: _exr_claiming(4096, 8192)),
}


def _gltf_claiming(count):
    doc = json.loads(seed_bytes("gltf"))
    doc["accessors"][0]["count"] = count
    return json.dumps(doc).encode()


BOMBS["gltf_accessor"] = ("gltf", ".gltf", lambda: _gltf_claiming(10**12))


@pytest.mark.parametrize("bomb", sorted(BOMBS))
def test_a_header_claiming_too_much_is_refused_before_allocating(bomb, tmp_path, box):
    reader, suffix, make = BOMBS[bomb]
    path = tmp_path / f"bomb{suffix}"
    path.write_bytes(make())
    # refused, and for what it claims
    assert outcome(box, reader, path, match=r"claims|out of range|bad size") == "refused"


def corpus_cases():
    if not CORPUS.is_dir():
        return []
    return sorted(p for p in CORPUS.rglob("*") if p.is_file() and p.parent.name in READERS)


@pytest.mark.parametrize("path", corpus_cases(), ids=lambda p: f"{p.parent.name}/{p.name}")
def test_corpus(path, tmp_path, box):
    """Cases fuzzing found once (each crashed or blew up a reader before it was fixed)."""
    suffix = READERS[path.parent.name][0]
    case = tmp_path / f"case{suffix}"
    case.write_bytes(path.read_bytes())
    outcome(box, path.parent.name, case)


def explore(names, examples, save):
    """A longer, random fuzzing session: every failing case is printed and, with ``save``,
    kept in the corpus (``python tests/test_fuzz.py --examples 2000 --save``)."""
    import hashlib
    import tempfile

    from fuzz_sandbox import Sandbox

    folder = Path(tempfile.mkdtemp())
    found = 0
    with Sandbox(MEMORY_BOUND, TIME_BOUND) as box:
        for name in names:
            suffix = READERS[name][0]
            seed_data = seed_bytes(name)
            failures = []

            @settings(max_examples=examples, deadline=None, database=None, suppress_health_check=list(HealthCheck))
            @given(st.lists(mutation, min_size=1, max_size=6))
            def case(ops):
                data = mutate(seed_data, ops)
                path = folder / f"case{suffix}"
                path.write_bytes(data)
                try:
                    outcome(box, name, path)
                except AssertionError as exc:  # every failure is recorded
                    failures.append((data, str(exc).splitlines()[0] if str(exc) else "AssertionError"))

            case()
            print(f"{name}: {examples} cases, {len(failures)} failures")
            for data, why in failures:
                digest = hashlib.blake2b(data, digest_size=6).hexdigest()
                print(f"  {digest}: {why}")
                if save:
                    (CORPUS / name).mkdir(parents=True, exist_ok=True)
                    (CORPUS / name / f"{digest}{suffix}").write_bytes(data)
            found += len(failures)
    return found


if __name__ == "__main__":
    import argparse
    import sys

    parser = argparse.ArgumentParser(description=explore.__doc__)
    parser.add_argument("--examples", type=int, default=500)
    parser.add_argument("--save", action="store_true")
    parser.add_argument("readers", nargs="*", default=sorted(READERS))
    args = parser.parse_args()
    sys.exit(1 if explore(args.readers, args.examples, args.save) else 0)


CLI_READERS = {  # the command that reads each kind, for the whole path to the terminal
    **{name: lambda p, t: ["buffers", p, "-o", t / "out"] for name, (_, _, call) in READERS.items() if call is _read_mesh},
    "hdr": lambda p, t: ["sky", "--probe", p, "-o", t / "sh.json"],
    "exr": lambda p, t: ["sky", "--probe", p, "-o", t / "sh.json"],
}


#: seconds a command may take on one fuzzed file (this process: the command's own imports once)
CLI_TIME_BOUND = 60.0


@contextlib.contextmanager
def wall_clock(seconds, what):
    """Fail the block when it runs past ``seconds`` (a timer signal interrupts it, a blocking
    read or open included), instead of stalling the test run."""
    def expired(signum, frame):
        raise AssertionError(f"{what}: still running after {seconds:.0f} s")

    previous = signal.signal(signal.SIGALRM, expired)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)


@pytest.mark.parametrize("name", sorted(CLI_READERS))
def test_fuzzed_files_on_the_command_line_give_one_line(name, tmp_path, capfd):
    """Through the command line: exit 0, or exit 2 with exactly one line on stderr (no
    library's log lines, warnings or C-level messages beside it) and no output written."""
    from meshprep.cli import main

    suffix = READERS[name][0]
    cases = [p.read_bytes() for p in corpus_cases() if p.parent.name == name]
    cases += [make() for reader, _, make in BOMBS.values() if reader == name]
    seed = seed_bytes(name)
    rng = np.random.default_rng(7)
    for _ in range(8):  # single byte flips and truncations: the commonest real damage
        data = bytearray(seed)
        at = int(rng.integers(len(data)))
        if rng.random() < 0.5:
            data[at] ^= int(rng.integers(1, 256))
        else:
            del data[at:]
        cases.append(bytes(data))
    for k, data in enumerate(cases):
        path = tmp_path / f"case{k}{suffix}"
        path.write_bytes(data)
        args = [str(a) for a in CLI_READERS[name](path, tmp_path)]
        with wall_clock(CLI_TIME_BOUND, f"case {k} ({path.name})"):
            rc = main(args)
        err = capfd.readouterr().err
        lines = [x for x in err.splitlines() if x.strip()]
        if rc == 0:
            for out in ("out", "sh.json"):
                shutil.rmtree(tmp_path / out, ignore_errors=True) if out == "out" else (tmp_path / out).unlink(True)
            continue
        assert rc == 2, (k, err)
        assert len(lines) == 1, (k, err)
        assert not (tmp_path / "out").exists() and not (tmp_path / "sh.json").exists()


def test_library_chatter_stays_off_the_terminal(tmp_path):
    """In a fresh process (pytest captures log records and warnings, a user's terminal does
    not): trimesh's logged tracebacks for a binary STL whose count is off by one, numpy's
    overflow warnings for huge coordinates and libOpenEXR's own messages for a damaged offset
    table all stay off stderr; the one line, if any, is meshprep's."""
    import subprocess
    import sys

    text = seed_bytes("stl_ascii")
    first = NUMBER.search(text, text.index(b"normal"))
    stl = text[:first.start()] + b"x" + text[first.end():]  # a normal that is not a number: trimesh logs a traceback
    exr = bytearray(seed_bytes("exr"))
    at = exr.index(b"\x00\x00", len(exr) - 40)  # into the last chunk's offset or leader
    exr[at - 8:at] = b"\xff" * 8
    obj = "".join(f"v {x} 1e300 1e300\n" for x in range(3)) + "f 1 2 3\n"
    cases = {"a.stl": stl, "b.exr": bytes(exr), "c.obj": obj.encode()}
    for name, data in cases.items():
        path = tmp_path / name
        path.write_bytes(data)
        cmd = ["sky", "--probe", str(path), "-o", str(tmp_path / "sh.json")] if name.endswith(".exr") else \
            ["buffers", str(path), "-o", str(tmp_path / "out")]
        r = subprocess.run([sys.executable, "-m", "meshprep", *cmd], capture_output=True, text=True, timeout=120)
        lines = [x for x in r.stderr.splitlines() if x.strip()]
        assert r.returncode in (0, 2), (name, r.stderr)
        assert all(x.startswith("meshprep: error:") and name in x for x in lines), (name, r.stderr)
        assert len(lines) == (r.returncode == 2), (name, r.stderr)


def test_the_command_line_cases_have_a_wall_clock(tmp_path):
    """A command that blocks (opening a FIFO no one writes) fails at the limit."""
    fifo = tmp_path / "blocks"
    os.mkfifo(fifo)
    with pytest.raises(AssertionError, match="still running after 1 s"):
        with wall_clock(1.0, "a blocking open"):
            open(fifo, "rb").close()
