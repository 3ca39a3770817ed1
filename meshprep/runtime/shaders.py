"""The shading equation's shaders, written once (docs/design.md, "Shading equation"), in both
dialects the runtimes draw with: GLSL 3.30 for the renderer behind ``render``, ``timelapse``
and ``view`` (moderngl), GLSL ES 3.00 for the web viewer (WebGL 2, which ``meshprep web``
writes into the site as ``shaders.js``). The numpy evaluator (:mod:`meshprep.runtime.evaluate`)
is the reference both are tested against, vertex by vertex.

A shader is put together from the pieces below — the same light for the plain and the
textured buffers, the same sRGB curve everywhere —, never edited as text. The dialects differ
in their header and in how the sky dome is sampled: the renderer's probe is a float texture
filtered by the hardware, the viewer's RGBE texels (WebGL 2 filters no float texture without
an extension) decoded exactly and filtered bilinearly in the shader.
"""

import json

from meshprep.bake.shadows import BITS_PER_FLOAT
from meshprep.bake.shadowtimes import CODE_RANGE
from meshprep.runtime import sunmap

#: the dialects: their first lines
HEADERS = {
    "330": "#version 330\n",
    "300 es": "#version 300 es\nprecision highp float;\nprecision highp int;\n",
}

#: the sRGB curve, x in [0, 1] (linear below 0.0031308)
SRGB = """
vec3 srgb(vec3 x) {
    vec3 hi = 1.055 * pow(max(x, vec3(0.0031308)), vec3(1.0 / 2.4)) - 0.055;
    return mix(12.92 * x, hi, greaterThan(x, vec3(0.0031308)));
}
"""

#: the per-vertex light: uniforms, attributes, the shadow state and the irradiance
LIGHT = f"""
uniform mat4 mvp;
uniform int word;          // float word holding the step's shadow bit
uniform float divisor;     // 2**bit
uniform vec3 sun_dir;
uniform vec3 sun_rgb;
uniform vec3 sky_sh[9];
uniform int n_sh;
uniform float scale;       // 2**stops / pi
uniform int word_next;     // continuous shadows: the next step's word and 2**bit,
uniform float divisor_next;
uniform float step_f;      // the step,
uniform float fraction;    // the position between it and the next,
uniform float parts;       // the parts of a step a change is placed in; 0: the mask alone
uniform float soft;        // 1: a soft sun's second bit-plane (in_soft) makes the bit a share
uniform vec4 bounce_w;     // bounced sunlight: the entry's weights of the four functions of the day
in vec3 in_pos;
in vec3 in_normal;
in vec3 in_albedo;
in vec4 in_mask;
in vec4 in_t0;
in vec4 in_t1;
in vec4 in_t2;
in vec4 in_times;          // continuous shadows: eight 12-bit change codes, two a float
in vec4 in_soft;           // a soft sun: the second bit-plane, the mask's layout
in vec4 in_bounce;         // bounced sunlight: the vertex's four basis values

float mask_bit(int k, float d) {{  // floor(word / 2**bit) mod 2, exact in float32
    float q = floor(in_mask[k] / d);
    return q - 2.0 * floor(q / 2.0);
}}

float state(int k, float d) {{  // the bit; with a soft sun the visible share 0, 1/3, 2/3, 1
    float h = mask_bit(k, d);
    if (soft > 0.0) {{
        float q = floor(in_soft[k] / d);
        float e = q - 2.0 * floor(q / 2.0);
        h = h > 0.0 ? 1.0 - e * (1.0 / 3.0) : e * (1.0 / 3.0);
    }}
    return h;
}}

float sun_state() {{  // the baked shadow state at this step (between two, with continuous shadows)
    float bit = state(word, divisor);
    if (parts > 0.0) {{  // between two steps: the first's state before the change, the next's after
        float b1 = state(word_next, divisor_next);
        if (b1 != bit) {{
            float change = 0.5;  // a change not stored: the middle of the step
            for (int i = 0; i < 4; ++i) {{
                float hi = floor(in_times[i] / {CODE_RANGE:.1f});
                float lo = in_times[i] - hi * {CODE_RANGE:.1f};
                if (floor(hi / parts) == step_f) change = (hi - step_f * parts + 0.5) / parts;
                if (floor(lo / parts) == step_f) change = (lo - step_f * parts + 0.5) / parts;
            }}
            if (fraction >= change) bit = b1;
        }}
    }}
    return bit;
}}

vec3 sun_light() {{  // the direct sun where nothing shadows it: Lambert toward the sun
    return max(dot(in_normal, sun_dir), 0.0) * sun_rgb;
}}

vec3 sky_light() {{  // the rest: the bounced sun and the sky's SH through the transfer
    float t[9] = float[9](in_t0.x, in_t0.y, in_t0.z, in_t0.w, in_t1.x, in_t1.y, in_t1.z, in_t1.w, in_t2.x);
    vec3 e = dot(in_bounce, bounce_w) * sun_rgb;
    for (int i = 0; i < 9; ++i) {{
        if (i < n_sh) e += t[i] * sky_sh[i];
    }}
    return e;
}}

vec3 irradiance() {{  // the baked light: the sun through its shadow state, and the rest
    return sun_state() * sun_light() + sky_light();
}}
"""

