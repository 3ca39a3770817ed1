"""A small glTF 2.0 binary (GLB) writer and reader: one mesh per buffer, any vertex
attributes.

Written by hand rather than through a scene graph library so that custom attributes
(``_SHADOWMASK``, ``_SHTRANSFER``) and exact dtypes pass through unchanged.

**Frames.** meshprep works in metres, x east, y north, z up (ENU); glTF 2.0 is y-up. The
file keeps the vertex data in ENU and says how to stand it up in its node tree: a root node
``meshprep_enu_to_gltf`` rotates by -90° about x ((e, n, u) -> (e, u, -n): up is +y, north
is -z), and its child ``origin_enu`` translates by the float64 origin. POSITION is float32
*relative to that origin*, so a georeferenced model at UTM-sized coordinates keeps
sub-millimetre precision (float32 has 24 bits: at 4.2e6 m its step is 0.5 m, at 100 m from
the origin 8 µm). A root rotation rather than converted coordinates because the per-vertex
data that is not a position — normals, the sun directions of the lapse table the shadow bits
were baked for, the SH transfer's basis — stays in the frame it was computed in; every
glTF viewer applies the node transforms. :func:`read_glb` undoes both.
"""

import json
import math
import struct
from pathlib import Path

import numpy as np

from meshprep.infra.atomic import atomic_path

_COMPONENT = {np.dtype("float32"): 5126, np.dtype("uint32"): 5125, np.dtype("uint16"): 5123,
              np.dtype("uint8"): 5121, np.dtype("int16"): 5122, np.dtype("int8"): 5120}
#: the largest position error [m] KHR_mesh_quantization may add (int16 per buffer)
QUANTIZE_POSITION_M = 1e-3
_TYPE = {1: "SCALAR", 2: "VEC2", 3: "VEC3", 4: "VEC4"}
#: the vertex albedo of a textured primitive: glTF multiplies COLOR_0 into the base-colour
#: texture, so a stock viewer (three.js, Blender, model-viewer) would apply the albedo twice;
#: a custom attribute (its name starts with "_") is ignored by every viewer but meshprep's
TEXTURED_ALBEDO = "_ALBEDO"


def albedo_key(textured):
    """The attribute that holds a primitive's vertex albedo: COLOR_0, or for a textured one
    :data:`TEXTURED_ALBEDO`."""
    return TEXTURED_ALBEDO if textured else "COLOR_0"


#: the root node's rotation, (x, y, z, w): -90° about x, ENU (z up) to glTF (y up)
ENU_TO_GLTF = (-math.sqrt(0.5), 0.0, 0.0, math.sqrt(0.5))
_R_ENU_TO_GLTF = np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]])


def enu_to_gltf(points):
    """(n, 3) ENU coordinates as glTF's y-up ones: (e, n, u) -> (e, u, -n)."""
    return np.asarray(points, np.float64) @ _R_ENU_TO_GLTF.T


def gltf_to_enu(points):
    """(n, 3) glTF y-up coordinates as ENU: (x, y, z) -> (x, -z, y)."""
    return np.asarray(points, np.float64) @ _R_ENU_TO_GLTF


def default_origin(meshes):
    """The centre of the meshes' POSITION bounds, to the metre (float64, ENU)."""
    pts = [np.asarray(m["attributes"]["POSITION"], np.float64) for m in meshes if len(m["attributes"]["POSITION"])]
    if not pts:
        return np.zeros(3)
    lo = np.min([p.min(axis=0) for p in pts], axis=0)
    hi = np.max([p.max(axis=0) for p in pts], axis=0)
    return np.round(0.5 * (lo + hi))


