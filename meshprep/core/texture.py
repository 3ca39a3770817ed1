"""Texture atlases: the albedo of a textured scan, kept as the image it came in.

A :class:`Texture` holds one atlas (8-bit sRGB, row 0 the top of the image) and the linear
base-colour factor it is multiplied by (glTF's ``baseColorFactor``; 1 elsewhere). Texture
coordinates follow the OBJ/PLY convention (v up, (0, 0) the image's bottom-left corner;
trimesh turns glTF's v-down coordinates this way when it reads them) and wrap: values outside
[0, 1] repeat the atlas, as glTF's default sampler does.

Sampling decodes each texel from sRGB before filtering (what an sRGB texture does on the
GPU), so the CPU's bilinear lookup and the fragment shader's agree. A vertex's albedo for
the interreflections and for untextured renderers is the mean albedo of the texels around it:
the atlas's box-filtered mip level whose texel is about the size of the vertex's footprint,
read bilinearly (:func:`vertex_albedo`).
"""

import hashlib
import io
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

#: 8-bit sRGB code -> linear value, IEC 61966-2-1
SRGB_TO_LINEAR = np.where(np.arange(256) / 255.0 <= 0.04045, np.arange(256) / 255.0 / 12.92,
                          ((np.arange(256) / 255.0 + 0.055) / 1.055) ** 2.4).astype(np.float32)
SRGB_TO_LINEAR.setflags(write=False)


