"""Texture atlases for the synthetic scene, as the seed's data had them: the temple's two
short (east and west) facades carry an albedo atlas per chunk — procedural Pentelic marble,
one texel per ``texel_m`` of the facade plane —, the ground one atlas of limestone, rock and
scrub over its extent; everything else keeps its vertex colour.

Texture coordinates are a planar projection (the facade's y-z plane, the ground's x-y plane),
as an atlas projected from photographs is; a chunk's facade faces get their own copies of
the vertices they share with its other faces (the same positions: a UV seam, no crack).
"""

import numpy as np

from meshprep.core.mesh import Mesh
from meshprep.core.texture import Texture, vertex_albedo
from meshprep.synthetic.noise import fbm
from meshprep.synthetic.temple import DIM, facade_mask, marble_colour

#: the largest atlas side [texels]
MAX_SIDE = 4096


def linear_to_srgb8(x):
    """uint8 sRGB codes of linear values in [0, 1]."""
    x = np.clip(np.asarray(x, np.float64), 0.0, 1.0)
    s = np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(np.maximum(x, 0.0031308), 1 / 2.4) - 0.055)
    return np.clip(np.rint(s * 255.0), 0, 255).astype(np.uint8)


def _planar(P, axes, texel_m):
    """Texture coordinates of points ``P`` projected on ``axes`` (two of x, y, z) and the
    atlas's (origin, texel size, (W, H)) covering them, one texel per ``texel_m`` at most
    (coarser where the atlas would pass MAX_SIDE)."""
    Q = P[:, axes]
    lo = Q.min(axis=0) - texel_m
    extent = Q.max(axis=0) + texel_m - lo
    texel = max(texel_m, float(extent.max()) / MAX_SIDE)
    size = np.maximum(np.ceil(extent / texel).astype(int), 2)
    uv = (Q - lo) / (size * texel)
    return uv, lo, texel, size


def _texel_points(lo, texel, size):
    """(H, W, 2) coordinates of the texel centres, row 0 the top of the image (v = 1)."""
    W, H = int(size[0]), int(size[1])
    a = lo[0] + (np.arange(W) + 0.5) * texel
    b = lo[1] + (H - 1 - np.arange(H) + 0.5) * texel
    A, B = np.meshgrid(a, b)
    return np.stack([A, B], axis=-1)


def texture_facades(chunk, texel_m, seed, name):
    """``chunk`` (a Mesh of the temple) with its facade faces textured: their own vertex
    copies, planar UVs on the facade, one marble atlas; the chunk unchanged where it holds no
    facade face."""
    V, F = chunk.vertices, chunk.faces
    on = facade_mask(V)[F].all(axis=1)
    if not on.any():
        return chunk
    used_on = np.unique(F[on])
    used_off = np.unique(F[~on]) if (~on).any() else np.zeros(0, np.int64)
    shared = np.intersect1d(used_on, used_off)
    copy = np.full(len(V), -1, np.int64)
    copy[shared] = len(V) + np.arange(len(shared))
    F2 = F.copy()
    sub = F2[on]
    sub = np.where(copy[sub] >= 0, copy[sub], sub)
    F2[on] = sub
    V2 = np.vstack([V, V[shared]])
    A2 = np.vstack([chunk.albedo, chunk.albedo[shared]]) if chunk.albedo is not None else None
    textured = np.unique(F2[on])
    P = V2[textured]
    uv = np.zeros((len(V2), 2), np.float32)
    material = np.full(len(V2), -1, np.int32)
    uv_t, lo, texel, size = _planar(P, [1, 2], texel_m)
    uv[textured] = uv_t
    material[textured] = 0
    # the atlas: marble evaluated on the facade plane (x at the facade's mean), texel noise
    yz = _texel_points(lo, texel, size).reshape(-1, 2)
    x = np.full((len(yz), 1), float(P[:, 0].mean()))
    colour = marble_colour(np.hstack([x, yz]))
    rng = np.random.default_rng(seed)
    colour *= (1 + 0.03 * rng.standard_normal(len(colour)))[:, None]
    image = linear_to_srgb8(colour).reshape(int(size[1]), int(size[0]), 3)
    out = Mesh(V2, F2, A2, chunk.name, dict(chunk.meta), uv=uv, material=material,
               textures=[Texture(name, image)])
    out.albedo = vertex_albedo(out)
    return out


def texture_ground(ground, texel_m, seed, name="ground atlas"):
    """The ground with one planar (x-y) atlas over its extent: its vertex colour's pattern
    (limestone, ochre rock, scrub) interpolated to the texels, with finer variation added."""
    from scipy.interpolate import LinearNDInterpolator, RegularGridInterpolator

    V = ground.vertices
    uv, lo, texel, size = _planar(V, [0, 1], texel_m)
    xy = _texel_points(lo, texel, size).reshape(-1, 2)
    albedo = ground.albedo if ground.albedo is not None else np.full((len(V), 3), 0.4)
    xs, ys = np.unique(V[:, 0]), np.unique(V[:, 1])
    if len(xs) * len(ys) == len(V):  # the synthetic ground: a (graded) grid, x-major
        order = np.lexsort((V[:, 1], V[:, 0]))
        grid = albedo[order].reshape(len(xs), len(ys), 3)
        base = RegularGridInterpolator((xs, ys), grid, bounds_error=False, fill_value=None)
    else:
        base = LinearNDInterpolator(V[:, :2], albedo)
    colour = np.nan_to_num(base(xy), nan=0.4)
    detail = fbm(xy / 1.5, seed=seed + 31, octaves=3)[:, None]
    colour = colour * (1 + 0.15 * detail)
    image = linear_to_srgb8(colour).reshape(int(size[1]), int(size[0]), 3)
    out = Mesh(V, ground.faces, ground.albedo, ground.name, dict(ground.meta), uv=uv,
               material=np.zeros(len(V), np.int32), textures=[Texture(name, image)])
    out.albedo = vertex_albedo(out)
    return out


def facade_extent():
    """(y, z) extent of a facade [m]: what one texel size costs in atlas texels."""
    x0, y0, x1, y1 = DIM.footprint
    return (y1 - y0, DIM.apex)
