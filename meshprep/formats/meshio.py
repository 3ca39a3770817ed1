"""One mesh loader for every stage, and the binary PLY writer used between stages.

Vertex colours in files are 8-bit *linear* albedo (value / 255), the same numbers that
glTF's COLOR_0 holds; that is how meshprep writes them and how it reads them back.
"""

import contextlib
import os
from pathlib import Path

import numpy as np

from meshprep.core.mesh import Mesh, check_mesh, concatenate
from meshprep.infra.atomic import atomic_path, atomic_paths, write_bytes
from meshprep.infra.guard import not_a_file
from meshprep.infra.errors import MeshError

#: metres per unit, for the manifest's ``[model] units``
UNITS = {"m": 1.0, "dm": 0.1, "cm": 0.01, "mm": 0.001, "km": 1000.0, "ft": 0.3048, "in": 0.0254}

#: suffixes read by trimesh, with the name we give them in messages
TRIMESH_FORMATS = {".obj": "OBJ", ".ply": "PLY", ".stl": "STL", ".off": "OFF", ".glb": "glTF", ".gltf": "glTF"}


def mesh_format(path):
    """The format name of ``path`` from its suffix, or None if meshprep cannot read it."""
    path = Path(path)
    name = path.name.lower()
    if name.endswith(".json") or name.endswith(".city.json"):
        return "CityJSON"
    return TRIMESH_FORMATS.get(path.suffix.lower())


def load_mesh(path, units="m", check=True):
    """Read a mesh file into a :class:`~meshprep.core.mesh.Mesh` [m].

    Parameters
    ----------
    path : str or Path
        OBJ, PLY, STL, OFF, glTF/GLB (anything trimesh reads; a scene is flattened with its
        node transforms) or CityJSON (``.json``).
    units : str
        Unit of the file's coordinates, a key of :data:`UNITS`; coordinates are scaled to m.
    check : bool
        Refuse empty meshes, NaN/inf vertices and out-of-range indices (default).

    Raises
    ------
    MeshError
        With the file name and what is wrong with it.
    """
    path = Path(path)
    if units not in UNITS:
        raise MeshError(f"{path}: unknown units {units!r}; use one of {', '.join(UNITS)}")
    if not path.exists():
        raise MeshError(f"{path}: no such file")
    if not path.is_file():
        raise MeshError(f"{path}: not a file")
    if not os.access(path, os.R_OK):
        raise MeshError(f"{path}: not readable (check its permissions)")
    fmt = mesh_format(path)
    if fmt is None:
        raise MeshError(f"{path}: unknown mesh format {path.suffix!r}; "
                        f"meshprep reads {', '.join(sorted(set(TRIMESH_FORMATS.values())))} and CityJSON")
    if path.stat().st_size == 0:
        raise MeshError(f"{path}: the file is empty (0 bytes)")
    if fmt == "CityJSON":
        from meshprep.formats.cityjson import load_cityjson

        with quiet_reader():
            mesh = load_cityjson(path)
    else:
        mesh = _load_trimesh(path, fmt)
    if UNITS[units] != 1.0:
        mesh.vertices = mesh.vertices * UNITS[units]
    if check:
        check_mesh(mesh, str(path))
    return mesh


