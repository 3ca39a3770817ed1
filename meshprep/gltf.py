"""A small glTF 2.0 binary (GLB) writer: one mesh per buffer, any vertex attributes.

Written by hand rather than through a scene graph library so that custom attributes
(``_SHADOWMASK``, ``_SHTRANSFER``) and exact dtypes pass through unchanged.
"""

import json
import struct

import numpy as np

from .atomic import atomic_path

_COMPONENT = {np.dtype("float32"): 5126, np.dtype("uint32"): 5125, np.dtype("uint16"): 5123,
              np.dtype("uint8"): 5121}
_TYPE = {1: "SCALAR", 2: "VEC2", 3: "VEC3", 4: "VEC4"}


def write_glb(path, meshes, generator="meshprep"):
    """Write ``meshes`` to ``path`` (GLB), atomically.

    Parameters
    ----------
    meshes : list of dict with ``name`` (str), ``indices`` (n_faces, 3) int (uint16 where all
        indices < 65536, else uint32), ``attributes`` {glTF name: (n_verts, k) array}. POSITION
        must be float32 (n_verts, 3) and gets min/max. COLOR_0 float32 is linear RGB.
    """
    blob = bytearray()
    views, accessors, gl_meshes, nodes = [], [], [], []

    def add(array, target, minmax=False):
        array = np.ascontiguousarray(array)
        while len(blob) % 4:
            blob.append(0)
        views.append({"buffer": 0, "byteOffset": len(blob), "byteLength": array.nbytes, "target": target})
        blob.extend(array.tobytes())
        k = 1 if array.ndim == 1 else array.shape[1]
        acc = {"bufferView": len(views) - 1, "componentType": _COMPONENT[array.dtype],
               "count": int(array.shape[0]), "type": _TYPE[k]}
        if minmax:
            acc["min"] = array.min(axis=0).astype(float).tolist()
            acc["max"] = array.max(axis=0).astype(float).tolist()
        accessors.append(acc)
        return len(accessors) - 1

    for m in meshes:
        attrs = {}
        for name, values in m["attributes"].items():
            values = np.asarray(values)
            if values.dtype.kind == "f":
                values = values.astype(np.float32)
            attrs[name] = add(values, 34962, minmax=(name == "POSITION"))
        idx = np.asarray(m["indices"]).reshape(-1)
        idx = idx.astype(np.uint16 if idx.size and idx.max() < 65536 else np.uint32)
        prim = {"attributes": attrs, "indices": add(idx, 34963), "mode": 4}
        gl_meshes.append({"name": m["name"], "primitives": [prim]})
        nodes.append({"name": m["name"], "mesh": len(gl_meshes) - 1})
    while len(blob) % 4:
        blob.append(0)
    doc = {"asset": {"version": "2.0", "generator": generator}, "scene": 0,
           "scenes": [{"nodes": list(range(len(nodes)))}], "nodes": nodes, "meshes": gl_meshes,
           "accessors": accessors, "bufferViews": views, "buffers": [{"byteLength": len(blob)}]}
    text = json.dumps(doc, separators=(",", ":")).encode("utf-8")
    text += b" " * (-len(text) % 4)
    total = 12 + 8 + len(text) + 8 + len(blob)
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        fh.write(struct.pack("<4sII", b"glTF", 2, total))
        fh.write(struct.pack("<I4s", len(text), b"JSON"))
        fh.write(text)
        fh.write(struct.pack("<I4s", len(blob), b"BIN\x00"))
        fh.write(bytes(blob))


_DTYPE = {v: k for k, v in _COMPONENT.items()}
_WIDTH = {v: k for k, v in _TYPE.items()}


def read_glb(path):
    """Read a GLB written by :func:`write_glb` (or any glTF 2.0 binary whose meshes are
    indexed triangle lists in its one BIN buffer, unstrided).

    Returns a list of dict ``name``, ``indices`` (n_faces, 3) int64, ``attributes``
    {glTF name: (n_verts, k) array}. Raises :class:`InputError` on a file that is not one.
    """
    from .errors import InputError

    data = open(path, "rb").read()
    if len(data) < 20 or data[:4] != b"glTF":
        raise InputError(f"{path}: not a glTF binary (GLB) file")
    _, version, total = struct.unpack_from("<4sII", data, 0)
    if version != 2 or total > len(data):
        raise InputError(f"{path}: GLB version {version}, {total} bytes declared, {len(data)} present: "
                         "truncated or not glTF 2.0")
    offset, doc, blob = 12, None, b""
    while offset + 8 <= total:
        length, kind = struct.unpack_from("<I4s", data, offset)
        chunk = data[offset + 8:offset + 8 + length]
        if kind == b"JSON":
            doc = json.loads(chunk.decode("utf-8"))
        elif kind == b"BIN\x00":
            blob = chunk
        offset += 8 + length
    if doc is None:
        raise InputError(f"{path}: GLB without a JSON chunk")

    def accessor(i):
        acc = doc["accessors"][i]
        view = doc["bufferViews"][acc["bufferView"]]
        if view.get("byteStride"):
            raise InputError(f"{path}: strided buffer views are not supported")
        dtype = np.dtype(_DTYPE[acc["componentType"]])
        k = _WIDTH[acc["type"]]
        start = view.get("byteOffset", 0) + acc.get("byteOffset", 0)
        a = np.frombuffer(blob, dtype, acc["count"] * k, start)
        return a.reshape(acc["count"], k) if k > 1 else a

    out = []
    for m in doc.get("meshes", []):
        for prim in m["primitives"]:
            if prim.get("mode", 4) != 4 or "indices" not in prim:
                raise InputError(f"{path}: mesh {m.get('name')!r} is not an indexed triangle list")
            out.append({"name": m.get("name", f"mesh_{len(out)}"),
                        "indices": accessor(prim["indices"]).astype(np.int64).reshape(-1, 3),
                        "attributes": {name: accessor(i) for name, i in prim["attributes"].items()}})
    return out
