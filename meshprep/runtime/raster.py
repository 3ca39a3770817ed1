"""Headless float rasterisation of per-vertex values through a window (moderngl, EGL)."""

import numpy as np


def render_vertex_values(vertices, faces, values, window, eye, size, near=0.05, far=5000.0, cull=False, origin=None,
                         flat=False):
    """Float32 image (H, W, 3) of per-vertex ``values`` (n_verts, 3), interpolated across
    faces, seen from ``eye`` through ``window`` with its off-axis projection; and the
    (H, W) bool coverage. Row 0 is the top. Vertices are shifted to the eye before the
    float32 conversion (georeferenced scenes keep their precision; ``origin`` shifts them
    to another point instead: the runtime's, to rasterise the very same float32 triangles).
    ``cull``: back faces (clockwise seen from the eye) are not drawn, as the runtime draws them.
    ``flat``: each face takes its last corner's values, not interpolated (exact: an index)."""
    import moderngl

    ctx = moderngl.create_standalone_context(backend="egl")
    try:
        qualifier = "flat " if flat else ""
        prog = ctx.program(vertex_shader=f"""
            #version 330
            uniform mat4 mvp;
            in vec3 in_pos; in vec3 in_val;
            {qualifier}out vec3 val;
            void main() {{ gl_Position = mvp * vec4(in_pos, 1.0); val = in_val; }}""",
                           fragment_shader=f"""
            #version 330
            {qualifier}in vec3 val; out vec4 colour;
            void main() {{ colour = vec4(val, 1.0); }}""")
        eye = np.asarray(eye, np.float64)
        P, V = window.off_axis_projection(eye, near=near, far=far)
        origin = eye if origin is None else np.asarray(origin, np.float64)
        shift = np.eye(4)
        shift[:3, 3] = origin
        prog["mvp"].write((P @ V @ shift).T.astype("f4").tobytes())
        pos = (np.asarray(vertices, np.float64) - origin).astype("f4")
        vbo = ctx.buffer(np.hstack([pos, np.asarray(values, np.float64).astype("f4")]).tobytes())
        ibo = ctx.buffer(np.asarray(faces).astype("i4").tobytes())
        vao = ctx.vertex_array(prog, [(vbo, "3f 3f", "in_pos", "in_val")], ibo)
        fbo = ctx.framebuffer(color_attachments=[ctx.texture(size, 4, dtype="f4")],
                              depth_attachment=ctx.depth_renderbuffer(size))
        fbo.use()
        ctx.enable(moderngl.DEPTH_TEST | (moderngl.CULL_FACE if cull else 0))
        ctx.front_face = "ccw"
        ctx.clear(0.0, 0.0, 0.0, 0.0)
        vao.render()
        data = np.frombuffer(fbo.read(components=4, dtype="f4"), "f4").reshape(size[1], size[0], 4)[::-1]
        return data[..., :3].copy(), data[..., 3] > 0.5
    finally:
        ctx.release()


def vertex_light(buffer, c):
    """(n, 3) float64: a package buffer's exposed linear light per vertex, before the albedo —
    2**stops/π · (bit · E_sun · max(0, n·l) + Σ T_i S_i), the numpy evaluator's equation."""
    from meshprep.runtime.evaluate import bounce_light, radiance, shadow_state

    bit = shadow_state(buffer["mask"], buffer.get("times"), c, buffer.get("soft"))  # the bit, a share, between steps
    ones = np.ones((len(bit), 3))
    return c.exposure * radiance(ones, buffer["normal"], bit, buffer["transfer"], c.sun_direction, c.sun_rgb, c.sky_sh,
                                 bounce_light(buffer.get("bounce"), c))


def render_package(package, c, window, eye, size):
    """uint8 (H, W, 3) sRGB and (H, W) bool coverage: a baked package shaded on the CPU —
    the light per vertex from the numpy evaluator, interpolated across faces; where a buffer
    is textured, its atlas read per pixel trilinearly (texels decoded from sRGB first, the mip
    level from the pixel's footprint) and multiplied in, then clamped and encoded: the same
    equation as the GLSL runtime's fragment shader, evaluated by other code."""
    from meshprep.runtime.evaluate import srgb

    parts = []
    for b in package.buffers:
        lit = vertex_light(b, c)
        if b.get("texture") is None:  # the seed's vertex shader: the display colour per vertex, interpolated
            colour = srgb(np.clip(lit * np.asarray(b["albedo"], np.float64), 0.0, 1.0))
            parts.append((b["position"], b["indices"], colour, None, None, True))
        else:
            parts.append((b["position"], b["indices"], lit, b["texture"], b["texcoord"]))
    return render_parts(parts, window, eye, size, mip=True)