def _load_trimesh(path, fmt):
    import trimesh

    from meshprep.infra.claims import check_claims

    check_claims(path, fmt)  # counts a header claims that the file cannot hold: refused before allocating
    atlases = texture_references(path, fmt)  # every image the file names: missing -> MeshError, before reading
    if fmt == "PLY" and atlases and _written_by_meshprep(path):
        return _read_textured_ply(path, atlases)
    source, kind = str(path), None
    if fmt == "glTF":  # compressed, quantised or transformed glTF decoded first (meshprep.formats.gltf_in)
        plain, doc = _plain_gltf(path)
        _warn_undrawn_materials(path, doc)
        if plain is not None:
            import io

            source, kind = io.BytesIO(plain), "glb"
    try:
        with quiet_reader():
            loaded = trimesh.load(source, file_type=kind, process=False)
    except Exception as exc:  # trimesh raises many types for corrupt files
        raise MeshError(f"{path}: cannot read as {fmt}: {_reason(exc)}") from None
    if isinstance(loaded, trimesh.Scene):
        _warn_tinted_textures(path, loaded.geometry.values())
        with quiet_reader():
            parts = [g for g in loaded.dump(concatenate=False) if isinstance(g, trimesh.Trimesh)]
        if not parts:
            raise MeshError(f"{path}: holds no triangle mesh (a scene of {len(loaded.geometry)} other geometries)")
    elif isinstance(loaded, trimesh.Trimesh):
        parts = [loaded]
    elif isinstance(loaded, trimesh.PointCloud):  # vertices and no faces: the empty-mesh error follows
        points = np.asarray(loaded.vertices, np.float64)
        if points.ndim != 2 or points.shape[1] != 3:
            raise MeshError(f"{path}: cannot read as {fmt}: vertices are not x y z triples")
        return Mesh(points, np.zeros((0, 3), np.int64), None, str(path))
    else:
        raise MeshError(f"{path}: holds no triangle mesh (read as {type(loaded).__name__})")
    textures = [read_atlas(p, path) for p in atlases]
    try:
        meshes = [_part(path, fmt, g, textures) for g in parts]
        mesh = concatenate(meshes, name=str(path)) if len(meshes) > 1 else meshes[0]
    except (ValueError, TypeError, IndexError) as exc:  # ragged or mistyped arrays from a corrupt file
        raise MeshError(f"{path}: cannot read as {fmt}: {_reason(exc)}") from None
    coloured = any(m.albedo is not None or m.uv is not None for m in meshes)
    mesh.name = str(path)
    if not coloured:
        mesh.albedo = None
    if mesh.uv is not None:
        import logging

        from meshprep.core.texture import vertex_albedo

        check_mesh(mesh, str(path))
        mesh.albedo = vertex_albedo(mesh)
        used = sorted({int(k) for k in np.unique(mesh.material) if k >= 0})
        logging.getLogger("meshprep.formats.meshio").info(
            "%s: %d texture atlas(es) read (%s), %d textured vertices", path, len(used),
            ", ".join(f"{mesh.textures[k].size[0]}x{mesh.textures[k].size[1]}" for k in used),
            int((mesh.material >= 0).sum()))
    return mesh


def _plain_gltf(path):
    """A glTF's bytes as plain GLB where it uses an extension meshprep decodes (Draco, meshopt,
    quantisation, texture transforms), else None; refuses an extension it requires that
    meshprep cannot decode."""
    from meshprep.formats import gltf_in

    if path.suffix.lower() == ".gltf":
        import json

        try:
            doc = json.loads(path.read_text("utf-8"))
        except (ValueError, UnicodeDecodeError, RecursionError):
            return None, None  # the reader says what is wrong with it
        if not isinstance(doc, dict):
            return None, None
        gltf_in.check_required(path, doc)
        used = [x for x in sum(gltf_in.extensions(doc), []) if x in gltf_in.DECODED and x != gltf_in.TRANSFORM]
        if used:
            raise MeshError(f"{path}: uses {', '.join(sorted(set(used)))}, which meshprep decodes in a GLB only; "
                            "convert it to .glb (e.g. gltf-transform copy or Blender) and give that")
        return None, doc
    from meshprep.formats.gltf import glb_json

    doc = glb_json(path)  # the JSON chunk alone: a plain GLB is read whole once, by the reader
    if not isinstance(doc, dict):
        return None, None
    gltf_in.check_required(path, doc)
    if not gltf_in.needs_decoding(doc):
        return None, doc
    return gltf_in.plain_glb(path, path.read_bytes()), doc


def _warn_undrawn_materials(path, doc):
    """Say which glTF materials meshprep does not draw as they are: it draws diffuse light
    (albedo x irradiance) only, so a metallic surface (metallicFactor above 0, or a
    metallic-roughness texture; glTF's default metallicFactor is 1) is drawn as a diffuse one
    of its base colour, and roughness, emission and transmission are not drawn."""
    import logging

    if not isinstance(doc, dict) or not isinstance(doc.get("materials"), list):
        return
    found = []
    for k, m in enumerate(doc["materials"]):
        if not isinstance(m, dict):
            continue
        pbr = m.get("pbrMetallicRoughness") if isinstance(m.get("pbrMetallicRoughness"), dict) else {}
        metallic = pbr.get("metallicFactor", 1.0)
        textured = "metallicRoughnessTexture" in pbr
        if isinstance(metallic, (int, float)) and not isinstance(metallic, bool) and (metallic > 0 or textured):
            how = f"metallicFactor {float(metallic):g}" + ("" if "metallicFactor" in pbr else ", glTF's default")
            found.append(f"{m.get('name') or f'material {k}'!r} ({how}{', a metallic-roughness texture' if textured else ''})")
        exts = m.get("extensions") if isinstance(m.get("extensions"), dict) else {}
        extra = [e for e in ("emissiveTexture",) if e in m] + [e for e in exts if e in (
            "KHR_materials_transmission", "KHR_materials_emissive_strength")]
        if extra:
            found.append(f"{m.get('name') or f'material {k}'!r} ({', '.join(extra)})")
    if found:
        logging.getLogger("meshprep.formats.meshio").warning(
            "%s: meshprep draws diffuse light only; %s drawn as diffuse surfaces of their base colour (metal, "
            "roughness, emission and transmission are not drawn; a textured material's metallic and roughness "
            "factors are kept in baked.glb)", path, "; ".join(found))


