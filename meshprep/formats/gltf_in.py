"""glTF extensions on input: what a museum's or a pipeline's GLB uses, decoded before reading.

Scans are published compressed — the Smithsonian's open-access models as Draco GLBs, web
pipelines with meshoptimizer's codec and quantised attributes. The mesh reader (trimesh)
reads plain glTF only, and read a Draco file's placeholder accessors as a mesh of degenerate
faces. So a GLB that uses any of

- ``KHR_draco_mesh_compression`` (decoded with DracoPy, Google's Draco decoder),
- ``EXT_meshopt_compression`` (decoded with meshoptimizer),
- ``KHR_mesh_quantization`` (integer attributes, normalised or not, turned into float32),
- ``KHR_texture_transform`` on a base-colour texture (applied to that texture's coordinates)

is first rewritten as a plain GLB in memory: each primitive's attributes and indices decoded
into new float32 / uint32 accessors, the extensions removed, everything else (materials,
embedded images, nodes and their transforms) kept as it was. A GLB that *requires* an
extension not in :data:`SUPPORTED` is refused, naming it.
"""

import json
import struct

import numpy as np

from meshprep.formats.gltf import split_glb
from meshprep.infra.errors import MeshError

DRACO = "KHR_draco_mesh_compression"
MESHOPT = "EXT_meshopt_compression"
QUANTIZATION = "KHR_mesh_quantization"
TRANSFORM = "KHR_texture_transform"
#: extensions decoded here, before the mesh reader sees the file
DECODED = (DRACO, MESHOPT, QUANTIZATION, TRANSFORM)
#: extensions a required list may name: those decoded here, and those that change nothing
#: meshprep reads (an unlit material's base colour is its albedo, as it is for a lit one)
SUPPORTED = DECODED + ("KHR_materials_unlit", "KHR_materials_emissive_strength")

_COMPONENT = {5120: np.int8, 5121: np.uint8, 5122: np.int16, 5123: np.uint16, 5125: np.uint32, 5126: np.float32}
_WIDTH = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4}


def join_glb(doc, blob):
    """GLB bytes of a JSON document and a BIN chunk."""
    text = json.dumps(doc, separators=(",", ":")).encode()
    text += b" " * (-len(text) % 4)
    blob = bytes(blob) + bytes(-len(blob) % 4)
    total = 12 + 8 + len(text) + (8 + len(blob) if blob else 0)
    out = struct.pack("<4sII", b"glTF", 2, total) + struct.pack("<I4s", len(text), b"JSON") + text
    if blob:
        out += struct.pack("<I4s", len(blob), b"BIN\x00") + blob
    return out


def extensions(doc):
    """(used, required) extension names of a glTF document."""
    used = doc.get("extensionsUsed") or []
    required = doc.get("extensionsRequired") or []
    if not isinstance(used, list) or not isinstance(required, list):
        return [], []
    return [str(x) for x in used], [str(x) for x in required]


def check_required(path, doc):
    """Refuse a glTF that requires an extension meshprep cannot decode, naming it."""
    _, required = extensions(doc)
    missing = [x for x in required if x not in SUPPORTED]
    if missing:
        raise MeshError(f"{path}: requires the glTF extension{'s' if len(missing) > 1 else ''} "
                        f"{', '.join(missing)}, which meshprep does not decode (it decodes {', '.join(DECODED)}); "
                        "export the model without it")


def needs_decoding(doc):
    used, required = extensions(doc)
    return any(x in DECODED for x in used + required)


def plain_glb(path, data):
    """The GLB bytes ``data`` with every extension of :data:`DECODED` decoded (see the
    module's text), or None where the file uses none of them (it is read as it is)."""
    doc, blob = split_glb(path, data)
    check_required(path, doc)
    if not needs_decoding(doc):
        return None
    try:
        return _Rewrite(path, doc, blob).run()
    except MeshError:
        raise
    except (KeyError, IndexError, TypeError, ValueError, AttributeError, OverflowError) as exc:
        raise MeshError(f"{path}: its compressed or quantised glTF data does not decode "
                        f"({type(exc).__name__}: {exc})") from None


