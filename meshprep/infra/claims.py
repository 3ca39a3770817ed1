"""What a file's header claims, checked against what the file can hold, before any reader
allocates for it.

A PLY header that says ``element vertex 1000000000000``, an OFF header with a billion faces,
a binary STL's triangle count, a glTF accessor whose ``count`` runs past its buffer: each
would make a reader allocate for data that is not there. :func:`check_claims` reads only
the header (and a glTF's JSON), computes the fewest bytes the claimed elements need, and
refuses the file with a one-line :class:`~meshprep.infra.errors.MeshError` when the file is
shorter. Image readers check their sizes with :func:`check_pixels`.
"""

import json
import os
import struct
from pathlib import Path

from meshprep.infra.errors import InputError, MeshError

#: the most pixels an image may have (an equirect sky of 16k x 8k is 2^27); raise it with the
#: environment variable MESHPREP_MAX_PIXELS
MAX_PIXELS = 1 << 28
#: the most elements (vertices, faces) a mesh file may claim
MAX_ELEMENTS = 1 << 31

PLY_SIZES = {"char": 1, "uchar": 1, "int8": 1, "uint8": 1, "short": 2, "ushort": 2, "int16": 2, "uint16": 2,
             "int": 4, "uint": 4, "int32": 4, "uint32": 4, "float": 4, "float32": 4, "double": 8, "float64": 8}
HEADER_LIMIT = 1 << 16  # bytes of a PLY header read at most


def max_pixels():
    try:
        return int(os.environ.get("MESHPREP_MAX_PIXELS", MAX_PIXELS))
    except ValueError:
        raise InputError(f"MESHPREP_MAX_PIXELS={os.environ['MESHPREP_MAX_PIXELS']!r} is not a whole number") from None


def check_pixels(path, width, height, what="image"):
    """Refuse an image of ``width`` x ``height`` beyond :func:`max_pixels`."""
    limit = max_pixels()
    if width * height > limit:
        raise InputError(f"{path}: the {what} claims {width} x {height} pixels, more than the limit of {limit:,} "
                         "(set MESHPREP_MAX_PIXELS to raise it, if the machine has the memory)")


def check_claims(path, fmt):
    """Refuse ``path`` (a mesh file of format ``fmt``, as :func:`meshprep.formats.meshio.mesh_format`
    names it) when its header claims more than the file holds."""
    path = Path(path)
    size = path.stat().st_size
    with open(path, "rb") as fh:
        head = fh.read(HEADER_LIMIT)
    if fmt == "PLY":
        _ply(path, head, size)
    elif fmt == "OFF":
        _off(path, head, size)
    elif fmt == "STL":
        _stl(path, head, size)
    elif fmt == "glTF":
        _gltf(path, size)


def _memory(path, n_verts, n_faces):
    """A mesh of this size as read (float64 vertices, int64 faces) and the reader's copies."""
    from meshprep.infra.limits import check_memory

    check_memory(3 * (n_verts * 24 + n_faces * 24), f"{path} ({n_verts:,} vertices, {n_faces:,} triangles)",
                 "cut it into chunks (the manifest's [model] chunks) or simplify it first")


def _refuse(path, claim, need, have):
    raise MeshError(f"{path}: its header claims {claim} (at least {need:,} bytes) but the file holds {have:,}; "
                    "the file is truncated or corrupt")


def _count(path, text, what):
    try:
        n = int(text)
    except ValueError:
        raise MeshError(f"{path}: {what} count {text!r} is not a whole number") from None
    if n < 0 or n > MAX_ELEMENTS:
        raise MeshError(f"{path}: {what} count {n} is out of range (0 to {MAX_ELEMENTS:,})")
    return n