def _part(path, fmt, g, textures):
    """One trimesh geometry as a Mesh: vertex colours as albedo, a texture as UVs and an atlas."""
    vertices = np.asarray(g.vertices, dtype=np.float64)
    if fmt == "glTF":  # glTF is y-up (trimesh applied the node transforms): turn it to z-up
        from meshprep.formats.gltf import gltf_to_enu

        vertices = gltf_to_enu(vertices)
    faces = np.asarray(g.faces, dtype=np.int64).reshape(-1, 3)
    visual = getattr(g, "visual", None)
    kind = getattr(visual, "kind", None)
    if kind == "vertex":
        colors = np.asarray(visual.vertex_colors)
        albedo = colors[:, :3].astype(np.float32) / 255.0 if colors.shape[0] == len(vertices) else None
        return Mesh(vertices, faces, albedo, str(path))
    uv = getattr(visual, "uv", None)
    if visual is None or (kind != "texture" and uv is None):
        return Mesh(vertices, faces, None, str(path))
    texture = _part_texture(path, visual, textures)
    if texture is None or uv is None:
        factor = _base_factor(getattr(visual, "material", None))
        if factor is not None:  # a base colour alone (linear)
            return Mesh(vertices, faces, np.broadcast_to(factor, (len(vertices), 3)).copy(), str(path))
        return Mesh(vertices, faces, None, str(path))
    if len(uv) != len(vertices):
        raise MeshError(f"{path}: {len(uv)} texture coordinates for {len(vertices)} vertices; the file is corrupt")
    return Mesh(vertices, faces, None, str(path), uv=np.asarray(uv, np.float64),
                material=np.zeros(len(vertices), np.int32), textures=[texture])


def _warn_tinted_textures(path, geometries):
    """Say so where vertex colours multiply a texture (glTF's COLOR_0 with a base-colour
    texture): meshprep keeps the texture and drops them."""
    for g in geometries:
        visual = getattr(g, "visual", None)
        if getattr(visual, "kind", None) != "texture":
            continue
        colours = getattr(visual, "vertex_attributes", {}).get("color")
        if colours is not None and np.asarray(colours).size and np.asarray(colours)[:, :3].min() < 255:
            import logging

            logging.getLogger("meshprep.formats.meshio").warning(
                "%s: its vertex colours multiply its texture (glTF's COLOR_0); meshprep keeps the texture and drops "
                "the vertex colours", path)
            return


def _base_factor(material):
    factor = getattr(material, "baseColorFactor", None)
    if factor is None:
        return None
    f = np.asarray(factor, np.float64).reshape(-1)[:3]
    return (f / 255.0 if f.max() > 1.0 else f).astype(np.float32)  # trimesh keeps the factor as 8-bit


def _part_texture(path, visual, textures):
    """The atlas of one textured geometry: the image its material holds, found among the
    atlases the file names (decoded by meshprep, so their own bytes can be written again);
    an image embedded in the file is taken as trimesh decoded it."""
    import hashlib

    from meshprep.core.texture import Texture

    material = getattr(visual, "material", None)
    image = getattr(material, "baseColorTexture", None)
    if image is None:
        image = getattr(material, "image", None)
    if image is None:
        if textures:  # the file names an atlas, trimesh could not apply it
            raise MeshError(f"{path}: its material names the texture atlas {textures[0].name}, which could not be "
                            "applied; check the image and the texture coordinates")
        return None
    factor = _base_factor(material)
    factor = np.ones(3, np.float32) if factor is None else factor
    pbr = _pbr_factors(material)
    if len(textures) == 1 and tuple(image.size) == textures[0].size:  # the one atlas the file names
        tex = textures[0]
        return Texture(tex.name, tex.image, factor, tex.encoded, tex.mime, *pbr)
    with quiet_reader():
        arr = np.ascontiguousarray(np.asarray(image.convert("RGB")))
    key = hashlib.sha1(arr.tobytes()).hexdigest()
    for tex in textures:
        if tex.image.shape == arr.shape and hashlib.sha1(tex.image.tobytes()).hexdigest() == key:
            return Texture(tex.name, tex.image, factor, tex.encoded, tex.mime, *pbr)
    return Texture(f"{path}: embedded image", arr, factor, metallic=pbr[0], roughness=pbr[1])


