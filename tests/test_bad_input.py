"""Bad input across meshes, manifests, HDR files, baked packages and the command line: each
gives exit status 2, one line on stderr naming the input and the problem, no traceback, and
no output file."""

import re
import shutil
import struct

import pytest

from meshprep.cli import main

CUBE_OBJ = """v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv 0 0 1\nv 1 0 1\nv 1 1 1\nv 0 1 1
f 1 3 2\nf 1 4 3\nf 5 6 7\nf 5 7 8\nf 1 2 6\nf 1 6 5\nf 2 3 7\nf 2 7 6\nf 3 4 8\nf 3 8 7\nf 4 1 5\nf 4 5 8
"""


def write(path, text):
    path.write_text(text)
    return str(path)


def scene_copy(tmp, folder, edit=None):
    """A copy of the small scene's manifest beside links to its data, edited by ``edit``."""
    for name in ("temple", "sky", "truth"):
        if not (tmp / name).exists():
            (tmp / name).symlink_to(folder / name)
    for name in ("ground.ply", "filler.ply"):
        if not (tmp / name).exists():
            (tmp / name).symlink_to(folder / name)
    text = (folder / "scene.toml").read_text()
    if edit:
        text = edit(text)
    return write(tmp / "scene.toml", text)


def mesh_cases():
    def missing(t, f):
        return ["buffers", str(t / "nope.ply"), "-o", str(t / "out")], r"nope\.ply: no such file"

    def empty(t, f):
        return ["buffers", write(t / "e.obj", ""), "-o", str(t / "out")], r"e\.obj: the file is empty"

    def truncated_ply(t, f):
        p = t / "t.ply"
        header = ("ply\nformat binary_little_endian 1.0\nelement vertex 8\nproperty float x\nproperty float y\n"
                  "property float z\nelement face 12\nproperty list uchar int vertex_indices\nend_header\n")
        p.write_bytes(header.encode() + struct.pack("<12f", *range(12)))  # 4 of 8 vertices, no faces
        return ["buffers", str(p), "-o", str(t / "out")], r"t\.ply"

    def nan_vertex(t, f):
        return ["buffers", write(t / "n.obj", CUBE_OBJ.replace("v 1 1 1", "v nan 1 1")), "-o", str(t / "out")], \
            r"n\.obj: 1 vertices have NaN or infinite"

    def inf_vertex(t, f):
        return ["buffers", write(t / "i.obj", CUBE_OBJ.replace("v 1 1 1", "v inf 1 1")), "-o", str(t / "out")], \
            r"i\.obj: 1 vertices have NaN or infinite"

    def bad_index(t, f):
        return ["buffers", write(t / "x.obj", CUBE_OBJ + "f 1 2 99\n"), "-o", str(t / "out")], r"x\.obj"

    def no_faces(t, f):
        return ["buffers", write(t / "v.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\n"), "-o", str(t / "out")], r"v\.obj"

    def all_degenerate(t, f):
        text = "v 0 0 0\nv 1 0 0\nv 2 0 0\nv 3 0 0\nf 1 2 3\nf 2 3 4\nf 1 1 2\n"
        return ["buffers", write(t / "d.obj", text), "-o", str(t / "out")], r"d\.obj: every one of its 3 faces is degenerate"

    def unknown_format(t, f):
        return ["buffers", write(t / "m.xyz", "0 0 0\n"), "-o", str(t / "out")], r"m\.xyz: unknown mesh format"

    def directory(t, f):
        (t / "adir.obj").mkdir()
        return ["buffers", str(t / "adir.obj"), "-o", str(t / "out")], r"adir\.obj' is a directory"

    def corrupt_cityjson(t, f):
        return ["buffers", write(t / "c.json", '{"type": "CityJSON", "vertices": [[0, 0'), "-o", str(t / "out")], r"c\.json"

    return [missing, empty, truncated_ply, nan_vertex, inf_vertex, bad_index, no_faces, all_degenerate,
            unknown_format, directory, corrupt_cityjson]