@dataclass(eq=False)
class Texture:
    """One albedo atlas.

    name : str — where it came from, for messages (the image's path, or the mesh file and
        the image's index for an embedded one)
    image : (H, W, 3) uint8 — sRGB, row 0 the top
    factor : (3,) float32 — linear multiplier (glTF ``baseColorFactor``)
    encoded : bytes or None — the image file's own bytes (JPEG or PNG), written unchanged
        where the atlas is written again; None: encoded as PNG when needed
    mime : str — ``image/jpeg`` or ``image/png``
    metallic, roughness : float — the material's glTF ``metallicFactor`` and
        ``roughnessFactor``, kept through every stage into baked.glb's material (meshprep's
        shading is diffuse: they are not drawn, and the reader says so for a metallic one)
    """

    name: str
    image: np.ndarray
    factor: np.ndarray = field(default_factory=lambda: np.ones(3, np.float32))
    encoded: bytes | None = None
    mime: str = "image/png"
    metallic: float = 0.0
    roughness: float = 1.0

    def __post_init__(self):
        img = np.asarray(self.image)
        if img.ndim == 2:
            img = np.repeat(img[..., None], 3, axis=2)
        self.image = np.ascontiguousarray(img[..., :3], np.uint8)
        self.factor = np.asarray(self.factor, np.float32).reshape(3)
        self.metallic, self.roughness = float(self.metallic), float(self.roughness)

    @property
    def size(self):
        """(width, height) in texels."""
        return int(self.image.shape[1]), int(self.image.shape[0])

    def key(self):
        """A digest of the image and factor: the same atlas read twice is one texture."""
        h = hashlib.sha1(self.image.tobytes())
        h.update(self.factor.tobytes())
        if (self.metallic, self.roughness) != (0.0, 1.0):  # a material of its own
            h.update(np.array([self.metallic, self.roughness], np.float64).tobytes())
        return h.hexdigest()

    def image_bytes(self):
        """(bytes, mime): the atlas as an image file — its own bytes where it came from one."""
        if self.encoded is not None:
            return self.encoded, self.mime
        from PIL import Image

        buf = io.BytesIO()
        Image.fromarray(self.image).save(buf, format="PNG")
        self.encoded, self.mime = buf.getvalue(), "image/png"  # encoded once
        return self.encoded, self.mime

    def levels(self):
        """The box-filtered mip chain of the linear atlas (times the factor), from level 1
        (half size) down to one texel: a list of float32 (H_k, W_k, 3). Level 0 is the atlas
        itself, read through the sRGB table (:func:`sample`). Built on each call (level 1 of
        a 4096² atlas is 50 MB): callers keep it while they need it."""
        img = self.image
        h, w = (img.shape[0] // 2) * 2, (img.shape[1] // 2) * 2
        if h == 0 or w == 0:
            return []
        a = img[:h, :w]
        first = 0.25 * (SRGB_TO_LINEAR[a[0::2, 0::2]] + SRGB_TO_LINEAR[a[1::2, 0::2]]
                        + SRGB_TO_LINEAR[a[0::2, 1::2]] + SRGB_TO_LINEAR[a[1::2, 1::2]]) * self.factor
        levels = [first.astype(np.float32)]
        while min(levels[-1].shape[:2]) > 1:
            a = levels[-1]
            h, w = (a.shape[0] // 2) * 2, (a.shape[1] // 2) * 2
            a = a[:h, :w]
            levels.append(0.25 * (a[0::2, 0::2] + a[1::2, 0::2] + a[0::2, 1::2] + a[1::2, 1::2]))
        return levels


def bilinear(image, uv, table=None):
    """(n, 3) float32: ``image`` (H, W, 3) read at texture coordinates ``uv`` (n, 2) (v up,
    wrapping), bilinearly between texel centres — where ``table`` is given, each texel is
    decoded through it (uint8 image -> linear) before the weights apply."""
    uv = np.asarray(uv, np.float64)
    H, W = image.shape[:2]
    x = uv[:, 0] * W - 0.5
    y = (1.0 - uv[:, 1]) * H - 0.5
    x0, y0 = np.floor(x), np.floor(y)
    fx, fy = (x - x0)[:, None], (y - y0)[:, None]
    x0 = x0.astype(np.int64) % W
    y0 = y0.astype(np.int64) % H
    x1, y1 = (x0 + 1) % W, (y0 + 1) % H

    def tap(r, c):
        t = image[r, c]
        return table[t] if table is not None else t.astype(np.float64)

    out = ((1 - fx) * (1 - fy) * tap(y0, x0) + fx * (1 - fy) * tap(y0, x1)
           + (1 - fx) * fy * tap(y1, x0) + fx * fy * tap(y1, x1))
    return out.astype(np.float32)


def sample(texture, uv):
    """(n, 3) float32 linear albedo of ``texture`` at ``uv`` (n, 2): bilinear, each texel
    decoded from sRGB first, times the factor — what the fragment shader computes."""
    return bilinear(texture.image, uv, SRGB_TO_LINEAR) * texture.factor


def footprint_texels(uv, faces, size):
    """(n_verts,) float64: each vertex's footprint in texels — the mean length, in texels
    of an atlas ``size`` (W, H), of the edges of the faces around it in texture space."""
    uv = np.asarray(uv, np.float64) * np.asarray(size, np.float64)
    F = np.asarray(faces, np.int64)
    total = np.zeros(len(uv))
    count = np.zeros(len(uv))
    for a, b in ((0, 1), (1, 2), (2, 0)):
        length = np.linalg.norm(uv[F[:, a]] - uv[F[:, b]], axis=1)
        for c in (a, b):
            np.add.at(total, F[:, c], length)
            np.add.at(count, F[:, c], 1.0)
    return np.where(count > 0, total / np.maximum(count, 1), 1.0)


def mean_albedo(texture, uv, texels, levels=None):
    """(n, 3) float32: the mean linear albedo of the texels around ``uv`` (n, 2), over a
    footprint of ``texels`` (n,) texels across: the mip level whose texel is that wide
    (box filtered from the atlas in linear values), read bilinearly; below two texels the
    atlas itself (:func:`sample`). ``levels``: :meth:`Texture.levels`, where the caller has it."""
    uv = np.asarray(uv, np.float64)
    level = np.floor(np.log2(np.maximum(np.asarray(texels, np.float64), 1.0))).astype(int)
    out = np.empty((len(uv), 3), np.float32)
    if (level > 0).any() and levels is None:
        levels = texture.levels()
    level = np.clip(level, 0, len(levels or []))
    for k in np.unique(level):
        sel = level == k
        out[sel] = sample(texture, uv[sel]) if k == 0 else bilinear(levels[k - 1], uv[sel])
    return out


def vertex_albedo(mesh):
    """(n_verts, 3) float32: ``mesh.albedo`` with every textured vertex's colour replaced by
    the mean albedo of its texels (:func:`mean_albedo` over :func:`footprint_texels`); the
    albedo unchanged where the mesh has no texture."""
    from meshprep.core.colour import DEFAULT_ALBEDO

    base = mesh.albedo if mesh.albedo is not None else np.full((mesh.n_verts, 3), DEFAULT_ALBEDO, np.float32)
    if mesh.uv is None or not mesh.textures:
        return np.asarray(base, np.float32)
    out = np.array(base, np.float32)
    for k, tex in enumerate(mesh.textures):
        sel = np.flatnonzero(mesh.material == k)
        if not len(sel):
            continue
        faces = mesh.faces[(mesh.material[mesh.faces[:, 0]] == k)]
        texels = footprint_texels(mesh.uv, faces, tex.size)[sel]
        out[sel] = mean_albedo(tex, mesh.uv[sel], texels)
    return np.clip(out, 0.0, 1.0)


def read_image(path, name=None):
    """A :class:`Texture` from an image file (JPEG, PNG, ...); raises :class:`MeshError`
    naming the file where it is missing or does not decode."""
    from meshprep.infra.errors import MeshError

    from meshprep.infra.guard import not_a_file

    path = Path(path)
    label = name or str(path)
    why = not_a_file(path)
    if why is not None:
        raise MeshError(f"{label}: the texture atlas {path} {why}; put the image beside the mesh "
                        "or fix the name its material gives")
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise MeshError(f"{label}: the texture atlas {path} is not readable ({exc.strerror})") from None
    return texture_from_bytes(data, label, str(path))


def texture_from_bytes(data, label, name, factor=None):
    """A :class:`Texture` from an encoded image ``data`` (bytes); ``label`` names it in a
    :class:`MeshError` where it does not decode."""
    from PIL import Image

    from meshprep.infra.claims import check_pixels
    from meshprep.infra.errors import InputError, MeshError

    if not len(data):
        raise MeshError(f"{label}: the texture atlas {name} is empty (0 bytes)")
    try:
        with Image.open(io.BytesIO(data)) as im:
            size, fmt = im.size, (im.format or "").upper()
            check_pixels(name, size[0], size[1], "texture atlas")
            arr = np.asarray(im.convert("RGB"))
    except InputError:
        raise
    except Exception as exc:  # PIL raises many types for a corrupt image
        reason = "not an image format meshprep reads" if "BytesIO" in str(exc) else str(exc)  # no object address
        raise MeshError(f"{label}: the texture atlas {name} does not decode as an image ({reason})") from None
    mime = {"JPEG": "image/jpeg", "PNG": "image/png"}.get(fmt)
    return Texture(name, arr, np.ones(3) if factor is None else factor, data if mime else None, mime or "image/png")