def _pbr_factors(material):
    """(metallic, roughness) of a glTF material as trimesh reads it (glTF's defaults, 1 and 1,
    where the file gives none); (0, 1) for a material that is not glTF's (an OBJ's: diffuse)."""
    if not hasattr(material, "metallicFactor"):
        return 0.0, 1.0
    m, r = material.metallicFactor, material.roughnessFactor
    return (1.0 if m is None else float(m)), (1.0 if r is None else float(r))


def read_atlas(image_path, mesh_path):
    """The :class:`~meshprep.core.texture.Texture` of an atlas a mesh file names (errors name the mesh)."""
    from meshprep.core.texture import read_image

    return read_image(image_path, str(mesh_path))


def texture_references(path, fmt):
    """The texture atlases a mesh file names, as paths, in the file's order; raises
    :class:`MeshError` naming the file where one (or an OBJ's material library) does not exist.
    OBJ: its MTL files' ``map_Kd``; glTF: the base-colour images given by URI; PLY:
    ``comment TextureFile``."""
    path = Path(path)
    found = []
    if fmt == "OBJ":
        for lib in _lines_starting(path, "mtllib"):
            mtl = path.parent / lib
            if not mtl.is_file():  # the geometry is whole; what the materials held is lost, and said so
                import logging

                logging.getLogger("meshprep.formats.meshio").warning(
                    "%s: its material library %s does not exist beside it; its materials' colours and textures "
                    "are lost (the default albedo is used)", path, lib)
                continue
            for rest in _lines_starting(mtl, "map_Kd"):
                name = _map_name(mtl.parent, rest)
                image = mtl.parent / name
                why = not_a_file(image)
                if why is not None:
                    raise MeshError(f"{mtl}: names the texture atlas {name}, which {why}")
                found.append(image)
    elif fmt == "PLY":
        for name in _ply_texture_files(path):
            image = path.parent / name
            why = not_a_file(image)
            if why is not None:
                raise MeshError(f"{path}: names the texture atlas {name} (comment TextureFile), which {why}")
            found.append(image)
    elif fmt == "glTF" and path.suffix.lower() == ".gltf":
        found = _gltf_images(path)
    return list(dict.fromkeys(found))


def companion_files(path):
    """The files a mesh file names and that exist — an OBJ's MTL libraries and their atlases,
    a PLY's ``TextureFile``, a .gltf's buffers and images —, in the file's order: what a cache
    key and the overlap check must see besides the mesh file itself. Only regular files are
    read to find them; a named path that exists but is not a regular file (a FIFO, a device,
    a folder) is listed, unread, for the check to refuse."""
    import json
    import os
    import stat
    from urllib.parse import unquote

    def regular(p):
        try:
            return stat.S_ISREG(os.stat(p).st_mode)
        except OSError:
            return False

    path = Path(path)
    if not regular(path):
        return []  # the check refuses it, or the reader says it is missing
    fmt = mesh_format(path)
    out = []
    try:
        if fmt == "OBJ":
            for lib in _lines_starting(path, "mtllib"):
                mtl = path.parent / lib
                out.append(mtl)
                if regular(mtl):
                    out += [mtl.parent / _map_name(mtl.parent, r) for r in _lines_starting(mtl, "map_Kd")]
        elif fmt == "PLY":
            out = [path.parent / n for n in _ply_texture_files(path)]
        elif fmt == "glTF" and path.suffix.lower() == ".gltf":
            doc = json.loads(path.read_text(encoding="utf-8"))
            for item in (doc.get("buffers") or []) + (doc.get("images") or []):
                uri = (item or {}).get("uri")
                if isinstance(uri, str) and not uri.startswith("data:"):
                    out.append(path.parent / unquote(uri))
    except (OSError, ValueError, UnicodeDecodeError, MeshError, AttributeError, TypeError, RecursionError):
        return []  # the reader says what is wrong with the file
    return [p for p in dict.fromkeys(out) if os.path.exists(p)]