def manifest_cases():
    def missing(t, f):
        return ["check", str(t / "none.toml")], r"none\.toml"

    def not_toml(t, f):
        return ["check", write(t / "bad.toml", "[room\nmin = 1")], r"bad\.toml"

    def unknown_key(t, f):
        return ["check", scene_copy(t, f, lambda s: s.replace("latitude_deg", "lattitude_deg"))], \
            r"lattitude_deg.*did you mean"

    def no_room(t, f):
        def edit(s):
            a, b = s.index("[room]"), s.index("[sky]")
            return s[:a] + s[b:]
        return ["check", scene_copy(t, f, edit)], r"room"

    def room_inverted(t, f):
        return ["check", scene_copy(t, f, lambda s: s.replace("min = [-57.0, 50.0, 0.0]", "min = [-50.0, 50.0, 0.0]"))], \
            r"room"

    def window_facing_away(t, f):
        return ["check", scene_copy(t, f, lambda s: s.replace('u = [0.0, -2.0, 0.0]', 'u = [0.0, 2.0, 0.0]', 1))], \
            r"window"

    def window_zero_area(t, f):
        return ["check", scene_copy(t, f, lambda s: s.replace('v = [0.0, 0.0, 1.5]', 'v = [0.0, -1.0, 0.0]', 1))], \
            r"zero area"

    def wrong_units(t, f):
        return ["check", scene_copy(t, f, lambda s: s.replace('units = "m"', 'units = "km"'))], r"wrong units"

    def no_chunks(t, f):
        return ["check", scene_copy(t, f, lambda s: s.replace('chunk_*.ply', 'nothing_*.ply'))], r"chunks"

    def times_mismatch(t, f):
        return ["check", scene_copy(t, f, lambda s: s.replace('times = ["05:20", ', 'times = ['))], r"times"

    def bad_timezone(t, f):
        return ["check", scene_copy(t, f, lambda s: s.replace('Europe/Athens', 'Europe/Atlantis'))], r"timezone"

    def room_inside_geometry(t, f):
        # the room moved into the temple's solid stylobate-free interior: a closed cube around it
        cube = t / "block.obj"
        lines = [f"v {x} {y} {z}" for x in (-60, -50) for y in (45, 58) for z in (-1, 5)]
        faces = ["f 1 2 4", "f 1 4 3", "f 5 7 8", "f 5 8 6", "f 1 5 6", "f 1 6 2", "f 3 4 8", "f 3 8 7",
                 "f 1 3 7", "f 1 7 5", "f 2 6 8", "f 2 8 4"]
        cube.write_text("\n".join(lines + faces) + "\n")
        return ["cull", str(cube), "--scene", scene_copy(t, f), "-o", str(t / "c.ply")], r"inside the model"

    return [missing, not_toml, unknown_key, no_room, room_inverted, window_facing_away, window_zero_area,
            wrong_units, no_chunks, times_mismatch, bad_timezone, room_inside_geometry]