#: what the map programs' vertex shaders hand their fragment shaders (the baked programs hand
#: on the display colour alone: the seed's shader, as few varyings as it had)
PER_PIXEL_OUT = """
out vec3 v_sun;            // the exposed direct sun where unshadowed (linear; times the albedo untextured)
out vec3 v_rest;           // the exposed rest of the light (linear; likewise)
out float v_bit;           // the baked shadow state (the fallback where the map cannot tell)
out vec3 v_map;            // the position in the map's clip space (orthographic: exact when interpolated)
uniform mat4 light_mvp;    // origin-relative position -> the map's clip space
"""

PER_PIXEL_IN = """
in vec3 v_sun;
in vec3 v_rest;
in float v_bit;
in vec3 v_map;
"""

#: the sun's shadow per pixel (fragment shaders): a depth map drawn from the sun each time it
#: moves (orthographic, over the package's box), read with percentage-closer soft shadows — a
#: blocker search, then a filter as wide as the sun's disc makes the penumbra at the blockers'
#: distance —, each sample compared against the receiver's own plane in the map (its depth's
#: gradient over the map, from the pixel's screen derivatives: no acne, no light leaking under
#: thin casters). Where the pixel lies outside the map, or the baked state says every corner of
#: its face is in shadow (a caster the package does not hold: cull removed it), the baked state.
SUN_MAP = f"""
uniform int shadows;          // 1: the map's share shades the sun; 2: the share is shown (grey)
uniform highp sampler2D shadow_map;  // depth from the sun, 0 at the near plane, 1 at the far
uniform float texel;          // one texel [m]
uniform float depth_range;    // far - near [m]
uniform float sun_tan;        // tan of the sun's angular radius
uniform float max_radius;     // the widest filter [texels]
uniform float map_size;       // texels a side
uniform float trust_baked;    // 1: a face shadowed at every corner by the bake stays shadowed

vec2 vogel(int i, float n) {{  // the i-th of n points spread evenly over the unit disc
    float r = sqrt((float(i) + 0.5) / n);
    float a = float(i) * {2.399963229728653:.9f} + 0.5;
    return r * vec2(cos(a), sin(a));
}}

float texel_at(vec2 p) {{  // the map's depth at texel coordinates p (clamped to the map: reads past it are undefined)
    return texelFetch(shadow_map, ivec2(clamp(floor(p), vec2(0.0), vec2(map_size - 1.0))), 0).r;
}}

float sun_share(vec2 at, float d, vec2 gd, float baked) {{  // the share of the sun's disc seen at this pixel
    if (at.x <= 0.0 || at.x >= map_size || at.y <= 0.0 || at.y >= map_size || d <= 0.0 || d >= 1.0) return baked;
    if (trust_baked > 0.0 && baked <= 0.0) return 0.0;
    // the bias: half a texel and the depth the receiver's plane spans within the texel, the slope
    // counted up to 8 (the sun within 7 deg of the face: a plane that steep is mostly noise)
    float slope = length(gd);
    float bias = 0.5 * texel / depth_range + 0.75 * min(slope, 8.0 * texel / depth_range) + 2e-6;
    // blockers: within the widest penumbra a blocker at the near plane would make
    float rs = clamp(d * depth_range * sun_tan / texel, 1.0, max_radius);
    float sum = 0.0, count = 0.0;
    // first the centre and four points at the search radius: where all five agree the pixel is in
    // full sun or in the umbra (no filter to run: most pixels), else the full search
    for (int i = 0; i < 5; ++i) {{
        vec2 o = i == 0 ? vec2(0.0) : rs * vec2(i == 1 ? 1.0 : i == 2 ? -1.0 : 0.0, i == 3 ? 1.0 : i == 4 ? -1.0 : 0.0);
        float z = texel_at(at + o);
        if (z < d + dot(gd, o) - bias) {{ sum += z; count += 1.0; }}
    }}
    if (count == 0.0) return 1.0;
    if (count == 5.0) return 0.0;
    for (int i = 0; i < 16; ++i) {{
        vec2 o = rs * vogel(i, 16.0);
        float z = texel_at(at + o);
        if (z < d + dot(gd, o) - bias) {{ sum += z; count += 1.0; }}
    }}
    // the penumbra's radius at the blockers' mean distance, then the share of lit samples
    float r = clamp((d - sum / count) * depth_range * sun_tan / texel, 0.7, max_radius);
    float lit = 0.0;
    for (int i = 0; i < 32; ++i) {{
        vec2 o = r * vogel(i, 32.0);
        float z = texel_at(at + o);
        if (z >= d + dot(gd, o) - bias) lit += 1.0;
    }}
    return lit / 32.0;
}}

float pixel_share() {{
    vec2 at = (v_map.xy * 0.5 + 0.5) * map_size;   // the map's texel coordinates
    float d = v_map.z * 0.5 + 0.5;                  // the receiver's depth
    // the receiver's plane: the depth's change per texel across the map, from the screen
    // derivatives of (at, d) — here, in uniform control flow, before any branch
    vec2 ax = dFdx(at), ay = dFdy(at);
    vec2 dd = vec2(dFdx(d), dFdy(d));
    float det = ax.x * ay.y - ay.x * ax.y;
    vec2 gd = abs(det) > 1e-12 ? vec2(dd.x * ay.y - dd.y * ax.y, dd.y * ax.x - dd.x * ay.x) / det : vec2(0.0);
    float most = 64.0 * texel / depth_range;        // a slope of 64 at most (the sun within 0.9 deg of the face)
    if (length(gd) > most) gd *= most / length(gd);
    // no map read where the sun adds nothing (a face turned from it, the sun down)
    return shadows == 1 && max(v_sun.r, max(v_sun.g, v_sun.b)) <= 0.0 ? 0.0 : sun_share(at, d, gd, v_bit);
}}
"""