def _gltf_images(path):
    import json
    from urllib.parse import unquote

    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (ValueError, UnicodeDecodeError, OSError):
        return []  # the reader says what is wrong with it
    except RecursionError:
        raise MeshError(f"{path}: its JSON nests arrays or objects too deeply to read") from None
    if not isinstance(doc, dict):
        return []
    check_texture_transform(path, doc)
    images, textures = doc.get("images") or [], doc.get("textures") or []
    wanted = set()
    for m in doc.get("materials") or []:
        t = ((m or {}).get("pbrMetallicRoughness") or {}).get("baseColorTexture")
        if isinstance(t, dict) and isinstance(t.get("index"), int) and 0 <= t["index"] < len(textures):
            src = (textures[t["index"]] or {}).get("source")
            if isinstance(src, int) and 0 <= src < len(images):
                wanted.add(src)
    found = []
    for k in sorted(wanted):
        uri = (images[k] or {}).get("uri")
        if isinstance(uri, str) and not uri.startswith("data:"):
            image = path.parent / unquote(uri)
            if not image.is_file():
                raise MeshError(f"{path}: its base-colour image {uri} does not exist beside it")
            found.append(image)
    return found


def check_texture_transform(path, doc):
    """Refuse a glTF whose base-colour textures use ``KHR_texture_transform``: meshprep does not
    apply it yet, and the atlas would be misplaced."""
    for m in doc.get("materials") or []:
        t = ((m or {}).get("pbrMetallicRoughness") or {}).get("baseColorTexture") or {}
        if isinstance(t, dict) and "KHR_texture_transform" in (t.get("extensions") or {}):
            raise MeshError(f"{path}: material {m.get('name', '?')!r} uses KHR_texture_transform, which meshprep does "
                            "not apply yet; export the glTF with the transform baked into the texture coordinates")


def _lines_starting(path, keyword):
    """The rest of every line of text file ``path`` that starts with ``keyword``."""
    out = []
    try:
        with open(path, "rb") as fh:
            for raw in fh:
                line = raw.decode("utf-8", "replace").strip()
                if line.split(None, 1)[:1] == [keyword]:
                    out.append(line[len(keyword):].strip())
    except OSError as exc:
        raise MeshError(f"{path}: not readable ({exc.strerror})") from None
    return out


def _map_name(folder, rest):
    """The image file of an MTL ``map_Kd`` line's arguments (options such as ``-s 1 1 1``
    come first; a name may hold spaces)."""
    if (folder / rest).is_file():
        return rest
    return rest.split()[-1] if rest.split() else rest


def _ply_texture_files(path):
    out = []
    with open(path, "rb") as fh:
        for _ in range(10_000):
            line = fh.readline()
            if not line or line.strip() == b"end_header":
                break
            parts = line.decode("latin-1").strip().split(None, 2)
            if len(parts) == 3 and parts[0] == "comment" and parts[1].lower() == "texturefile":
                out.append(parts[2].strip())
    return out


def _written_by_meshprep(path):
    with open(path, "rb") as fh:
        head = fh.read(4096)
    return b"comment written by meshprep" in head


def _read_textured_ply(path, atlases):
    """A textured PLY that :func:`write_ply` wrote: per-vertex ``texture_u texture_v``,
    per-face ``texnumber`` (-1 untextured), its atlases named by ``comment TextureFile``."""
    with open(path, "rb") as fh:
        data = fh.read()
    end = data.find(b"end_header\n")
    counts, props, element = {}, {}, None
    for line in data[:max(end, 0)].decode("latin-1").splitlines():
        parts = line.split()
        if parts[:1] == ["element"] and len(parts) == 3:
            element = parts[1]
            counts[element] = int(parts[2])
            props[element] = []
        elif parts[:1] == ["property"] and element:
            props[element].append(parts[1:])
    types = {"float": "<f4", "double": "<f8", "uchar": "u1", "int": "<i4"}
    try:
        vdt = np.dtype([(p[-1], types[p[0]]) for p in props["vertex"]])
        fdt = np.dtype([("n", "u1"), ("i", "<i4", (3,)), ("texnumber", "<i4")])
        body = end + len(b"end_header\n")
        vert = np.frombuffer(data, vdt, counts["vertex"], body)
        face = np.frombuffer(data, fdt, counts["face"], body + vert.nbytes)
        uv = np.stack([vert["texture_u"], vert["texture_v"]], axis=1)
    except (KeyError, ValueError, TypeError) as exc:
        raise MeshError(f"{path}: not a textured PLY as meshprep writes it ({_reason(exc)})") from None
    V = np.stack([vert["x"], vert["y"], vert["z"]], axis=1).astype(np.float64)
    albedo = None
    if "red" in vert.dtype.names:
        albedo = np.stack([vert["red"], vert["green"], vert["blue"]], axis=1).astype(np.float32) / 255.0
    F = face["i"].astype(np.int64)
    if len(F) and (F.min() < 0 or F.max() >= len(V)):
        raise MeshError(f"{path}: faces index vertices outside 0..{len(V) - 1}; the file is corrupt")
    material = np.full(len(V), -1, np.int32)
    material[F.reshape(-1)] = np.repeat(face["texnumber"], 3)
    textures = [read_atlas(p, path) for p in atlases]
    for line in data[:max(end, 0)].decode("latin-1").splitlines():  # a base-colour factor per atlas
        parts = line.split()
        if parts[:2] == ["comment", "TextureFactor"] and len(parts) == 6:
            try:
                k = int(parts[2])
                textures[k].factor = np.array([float(x) for x in parts[3:6]], np.float32)
            except (ValueError, IndexError):
                raise MeshError(f"{path}: a bad TextureFactor comment: {line!r}") from None
        if parts[:2] == ["comment", "TextureMaterial"] and len(parts) == 5:  # metallic, roughness per atlas
            try:
                k = int(parts[2])
                textures[k].metallic, textures[k].roughness = float(parts[3]), float(parts[4])
            except (ValueError, IndexError):
                raise MeshError(f"{path}: a bad TextureMaterial comment: {line!r}") from None
    return Mesh(V, F, albedo, str(path), uv=uv, material=material, textures=textures)