class _Rewrite:
    def __init__(self, path, doc, blob):
        self.path, self.doc = path, doc
        self.blob = bytes(blob)
        self.out_blob = bytearray()
        self.views = doc.get("bufferViews", [])
        self.accessors = doc.get("accessors", [])
        self.decoded = {}  # meshopt view -> bytes
        # what the rewritten file holds: the images' views (renumbered) and the new accessors'
        self.out_views, self.out_accessors, self.moved = [], [], {}
        for image in doc.get("images", []):
            v = image.get("bufferView") if isinstance(image, dict) else None
            if v is not None and v not in self.moved:
                data, _ = self.view_bytes(v)
                self.moved[v] = self.add_view(data)

    def view_bytes(self, v):
        """A buffer view's bytes (meshopt-decoded where compressed) and its byte stride."""
        view = self.views[v]
        ext = (view.get("extensions") or {}).get(MESHOPT)
        if ext is None:
            if view.get("buffer", 0) != 0:
                raise MeshError(f"{self.path}: bufferViews[{v}] is in buffer {view.get('buffer')}; a GLB's data "
                                "is in its one BIN chunk")
            start = view.get("byteOffset", 0)
            return bytes(self.blob[start:start + view["byteLength"]]), view.get("byteStride")
        if v not in self.decoded:
            import meshoptimizer

            start = ext.get("byteOffset", 0)
            raw = bytes(self.blob[start:start + ext["byteLength"]])
            count, stride, mode = int(ext["count"]), int(ext["byteStride"]), ext.get("mode")
            kind = ext.get("filter", "NONE")
            # the strides the extension allows (the decoders and filters write past others)
            allowed = {"ATTRIBUTES": stride % 4 == 0 and 4 <= stride <= 256, "TRIANGLES": stride in (2, 4)
                       and count % 3 == 0, "INDICES": stride in (2, 4)}.get(mode, True)
            filters = {"NONE": True, "OCTAHEDRAL": stride in (4, 8), "QUATERNION": stride == 8,
                       "EXPONENTIAL": stride % 4 == 0}
            if count < 0 or not allowed or (kind != "NONE" and mode != "ATTRIBUTES") or not filters.get(kind, True):
                raise MeshError(f"{self.path}: bufferViews[{v}]'s meshopt compression is malformed (mode {mode!r}, "
                                f"byteStride {stride}, count {count}, filter {kind!r})")
            if count * stride > 64 * max(len(raw), 1) + (1 << 20):
                raise MeshError(f"{self.path}: bufferViews[{v}] claims {count * stride:,} bytes from {len(raw):,} "
                                "compressed ones")
            try:
                if mode == "ATTRIBUTES":
                    out = meshoptimizer.decode_vertex_buffer(count, stride, raw)
                elif mode == "TRIANGLES":
                    out = meshoptimizer.decode_index_buffer(count, stride, raw)
                elif mode == "INDICES":
                    out = meshoptimizer.decode_index_sequence(count, stride, raw)
                else:
                    raise MeshError(f"{self.path}: bufferViews[{v}] uses meshopt mode {mode!r}, which meshprep "
                                    "does not decode")
                if kind != "NONE":  # the codec's filters, undone after decoding (the extension's order)
                    undo = {"OCTAHEDRAL": meshoptimizer.decode_filter_oct, "QUATERNION": meshoptimizer.decode_filter_quat,
                            "EXPONENTIAL": meshoptimizer.decode_filter_exp}.get(kind)
                    if undo is None:
                        raise MeshError(f"{self.path}: bufferViews[{v}] uses the meshopt filter {kind!r}, which "
                                        "meshprep does not decode")
                    out = undo(np.ascontiguousarray(out), count, stride)
            except (ValueError, RuntimeError) as exc:
                raise MeshError(f"{self.path}: bufferViews[{v}] does not decode ({exc})") from None
            self.decoded[v] = np.ascontiguousarray(out).tobytes()
        return self.decoded[v], int(ext["byteStride"])

    def accessor(self, i):
        """Accessor ``i`` as an array of its values: float32 for normalised integers, else its type."""
        acc = self.accessors[i]
        if "sparse" in acc:
            raise MeshError(f"{self.path}: accessors[{i}] is sparse; meshprep reads sparse accessors only in "
                            "uncompressed glTF")
        dtype = np.dtype(_COMPONENT[acc["componentType"]])
        k = _WIDTH[acc["type"]]
        count = int(acc["count"])
        if "bufferView" not in acc:
            a = np.zeros((count, k), dtype)
        else:
            data, stride = self.view_bytes(acc["bufferView"])
            start = acc.get("byteOffset", 0)
            row = dtype.itemsize * k
            stride = stride or row
            if not (isinstance(start, int) and start >= 0 and count >= 0 and isinstance(stride, int)
                    and row <= stride <= 256):
                raise MeshError(f"{self.path}: accessors[{i}] has a byteOffset, count or byteStride out of range")
            if count and start + (count - 1) * stride + row > len(data):
                raise MeshError(f"{self.path}: accessors[{i}] runs past its bufferView")
            raw = np.frombuffer(data, np.uint8, max(0, len(data) - start), start)
            a = np.lib.stride_tricks.as_strided(raw, (count, row), (stride, 1)).copy().view(dtype).reshape(count, k)
        if acc.get("normalized") and dtype.kind in "iu":
            a = np.maximum(a.astype(np.float32) / float(np.iinfo(dtype).max), -1.0)
        return a

    def add_view(self, data, target=None):
        """A new buffer view of ``data`` (bytes) in the rewritten file's BIN chunk; its index."""
        self.out_blob += bytes(-len(self.out_blob) % 4)
        view = {"buffer": 0, "byteOffset": len(self.out_blob), "byteLength": len(data)}
        if target:
            view["target"] = target
        self.out_blob += data
        self.out_views.append(view)
        return len(self.out_views) - 1

    def add(self, array, kind, target=None, minmax=False):
        """A new accessor of ``array`` in the rewritten file; its index."""
        array = np.ascontiguousarray(array)
        component = {np.dtype(np.float32): 5126, np.dtype(np.uint32): 5125}[array.dtype]
        acc = {"bufferView": self.add_view(array.tobytes(), target), "componentType": component,
               "count": int(len(array)), "type": kind}
        if minmax and len(array):
            acc["min"] = array.min(axis=0).tolist()
            acc["max"] = array.max(axis=0).tolist()
        self.out_accessors.append(acc)
        return len(self.out_accessors) - 1

    def draco(self, prim, ext):
        import DracoPy

        data, _ = self.view_bytes(ext["bufferView"])
        try:
            mesh = DracoPy.decode(data)
        except Exception as exc:  # DracoPy raises its own and ValueError types for corrupt data
            raise MeshError(f"{self.path}: a Draco-compressed primitive does not decode ({exc})") from None
        if not hasattr(mesh, "faces"):
            raise MeshError(f"{self.path}: a Draco primitive holds points, not triangles")
        out = {}
        for name, uid in (ext.get("attributes") or {}).items():
            attr = mesh.get_attribute_by_unique_id(int(uid))
            if attr is None:
                raise MeshError(f"{self.path}: its Draco data has no attribute {uid} for {name}")
            values = np.asarray(attr["data"])
            values = values.reshape(len(values), -1)
            acc = self.accessors[prim["attributes"][name]] if name in prim.get("attributes", {}) else {}
            if values.dtype.kind in "iu" and acc.get("normalized"):
                values = values.astype(np.float32) / float(np.iinfo(values.dtype).max)
            out[name] = values.astype(np.float32)
        faces = np.asarray(mesh.faces).reshape(-1)
        return out, faces

    def run(self):
        doc = self.doc
        materials = doc.get("materials", [])
        for mesh in doc.get("meshes", []):
            for prim in mesh.get("primitives", []):
                ext = (prim.get("extensions") or {}).pop(DRACO, None)
                if ext is not None:
                    attrs, indices = self.draco(prim, ext)
                    # attributes the Draco data does not hold stay as they are (uncompressed)
                    for name, i in (prim.get("attributes") or {}).items():
                        if name not in attrs and "bufferView" in self.accessors[i]:
                            attrs[name] = self.accessor(i)
                else:
                    attrs = {name: self.accessor(i) for name, i in (prim.get("attributes") or {}).items()}
                    indices = self.accessor(prim["indices"]).reshape(-1) if "indices" in prim else None
                transform = _base_colour_transform(materials, prim.get("material"))
                if transform is not None:
                    key = f"TEXCOORD_{int(transform.get('texCoord', _base_texcoord(materials, prim)))}"
                    if key in attrs:
                        attrs[key] = apply_texture_transform(attrs[key], transform)
                new = {}
                for name, values in attrs.items():
                    values = np.asarray(values, np.float32)
                    kind = {1: "SCALAR", 2: "VEC2", 3: "VEC3", 4: "VEC4"}[values.shape[1]]
                    new[name] = self.add(values, kind, 34962, minmax=name == "POSITION")
                prim["attributes"] = new
                prim.pop("targets", None)  # morph targets name accessors not carried over (meshprep reads none)
                if indices is not None:
                    if len(indices) and (indices.min() < 0 or indices.max() >= len(attrs.get("POSITION", ()))):
                        raise MeshError(f"{self.path}: mesh {mesh.get('name', '?')!r} has indices beyond its vertices")
                    prim["indices"] = self.add(indices.astype(np.uint32), "SCALAR", 34963)
                if not prim.get("extensions"):
                    prim.pop("extensions", None)
        for m in materials:  # the transforms are applied: the materials no longer name them
            ref = ((m or {}).get("pbrMetallicRoughness") or {}).get("baseColorTexture")
            if isinstance(ref, dict) and isinstance(ref.get("extensions"), dict):
                if TRANSFORM in ref["extensions"]:
                    ref["texCoord"] = int(ref["extensions"][TRANSFORM].get("texCoord", ref.get("texCoord", 0)))
                ref["extensions"].pop(TRANSFORM, None)
        for image in doc.get("images", []):
            if isinstance(image, dict) and image.get("bufferView") is not None:
                image["bufferView"] = self.moved[image["bufferView"]]
        for node in doc.get("nodes", []):  # instancing names accessors not carried over
            if isinstance(node, dict) and isinstance(node.get("extensions"), dict):
                node["extensions"].pop("EXT_mesh_gpu_instancing", None)
        for key in ("animations", "skins"):  # not read by meshprep, and may name compressed views
            doc.pop(key, None)
        used, required = extensions(doc)
        doc["extensionsUsed"] = [x for x in used if x not in DECODED]
        doc["extensionsRequired"] = [x for x in required if x not in DECODED]
        for key in ("extensionsUsed", "extensionsRequired"):
            if not doc[key]:
                del doc[key]
        doc["bufferViews"], doc["accessors"] = self.out_views, self.out_accessors
        doc["buffers"] = [{"byteLength": len(self.out_blob) + (-len(self.out_blob) % 4)}]
        return join_glb(doc, self.out_blob)