def _ply(path, head, size):
    end = head.find(b"end_header")
    if not head.startswith(b"ply") or end < 0:
        return  # not a PLY header meshprep can check: the reader's error says why
    stop = head.find(b"\n", end)
    body = size - (stop + 1 if stop >= 0 else len(head))
    lines = head[:end].decode("latin-1").splitlines()
    binary = any(line.split()[:2] in (["format", "binary_little_endian"], ["format", "binary_big_endian"])
                 for line in lines if line.strip())
    need, claims, current = 0, [], None
    for line in lines:
        words = line.split()
        if len(words) >= 3 and words[0] == "element":
            current = [words[1], _count(path, words[2], words[1]), 0]
            claims.append(current)
        elif len(words) >= 3 and words[0] == "property" and current is not None:
            if words[1] == "list":
                current[2] += PLY_SIZES.get(words[2], 1) if binary else 2  # the list's length, at least
            else:
                current[2] += PLY_SIZES.get(words[1], 1) if binary else 2  # a digit and a separator
    for name, n, per in claims:
        need += n * max(per, 1 if not binary else 0)
    if need > body:
        what = " and ".join(f"{n:,} {name}" for name, n, _ in claims)
        _refuse(path, what, need, body)
    counts = {name: n for name, n, _ in claims}
    _memory(path, counts.get("vertex", 0), counts.get("face", 0))


def _off(path, head, size):
    text = head.decode("latin-1")
    lines = [ln.split("#", 1)[0].strip() for ln in text.splitlines()]
    lines = [ln for ln in lines if ln]
    if not lines or not lines[0].split()[0].upper().endswith("OFF"):  # OFF, COFF, NOFF, ...
        return
    first = lines[0].split()
    counts = first[1:] if len(first) > 1 else (lines[1].split() if len(lines) > 1 else [])
    if len(counts) < 2:
        return
    nv, nf = _count(path, counts[0], "vertex"), _count(path, counts[1], "face")
    need = nv * 6 + nf * 8  # "0 0 0\n" per vertex, "3 0 0 0\n" per face
    if need > size:
        _refuse(path, f"{nv:,} vertices and {nf:,} faces", need, size)
    _memory(path, nv, nf)


def _stl(path, head, size):
    if size < 84:
        return
    (n,) = struct.unpack("<I", head[80:84])
    binary_size = 84 + 50 * n
    if binary_size == size:
        _memory(path, 3 * n, n)
        return  # a binary STL (whatever its header says)
    if head.lstrip().startswith(b"solid"):
        return  # an ASCII STL: parsed as text
    if binary_size > size:
        _refuse(path, f"{n:,} triangles (binary STL)", binary_size, size)
    if (size - 84) % 50 == 0:  # whole triangles beyond the count: the count is wrong
        raise MeshError(f"{path}: a binary STL whose header counts {n:,} triangles ({binary_size:,} bytes) but whose "
                        f"{size:,} bytes hold {(size - 84) // 50:,}; the count in bytes 80-83 is wrong (or the file "
                        "was cut and appended to)")


def _gltf(path, size):
    """A glTF's buffers, buffer views and accessors against the bytes behind them."""
    with open(path, "rb") as fh:
        data = fh.read()
    bin_length = None
    if data[:4] == b"glTF":
        if len(data) < 20:
            raise MeshError(f"{path}: GLB shorter than its 20-byte header")
        _, _, length = struct.unpack("<4sII", data[:12])
        if length != size:
            raise MeshError(f"{path}: its GLB header gives {length:,} bytes but the file holds {size:,}; the file is "
                            "truncated or corrupt")
        pos, text = 12, b""
        while pos + 8 <= size:  # every chunk within the file (readers allocate a chunk's length)
            n, kind = struct.unpack("<II", data[pos:pos + 8])
            if pos + 8 + n > size:
                _refuse(path, f"a chunk of {n:,} bytes at byte {pos}", pos + 8 + n, size)
            if pos == 12:
                if kind != 0x4E4F534A:
                    raise MeshError(f"{path}: GLB's first chunk is not JSON")
                text = data[20:20 + n]
            elif kind == 0x004E4942 and bin_length is None:
                bin_length = n
            pos += 8 + n
    else:
        text = data
    try:
        doc = json.loads(text)
    except (ValueError, RecursionError):
        return  # the reader says the JSON is invalid
    if not isinstance(doc, dict):
        return
    try:
        _gltf_doc(path, doc, bin_length, size)
    except (TypeError, KeyError, AttributeError, IndexError):
        raise MeshError(f"{path}: glTF buffers, bufferViews or accessors malformed") from None