_VERTEX_MAIN = """
out vec3 v_colour;
void main() {
    gl_Position = mvp * vec4(in_pos, 1.0);
    v_colour = srgb(clamp(scale * in_albedo * irradiance(), 0.0, 1.0));
}
"""

_FRAGMENT = """
in vec3 v_colour;
out vec4 colour;
void main() { colour = vec4(v_colour, 1.0); }
"""

_VERTEX_MAP_MAIN = PER_PIXEL_OUT + """
void main() {
    gl_Position = mvp * vec4(in_pos, 1.0);
    v_sun = scale * in_albedo * sun_light();
    v_rest = scale * in_albedo * sky_light();
    v_bit = sun_state();
    v_map = (light_mvp * vec4(in_pos, 1.0)).xyz;
}
"""

_FRAGMENT_MAP = PER_PIXEL_IN + """
out vec4 colour;
""" + SRGB + SUN_MAP + """
void main() {
    float share = pixel_share();
    colour = shadows == 2 ? vec4(vec3(share), 1.0) : vec4(srgb(clamp(v_rest + share * v_sun, 0.0, 1.0)), 1.0);
}
"""

# A textured buffer: the vertex shader's light without the albedo (linear, exposed); the
# fragment shader multiplies it by the atlas's albedo (an sRGB texture: decoded per texel,
# then filtered bilinearly) and the base-colour factor, clamps and encodes, as the seed's did.
_TEXTURED_VERTEX_MAIN = """
in vec2 in_uv;
out vec3 v_light;
out vec2 v_uv;
void main() {
    gl_Position = mvp * vec4(in_pos, 1.0);
    v_light = scale * irradiance();
    v_uv = in_uv;
}
"""