def _base_colour_transform(materials, index):
    if index is None or not isinstance(index, int) or not 0 <= index < len(materials):
        return None
    ref = ((materials[index] or {}).get("pbrMetallicRoughness") or {}).get("baseColorTexture") or {}
    return ((ref.get("extensions") or {}) if isinstance(ref, dict) else {}).get(TRANSFORM)


def _base_texcoord(materials, prim):
    ref = ((materials[prim["material"]] or {}).get("pbrMetallicRoughness") or {}).get("baseColorTexture") or {}
    return ref.get("texCoord", 0)


def apply_texture_transform(uv, transform):
    """Texture coordinates (n, 2) moved by a ``KHR_texture_transform``: ``offset``,
    ``rotation`` (radians, counter-clockwise in UV space) and ``scale``, applied as the
    extension's matrix translation x rotation x scale."""
    ox, oy = (float(x) for x in transform.get("offset", (0.0, 0.0)))
    sx, sy = (float(x) for x in transform.get("scale", (1.0, 1.0)))
    r = float(transform.get("rotation", 0.0))
    c, s = np.cos(r), np.sin(r)
    u, v = np.asarray(uv, np.float64)[:, 0], np.asarray(uv, np.float64)[:, 1]
    return np.stack([ox + c * sx * u + s * sy * v, oy - s * sx * u + c * sy * v], axis=1).astype(np.float32)
