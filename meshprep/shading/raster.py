"""Headless float rasterisation of per-vertex values through a window (moderngl, EGL)."""

import numpy as np


def render_vertex_values(vertices, faces, values, window, eye, size, near=0.05, far=5000.0, cull=False):
    """Float32 image (H, W, 3) of per-vertex ``values`` (n_verts, 3), interpolated across
    faces, seen from ``eye`` through ``window`` with its off-axis projection; and the
    (H, W) bool coverage. Row 0 is the top. Vertices are shifted to the eye before the
    float32 conversion (georeferenced scenes keep their precision). ``cull``: back faces
    (clockwise seen from the eye) are not drawn, as the runtime draws them."""
    import moderngl

    ctx = moderngl.create_standalone_context(backend="egl")
    try:
        prog = ctx.program(vertex_shader="""
            #version 330
            uniform mat4 mvp;
            in vec3 in_pos; in vec3 in_val;
            out vec3 val;
            void main() { gl_Position = mvp * vec4(in_pos, 1.0); val = in_val; }""",
                           fragment_shader="""
            #version 330
            in vec3 val; out vec4 colour;
            void main() { colour = vec4(val, 1.0); }""")
        eye = np.asarray(eye, np.float64)
        P, V = window.off_axis_projection(eye, near=near, far=far)
        shift = np.eye(4)
        shift[:3, 3] = eye
        prog["mvp"].write((P @ V @ shift).T.astype("f4").tobytes())
        pos = (np.asarray(vertices, np.float64) - eye).astype("f4")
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
    from .evaluate import radiance

    w = np.asarray(buffer["mask"], np.float32)[:, c.word]
    q = np.floor(w / np.float32(c.divisor))
    bit = q - np.float32(2.0) * np.floor(q / np.float32(2.0))
    ones = np.ones((len(w), 3))
    return c.exposure * radiance(ones, buffer["normal"], bit, buffer["transfer"], c.sun_direction, c.sun_rgb, c.sky_sh)


def render_package(package, c, window, eye, size):
    """uint8 (H, W, 3) sRGB and (H, W) bool coverage: a baked package shaded on the CPU —
    the light per vertex from the numpy evaluator, interpolated across faces; where a buffer
    is textured, its atlas read per pixel bilinearly (texels decoded from sRGB first) and
    multiplied in, then clamped and encoded: the same equation as the GLSL runtime's
    fragment shader, evaluated by other code. Depth is resolved across buffers by one float
    raster of every buffer's light, texture coordinates and buffer index."""
    from meshprep.texture import bilinear, SRGB_TO_LINEAR

    from .evaluate import srgb

    verts, faces, light, extra, off = [], [], [], [], 0
    for k, b in enumerate(package.buffers):
        n = len(b["position"])
        lit = vertex_light(b, c)
        if b.get("texture") is None:
            lit = lit * np.asarray(b["albedo"], np.float64)
            tc = np.zeros((n, 2))
        else:
            tc = np.asarray(b["texcoord"], np.float64)
        verts.append(np.asarray(b["position"], np.float64))
        faces.append(np.asarray(b["indices"]) + off)
        light.append(lit)
        extra.append(np.hstack([tc, np.full((n, 1), k + 0.5)]))
        off += n
    V, F = np.concatenate(verts), np.concatenate(faces)
    L, cover = render_vertex_values(V, F, np.concatenate(light), window, eye, size, far=20000.0, cull=True)
    X, _ = render_vertex_values(V, F, np.concatenate(extra), window, eye, size, far=20000.0, cull=True)
    out = np.clip(L.astype(np.float64), 0.0, 1.0e30)
    which = np.floor(X[..., 2]).astype(int)
    for k, b in enumerate(package.buffers):
        tex = b.get("texture")
        sel = cover & (which == k)
        if tex is None or not sel.any():
            continue
        uv = X[sel][:, :2].astype(np.float64)
        albedo = bilinear(tex.image, np.stack([uv[:, 0], 1.0 - uv[:, 1]], axis=1), SRGB_TO_LINEAR) * tex.factor
        out[sel] = out[sel] * albedo
    colour = (srgb(np.clip(out, 0.0, 1.0)) * 255 + 0.5).astype(np.uint8)
    colour[~cover] = 0
    return colour, cover


def tone_map(radiance, stops):
    """uint8 sRGB of linear ``radiance`` x 2**stops, clamped (the shader's last step)."""
    from .evaluate import display

    return (display(radiance, stops) * 255 + 0.5).astype(np.uint8)