_ATLAS = """
uniform sampler2D atlas;   // sRGB8: texels decoded to linear before filtering
uniform vec3 factor;       // the material's base-colour factor (linear)
in vec2 v_uv;
out vec4 colour;
"""

_TEXTURED_FRAGMENT = """
in vec3 v_light;
""" + _ATLAS + SRGB + """
void main() {
    vec3 x = clamp(v_light * texture(atlas, v_uv).rgb * factor, 0.0, 1.0);
    colour = vec4(srgb(x), 1.0);
}
"""

_TEXTURED_VERTEX_MAP_MAIN = """
in vec2 in_uv;
out vec2 v_uv;
""" + PER_PIXEL_OUT + """
void main() {
    gl_Position = mvp * vec4(in_pos, 1.0);
    v_sun = scale * sun_light();
    v_rest = scale * sky_light();
    v_bit = sun_state();
    v_map = (light_mvp * vec4(in_pos, 1.0)).xyz;
    v_uv = in_uv;
}
"""

_TEXTURED_FRAGMENT_MAP = PER_PIXEL_IN + _ATLAS + SRGB + SUN_MAP + """
void main() {
    float share = pixel_share();
    if (shadows == 2) { colour = vec4(vec3(share), 1.0); return; }
    vec3 x = clamp((v_rest + share * v_sun) * texture(atlas, v_uv).rgb * factor, 0.0, 1.0);
    colour = vec4(srgb(x), 1.0);
}
"""

_SKY_VERTEX = """
in vec2 in_xy;
out vec2 ndc;
void main() { ndc = in_xy; gl_Position = vec4(in_xy, 0.99999, 1.0); }
"""

#: how each dialect reads the dome's radiance at equirect coordinates ``uv``
_SKY_SAMPLE = {
    "330": """
uniform sampler2D probe;     // equirect float texture: centre column north, row 0 the zenith
vec3 sky(vec2 uv) { return texture(probe, uv).rgb; }
""",
    "300 es": """
uniform highp sampler2D probe;  // equirect RGBE texels (RGBA8, read exactly)
vec3 texel(ivec2 p, ivec2 size) {  // x repeats (azimuth), y clamps (zenith to nadir)
    p.x = p.x - size.x * int(floor(float(p.x) / float(size.x)));  // wraps negative x too (% is undefined there)
    p.y = clamp(p.y, 0, size.y - 1);
    vec4 c = texelFetch(probe, p, 0) * 255.0;
    return c.a > 0.0 ? (c.rgb + 0.5) / 256.0 * exp2(c.a - 128.0) : vec3(0.0);
}
vec3 sky(vec2 uv) {  // bilinear, as the renderer's float texture is filtered
    ivec2 size = textureSize(probe, 0);
    vec2 st = uv * vec2(size) - 0.5;
    vec2 f = fract(st);
    ivec2 i = ivec2(floor(st));
    return mix(mix(texel(i, size), texel(i + ivec2(1, 0), size), f.x),
               mix(texel(i + ivec2(0, 1), size), texel(i + ivec2(1, 1), size), f.x), f.y);
}
""",
}

_SKY_FRAGMENT_MAIN = """
uniform mat4 inv_rot_proj;   // NDC -> world direction (eye at the origin)
uniform float exposure;      // 2**stops
in vec2 ndc;
out vec4 colour;
const float PI = 3.14159265358979;
void main() {
    vec4 p = inv_rot_proj * vec4(ndc, 1.0, 1.0);
    vec3 d = normalize(p.xyz / p.w);
    float az = atan(d.x, d.y);
    float el = asin(clamp(d.z, -1.0, 1.0));
    vec3 L = sky(vec2(az / (2.0 * PI) + 0.5, 0.5 - el / PI));
    colour = vec4(srgb(clamp(exposure * L, 0.0, 1.0)), 1.0);
}
"""

