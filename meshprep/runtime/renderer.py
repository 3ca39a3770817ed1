"""The real-time half: a baked package (baked.glb + lapse.json) drawn with the seed system's
vertex shader through a window's off-axis frustum, with a sky dome; headless through
moderngl's EGL context (Mesa's llvmpipe here, a GPU where there is one).

The vertex shader is the whole lighting model (docs/design.md, "Shading equation";
:mod:`meshprep.runtime.shaders` writes it, GLSL 3.30 here): the shadow bit decoded from a float
word with the divide-and-check-the-rest trick, Lambert toward the sun, the SH dot product of
transfer and sky, times albedo/π, the exposure, clamped, sRGB.
The sky is the lapse entry's probe (equirect) on a dome around the eye, exposed the same
way. Faces are drawn single-sided (back faces culled), as cull assumes.
"""

import json
from pathlib import Path

import numpy as np

from meshprep.core.clock import minutes_of, parse_hhmm
from meshprep.formats.gltf import TEXTURED_ALBEDO
from meshprep.infra.errors import InputError, require_files
from meshprep.runtime.dome import PackageScene
from meshprep.runtime.shaders import shader


class BakedPackage:
    """A bake's output folder: per-buffer vertex arrays and the lapse table.

    Attributes
    ----------
    buffers : list of dict — ``name``, ``indices`` (n_faces, 3), ``position`` (n, 3) float64
        [m, ENU], ``normal``, ``albedo`` (n, 3) float32 (a textured vertex's: the mean of its
        texels), ``mask`` (n, 4) float32 (float23 words), ``transfer`` (n, 12) float32 (the SH
        transfer, zero-padded to 12), ``texture`` (:class:`meshprep.core.texture.Texture` or None)
        and, where textured, ``texcoord`` (n, 2) float32 (glTF's TEXCOORD_0: v down)
    lapse : dict — lapse.json
    """

    def __init__(self, buffers, lapse, folder, scene=None):
        self.buffers = buffers
        self.lapse = lapse
        self.folder = Path(folder)
        # the room, windows and sky dome the package keeps (None: baked before it kept them);
        # read from the folder unless given (a package just written hands its own on)
        self.scene = PackageScene.load(self.folder, lapse) if scene is None else scene

    @classmethod
    def load(cls, folder):
        """Read the package ``meshprep bake`` wrote into ``folder`` (baked.glb + lapse.json)."""
        from meshprep.formats.gltf import read_glb

        folder = Path(folder)
        glb, lapse_path = require_files(folder, ("baked.glb", "lapse.json"), "meshprep bake")
        try:
            lapse = json.loads(lapse_path.read_text())
        except (ValueError, UnicodeDecodeError) as exc:
            raise InputError(f"{lapse_path}: not valid JSON ({exc})") from None
        if not lapse.get("entries"):
            raise InputError(f"{lapse_path}: no entries")
        return cls.from_gltf_meshes(read_glb(glb), lapse, folder, glb)

    @classmethod
    def from_gltf_meshes(cls, meshes, lapse, folder, source="baked.glb", scene=None):
        """The package from glTF meshes as :func:`meshprep.formats.gltf.read_glb` gives them (or as
        bake hands them to :func:`meshprep.formats.gltf.write_glb`) and the lapse table."""
        buffers = []
        for m in meshes:
            a = m["attributes"]
            a = dict(a)
            if "COLOR_0" not in a and TEXTURED_ALBEDO in a:  # a textured primitive's albedo (formats.gltf)
                a["COLOR_0"] = a[TEXTURED_ALBEDO]
            missing = [k for k in ("POSITION", "NORMAL", "COLOR_0", "_SHADOWMASK", "_SHTRANSFER") if k not in a]
            if missing:
                raise InputError(f"{source}: mesh {m['name']!r} lacks {', '.join(missing)}: not a baked package")
            n = len(a["POSITION"])
            blocks = [np.asarray(a[k], np.float32).reshape(n, -1)
                      for k in ("_SHTRANSFER", "_SHTRANSFER1", "_SHTRANSFER2") if k in a]
            t = np.zeros((n, 12), np.float32)
            flat = np.hstack(blocks)[:, :12]
            t[:, :flat.shape[1]] = flat
            mask = np.zeros((n, 4), np.float32)
            m4 = np.asarray(a["_SHADOWMASK"], np.float32).reshape(n, -1)[:, :4]
            mask[:, :m4.shape[1]] = m4
            times = (np.asarray(a["_SHADOWTIME"], np.float32).reshape(n, 4) if "_SHADOWTIME" in a
                     else None)
            bounce = (np.asarray(a["_SUNBOUNCE"], np.float32).reshape(n, 4) if "_SUNBOUNCE" in a else None)
            soft = None
            if "_SHADOWSOFT" in a:
                soft = np.zeros((n, 4), np.float32)
                s4 = np.asarray(a["_SHADOWSOFT"], np.float32).reshape(n, -1)[:, :4]
                soft[:, :s4.shape[1]] = s4
            buffers.append({"name": m["name"], "indices": np.asarray(m["indices"], np.int64).reshape(-1, 3),
                            "position": np.asarray(a["POSITION"], np.float64),  # float64: georeferenced positions stay exact
                            "normal": np.asarray(a["NORMAL"], np.float32),
                            "albedo": np.asarray(a["COLOR_0"], np.float32)[:, :3],
                            "mask": mask, "transfer": t, "texture": None, "times": times,
                            "soft": soft, "bounce": bounce})
            if m.get("texture") is not None and "TEXCOORD_0" in a:
                buffers[-1].update({"texture": m["texture"], "texcoord": np.asarray(a["TEXCOORD_0"], np.float32)})
        if not buffers:
            raise InputError(f"{source}: no meshes")
        return cls(buffers, lapse, folder, scene)

    @property
    def sh_coefficients(self):
        """int: SH coefficients per colour channel of the sky and the transfer (4 for order
        1, 9 for order 2), from the lapse table's ``sh_order``."""
        from meshprep.sky import sh

        order = self.lapse.get("sh_order")
        if order not in (1, 2):
            raise InputError(f"{self.folder / 'lapse.json'}: sh_order must be 1 or 2, got {order!r}")
        return sh.n_coefficients(order)

    def concatenated(self):
        """Every buffer's vertex arrays stacked: dict of (n_total, k) float32 arrays, the
        transfer cut to the lapse's SH coefficient count (:attr:`sh_coefficients`)."""
        out = {k: np.ascontiguousarray(np.concatenate([b[k] for b in self.buffers]))
               for k in ("position", "normal", "albedo", "mask", "transfer")}
        out["transfer"] = np.ascontiguousarray(out["transfer"][:, :self.sh_coefficients])
        return out

    @property
    def continuous(self):
        """bool: the package has continuous shadows (every buffer a ``_SHADOWTIME``
        attribute: ``meshprep bake --continuous-shadows``)."""
        return all(b.get("times") is not None for b in self.buffers)

    @property
    def soft(self):
        """bool: the package has a soft sun (every buffer a ``_SHADOWSOFT`` attribute:
        ``meshprep bake --sun-samples K``)."""
        return all(b.get("soft") is not None for b in self.buffers)

    @property
    def bounced_sun(self):
        """bool: the package has bounced sunlight (every buffer a ``_SUNBOUNCE`` attribute:
        ``meshprep bake --bounced-sun``)."""
        return all(b.get("bounce") is not None for b in self.buffers)

    def bounce_basis(self):
        """(n_total, 4) float32: every buffer's ``_SUNBOUNCE`` stacked, or None."""
        if not self.bounced_sun:
            return None
        return np.ascontiguousarray(np.concatenate([b["bounce"] for b in self.buffers]), np.float32)

    def soft_words(self):
        """(n_total, 4) float32: every buffer's ``_SHADOWSOFT`` words stacked, or None."""
        if not self.soft:
            return None
        return np.ascontiguousarray(np.concatenate([b["soft"] for b in self.buffers]), np.float32)

    def times(self):
        """(n_total, 4) float32: every buffer's ``_SHADOWTIME`` words stacked (zeros where
        the package has none)."""
        return np.ascontiguousarray(np.concatenate(
            [b["times"] if b.get("times") is not None else np.zeros((len(b["position"]), 4), np.float32)
             for b in self.buffers]), np.float32)

    def constants(self, index, stops=None, offset_stops=0.0):
        """Step constants at lapse entry ``index`` — a float entry position where the package
        has continuous shadows (the sun, sky and exposure blended between entries, the
        shadows between steps), else the nearest entry below."""
        from meshprep.runtime.evaluate import constants_at, step_constants

        if self.continuous:
            return constants_at(self.lapse, index, stops=stops, offset_stops=offset_stops)
        k = min(int(index), len(self.lapse["entries"]) - 1)
        return step_constants(self.lapse["entries"][k], stops=stops, offset_stops=offset_stops, index=k)

    def position_at(self, hhmm):
        """The float entry position of local time ``hhmm`` ("HH:MM") with continuous shadows
        (between the two entries around it, clamped to the sunlit day), else the nearest
        entry's index."""
        if not self.continuous:
            return self.entry_at(hhmm)
        target = parse_hhmm(hhmm, "--time")
        minutes = np.array([minutes_of(e["time_local"]) for e in self.lapse["entries"]], np.float64)
        return float(np.interp(target, minutes, np.arange(len(minutes), dtype=np.float64)))

    @property
    def vertices(self):
        return sum(len(b["position"]) for b in self.buffers)

    @property
    def triangles(self):
        return sum(len(b["indices"]) for b in self.buffers)

    def entry_at(self, hhmm):
        """Index of the lapse entry nearest to local time ``hhmm`` ("HH:MM")."""
        target = parse_hhmm(hhmm, "--time")
        minutes = np.array([minutes_of(e["time_local"]) for e in self.lapse["entries"]])
        return int(np.argmin(np.abs(minutes - target)))