@contextlib.contextmanager
def quiet_reader():
    """A reader's own chatter kept off the terminal: trimesh logs tracebacks for the formats it
    tries on a corrupt file, numpy warns of overflows; the error meshprep raises is the one line."""
    import logging
    import warnings

    logger = logging.getLogger("trimesh")
    level = logger.level
    logger.setLevel(logging.CRITICAL)
    try:
        with warnings.catch_warnings(), np.errstate(all="ignore"):
            warnings.simplefilter("ignore")
            yield
    finally:
        logger.setLevel(level)


def _reason(exc):
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


#: the suffixes meshprep writes meshes as
WRITE_SUFFIXES = (".ply", ".obj")


def _ply_double(V, double):
    if double is None:
        double = bool(len(V)) and float(np.abs(V).max()) > 1e4
    return bool(double)


def ply_stored(mesh, double=None):
    """The mesh :func:`write_ply` stores, as :func:`load_mesh` reads it back: coordinates
    rounded to float32 unless stored as float64, albedo to 8 bits. What a stage hands on is
    then the same whether the next stage reads the file or takes it from memory."""
    V = mesh.vertices
    if not _ply_double(V, double):
        V = V.astype(np.float32).astype(np.float64)
    albedo = None
    if mesh.albedo is not None:
        albedo = np.clip(np.rint(np.asarray(mesh.albedo) * 255.0), 0, 255).astype(np.uint8).astype(np.float32) / 255.0
    return Mesh(V, mesh.faces, albedo, mesh.name, dict(mesh.meta), **_stored_texture(mesh))


def _stored_texture(mesh):
    """The texture fields as a textured PLY keeps them: only the atlases some face uses (in
    their order, renumbered), untextured vertices' UVs zero."""
    if not mesh.textured:
        return {}
    fm = mesh.face_material()
    used = np.unique(fm[fm >= 0])
    renumber = np.full(len(mesh.textures) + 1, -1, np.int32)  # renumber[-1] = -1
    renumber[used] = np.arange(len(used))
    material = np.full(mesh.n_verts, -1, np.int32)
    material[mesh.faces.reshape(-1)] = np.repeat(renumber[fm], 3)
    uv = np.where((material >= 0)[:, None], mesh.uv, 0.0).astype(np.float32)
    return {"uv": uv, "material": material, "textures": [mesh.textures[k] for k in used]}


def atlas_names(path, textures):
    """The file names, beside ``path``, that :func:`write_ply` writes ``textures`` as."""
    stem = Path(path).stem
    return [f"{stem}_atlas{k}.{'jpg' if t.image_bytes()[1] == 'image/jpeg' else 'png'}"
            for k, t in enumerate(textures)]


def write_mesh(path, mesh, double=None):
    """Write ``mesh`` as PLY or OBJ by the suffix of ``path``, atomically (``double``: as
    :func:`write_ply`)."""
    suffix = Path(path).suffix.lower()
    if suffix == ".ply":
        write_ply(path, mesh, double)
    elif suffix == ".obj":
        write_obj(path, mesh)
    else:
        raise MeshError(f"{path}: output must be .ply or .obj")


