"""Headless float rasterisation of per-vertex values through a window (moderngl, EGL)."""

import numpy as np


def render_vertex_values(vertices, faces, values, window, eye, size, near=0.05, far=5000.0):
    """Float32 image (H, W, 3) of per-vertex ``values`` (n_verts, 3), interpolated across
    faces, seen from ``eye`` through ``window`` with its off-axis projection; and the
    (H, W) bool coverage. Row 0 is the top. Vertices are shifted to the eye before the
    float32 conversion (georeferenced scenes keep their precision)."""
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
        ctx.enable(moderngl.DEPTH_TEST)
        ctx.clear(0.0, 0.0, 0.0, 0.0)
        vao.render()
        data = np.frombuffer(fbo.read(components=4, dtype="f4"), "f4").reshape(size[1], size[0], 4)[::-1]
        return data[..., :3].copy(), data[..., 3] > 0.5
    finally:
        ctx.release()


def tone_map(radiance, stops):
    """uint8 sRGB of linear ``radiance`` x 2**stops, clamped (the shader's last step)."""
    from .evaluate import display

    return (display(radiance, stops) * 255 + 0.5).astype(np.uint8)