def _int(path, value, what):
    if not isinstance(value, int) or isinstance(value, bool) or value < 0:
        raise MeshError(f"{path}: glTF {what} {value!r} is not a non-negative whole number")
    return value


COMPONENT = {5120: 1, 5121: 1, 5122: 2, 5123: 2, 5125: 4, 5126: 4}
ELEMENT = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9, "MAT4": 16}


#: the bytes of zeros a glTF's accessors without a bufferView may stand for: this many times the
#: file's size, and 16 MiB (a zero accessor holds no data: a count claimed, nothing behind it)
ZERO_ACCESSOR_RATIO = 16
ZERO_ACCESSOR_BYTES = 16 << 20


def _gltf_doc(path, doc, bin_length, size=0):
    have = []
    for k, buf in enumerate(doc.get("buffers", [])):
        n = _int(path, buf.get("byteLength"), f"buffers[{k}].byteLength")
        uri = buf.get("uri")
        if uri is None:
            avail = bin_length if bin_length is not None else 0
        elif isinstance(uri, str) and uri.startswith("data:"):
            avail = len(uri.split(",", 1)[-1]) * 3 // 4
        else:
            target = Path(path).parent / str(uri)
            avail = target.stat().st_size if target.is_file() else n  # a missing file: the reader says so
        if n > avail:
            _refuse(path, f"buffers[{k}] of {n:,} bytes", n, avail)
        have.append(n)
    views = []
    for k, view in enumerate(doc.get("bufferViews", [])):
        b = _int(path, view.get("buffer"), f"bufferViews[{k}].buffer")
        off = _int(path, view.get("byteOffset", 0), f"bufferViews[{k}].byteOffset")
        n = _int(path, view.get("byteLength"), f"bufferViews[{k}].byteLength")
        if b >= len(have) or off + n > have[b]:
            raise MeshError(f"{path}: glTF bufferViews[{k}] runs past its buffer")
        views.append((n, view.get("byteStride")))
    zeros = 0
    for k, acc in enumerate(doc.get("accessors", [])):
        count = _int(path, acc.get("count"), f"accessors[{k}].count")
        if count > MAX_ELEMENTS:
            raise MeshError(f"{path}: glTF accessors[{k}].count {count} is out of range")
        element = COMPONENT.get(acc.get("componentType"), 1) * ELEMENT.get(acc.get("type"), 1)
        sparse = acc.get("sparse")
        if sparse is not None:
            n = _int(path, sparse.get("count"), f"accessors[{k}].sparse.count")
            if n > count:
                raise MeshError(f"{path}: glTF accessors[{k}].sparse.count {n} exceeds its count {count}")
            for part, per in (("indices", COMPONENT.get(sparse["indices"].get("componentType"), 4)),
                              ("values", element)):
                v = _int(path, sparse[part].get("bufferView"), f"accessors[{k}].sparse.{part}.bufferView")
                off = _int(path, sparse[part].get("byteOffset", 0), f"accessors[{k}].sparse.{part}.byteOffset")
                if v >= len(views) or off + n * per > views[v][0]:
                    raise MeshError(f"{path}: glTF accessors[{k}].sparse.{part} runs past its bufferView")
        if "bufferView" not in acc:  # zeros (or sparse): no bytes behind it, but a count to allocate
            zeros += count * element
            limit = ZERO_ACCESSOR_RATIO * size + ZERO_ACCESSOR_BYTES
            if zeros > limit:
                raise MeshError(f"{path}: glTF accessors without a bufferView claim {zeros:,} bytes of zeros (accessors"
                                f"[{k}]: {count:,} elements), more than {limit:,} for a file of {size:,} bytes; the "
                                "file is corrupt or crafted")
            continue
        v = _int(path, acc["bufferView"], f"accessors[{k}].bufferView")
        if v >= len(views):
            raise MeshError(f"{path}: glTF accessors[{k}] names bufferViews[{v}], which does not exist")
        stride = views[v][1] if isinstance(views[v][1], int) and views[v][1] > 0 else element
        off = _int(path, acc.get("byteOffset", 0), f"accessors[{k}].byteOffset")
        need = off + (count - 1) * stride + element if count else 0
        if need > views[v][0]:
            _refuse(path, f"accessors[{k}] of {count:,} elements", need, views[v][0])