def render_albedo(mesh, window, eye, size, mip=True):
    """uint8 (H, W, 3) sRGB of ``mesh``'s albedo alone (no light) seen through ``window``,
    and the (H, W) coverage: its atlases read per pixel where it is textured, its vertex
    albedo elsewhere — what the albedo error of lod and cull is measured on. ``mip``: the
    atlases filtered trilinearly (the mip level from each pixel's footprint in texels), so
    that two renders differ by what the meshes change, not by the aliasing of a minified
    atlas."""
    from meshprep.core.colour import DEFAULT_ALBEDO

    fm = mesh.face_material()
    parts = []
    for k in np.unique(fm):
        sub, _, _ = mesh.submesh(fm == k)
        if k < 0:
            albedo = sub.albedo if sub.albedo is not None else np.full((sub.n_verts, 3), DEFAULT_ALBEDO)
            parts.append((sub.vertices, sub.faces, albedo, None, None))
        else:
            tc = np.stack([sub.uv[:, 0], 1.0 - sub.uv[:, 1]], axis=1)
            parts.append((sub.vertices, sub.faces, np.ones((sub.n_verts, 3)), mesh.textures[k], tc))
    return render_parts(parts, window, eye, size, mip=mip)


def render_parts(parts, window, eye, size, mip=False):
    """uint8 (H, W, 3) sRGB and (H, W) coverage of ``parts``, each ``(positions, faces,
    light (n, 3) linear, texture or None, texcoord (n, 2) v-down or None[, encoded])``: the
    light interpolated, times the atlas read bilinearly per pixel, clamped, sRGB — or, where
    ``encoded``, the values are display colours already, interpolated as they are. Back faces are
    not drawn; depth is resolved across parts by one float raster of every part's light
    and one of its texture coordinates and part index. ``mip``: trilinear filtering, the
    level from the pixel's footprint (the longer screen-space derivative of the texel
    coordinates, of the pixel's own triangle), as a GPU's mipmapped sampler chooses it."""
    from meshprep.core.texture import SRGB_TO_LINEAR, bilinear
    from meshprep.runtime.evaluate import srgb

    verts, faces, light, extra, off = [], [], [], [], 0
    for k, (pos, idx, lit, tex, tc, *_) in enumerate(parts):
        n = len(pos)
        tc = np.zeros((n, 2)) if tc is None else np.asarray(tc, np.float64)
        verts.append(np.asarray(pos, np.float64))
        faces.append(np.asarray(idx) + off)
        light.append(np.asarray(lit, np.float64))
        extra.append(np.hstack([tc, np.full((n, 1), k + 0.5)]))
        off += n
    V, F = np.concatenate(verts), np.concatenate(faces)
    origin = 0.5 * (V.min(axis=0) + V.max(axis=0))  # the runtime's (Renderer): the same float32 triangles
    kw = {"near": 0.05, "far": 20000.0, "cull": True, "origin": origin}
    L, cover = render_vertex_values(V, F, np.concatenate(light), window, eye, size, **kw)
    X, _ = render_vertex_values(V, F, np.concatenate(extra), window, eye, size, **kw)
    if mip:  # each pixel's texture-coordinate derivatives, from its own triangle (as a GPU's are)
        TC = np.concatenate([e[:, :2] for e in extra])
        duv = _uv_derivatives(V, F, TC, _face_ids(V, F, window, eye, size, kw), window, eye, size, origin)
    out = np.maximum(L.astype(np.float64), 0.0)
    which = np.floor(X[..., 2]).astype(int)
    encoded = np.zeros(L.shape[:2], bool)
    for k, part in enumerate(parts):
        if len(part) > 5 and part[5]:
            encoded |= cover & (which == k)
    for k, (_, _, _, tex, _, *_) in enumerate(parts):
        sel = cover & (which == k)
        if tex is None or not sel.any():
            continue
        uv = X[sel][:, :2].astype(np.float64)
        vup = np.stack([uv[:, 0], 1.0 - uv[:, 1]], axis=1)
        if mip:
            albedo = _trilinear(tex, vup, _footprint(duv, tex.size)[sel])
        else:
            albedo = bilinear(tex.image, vup, SRGB_TO_LINEAR) * tex.factor
        out[sel] = out[sel] * albedo
    shown = srgb(np.clip(out, 0.0, 1.0))
    shown[encoded] = np.clip(out[encoded], 0.0, 1.0)
    colour = (shown * 255 + 0.5).astype(np.uint8)
    colour[~cover] = 0
    return colour, cover


def _face_ids(V, F, window, eye, size, kw):
    """(H, W) int: the face drawn at each pixel, -1 where none (every face rasterised with its
    index, not interpolated: exact in float32 below 2**24 faces)."""
    corners = np.asarray(V, np.float64)[np.asarray(F)].reshape(-1, 3)
    ids = np.zeros((len(corners), 3))
    ids[:, 0] = np.repeat(np.arange(len(F), dtype=np.float64), 3)
    img, cover = render_vertex_values(corners, np.arange(len(corners)).reshape(-1, 3), ids, window, eye, size, flat=True,
                                      **kw)
    return np.where(cover, np.rint(img[..., 0]).astype(np.int64), -1)