# Positions alone through one matrix: the web viewer's immersive mode (WebXR) draws the windows'
# rectangles into the stencil with them, and both runtimes the sun's depth map (mvp the map's
# matrix; every face, both sides, the colour unused). The clock's panel in the room (a canvas
# texture, shown as it is) is the immersive mode's too.
_FRAME_VERTEX = """
uniform mat4 mvp;
in vec3 in_pos;
void main() { gl_Position = mvp * vec4(in_pos, 1.0); }
"""

_FRAME_FRAGMENT = """
out vec4 colour;
void main() { colour = vec4(1.0); }
"""

_PANEL_VERTEX = """
uniform mat4 mvp;
in vec3 in_pos;
in vec2 in_uv;
out vec2 uv;
void main() { gl_Position = mvp * vec4(in_pos, 1.0); uv = in_uv; }
"""

_PANEL_FRAGMENT = """
uniform sampler2D image;
in vec2 uv;
out vec4 colour;
void main() { colour = vec4(texture(image, uv).rgb, 1.0); }
"""

#: the shaders by name
NAMES = ("vertex", "fragment", "textured_vertex", "textured_fragment", "vertex_map", "fragment_map",
         "textured_vertex_map", "textured_fragment_map", "sky_vertex", "sky_fragment", "frame_vertex", "frame_fragment",
         "panel_vertex", "panel_fragment")


def shader(name, dialect="330"):
    """The source of shader ``name`` (one of :data:`NAMES`) in ``dialect`` ("330" or "300 es")."""
    if dialect not in HEADERS:
        raise ValueError(f"unknown GLSL dialect {dialect!r}; one of {', '.join(HEADERS)}")
    body = {
        "vertex": SRGB + LIGHT + _VERTEX_MAIN,
        "fragment": _FRAGMENT,
        "textured_vertex": SRGB + LIGHT + _TEXTURED_VERTEX_MAIN,
        "textured_fragment": _TEXTURED_FRAGMENT,
        "vertex_map": SRGB + LIGHT + _VERTEX_MAP_MAIN,
        "fragment_map": _FRAGMENT_MAP,
        "textured_vertex_map": SRGB + LIGHT + _TEXTURED_VERTEX_MAP_MAIN,
        "textured_fragment_map": _TEXTURED_FRAGMENT_MAP,
        "sky_vertex": _SKY_VERTEX,
        "sky_fragment": SRGB + _SKY_SAMPLE[dialect] + _SKY_FRAGMENT_MAIN,
        "frame_vertex": _FRAME_VERTEX,
        "frame_fragment": _FRAME_FRAGMENT,
        "panel_vertex": _PANEL_VERTEX,
        "panel_fragment": _PANEL_FRAGMENT,
    }[name]
    return HEADERS[dialect] + body.lstrip("\n")


def javascript_module():
    """``shaders.js`` for the web viewer: the GLSL ES shaders and the constants of the shadow
    words and change codes and of the sun's map, as an ES module."""
    lines = ["// Written by meshprep web from meshprep/runtime/shaders.py: the shading equation's",
             "// GLSL ES shaders and the constants of the packed shadow data. Do not edit.",
             f"export const BITS_PER_FLOAT = {BITS_PER_FLOAT};",
             f"export const CODE_RANGE = {CODE_RANGE};",
             f"export const MAP_SIZE = {sunmap.MAP_SIZE};",
             f"export const SUN_TAN = {sunmap.SUN_TAN!r};",
             f"export const MAX_RADIUS = {sunmap.MAX_RADIUS!r};",
             f"export const SHADOW_MODES = {json.dumps(sunmap.MODES)};"]
    for name in NAMES:
        text = shader(name, "300 es")
        assert "`" not in text and "${" not in text  # a template literal holds it as it is
        lines.append(f"export const {name.upper()} = `{text}`;")
    return "\n".join(lines) + "\n"
