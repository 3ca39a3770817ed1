"""The sun's shadow per pixel at runtime: a depth map drawn from the sun's current direction
and read with percentage-closer soft shadows filtered to the sun's disc (the fragment
shaders' ``sun_share``, :mod:`meshprep.runtime.shaders`), and the CPU reference it is tested
against — rays a pixel toward points of the sun's disc, through Embree.

The 2006 system stored one shadow bit per vertex and step because its GPUs could do no
better; a shadow map follows the pixels and the sun continuously. The baked state stays the
fallback: where a pixel lies outside the map, and (by default) where every corner of its face
is shadowed in the bake — by a caster that cull removed from the package, which no map drawn
from the package can hold.

The map's frame is orthographic along the sun, square, over the light-space box of the
package's box (its 8 corners; the package is what the room sees of the model, so this is the
room's view of it), a texel of margin each side; depth over the same box. Both runtimes
compute it from the same numbers: :func:`light_frame` here, ``lightFrame`` in the web viewer.
"""

import math

import numpy as np

from meshprep.sky.skymodel import SUN_RADIUS_DEG

#: texels along each side of the map both runtimes draw by default
MAP_SIZE = 4096
#: tan of the sun's angular radius (0.2666 deg: a disc 0.533 deg across)
SUN_TAN = math.tan(math.radians(SUN_RADIUS_DEG))
#: the widest filter and blocker search [texels]
MAX_RADIUS = 16.0
#: the runtimes' shadow modes: the shaders' ``shadows`` uniform
MODES = {"baked": 0, "map": 1, "share": 2}