def _uv_derivatives(V, F, TC, face, window, eye, size, origin):
    """(H, W, 2, 2) float64: at each pixel, the derivatives of the texture coordinates ``TC``
    (per vertex) across and down the image, d(u, v)/dx and d(u, v)/dy, of the pixel's own
    triangle ``face`` (per pixel), perspective-correct, at the pixel's centre — what a GPU's
    derivatives of an interpolated attribute measure, without crossing to a neighbouring
    triangle (whose coordinates may lie in another chart of the atlas). Zero where no face."""
    W, H = size
    P, view = window.off_axis_projection(np.asarray(eye, np.float64), near=0.05, far=20000.0)
    shift = np.eye(4)
    shift[:3, 3] = origin
    M = P @ view @ shift
    out = np.zeros((H, W, 2, 2))
    ys, xs = np.nonzero(face >= 0)
    if not len(ys):
        return out
    tri = np.asarray(F)[face[ys, xs]]
    pos = np.hstack([np.asarray(V, np.float64) - origin, np.ones((len(V), 1))])
    clip = (pos[tri.reshape(-1)] @ M.T).reshape(-1, 3, 4)
    q = 1.0 / clip[..., 3]  # 1/w per corner
    sx = (clip[..., 0] * q + 1.0) * 0.5 * W
    sy = (1.0 - clip[..., 1] * q) * 0.5 * H  # image rows run down
    t = np.asarray(TC, np.float64)[tri.reshape(-1)].reshape(-1, 3, 2)
    e1x, e1y = sx[:, 1] - sx[:, 0], sy[:, 1] - sy[:, 0]
    e2x, e2y = sx[:, 2] - sx[:, 0], sy[:, 2] - sy[:, 0]
    det = e1x * e2y - e1y * e2x
    det = np.where(np.abs(det) > 1e-12, det, 1e-12)
    px, py = xs + 0.5 - sx[:, 0], ys + 0.5 - sy[:, 0]
    b1 = (px * e2y - py * e2x) / det
    b2 = (py * e1x - px * e1y) / det
    b = np.stack([1.0 - b1 - b2, b1, b2], axis=1)  # screen-space barycentrics
    gx = np.stack([(e1y - e2y) / det, e2y / det, -e1y / det], axis=1)  # their derivatives across
    gy = np.stack([(e2x - e1x) / det, -e2x / det, e1x / det], axis=1)  # and down
    A = np.einsum("ni,ni,nic->nc", b, q, t)
    B = np.einsum("ni,ni->n", b, q)
    for k, g in enumerate((gx, gy)):
        dA = np.einsum("ni,ni,nic->nc", g, q, t)
        dB = np.einsum("ni,ni->n", g, q)
        out[ys, xs, k] = (dA * B[:, None] - A * dB[:, None]) / (B * B)[:, None]
    return out


def _footprint(duv, size):
    """(H, W) texels per pixel: the longer of the texel-coordinate steps across and down
    (``duv`` from :func:`_uv_derivatives`, in an atlas of ``size`` (W, H) texels)."""
    T = duv * np.asarray(size, np.float64)
    return np.maximum(np.linalg.norm(T[..., 0, :], axis=-1), np.linalg.norm(T[..., 1, :], axis=-1))


def _trilinear(texture, uv, texels):
    """(n, 3) linear albedo: ``texture`` at ``uv`` (v up) between the two mip levels around
    log2 of ``texels`` (n,) per pixel, each read bilinearly; a level's texels rounded to the
    atlas's 8 bits of sRGB, as a GPU stores its mip chain."""
    from meshprep.core.texture import bilinear, sample

    from meshprep.core.texture import SRGB_TO_LINEAR
    from meshprep.runtime.evaluate import srgb

    f = np.asarray(texture.factor, np.float64)
    f = np.where(f > 0, f, 1.0)
    # each level stored as a GPU stores it, in the atlas's format: 8-bit sRGB
    levels = [SRGB_TO_LINEAR[np.round(srgb(np.clip(x / f, 0.0, 1.0)) * 255).astype(np.uint8)] * f
              for x in texture.levels()]
    lam = np.clip(np.log2(np.maximum(texels, 1.0)), 0.0, len(levels))
    lo = np.floor(lam).astype(int)
    out = np.zeros((len(uv), 3))

    def read(k, sel):
        return sample(texture, uv[sel]) if k == 0 else bilinear(levels[k - 1], uv[sel])

    for k in np.unique(lo):
        sel = lo == k
        t = (lam[sel] - k)[:, None]
        a = read(k, sel)
        b = read(min(k + 1, len(levels)), sel) if k < len(levels) else a
        out[sel] = (1 - t) * a + t * b
    return out.astype(np.float32)


def tone_map(radiance, stops):
    """uint8 sRGB of linear ``radiance`` x 2**stops, clamped (the shader's last step)."""
    from meshprep.runtime.evaluate import display

    return (display(radiance, stops) * 255 + 0.5).astype(np.uint8)