def write_ply(path, mesh, double=None):
    """Write ``mesh`` as binary little-endian PLY, atomically, byte-for-byte deterministic.

    Parameters
    ----------
    double : bool or None
        Store coordinates as float64. ``None`` picks float64 when any coordinate is beyond
        10^4 m (georeferenced data), where float32 would lose millimetres.
    """
    V = mesh.vertices
    double = _ply_double(V, double)
    vtype = "<f8" if double else "<f4"
    textured = mesh.textured
    fields = [("x", vtype), ("y", vtype), ("z", vtype)]
    if mesh.albedo is not None:
        fields += [("red", "u1"), ("green", "u1"), ("blue", "u1")]
    if textured:
        fields += [("texture_u", "<f4"), ("texture_v", "<f4")]
    vert = np.empty(len(V), dtype=fields)
    vert["x"], vert["y"], vert["z"] = V[:, 0], V[:, 1], V[:, 2]
    if mesh.albedo is not None:
        rgb = np.clip(np.rint(np.asarray(mesh.albedo) * 255.0), 0, 255).astype(np.uint8)
        vert["red"], vert["green"], vert["blue"] = rgb[:, 0], rgb[:, 1], rgb[:, 2]
    face_fields = [("n", "u1"), ("i", "<i4", (3,))] + ([("texnumber", "<i4")] if textured else [])
    face = np.empty(len(mesh.faces), dtype=face_fields)
    face["n"] = 3
    face["i"] = mesh.faces
    ptype = "double" if double else "float"
    header = ["ply", "format binary_little_endian 1.0", "comment written by meshprep"]
    stored = _stored_texture(mesh) if textured else {"textures": []}
    names = atlas_names(path, stored["textures"])
    if textured:
        vert["texture_u"], vert["texture_v"] = stored["uv"][:, 0], stored["uv"][:, 1]
        face["texnumber"] = stored["material"][mesh.faces[:, 0]] if len(mesh.faces) else []
        header += [f"comment TextureFile {n}" for n in names]
        header += [f"comment TextureFactor {k} " + " ".join(f"{float(x):.9g}" for x in t.factor)
                   for k, t in enumerate(stored["textures"]) if not np.all(t.factor == 1.0)]
        header += [f"comment TextureMaterial {k} {t.metallic:.9g} {t.roughness:.9g}"
                   for k, t in enumerate(stored["textures"]) if (t.metallic, t.roughness) != (0.0, 1.0)]
    header += [f"element vertex {len(V)}", f"property {ptype} x", f"property {ptype} y", f"property {ptype} z"]
    if mesh.albedo is not None:
        header += ["property uchar red", "property uchar green", "property uchar blue"]
    if textured:
        header += ["property float texture_u", "property float texture_v"]
    header += [f"element face {len(mesh.faces)}", "property list uchar int vertex_indices"]
    header += ["property int texnumber"] if textured else []
    header += ["end_header"]
    # the atlases beside the file, their own bytes, and the file: replaced together or not at all
    with atomic_paths([Path(path)] + [Path(path).parent / n for n in names]) as (tmp, *atlas_tmps):
        for t, tex in zip(atlas_tmps, stored["textures"]):
            t.write_bytes(tex.image_bytes()[0])
        with open(tmp, "wb") as fh:
            fh.write(("\n".join(header) + "\n").encode("ascii"))
            fh.write(vert.tobytes())
            fh.write(face.tobytes())


def factor_dropped(mesh):
    """Whether an OBJ of ``mesh`` keeps an atlas's base-colour factor only as the Kd that most
    readers ignore beside map_Kd."""
    return mesh.textured and any(not np.all(np.asarray(t.factor) == 1.0) for t in mesh.textures)