#: the widest or highest view drawn [pixels] (as --size allows)
MAX_VIEW = 8192


def view_sizes(size, windows):
    """(W, H) of each window's view, side by side at one height: ``size`` None, each window at
    its own pixels' aspect, the first at its pixels; (W, 0), the first W wide; (W, H), every
    view W x H as asked (a window of another aspect is then stretched). The others are as
    wide as their aspect makes them at the first's height."""
    if size is not None and size[1]:
        return [(int(size[0]), int(size[1]))] * len(windows)
    first = windows[0].pixels
    width = int(first[0]) if size is None else int(size[0])
    height = max(1, round(width * first[1] / first[0]))
    sizes = [(width if k == 0 else max(1, round(height * w.pixels[0] / w.pixels[1])), height)
             for k, w in enumerate(windows)]
    worst = max(max(s) for s in sizes)
    if worst > MAX_VIEW:
        raise InputError(f"the windows' aspect makes a view {worst:,} pixels across at {width} wide (at most "
                         f"{MAX_VIEW:,}): give --size WxH")
    return sizes


class Renderer:
    """Draws a :class:`BakedPackage` through windows, headless (EGL).

    Vertex positions are uploaded relative to ``origin`` (the package's centre) so that
    georeferenced scenes keep their precision in float32.

    ``shadows``: "map", the sun's shadow per pixel from a depth map drawn from the sun
    (:mod:`meshprep.runtime.sunmap`; the baked state where the map cannot tell), or "baked",
    the baked state per vertex (the seed's shader). ``map_size``: the map's texels a side.
    ``trust_baked``: a face shadowed at every corner by the bake stays shadowed (a caster cull
    removed from the package).
    """

    def __init__(self, package, size=(1024, 768), shadows="map", map_size=None, trust_baked=True):
        import moderngl

        from meshprep.runtime.sunmap import MAP_SIZE, MODES

        if shadows not in ("map", "baked"):
            raise ValueError(f"shadows must be 'map' or 'baked', got {shadows!r}")
        if map_size is not None and not 16 <= int(map_size) <= 16384:
            raise ValueError(f"map_size must be 16 to 16384 texels, got {map_size!r}")
        self.shadows = shadows
        self.trust_baked = bool(trust_baked)

        self.package = package
        self.size = tuple(int(x) for x in size)
        self.ctx = moderngl.create_standalone_context(backend="egl")
        mode = "_map" if shadows == "map" else ""  # the map's programs, or the seed's (per vertex)
        self.prog = self.ctx.program(vertex_shader=shader("vertex" + mode), fragment_shader=shader("fragment" + mode))
        self.textured = None
        if any(b.get("texture") is not None for b in package.buffers):
            self.textured = self.ctx.program(vertex_shader=shader("textured_vertex" + mode),
                                             fragment_shader=shader("textured_fragment" + mode))
        atlases = {}
        self.sky = self.ctx.program(vertex_shader=shader("sky_vertex"), fragment_shader=shader("sky_fragment"))
        lo = np.min([b["position"].min(axis=0) for b in package.buffers], axis=0).astype(np.float64)
        hi = np.max([b["position"].max(axis=0) for b in package.buffers], axis=0).astype(np.float64)
        self.origin = 0.5 * (lo + hi)
        self.vaos, self.counts = [], []
        self._vbos = []  # per buffer: (its vertex buffer, its vertex count), for the captures
        self._captures = {}  # GLSL dialect -> (transform-feedback program, its vertex arrays)
        layout = self._layout = "3f 3f 3f 4f 4f 4f 4f 4f 4f 4f"
        names = self._names = ("in_pos", "in_normal", "in_albedo", "in_mask", "in_t0", "in_t1", "in_t2", "in_times",
                               "in_soft", "in_bounce")
        self.soft = package.soft
        self.atlases = []  # per buffer: (moderngl texture, factor) or None
        draws = []  # per buffer: (vertex buffer, index buffer, index count), for the sun's map
        for b in package.buffers:
            pos = (b["position"].astype(np.float64) - self.origin).astype(np.float32)
            times = b["times"] if b.get("times") is not None else np.zeros((len(pos), 4), np.float32)
            soft = b["soft"] if b.get("soft") is not None else np.zeros((len(pos), 4), np.float32)
            bounce = b["bounce"] if b.get("bounce") is not None else np.zeros((len(pos), 4), np.float32)
            data = np.hstack([pos, b["normal"], b["albedo"], b["mask"], b["transfer"], times, soft,
                              bounce]).astype("f4")
            vbo = self.ctx.buffer(data.tobytes())
            ibo = self.ctx.buffer(b["indices"].astype("i4").tobytes())
            draws.append((vbo, ibo, len(b["indices"]) * 3))
            tex = b.get("texture")
            if tex is not None:
                if id(tex) not in atlases:
                    atlases[id(tex)] = self._atlas(tex)
                uvo = self.ctx.buffer(np.ascontiguousarray(b["texcoord"], "f4").tobytes())
                self.vaos.append(self.ctx.vertex_array(
                    self.textured, [(vbo, layout, *names), (uvo, "2f", "in_uv")], ibo, skip_errors=True))
                self.atlases.append((atlases[id(tex)], tuple(float(x) for x in tex.factor)))
            else:
                self.vaos.append(self.ctx.vertex_array(self.prog, [(vbo, layout, *names)], ibo))
                self.atlases.append(None)
            self._vbos.append((vbo, len(pos)))
            self.counts.append(len(b["indices"]) * 3)
        quad = self.ctx.buffer(np.array([-1, -1, 3, -1, -1, 3], "f4").tobytes())
        self.sky_vao = self.ctx.vertex_array(self.sky, [(quad, "2f", "in_xy")])
        self.fbo = self.ctx.framebuffer(color_attachments=[self.ctx.texture(self.size, 4)],
                                        depth_attachment=self.ctx.depth_renderbuffer(self.size))
        self._probe_key = None
        self._probe_tex = None
        self._mode = MODES[shadows]
        self.sun_map = None
        if shadows == "map":
            from meshprep.runtime.sunmap import SunMap

            depth = self.ctx.program(vertex_shader=shader("frame_vertex"), fragment_shader=shader("frame_fragment"))
            self.sun_map = SunMap(self.ctx, depth, draws, layout, lo - self.origin, hi - self.origin,
                                  MAP_SIZE if map_size is None else int(map_size))

    def release(self):
        if self.sun_map is not None:
            self.sun_map.release()
        self.ctx.release()

    def _atlas(self, texture):
        """The atlas as an sRGB8 texture (row 0 the image's top: glTF's v-down coordinates
        address it directly), mipmapped and filtered trilinearly — as a stock glTF viewer
        reads the base-colour texture (the sampler meshprep writes asks for it) and as the CPU
        reference (:func:`meshprep.runtime.raster.render_package`) filters —, repeating."""
        import moderngl

        img = np.ascontiguousarray(texture.image)
        gl_tex = self.ctx.texture((img.shape[1], img.shape[0]), 3, img.tobytes(), internal_format=0x8C41)  # GL_SRGB8
        gl_tex.build_mipmaps()
        gl_tex.filter = (moderngl.LINEAR_MIPMAP_LINEAR, moderngl.LINEAR)
        gl_tex.repeat_x = gl_tex.repeat_y = True
        return gl_tex

    def _uniforms(self, prog, c):
        prog["word"].value = int(c.word)
        prog["divisor"].value = float(c.divisor)
        prog["sun_dir"].value = tuple(float(x) for x in c.sun_direction)
        prog["sun_rgb"].value = tuple(float(x) for x in c.sun_rgb)
        sh = np.zeros((9, 3), np.float32)
        sh[:len(c.sky_sh)] = c.sky_sh
        prog["sky_sh"].write(sh.tobytes())
        prog["n_sh"].value = len(c.sky_sh)
        prog["scale"].value = float(c.exposure / np.pi)
        prog["word_next"].value = int(c.word_next)
        prog["divisor_next"].value = float(c.divisor_next)
        prog["step_f"].value = float(c.step)
        prog["fraction"].value = float(c.fraction)
        prog["parts"].value = float(c.subdivisions)
        prog["soft"].value = 1.0 if self.soft else 0.0
        w = c.bounce_weights if c.bounce_weights is not None else np.zeros(4)
        prog["bounce_w"].value = tuple(float(x) for x in w)
        if "shadows" in prog:  # the map's drawing programs
            prog["shadows"].value = self._mode
            self.sun_map.uniforms(prog, 2, self.trust_baked)

    def vertex_colours(self, c, dialect="330"):
        """The vertex shader's output colour for every vertex (transform feedback), buffer
        after buffer: (n_total, 3) float32 — what the differential tests compare. ``dialect``
        "300 es" runs the web viewer's GLSL ES text of the same shader (Mesa reads both)."""
        with self.ctx:  # current again, where another context was made current since
            return self._vertex_colours(c, dialect)

    def _vertex_colours(self, c, dialect):
        if dialect not in self._captures:
            prog = self.ctx.program(vertex_shader=shader("vertex", dialect), varyings=["v_colour"])
            self._captures[dialect] = prog, [(self.ctx.vertex_array(prog, [(vbo, self._layout, *self._names)]), n)
                                             for vbo, n in self._vbos]
        prog, vaos = self._captures[dialect]
        self._uniforms(prog, c)
        prog["mvp"].write(np.eye(4, dtype="f4").tobytes())
        self.fbo.use()  # transform feedback needs a bound framebuffer (none by default headless)
        out = []
        for vao, n in vaos:
            buf = self.ctx.buffer(reserve=n * 12)
            vao.transform(buf, mode=self.ctx.POINTS, vertices=n)
            out.append(np.frombuffer(buf.read(), "f4").reshape(n, 3).copy())
            buf.release()
        return np.concatenate(out)

    def _probe(self, image):
        key = id(image)
        if key != self._probe_key:
            if self._probe_tex is not None:
                self._probe_tex.release()
            img = np.ascontiguousarray(image[..., :3], np.float32)
            self._probe_tex = self.ctx.texture((img.shape[1], img.shape[0]), 3, img.tobytes(), dtype="f4")
            self._probe_tex.repeat_y = False
            self._probe_key = key
        return self._probe_tex

    def frame(self, window, eye, c, sky_image=None, size=None):
        """uint8 (H, W, 3) sRGB: the model (and the sky, when ``sky_image`` is an equirect
        float image) seen from ``eye`` [m] through ``window`` with its off-axis frustum, at
        ``size`` (W, H) within the renderer's (default: the renderer's size)."""
        with self.ctx:  # current again, where another context was made current since
            return self._frame(window, eye, c, sky_image, size)

    def sun_share(self, window, eye, c, size=None):
        """float64 (H, W): the share of the sun's disc the runtime's map gives each pixel of
        the model (0..1 in steps of 1/255), NaN where no face is drawn — what the tests hold
        against the CPU reference (:func:`meshprep.runtime.sunmap.reference_share`)."""
        if self.sun_map is None:
            raise ValueError("a renderer with shadows='baked' has no map")
        from meshprep.runtime.sunmap import MODES

        with self.ctx:
            self._mode = MODES["share"]
            try:
                img = self._frame(window, eye, c, None, size, background=(1.0, 0.0, 1.0))
            finally:
                self._mode = MODES["map"]
        out = img[..., 0].astype(np.float64) / 255.0
        out[(img[..., 0] == 255) & (img[..., 1] == 0) & (img[..., 2] == 255)] = np.nan
        return out

    def _frame(self, window, eye, c, sky_image=None, size=None, background=(0.0, 0.0, 0.0)):
        import moderngl

        if self.sun_map is not None:
            self.sun_map.update(c.sun_direction)
        w, h = self.size if size is None else (int(size[0]), int(size[1]))
        if w > self.size[0] or h > self.size[1]:
            raise ValueError(f"a view of {w}x{h} in a renderer of {self.size[0]}x{self.size[1]}")
        eye = np.asarray(eye, np.float64)
        P, V = window.off_axis_projection(eye, near=0.05, far=20000.0)
        shift = np.eye(4)
        shift[:3, 3] = self.origin
        self.fbo.use()
        self.ctx.viewport = (0, 0, w, h)
        self.ctx.clear(*background, 1.0)
        if sky_image is not None:
            self.ctx.disable(moderngl.DEPTH_TEST | moderngl.CULL_FACE)
            rot = V.copy()
            rot[:3, 3] = 0.0
            self.sky["inv_rot_proj"].write(np.linalg.inv(P @ rot).T.astype("f4").tobytes())
            self.sky["exposure"].value = float(c.exposure)
            self._probe(sky_image).use(0)
            self.sky["probe"].value = 0
            self.sky_vao.render(moderngl.TRIANGLES, vertices=3)
        self.ctx.enable(moderngl.DEPTH_TEST | moderngl.CULL_FACE)
        self.ctx.front_face = "ccw"
        mvp = (P @ V @ shift).T.astype("f4").tobytes()
        for prog in (self.prog, self.textured):
            if prog is not None:
                self._uniforms(prog, c)
                prog["mvp"].write(mvp)
        for vao, count, atlas in zip(self.vaos, self.counts, self.atlases):
            if atlas is not None:
                atlas[0].use(1)
                self.textured["atlas"].value = 1
                self.textured["factor"].value = atlas[1]
            vao.render(moderngl.TRIANGLES, vertices=count)
        data = np.frombuffer(self.fbo.read(viewport=(0, 0, w, h), components=3), np.uint8).reshape(h, w, 3)
        return data[::-1].copy()


def stereo_eyes(window, eye, separation=0.064):
    """Left and right eye positions [m]: ``eye`` ± half the separation along the window's
    horizontal axis (the viewer faces the window, head level)."""
    right = np.asarray(window.u, np.float64) / window.width
    eye = np.asarray(eye, np.float64)
    return eye - 0.5 * separation * right, eye + 0.5 * separation * right


def read_head_positions(stream):
    """Eye positions, one ``x y z`` line per frame (blank lines and # comments skipped),
    from an open text stream: the stand-in for a head tracker. Yields (3,) float64."""
    for n, line in enumerate(stream, 1):
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        parts = line.replace(",", " ").split()
        try:
            xyz = np.array([float(p) for p in parts], np.float64)
        except ValueError:
            raise InputError(f"head positions line {n}: {line!r} is not three numbers x y z") from None
        if xyz.shape != (3,) or not np.isfinite(xyz).all():
            raise InputError(f"head positions line {n}: {line!r} is not three finite numbers x y z")
        yield xyz