def light_axes(sun_direction):
    """The map's axes (x, y, z) as unit (3,) float64 vectors: z away from the sun (the map's
    depth), x horizontal (perpendicular to up, or to east when the sun is within 25.8 deg of
    the zenith), y = z × x."""
    s = np.asarray(sun_direction, np.float64)
    s = s / np.linalg.norm(s)
    z = -s
    up = np.array([0.0, 0.0, 1.0]) if abs(s[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    x = np.cross(up, z)
    x /= np.linalg.norm(x)
    return x, np.cross(z, x), z


def light_frame(sun_direction, lo, hi, size=MAP_SIZE):
    """The map's frame for a sun toward ``sun_direction`` over the box ``lo``..``hi``
    (origin-relative [m]): dict with ``matrix`` (4, 4) float64 (origin-relative position ->
    clip space, row-major), ``texel`` [m] and ``depth_range`` [m]."""
    x, y, z = light_axes(sun_direction)
    lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
    corners = np.array([[(hi if i & 1 else lo)[0], (hi if i & 2 else lo)[1], (hi if i & 4 else lo)[2]]
                        for i in range(8)])
    px, py, pz = corners @ x, corners @ y, corners @ z
    cx, cy = 0.5 * (px.min() + px.max()), 0.5 * (py.min() + py.max())
    half = 0.5 * max(px.max() - px.min(), py.max() - py.min(), 1e-3) * (1.0 + 2.0 / size)
    pad = 0.01 * (pz.max() - pz.min()) + 0.1
    z0, z1 = pz.min() - pad, pz.max() + pad
    m = np.zeros((4, 4))
    m[0, :3], m[0, 3] = x / half, -cx / half
    m[1, :3], m[1, 3] = y / half, -cy / half
    m[2, :3], m[2, 3] = 2.0 * z / (z1 - z0), -(z0 + z1) / (z1 - z0)
    m[3, 3] = 1.0
    return {"matrix": m, "texel": 2.0 * half / size, "depth_range": z1 - z0}


class SunMap:
    """The sun's depth map of a renderer's vertex buffers (moderngl): drawn again only when
    the sun's direction changes."""

    def __init__(self, ctx, prog, draws, layout, lo, hi, size=MAP_SIZE):
        """``prog``: the depth pass's program (the shaders ``frame_vertex`` and
        ``frame_fragment``: positions through ``mvp``); ``draws``: (vertex buffer, index buffer, index count) each, the
        vertex buffer in ``layout`` (moderngl's format string, position first, floats only);
        ``lo``, ``hi``: the package's box, origin-relative [m]."""
        import moderngl

        self.ctx, self.size, self.lo, self.hi = ctx, int(size), lo, hi
        self.prog = prog
        floats = sum(int(t[:-1]) for t in layout.split())
        fmt = f"3f {4 * (floats - 3)}x"  # the position alone
        self.vaos = [(ctx.vertex_array(self.prog, [(vbo, fmt, "in_pos")], ibo), count) for vbo, ibo, count in draws]
        self.depth = ctx.depth_texture((self.size, self.size))
        self.depth.compare_func = ""  # the depth itself, read texel by texel
        self.depth.filter = (moderngl.NEAREST, moderngl.NEAREST)
        self.depth.repeat_x = self.depth.repeat_y = False
        self.fbo = ctx.framebuffer(depth_attachment=self.depth)
        self._key = None
        self.frame = None

    def update(self, sun_direction):
        """Draw the map for ``sun_direction`` (unless it is the one drawn last): the frame dict."""
        import moderngl

        key = tuple(np.asarray(sun_direction, np.float32).tolist())
        if key == self._key:
            return self.frame
        self.frame = light_frame(sun_direction, self.lo, self.hi, self.size)
        self.fbo.use()
        self.ctx.viewport = (0, 0, self.size, self.size)
        self.ctx.clear(depth=1.0)
        self.ctx.enable(moderngl.DEPTH_TEST)
        self.ctx.disable(moderngl.CULL_FACE)  # both sides: the package is open where cull cut it
        self.prog["mvp"].write(self.frame["matrix"].T.astype("f4").tobytes())
        for vao, count in self.vaos:
            vao.render(moderngl.TRIANGLES, vertices=count)
        self._key = key
        return self.frame

    def uniforms(self, prog, unit, trust_baked=True):
        """The map's uniforms in ``prog`` (its texture bound to ``unit``)."""
        f = self.frame
        self.depth.use(unit)
        prog["shadow_map"].value = unit
        prog["light_mvp"].write(f["matrix"].T.astype("f4").tobytes())
        prog["texel"].value = float(f["texel"])
        prog["depth_range"].value = float(f["depth_range"])
        prog["sun_tan"].value = SUN_TAN
        prog["max_radius"].value = MAX_RADIUS
        prog["map_size"].value = float(self.size)
        prog["trust_baked"].value = 1.0 if trust_baked else 0.0

    def release(self):
        self.fbo.release()
        self.depth.release()


def disc_directions(sun_direction, k):
    """(k, 3) float64 unit directions toward points of the sun's disc (radius
    :data:`~meshprep.sky.skymodel.SUN_RADIUS_DEG`), spread evenly over its area (Vogel's
    spiral, which holds no point of the shaders' own pattern's rotation)."""
    s = np.asarray(sun_direction, np.float64)
    s = s / np.linalg.norm(s)
    x, y, _ = light_axes(s)
    i = np.arange(k) + 0.5
    r = np.sqrt(i / k) * SUN_TAN
    a = i * math.pi * (3.0 - math.sqrt(5.0))
    d = s[None, :] + (r * np.cos(a))[:, None] * x + (r * np.sin(a))[:, None] * y
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def reference_share(package, sun_direction, window, eye, size, samples=64, threads=None, casters=None):
    """The CPU reference of the runtimes' per-pixel sun share: (H, W) float64 — at each pixel
    the model's surface point seen from ``eye`` through ``window`` (rasterised: the package's
    own triangles, back faces culled), the share of ``samples`` rays toward points of the sun's
    disc that no face of the package stops (Embree, robust) — or no face of ``casters`` (a list
    of :class:`~meshprep.core.mesh.Mesh`: the whole model, as the bake's rays saw it) —, NaN
    where no face is drawn; and (H, W) float64 n·l of the pixel's face (its geometric normal),
    NaN where none."""
    from meshprep.core.mesh import Mesh
    from meshprep.core.rays import EmbreeRays
    from meshprep.runtime.raster import _face_ids, render_vertex_values

    V = np.concatenate([np.asarray(b["position"], np.float64) for b in package.buffers])
    offsets = np.cumsum([0] + [len(b["position"]) for b in package.buffers])
    F = np.concatenate([np.asarray(b["indices"], np.int64) + o for b, o in zip(package.buffers, offsets)])
    origin = 0.5 * (V.min(axis=0) + V.max(axis=0))  # the renderer's: the same float32 triangles
    kw = {"near": 0.05, "far": 20000.0, "cull": True, "origin": origin}
    P, cover = render_vertex_values(V, F, V - origin, window, eye, size, **kw)
    face = _face_ids(V, F, window, eye, size, kw)
    cover &= face >= 0
    tri = V[F[face[cover]]]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
    s = np.asarray(sun_direction, np.float64)
    s = s / np.linalg.norm(s)
    cos = n @ s
    n = np.where(cos[:, None] < 0, -n, n)  # offset toward the sun's side
    # the point on its face (the raster's float32 interpolation, pulled onto the plane), lifted a hair
    p = P[cover].astype(np.float64) + origin
    p -= ((p - tri[:, 0]) * n).sum(axis=1, keepdims=True) * n
    scale = max(1.0, float(np.abs(V).max()))
    p += n * (2e-6 * scale + 1e-4)
    dirs = disc_directions(s, samples)
    rays = EmbreeRays([Mesh(V, F)] if casters is None else list(casters), threads=threads)
    try:
        o = np.repeat(p, samples, axis=0)
        d = np.tile(dirs, (len(p), 1))
        free = ~rays.occluded(o, d)
    finally:
        rays.close()
    share = np.full(cover.shape, np.nan)
    share[cover] = free.reshape(-1, samples).mean(axis=1)
    ndl = np.full(cover.shape, np.nan)
    ndl[cover] = cos
    return share, ndl