def _write_textured_obj(path, mesh, normals=None, warn=True, written=None):
    """A textured mesh as OBJ + MTL: ``vt`` per vertex, one material per atlas (``map_Kd``, the
    atlases beside it in their own bytes, ``Kd`` the factor), faces grouped by ``usemtl``;
    untextured faces under a material of their own (no map). Written atomically, the files
    together: a failure replaces none of them."""
    path = Path(path)
    stored = _stored_texture(mesh)
    if written is not None:  # the atlases are files beside it already, written once for many meshes
        names = [written[atlas_key(t)] for t in stored["textures"]]
    else:
        names = atlas_names(path, stored["textures"])
    mtl = path.with_suffix(".mtl")
    if warn and any(not np.all(t.factor == 1.0) for t in stored["textures"]):
        import logging

        logging.getLogger("meshprep.formats.meshio").warning(
            "%s: an atlas's base-colour factor is written as the material's Kd, which meshprep (and most readers) "
            "ignore beside a map_Kd; write .ply to keep it", path)
    lines = []
    for k, (name, tex) in enumerate(zip(names, stored["textures"])):
        lines += [f"newmtl atlas{k}", "Kd " + " ".join(f"{float(x):.6g}" for x in tex.factor), f"map_Kd {name}", ""]
    lines += ["newmtl untextured", "Kd 0.5 0.5 0.5", ""]
    V = np.asarray(mesh.vertices)
    out = [f"# meshprep: {mesh.n_verts} vertices, {mesh.n_faces} triangles, {len(names)} atlas(es)",
           f"mtllib {mtl.name}"]
    out += ["v %.9g %.9g %.9g" % tuple(r) for r in V]
    out += ["vt %.9g %.9g" % tuple(t) for t in stored["uv"]]
    if normals is not None:
        out += ["vn %.6f %.6f %.6f" % tuple(n) for n in np.asarray(normals)]
    fm = stored["material"][mesh.faces[:, 0]] if mesh.n_faces else np.zeros(0, np.int32)
    F = np.asarray(mesh.faces) + 1
    for k in np.unique(fm):
        out.append(f"usemtl {'untextured' if k < 0 else f'atlas{k}'}")
        if normals is not None:
            out += ["f %d/%d/%d %d/%d/%d %d/%d/%d" % (a, a, a, b, b, b, c, c, c) for a, b, c in F[fm == k]]
        else:
            out += ["f %d/%d %d/%d %d/%d" % (a, a, b, b, c, c) for a, b, c in F[fm == k]]
    # the atlases, the MTL and the OBJ: replaced together or not at all
    owned = [] if written is not None else [path.parent / n for n in names]
    with atomic_paths([path, mtl] + owned) as (tmp, mtl_tmp, *atlas_tmps):
        for t, tex in zip(atlas_tmps, stored["textures"]):
            t.write_bytes(tex.image_bytes()[0])
        mtl_tmp.write_text("\n".join(lines))
        tmp.write_text("\n".join(out) + "\n")


def atlas_key(texture):
    """What makes two atlases one file: their image's bytes (a factor is the material's Kd)."""
    import hashlib

    return hashlib.sha256(texture.image_bytes()[0]).hexdigest()


def write_shared_atlases(folder, meshes, stem="atlas"):
    """Each distinct atlas of ``meshes`` written once into ``folder`` (``<stem><k>.jpg|png``,
    its own bytes); returns {:func:`atlas_key`: file name}, for :func:`write_obj`'s
    ``atlases`` (many OBJ files naming one atlas rather than a copy each)."""
    names = {}
    for mesh in meshes:
        if not mesh.textured:
            continue
        for tex in _stored_texture(mesh)["textures"]:
            key = atlas_key(tex)
            if key not in names:
                data, mime = tex.image_bytes()
                names[key] = f"{stem}{len(names)}.{'jpg' if mime == 'image/jpeg' else 'png'}"
                write_bytes(Path(folder) / names[key], data)
    return names


def write_obj(path, mesh, normals=None, warn=True, atlases=None):
    """Write ``mesh`` as Wavefront OBJ, atomically: ``v x y z [r g b]`` (linear albedo in
    [0, 1], the common vertex-colour extension), ``vn`` if ``normals`` (n_verts, 3), faces
    1-based. ``warn``: say where an atlas's factor is kept only as Kd (a caller writing many
    files says it once itself); ``atlases``: the atlases' file names beside it, written
    already (:func:`write_shared_atlases`), else each OBJ writes its own."""
    if mesh.textured:
        return _write_textured_obj(path, mesh, normals, warn, atlases)
    V = np.asarray(mesh.vertices)
    cols = [V]
    fmt = "v %.9g %.9g %.9g"
    if mesh.albedo is not None:
        cols.append(np.asarray(mesh.albedo, np.float64))
        fmt += " %.4f %.4f %.4f"
    lines = [f"# meshprep: {mesh.n_verts} vertices, {mesh.n_faces} triangles"]
    body = "\n".join(fmt % tuple(row) for row in np.hstack(cols))
    parts = ["\n".join(lines), body]
    F = np.asarray(mesh.faces) + 1
    if normals is not None:
        parts.append("\n".join("vn %.6f %.6f %.6f" % tuple(n) for n in np.asarray(normals)))
        parts.append("\n".join("f %d//%d %d//%d %d//%d" % (a, a, b, b, c, c) for a, b, c in F))
    else:
        parts.append("\n".join("f %d %d %d" % tuple(f) for f in F))
    with atomic_path(path) as tmp:
        tmp.write_text("\n".join(parts) + "\n")