def write_glb(path, meshes, generator="meshprep", origin=None, extras=None, compress=False, unlit=False):
    """Write ``meshes`` to ``path`` (GLB), atomically; returns them as :func:`read_glb`
    reads them back (POSITION float64 ENU, as stored: float32 relative to the origin).

    Parameters
    ----------
    meshes : list of dict with ``name`` (str), ``indices`` (n_faces, 3) int (uint16 where all
        indices < 65535 — 65535 is WebGL 2's primitive restart —, else uint32), ``attributes``
        {glTF name: (n_verts, k) array}. POSITION (n_verts, 3) [m, ENU] in float64 (or float32),
        stored relative to ``origin``, with min/max. COLOR_0 float32 is linear RGB.
    origin : (3,) float64 [m, ENU] or None — default :func:`default_origin`
        A mesh's ``texture`` (:class:`meshprep.core.texture.Texture`), where given, becomes its
        material: the atlas embedded in the file (its own JPEG or PNG bytes) as the base-colour
        texture (sampler: linear, mipmapped, repeat), times its factor; TEXCOORD_0 is then
        glTF's v-down coordinates. Meshes without one have no material (glTF's default).
    extras : dict or None — kept in ``asset.extras.meshprep`` (e.g. the reference system)
    compress : bool — every buffer view through meshoptimizer's vertex and index codecs
        (``EXT_meshopt_compression``, required; lossless: each attribute decodes bit for bit,
        and each triangle to the same corners, maybe starting at another one — the index
        codec may rotate a triangle; its winding is kept), and ``KHR_mesh_quantization``
        where its loss is within a stated bound: NORMAL as normalised int8 (within 0.4° of the
        unit normal, every time), POSITION as normalised int16 over the buffer's own box,
        scaled back by the mesh's node, where that keeps every position within
        :data:`QUANTIZE_POSITION_M` (a buffer larger than about 38 m keeps float32 positions).
        The shadow words, the transfer and the albedo stay float32 (not quantisable without loss).
    unlit : bool — every primitive gets a material with ``KHR_materials_unlit`` (an untextured
        one a white unlit material, so that its COLOR_0 is shown as it is): a model whose light
        is baked into its colours (``meshprep export``)
    """
    origin = default_origin(meshes) if origin is None else np.asarray(origin, np.float64)
    if compress:
        import meshoptimizer

        meshoptimizer.encode_vertex_version(0)  # the version EXT_meshopt_compression specifies
    blob = bytearray()
    views, accessors, gl_meshes, nodes = [], [], [], []

    packed = bytearray()  # with compress: the codecs' output, the file's one BIN buffer

    quantized = False

    def add(array, target, minmax=False, components=None, normalized=False):
        array = np.ascontiguousarray(array)
        while len(blob) % 4:
            blob.append(0)
        view = {"buffer": 0, "byteOffset": len(blob), "byteLength": array.nbytes, "target": target}
        if compress:
            view["buffer"] = 1  # the uncompressed layout: a fallback buffer with no data
            while len(packed) % 4:
                packed.append(0)
            if target == 34963:  # indices: the triangle codec
                data = meshoptimizer.encode_index_buffer(array.astype(np.uint32), len(array))
                ext = {"mode": "TRIANGLES", "byteStride": array.itemsize, "count": int(len(array))}
            else:
                rows = array.reshape(len(array), -1)
                stride = rows.shape[1] * rows.itemsize
                data = meshoptimizer.encode_vertex_buffer(rows, len(rows), stride)
                ext = {"mode": "ATTRIBUTES", "byteStride": stride, "count": int(len(rows))}
                view["byteStride"] = stride
            ext.update({"buffer": 0, "byteOffset": len(packed), "byteLength": len(data)})
            view["extensions"] = {"EXT_meshopt_compression": ext}
            packed.extend(data)
        views.append(view)
        blob.extend(array.tobytes())
        k = (1 if array.ndim == 1 else array.shape[1]) if components is None else components
        if array.ndim == 2 and k != array.shape[1]:  # padded rows: the view is strided
            view["byteStride"] = array.shape[1] * array.itemsize
        acc = {"bufferView": len(views) - 1, "componentType": _COMPONENT[array.dtype],
               "count": int(array.shape[0]), "type": _TYPE[k]}
        if normalized:
            acc["normalized"] = True
        if minmax:
            body = array[:, :k] if array.ndim == 2 else array
            acc["min"] = body.min(axis=0).astype(float).tolist()
            acc["max"] = body.max(axis=0).astype(float).tolist()
        accessors.append(acc)
        return len(accessors) - 1

    images, materials, material_of = [], [], {}

    def add_image(data):
        target = packed if compress else blob
        while len(target) % 4:
            target.append(0)
        views.append({"buffer": 0, "byteOffset": len(target), "byteLength": len(data)})
        target.extend(data)
        return len(views) - 1

    def material(tex):
        if id(tex) not in material_of:
            data, mime = tex.image_bytes()
            images.append({"bufferView": add_image(data), "mimeType": mime, "name": Path(str(tex.name)).name})
            materials.append({"name": f"atlas_{len(materials)}", "pbrMetallicRoughness": {
                "baseColorTexture": {"index": len(images) - 1},
                "baseColorFactor": [float(x) for x in tex.factor] + [1.0],
                "metallicFactor": tex.metallic, "roughnessFactor": tex.roughness}, **unlit_ext})
            material_of[id(tex)] = len(materials) - 1
        return material_of[id(tex)]

    unlit_ext = {"extensions": {"KHR_materials_unlit": {}}} if unlit else {}

    def plain_material():
        if None not in material_of:
            materials.append({"name": "unlit", "pbrMetallicRoughness": {
                "baseColorFactor": [1.0, 1.0, 1.0, 1.0], "metallicFactor": 0.0, "roughnessFactor": 1.0}, **unlit_ext})
            material_of[None] = len(materials) - 1
        return material_of[None]

    for m in meshes:
        attrs = {}
        node = {"name": m["name"]}
        for name, values in m["attributes"].items():
            values = np.asarray(values)
            if name == "POSITION":
                values = np.asarray(values, np.float64) - origin
                if compress and len(values):
                    lo, hi = values.min(axis=0), values.max(axis=0)
                    centre, half = 0.5 * (lo + hi), float(0.5 * (hi - lo).max()) or 1.0
                    if math.sqrt(3) * half / 65534 <= QUANTIZE_POSITION_M:  # the rounding, at worst
                        q = np.zeros((len(values), 4), np.int16)
                        q[:, :3] = np.round((values - centre) / half * 32767).clip(-32767, 32767)
                        node.update({"translation": [float(x) for x in centre], "scale": [half] * 3})
                        attrs[name] = add(q, 34962, minmax=True, components=3, normalized=True)
                        quantized = True
                        continue
            if name == "NORMAL" and compress:
                n = np.zeros((len(values), 4), np.int8)
                n[:, :3] = np.round(np.asarray(values, np.float64) * 127).clip(-127, 127)
                attrs[name] = add(n, 34962, components=3, normalized=True)
                quantized = True
                continue
            if values.dtype.kind == "f":
                values = values.astype(np.float32)
            attrs[name] = add(values, 34962, minmax=(name == "POSITION"))
        idx = np.asarray(m["indices"]).reshape(-1)
        idx = idx.astype(np.uint16 if idx.size and idx.max() < 65535 else np.uint32)
        prim = {"attributes": attrs, "indices": add(idx, 34963), "mode": 4}
        if m.get("texture") is not None:
            prim["material"] = material(m["texture"])
        elif unlit:
            prim["material"] = plain_material()
        gl_meshes.append({"name": m["name"], "primitives": [prim]})
        node["mesh"] = len(gl_meshes) - 1
        nodes.append(node)
    while len(blob) % 4:
        blob.append(0)
    n_mesh_nodes = len(nodes)
    nodes.append({"name": "origin_enu", "translation": [float(x) for x in origin],
                  "children": list(range(n_mesh_nodes))})
    nodes.append({"name": "meshprep_enu_to_gltf", "rotation": list(ENU_TO_GLTF), "children": [n_mesh_nodes]})
    info = {"frame": "metres, x east, y north, z up; the root node stands it up as glTF's y-up",
            "origin_enu": [float(x) for x in origin], **(extras or {})}
    doc = {"asset": {"version": "2.0", "generator": generator, "extras": {"meshprep": info}}, "scene": 0,
           "scenes": [{"nodes": [len(nodes) - 1]}], "nodes": nodes, "meshes": gl_meshes,
           "accessors": accessors, "bufferViews": views, "buffers": [{"byteLength": len(blob)}]}
    if materials:
        doc["materials"] = materials
    if images:
        doc.update({"images": images,
                    "samplers": [{"magFilter": 9729, "minFilter": 9987, "wrapS": 10497, "wrapT": 10497}],
                    "textures": [{"sampler": 0, "source": k} for k in range(len(images))]})
        doc["buffers"][0]["byteLength"] = len(blob)
    if unlit:
        doc["extensionsUsed"] = ["KHR_materials_unlit"]
    if compress:
        while len(packed) % 4:
            packed.append(0)
        doc["extensionsRequired"] = ["EXT_meshopt_compression"] + (["KHR_mesh_quantization"] if quantized else [])
        doc["extensionsUsed"] = doc.get("extensionsUsed", []) + doc["extensionsRequired"]
        doc["buffers"] = [{"byteLength": len(packed)},
                          {"byteLength": len(blob), "extensions": {"EXT_meshopt_compression": {"fallback": True}}}]
        blob = packed
    text = json.dumps(doc, separators=(",", ":")).encode("utf-8")
    text += b" " * (-len(text) % 4)
    total = 12 + 8 + len(text) + 8 + len(blob)
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        fh.write(struct.pack("<4sII", b"glTF", 2, total))
        fh.write(struct.pack("<I4s", len(text), b"JSON"))
        fh.write(text)
        fh.write(struct.pack("<I4s", len(blob), b"BIN\x00"))
        fh.write(bytes(blob))
    stored = read_glb(path, textures=False)
    for m, given in zip(stored, meshes):  # the atlases as given: written in their own bytes, not decoded again
        m["texture"] = given.get("texture")
    return stored


