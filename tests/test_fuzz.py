"""Property-based fuzzing of every reader: a mutated file gives a clean InputError (exit 2,
one line) or a correct result — never another exception, a hang or a memory blow-up.

Each reader starts from a small valid file (a cube as PLY ASCII and binary, OBJ, STL ASCII
and binary, OFF, GLB and glTF; a CityJSON building; a Radiance HDR with run-length
scanlines; an OpenEXR image; the small scene's manifest; a lapse table; a head-position
stream) and hypothesis mutates it: bytes flipped, ranges deleted or duplicated, bytes
inserted, the file truncated, numbers in its text replaced by huge, negative or non-finite
ones. Every case runs under ``tracemalloc`` (numpy's buffers included) and a clock: a case may
allocate at most :data:`MEMORY_BOUND` and take at most :data:`TIME_BOUND`. The runs are
derandomised (the same cases in every CI run); cases found once are kept as files in
``tests/fuzz_corpus/<reader>/`` and replayed by :func:`test_corpus`.
"""

import json
import os
import re
import shutil
import time
import tracemalloc
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from meshprep.infra.errors import InputError

CORPUS = Path(__file__).parent / "fuzz_corpus"
MEMORY_BOUND = 256 * 2**20  # bytes a case may allocate (the seeds are a few kB)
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
    entry = {"index": 0, "time_local": "2026-06-21T12:00:00+03:00", "shadow_step": 0,
             "sun_direction_enu": [0.0, 0.3, 0.95], "sun_elevation_deg": 72.0, "sun_irradiance_rgb": [800.0, 780.0, 700.0],
             "sky_sh_rgb": [[40.0, 41.0, 33.0], [9.0, 6.0, 2.0], [15.0, 17.0, 16.0], [14.0, 10.0, 3.0]],
             "exposure_stops": -4.0, "sky_image": "sky_1200.hdr", "sky_image_index": 0}
    doc = {"format": "meshprep lapse 1", "site": {"latitude_deg": 37.97, "longitude_deg": 23.73},
           "units": "W/m2", "sh_order": 1, "sh_coefficients": 4, "shadow_steps": 1, "sky_per_step": 1,
           "sunlit_from": 0, "sunlit_to": 0, "entries": [entry, dict(entry, index=1)], "probes": 1, "sun_path": {}}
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


def _read_lapse(path):
    from meshprep.pipelines.artefacts import KINDS

    return KINDS["lapse"].load(path)


def _read_heads(path):
    from meshprep.pipelines.render import read_heads

    track = read_heads(path)
    assert all(np.isfinite(p).all() and p.shape == (3,) for p in track)
    return track


def _read_manifest(path):
    from meshprep.formats.manifest import load_scene

    return load_scene(path)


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


def outcome(call, path):
    """Run one case: "ok" or "refused"; any other exception, too much memory or time fails."""
    tracemalloc.start()
    t = time.perf_counter()
    try:
        call(path)
        result = "ok"
    except InputError as exc:
        text = str(exc)
        assert text and "\n" not in text.strip(), f"an InputError must be one line: {text!r}"
        result = "refused"
    finally:
        seconds = time.perf_counter() - t
        _, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
    assert seconds <= TIME_BOUND, f"{path.name}: {seconds:.1f} s"
    assert peak <= MEMORY_BOUND, f"{path.name}: {peak / 2**20:.0f} MB allocated"
    return result


@pytest.fixture(scope="module")
def manifest_seed(small_scene):
    """The small scene's manifest with its paths made absolute (the mutated copy lives elsewhere)."""
    folder = small_scene[0]
    text = (folder / "scene.toml").read_text()
    text = re.sub(r'= "((?:temple|sky)/[^"]+|ground\.ply|filler\.ply)"', lambda m: f'= "{folder / m.group(1)}"', text)
    return text.encode()


@pytest.mark.parametrize("name", sorted(READERS))
def test_the_seed_file_reads(name, tmp_path):
    suffix, _, call = READERS[name]
    path = tmp_path / f"seed{suffix}"
    path.write_bytes(seed_bytes(name))
    assert outcome(call, path) == "ok"


@pytest.mark.parametrize("name", sorted(READERS))
def test_fuzzed_reader(name, tmp_path_factory):
    suffix, _, call = READERS[name]
    seed = seed_bytes(name)
    folder = tmp_path_factory.mktemp(f"fuzz_{name}")

    @settings(max_examples=EXAMPLES, derandomize=True, deadline=None, database=None,
              suppress_health_check=list(HealthCheck))
    @given(st.lists(mutation, min_size=1, max_size=4))
    def case(ops):
        path = folder / f"case{suffix}"
        path.write_bytes(mutate(seed, ops))
        outcome(call, path)

    case()


def test_fuzzed_manifest(manifest_seed, tmp_path):
    @settings(max_examples=EXAMPLES, derandomize=True, deadline=None, database=None,
              suppress_health_check=list(HealthCheck))
    @given(st.lists(mutation, min_size=1, max_size=4))
    def case(ops):
        path = tmp_path / "scene.toml"
        path.write_bytes(mutate(manifest_seed, ops))
        outcome(_read_manifest, path)

    case()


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
def test_a_header_claiming_too_much_is_refused_before_allocating(bomb, tmp_path):
    reader, suffix, make = BOMBS[bomb]
    path = tmp_path / f"bomb{suffix}"
    path.write_bytes(make())
    assert outcome(READERS[reader][2], path) == "refused"
    with pytest.raises(InputError, match=r"claims|out of range|bad size"):  # refused for what it claims
        READERS[reader][2](path)


def corpus_cases():
    if not CORPUS.is_dir():
        return []
    return sorted(p for p in CORPUS.rglob("*") if p.is_file() and p.parent.name in READERS)


@pytest.mark.parametrize("path", corpus_cases(), ids=lambda p: f"{p.parent.name}/{p.name}")
def test_corpus(path, tmp_path):
    """Cases fuzzing found once (each crashed or blew up a reader before it was fixed)."""
    suffix, _, call = READERS[path.parent.name]
    case = tmp_path / f"case{suffix}"
    case.write_bytes(path.read_bytes())
    outcome(call, case)


def explore(names, examples, save):
    """A longer, random fuzzing session: every failing case is printed and, with ``save``,
    kept in the corpus (``python tests/test_fuzz.py --examples 2000 --save``)."""
    import hashlib
    import tempfile

    folder = Path(tempfile.mkdtemp())
    found = 0
    for name in names:
        suffix, _, call = READERS[name]
        seed = seed_bytes(name)
        failures = []

        @settings(max_examples=examples, deadline=None, database=None, suppress_health_check=list(HealthCheck))
        @given(st.lists(mutation, min_size=1, max_size=6))
        def case(ops):
            data = mutate(seed, ops)
            path = folder / f"case{suffix}"
            path.write_bytes(data)
            try:
                outcome(call, path)
            except Exception as exc:  # noqa: BLE001 - every failure is recorded
                failures.append((data, f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"))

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