def hdr_cases():
    def corrupt_header(t, f):
        p = t / "h.hdr"
        p.write_bytes(b"#?RADIANCE\nFORMAT=32-bit_rle_rgbe\n-Y 4 +X 4\n" + b"\x00" * 8)  # no blank line
        return ["sky", "--probe", str(p), "-o", str(t / "o.json")], r"h\.hdr"

    def truncated(t, f):
        good = min((f / "sky").glob("*.hdr")).read_bytes()
        p = t / "cut.hdr"
        p.write_bytes(good[: len(good) // 3])
        return ["sky", "--probe", str(p), "-o", str(t / "o.json")], r"cut\.hdr"

    def not_hdr(t, f):
        return ["sky", "--probe", write(t / "text.hdr", "hello\n"), "-o", str(t / "o.json")], r"text\.hdr: not a Radiance"

    def mixed_sizes(t, f):
        sky = t / "skymix"
        shutil.copytree(f / "sky", sky)
        small = sorted(sky.glob("*.hdr"))
        src = (f.parent.parent.parent / "shared" / "data" / "sky" / "pisa.hdr")
        if not src.exists():
            # a probe from the day, cut to another size with meshprep's own writer
            import numpy as np

            from meshprep.formats.probes import read_hdr, write_hdr

            img = read_hdr(small[0])
            write_hdr(small[3], np.ascontiguousarray(img[::2, ::2]))
        else:
            shutil.copy(src, small[3])
        path = scene_copy(t, f, lambda s: s.replace('probes = "sky/sky_*.hdr"', 'probes = "skymix/sky_*.hdr"'))
        return ["sky", path, "-o", str(t / "lapse.json")], r"one size"

    return [corrupt_header, truncated, not_hdr, mixed_sizes]


def cli_cases():
    def unknown_option(t, f):
        return ["lod", scene_copy(t, f), "-o", str(t / "l.ply"), "--frobnicate"], r"No such option"

    def bad_choice(t, f):
        return ["sky", "--probe", "x.hdr", "--order", "3", "-o", str(t / "o.json")], r"Invalid value for '--order'"

    def lod_budget(t, f):
        return ["lod", scene_copy(t, f), "-o", str(t / "l.ply"), "--budget", "0"], r"--budget"

    def cull_ring(t, f):
        return ["cull", CUBE(t), "--scene", scene_copy(t, f), "-o", str(t / "c.ply"), "--ring", "-1"], r"--ring"

    def cull_suffix(t, f):
        return ["cull", CUBE(t), "--scene", scene_copy(t, f), "-o", str(t / "c.stl")], r"c\.stl"

    def bake_rays(t, f):
        return ["bake", CUBE(t), "--scene", scene_copy(t, f), "-o", str(t / "b"), "--rays", "0"], r"--rays"

    def render_time(t, f):
        return ["render", baked(t), "--scene", scene_copy(t, f), "--time", "25:00", "-o", str(t / "f.png")], r"HH:MM"

    def render_eye(t, f):
        return ["render", baked(t), "--scene", scene_copy(t, f), "--time", "12:00", "-o", str(t / "f.png"),
                "--eye", "1,2"], r"--eye"

    def render_no_package(t, f):
        return ["render", str(t), "--scene", scene_copy(t, f), "--time", "12:00", "-o", str(t / "f.png")], \
            r"no baked\.glb"

    def corrupt_glb(t, f):
        d = t / "broken"
        d.mkdir()
        (d / "baked.glb").write_bytes(b"glTF\x02\x00\x00\x00\xff\xff\xff\x00")
        (d / "lapse.json").write_text('{"entries": [{"time_local": "2026-06-21T12:00:00+03:00"}]}')
        return ["render", str(d), "--scene", scene_copy(t, f), "--time", "12:00", "-o", str(t / "f.png")], r"baked\.glb"

    def timelapse_suffix(t, f):
        return ["timelapse", baked(t), "--scene", scene_copy(t, f), "-o", str(t / "day.avi")], r"day\.avi"

    return [unknown_option, bad_choice, lod_budget, cull_ring, cull_suffix, bake_rays, render_time, render_eye,
            render_no_package, corrupt_glb, timelapse_suffix]


def CUBE(t):
    return write(t / "cube.obj", CUBE_OBJ)


def baked(t):
    """A folder that looks like a package (render checks its arguments before drawing)."""
    d = t / "pkg"
    d.mkdir(exist_ok=True)
    return str(d)


CASES = mesh_cases() + manifest_cases() + hdr_cases() + cli_cases()


def test_there_are_at_least_25_kinds():
    assert len(CASES) >= 25


@pytest.mark.parametrize("case", CASES, ids=[c.__name__ for c in CASES])
def test_bad_input_exits_2_with_one_line_and_no_output(case, small_scene, tmp_path, capfd):
    folder, _ = small_scene
    work = tmp_path / "w"
    work.mkdir()
    args, words = case(work, folder)
    before = {p for p in work.rglob("*")}
    rc = main(args)
    err = capfd.readouterr().err
    assert rc == 2, (args, err)
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1, err
    assert "Traceback" not in err
    assert re.search(words, lines[0]), (words, lines[0])
    after = {p for p in work.rglob("*")}
    assert after == before, sorted(map(str, after - before))  # nothing written, not even a temp file