_DTYPE = {v: k for k, v in _COMPONENT.items()}
_WIDTH = {v: k for k, v in _TYPE.items()}


def _node_matrix(node):
    if "matrix" in node:
        return np.asarray(node["matrix"], np.float64).reshape(4, 4).T  # column-major
    M = np.eye(4)
    x, y, z, w = node.get("rotation", (0.0, 0.0, 0.0, 1.0))
    R = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                  [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                  [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
    M[:3, :3] = R * np.asarray(node.get("scale", (1.0, 1.0, 1.0)), np.float64)[None, :]
    M[:3, 3] = node.get("translation", (0.0, 0.0, 0.0))
    return M


def _mesh_transforms(doc):
    """mesh index -> its node's world matrix (4, 4) in the glTF frame (the first node that
    draws it, in the default scene)."""
    out = {}
    nodes = doc.get("nodes", [])
    scenes = doc.get("scenes", [])
    roots = scenes[doc.get("scene", 0)]["nodes"] if scenes else list(range(len(nodes)))
    stack = [(r, np.eye(4)) for r in roots]
    for _ in range(len(nodes) + 1):  # bounded: a node tree visits each node once
        if not stack:
            break
        nxt = []
        for k, parent in stack:
            M = parent @ _node_matrix(nodes[k])
            if "mesh" in nodes[k]:
                out.setdefault(nodes[k]["mesh"], M)
            nxt += [(c, M) for c in nodes[k].get("children", [])]
        stack = nxt
    return out


def glb_json(path):
    """The JSON chunk of the GLB ``path`` (read alone: the header and that chunk); raises
    :class:`InputError` on a file that is not a GLB or whose JSON does not parse."""
    from meshprep.infra.errors import InputError

    with open(path, "rb") as fh:
        head = fh.read(20)
        if len(head) < 20 or head[:4] != b"glTF":
            raise InputError(f"{path}: not a glTF binary (GLB) file")
        (n,) = struct.unpack_from("<I", head, 12)
        text = fh.read(min(n, 64 << 20))
    try:
        return json.loads(text)
    except (ValueError, UnicodeDecodeError):
        raise InputError(f"{path}: its JSON chunk does not parse") from None
    except RecursionError:
        raise InputError(f"{path}: its JSON chunk nests arrays or objects too deeply to read") from None


def split_glb(path, data):
    """(JSON document, BIN chunk bytes) of the GLB bytes ``data``; MeshError (an InputError)
    naming ``path`` where they are not a GLB 2.0 file."""
    from meshprep.infra.errors import MeshError

    if len(data) < 20 or data[:4] != b"glTF":
        raise MeshError(f"{path}: not a glTF binary (GLB) file")
    _, version, total = struct.unpack_from("<4sII", data, 0)
    if version != 2 or total > len(data):
        raise MeshError(f"{path}: GLB version {version}, {total} bytes declared, {len(data)} present: "
                        "truncated or not glTF 2.0")
    offset, doc, blob = 12, None, b""
    while offset + 8 <= total:
        length, kind = struct.unpack_from("<I4s", data, offset)
        chunk = data[offset + 8:offset + 8 + length]
        if kind == b"JSON":
            try:
                doc = json.loads(chunk.decode("utf-8"))
            except (ValueError, UnicodeDecodeError):
                raise MeshError(f"{path}: its JSON chunk does not parse") from None
            except RecursionError:
                raise MeshError(f"{path}: its JSON chunk nests arrays or objects too deeply to read") from None
        elif kind == b"BIN\x00":
            blob = chunk
        offset += 8 + length
    if not isinstance(doc, dict):
        raise MeshError(f"{path}: GLB without a JSON chunk")
    return doc, blob


def read_glb(path, textures=True):
    """Read a GLB written by :func:`write_glb` (or any glTF 2.0 binary whose meshes are
    indexed triangle lists in its one BIN buffer, unstrided).

    Returns a list of dict ``name``, ``indices`` (n_faces, 3) int64, ``attributes``
    {glTF name: (n_verts, k) array}, with POSITION (float64) and NORMAL turned into meshprep's
    frame (ENU): the node transforms applied, then glTF's y-up turned to z-up (for a file
    meshprep wrote: its origin added back). Raises :class:`InputError` on a file that is not
    one. ``textures``: decode each material's base-colour atlas (a mesh's ``texture``; None
    without, or where the caller needs only the geometry).
    """
    from meshprep.infra.errors import InputError

    with open(path, "rb") as fh:
        doc, blob = split_glb(path, fh.read())

    decoded = {}

    def view_bytes(v):
        """A buffer view's bytes and its offset in them (decoded where compressed)."""
        view = doc["bufferViews"][v]
        ext = view.get("extensions", {}).get("EXT_meshopt_compression")
        if ext is None:
            if view.get("byteStride") and view.get("target") != 34962:
                raise InputError(f"{path}: strided buffer views are not supported")
            return blob, view.get("byteOffset", 0)
        if v not in decoded:
            import meshoptimizer

            data = blob[ext.get("byteOffset", 0):ext.get("byteOffset", 0) + ext["byteLength"]]
            try:
                if ext["mode"] == "ATTRIBUTES":
                    # decoded as float32 rows, then taken as bytes (the stride is a multiple of 4)
                    out = meshoptimizer.decode_vertex_buffer(ext["count"], ext["byteStride"], bytes(data))
                elif ext["mode"] == "TRIANGLES":
                    out = meshoptimizer.decode_index_buffer(ext["count"], ext["byteStride"], bytes(data))
                else:
                    raise InputError(f"{path}: meshopt mode {ext['mode']!r} is not supported")
            except (ValueError, RuntimeError) as exc:
                raise InputError(f"{path}: a compressed buffer view does not decode ({exc})") from None
            decoded[v] = np.ascontiguousarray(out).tobytes()
        return decoded[v], 0

    def accessor(i):
        acc = doc["accessors"][i]
        view = doc["bufferViews"][acc["bufferView"]]
        data, offset = view_bytes(acc["bufferView"])
        dtype = np.dtype(_DTYPE[acc["componentType"]])
        k = _WIDTH[acc["type"]]
        start = offset + acc.get("byteOffset", 0)
        stride = view.get("byteStride") or dtype.itemsize * k
        if stride == dtype.itemsize * k:
            a = np.frombuffer(data, dtype, acc["count"] * k, start)
        else:
            # the rows' bytes, the last one padded to a whole stride, then viewed row by row
            raw = bytes(data[start:start + (acc["count"] - 1) * stride + dtype.itemsize * k])
            rows = np.frombuffer(raw + bytes(stride - dtype.itemsize * k), dtype)
            a = np.lib.stride_tricks.as_strided(rows, (acc["count"], k), (stride, dtype.itemsize)).copy()
        if acc.get("normalized") and dtype.kind in "iu":  # KHR_mesh_quantization's normalised integers
            top = float(np.iinfo(dtype).max)
            a = np.maximum(a.astype(np.float32) / top, -1.0)
        return a.reshape(acc["count"], k) if k > 1 else a

    atlases = {}

    def texture(prim):
        """The primitive's base-colour atlas (decoded once per image), or None."""
        mat = prim.get("material")
        if mat is None or not textures:
            return None
        pbr = doc["materials"][mat].get("pbrMetallicRoughness", {})
        ref = pbr.get("baseColorTexture")
        if ref is None:
            return None
        src = doc["textures"][ref["index"]]["source"]
        factor = (tuple(float(x) for x in pbr.get("baseColorFactor", [1.0, 1.0, 1.0, 1.0])[:3]),
                  float(pbr.get("metallicFactor", 1.0)), float(pbr.get("roughnessFactor", 1.0)))
        if src not in atlases:  # each image decoded once
            from meshprep.core.texture import texture_from_bytes

            image = doc["images"][src]
            if "bufferView" not in image:
                raise InputError(f"{path}: image {src} is not embedded (meshprep reads embedded atlases)")
            v = doc["bufferViews"][image["bufferView"]]
            data = bytes(blob[v.get("byteOffset", 0):v.get("byteOffset", 0) + v["byteLength"]])
            atlases[src] = {None: texture_from_bytes(data, f"{path}", f"{path}: image {src}")}
        if factor not in atlases[src]:  # one Texture per image and material (materials may share an image)
            from meshprep.core.texture import Texture

            base = atlases[src][None]
            atlases[src][factor] = Texture(base.name, base.image, factor[0], base.encoded, base.mime, *factor[1:])
        return atlases[src][factor]

    legacy = doc.get("asset", {}).get("generator") == "meshprep" and "extras" not in doc.get("asset", {})
    transforms = _mesh_transforms(doc)
    to_enu = np.eye(4)
    if not legacy:  # a file meshprep wrote before its root node stood it up was in ENU already
        to_enu[:3, :3] = _R_ENU_TO_GLTF.T
    out = []
    for k, m in enumerate(doc.get("meshes", [])):
        M = to_enu @ transforms.get(k, np.eye(4))
        for prim in m["primitives"]:
            if prim.get("mode", 4) != 4 or "indices" not in prim:
                raise InputError(f"{path}: mesh {m.get('name')!r} is not an indexed triangle list")
            attrs = {name: accessor(i) for name, i in prim["attributes"].items()}
            turned = not np.allclose(M[:3, :3], np.eye(3), rtol=0, atol=1e-12)
            if "POSITION" in attrs:  # meshprep's own files: origin + position, exactly
                p = attrs["POSITION"].astype(np.float64)
                attrs["POSITION"] = (p @ M[:3, :3].T if turned else p) + M[:3, 3]
            if "NORMAL" in attrs and turned:
                n = attrs["NORMAL"].astype(np.float64) @ np.linalg.inv(M[:3, :3])  # inverse transpose
                attrs["NORMAL"] = (n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-30)).astype(np.float32)
            out.append({"name": m.get("name", f"mesh_{len(out)}"),
                        "indices": accessor(prim["indices"]).astype(np.int64).reshape(-1, 3),
                        "attributes": attrs, "texture": texture(prim)})
    return out
