"""CPU rendering with moderngl on EGL (Mesa llvmpipe): colour, camera depth and body-part labels.

One ``Renderer`` holds the GL context. ``renderer.render(camera, transforms, ...)`` draws the
skinned body (linear blend skinning in the vertex shader: the bone transforms of
``Body.bone_transforms`` are uniforms) plus optional static scene quads (floor, walls), and
reads back, all top-down ``(H, W)`` images in the OpenCV camera convention of ``Camera``:

* ``colour (H, W, 3) uint8`` (lit, textured; background black, ``alpha`` tells),
* ``depth (H, W) float32`` camera z in metres, NaN where nothing was hit,
* ``parts (H, W) uint8`` the ``PART_NAMES`` index of the body part, 255 elsewhere
  (scene quads are 254).

Measured recipes in STACK.md section 5 (skinning in the shader is the fastest path here).
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from videomocap.body import CLOTH, EYE, HAIR, N_BODY_VERTICES, PART_NAMES, Body
from videomocap.synth.cameras import Camera

BACKGROUND_LABEL = 255
SCENE_LABEL = 254

_BODY_VS = """
#version 330
uniform mat4 bones[%(J)d];
uniform mat4 view;
uniform mat4 proj;
in vec3 in_pos;
in vec3 in_normal;
in vec2 in_uv;
in ivec4 in_bones;
in vec4 in_weights;
in float in_part;
in float in_along;
in float in_scalp;
out vec3 v_normal;
out vec2 v_uv;
out float v_z;
flat out int v_part;
out float v_along;
out float v_scalp;
out vec3 v_bind;
void main() {
    mat4 m = bones[in_bones.x] * in_weights.x + bones[in_bones.y] * in_weights.y
           + bones[in_bones.z] * in_weights.z + bones[in_bones.w] * in_weights.w;
    vec4 cam = view * (m * vec4(in_pos, 1.0));
    gl_Position = proj * cam;
    v_normal = mat3(view) * (mat3(m) * in_normal);
    v_uv = in_uv;
    v_z = cam.z;
    v_part = int(in_part + 0.5);
    v_along = in_along;
    v_scalp = in_scalp;
    v_bind = in_pos;
}
"""

_BODY_FS = """
#version 330
uniform sampler2D skin;
uniform vec3 skin_tint;
uniform vec4 rules[%(P)d];      // per part: x garment (0 skin), y cut (applies where along <= y),
                                // z split (1 waist, 2 collar), w garment of proxy clothes there
uniform vec3 colour_a[4];
uniform vec3 colour_b[4];
uniform vec2 pattern[4];        // x = kind (0 solid, 1 stripes, 2 checks, 3 mottled), y = period (m)
uniform vec3 hair_colour;
uniform float hair_on;
uniform vec3 light_dir;         // camera frame, unit, towards the light
uniform vec3 light_colour;
uniform float ambient;
uniform float waist;            // mesh A-pose height (m) of the shirt / trousers line
uniform float collar;           // mesh A-pose height (m) of the collar
in vec3 v_normal;
in vec2 v_uv;
in float v_z;
flat in int v_part;
in float v_along;
in float v_scalp;
in vec3 v_bind;
layout(location = 0) out vec4 out_colour;
layout(location = 1) out float out_z;
layout(location = 2) out float out_part;
float hash(vec3 p) { return fract(sin(dot(p, vec3(12.9898, 78.233, 37.719))) * 43758.5453); }
void main() {
    vec3 base = texture(skin, v_uv).rgb * skin_tint;
    vec4 rule = rules[v_part];
    int g = int(rule.x + 0.5);
    bool cloth = v_scalp > 7.5;  // a garment proxy: always its part's garment
    if (cloth) g = rule.z > 0.5 && rule.z < 1.5 ? (v_bind.y < waist ? 2 : 1) : max(int(rule.w + 0.5), 1);
    else if (rule.z > 1.5) g = (v_bind.y < collar || abs(v_bind.x) > 0.11) ? 1 : 0;  // shirt below the collar
    else if (rule.z > 0.5) g = v_bind.y < waist ? 2 : 1;  // torso parts: trousers below the waist line
    if (g > 0 && (cloth || v_along <= rule.y)) {
        vec2 pat = pattern[g];
        float t = 0.0;
        if (pat.x > 0.5 && pat.x < 1.5) t = step(0.5, fract(v_bind.y / pat.y));
        else if (pat.x > 1.5 && pat.x < 2.5)
            t = mod(floor(v_bind.x / pat.y) + floor(v_bind.y / pat.y) + floor(v_bind.z / pat.y), 2.0);
        else if (pat.x > 2.5) t = 0.5 * hash(floor(v_bind / pat.y));
        base = mix(colour_a[g], colour_b[g], t);
    }
    if (cloth) {}
    else if (v_scalp > 3.5) base = hair_colour * (0.8 + 0.4 * hash(floor(v_bind * 400.0)));  // hair proxy
    else if (v_scalp > 1.5) base = v_scalp > 2.5 ? vec3(0.12, 0.08, 0.05) : vec3(0.85, 0.83, 0.8);  // iris, sclera
    else if (hair_on > 0.5 && v_scalp > 0.5) base = hair_colour * (0.85 + 0.3 * hash(floor(v_bind * 300.0)));
    vec3 n = normalize(v_normal);
    if (!gl_FrontFacing) n = -n;
    float lambert = max(dot(n, light_dir), 0.0);
    vec3 view_dir = vec3(0.0, 0.0, -1.0);
    float spec = pow(max(dot(reflect(-light_dir, n), -view_dir), 0.0), 16.0) * 0.08;
    vec3 c = base * (ambient + (1.0 - ambient) * lambert) * light_colour + spec;
    // alpha carries the IR-dark flag (hair) for the depth sensor model
    bool dark = (v_scalp > 3.5 && v_scalp < 7.5) || (hair_on > 0.5 && v_scalp > 0.5 && v_scalp < 1.5);
    out_colour = vec4(clamp(c, 0.0, 1.0), dark ? 0.5 : 1.0);
    out_z = v_z;
    out_part = float(v_part) / 255.0;
}
"""

_SCENE_VS = """
#version 330
uniform mat4 view;
uniform mat4 proj;
in vec3 in_pos;
out float v_z;
void main() {
    vec4 cam = view * vec4(in_pos, 1.0);
    gl_Position = proj * cam;
    v_z = cam.z;
}
"""

_SCENE_FS = """
#version 330
in float v_z;
layout(location = 0) out vec4 out_colour;
layout(location = 1) out float out_z;
layout(location = 2) out float out_part;
void main() {
    out_colour = vec4(0.5, 0.5, 0.5, 1.0);
    out_z = v_z;
    out_part = 254.0 / 255.0;
}
"""


@dataclass(frozen=True)
class RenderOutput:
    """What one ``Renderer.render`` call read back (top-down rows, OpenCV pixel convention)."""

    colour: np.ndarray | None  # (H, W, 3) uint8
    depth: np.ndarray  # (H, W) float32 metres, NaN = nothing
    parts: np.ndarray | None  # (H, W) uint8
    dark: np.ndarray | None = None  # (H, W) bool: IR-dark surface (hair), when asked for


def projection_matrix(camera: Camera, near: float = 0.05, far: float = 50.0) -> np.ndarray:
    """GL clip matrix ``(4, 4)`` for OpenCV camera coordinates (x right, y down, z forward):
    pixel ``u = fx x / z + cx`` (pixel centres at integers) lands on the centre of column u."""
    w, h = camera.width, camera.height
    p = np.zeros((4, 4))
    p[0, 0] = 2.0 * camera.fx / w
    p[0, 2] = 2.0 * (camera.cx + 0.5) / w - 1.0
    p[1, 1] = -2.0 * camera.fy / h  # image rows go down, GL's y goes up; reading back flips rows
    p[1, 2] = 1.0 - 2.0 * (camera.cy + 0.5) / h
    p[2, 2] = (far + near) / (far - near)
    p[2, 3] = -2.0 * far * near / (far - near)
    p[3, 2] = 1.0
    return p


def body_vertex_table(body: Body) -> tuple[np.ndarray, np.ndarray]:
    """GL vertex data for a body, split at UV seams: ``(N, 19) float32`` rows
    (pos 3, normal 3, uv 2, bones 4 (as int32 bits), weights 4, part, along, scalp) and
    triangle indices ``(F, 3) int32``."""
    v, t, triangles = _seams(body.faces, body.face_uvs)
    table = np.zeros((len(v), 19), dtype=np.float32)
    table[:, 0:3] = body.bind_vertices[v]
    table[:, 3:6] = body.bind_normals[v]
    table[:, 6:8] = body.uvs[t]
    table[:, 8:12] = body.influences[v].astype(np.int32).view(np.float32)
    table[:, 12:16] = body.influence_weights[v]
    table[:, 16] = body.part_labels[v]
    table[:, 17] = body.bone_along[v]
    table[:, 18] = (body_scalp_mask(body)[v] + 2.0 * _eye_material(body)[v] + 4.0 * (body.materials[v] == HAIR)
                    + 8.0 * (body.materials[v] == CLOTH))
    return table, triangles


_SEAM_CACHE: list[tuple[np.ndarray, np.ndarray, tuple[np.ndarray, np.ndarray, np.ndarray]]] = []


def _seams(faces: np.ndarray, face_uvs: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Split vertices at UV seams: (vertex index (N,), uv index (N,), triangles (F, 3) int32)
    for unique (vertex, uv) corners; cached, since every body shares the mesh topology."""
    for f, t, result in _SEAM_CACHE:
        if f.shape == faces.shape and np.array_equal(f, faces) and np.array_equal(t, face_uvs):
            return result
    key = faces.ravel().astype(np.int64) * (int(face_uvs.max()) + 1) + face_uvs.ravel()
    unique, inverse = np.unique(key, return_inverse=True)
    result = (unique // (int(face_uvs.max()) + 1), unique % (int(face_uvs.max()) + 1),
              inverse.reshape(-1, 3).astype(np.int32))
    _SEAM_CACHE[:] = [(faces.copy(), face_uvs.copy(), result)]
    return result


def _eye_material(body: Body) -> np.ndarray:
    """``(V,)`` 0 off the eyes, 1 sclera, 1.5 iris (the front cap of each eyeball)."""
    eye = body.materials == EYE
    out = eye.astype(np.float64)
    for side in (1.0, -1.0):
        ball = eye & (np.sign(body.bind_vertices[:, 0]) == side)
        if ball.any():
            front = body.bind_vertices[ball, 2].max()
            out[ball & (body.bind_vertices[:, 2] > front - 0.004)] = 1.5
    return out


def body_scalp_mask(body: Body) -> np.ndarray:
    """``(V,)`` float 1 where hair grows on the head (above the brows, not the face), else 0."""
    cached = body.__dict__.get("_scalp")
    if cached is not None:
        return cached
    head = PART_NAMES.index("head")
    v = body.bind_vertices
    on_head = (body.part_labels == head) & (np.arange(len(v)) < N_BODY_VERTICES)
    if not on_head.any():
        return np.zeros(len(v))
    hv = v[on_head]
    top, front = hv[:, 1].max(), hv[:, 2].max()
    height = top - hv[:, 1].min()
    brow = top - 0.42 * height
    ear_line = top - 0.62 * height
    # the face: the forward part of the head below the hairline
    scalp = on_head & (v[:, 1] > brow) & ~((v[:, 2] > front - 0.07) & (v[:, 1] < top - 0.12 * height))
    scalp |= on_head & (v[:, 1] > ear_line) & (v[:, 2] < front - 0.13)
    mask = scalp.astype(np.float64)
    object.__setattr__(body, "_scalp", mask)
    return mask


@dataclass
class Appearance:
    """Everything that colours a body render (see ``videomocap.synth.appearance.random_appearance``).

    ``skin (H, W, 3) uint8`` a skin UV atlas; ``skin_tint (3,)``; ``rules (31, 4)`` per part
    garment id and cut; ``colour_a``/``colour_b (4, 3)`` garment colours (id 0 unused);
    ``pattern (4, 2)`` kind and period; hair; light direction (camera frame) and colour;
    ``waist`` the height (m, mesh A-pose) of the shirt/trousers line on parts with ``rules[:, 2] == 1``,
    ``collar`` that of the collar on parts with ``rules[:, 2] == 2`` (the neck base is at ~0.6 m).
    """

    skin: np.ndarray
    skin_tint: np.ndarray
    rules: np.ndarray
    colour_a: np.ndarray
    colour_b: np.ndarray
    pattern: np.ndarray
    hair_colour: np.ndarray
    hair_on: bool
    light_dir: np.ndarray
    light_colour: np.ndarray
    ambient: float
    waist: float = 0.16
    collar: float = 0.57


class Renderer:
    """A headless GL context (EGL) that renders bodies; make one per process and reuse it."""

    MAX_BODIES = 16

    def __init__(self, threads: int | None = None) -> None:
        import moderngl

        if threads:
            os.environ.setdefault("LP_NUM_THREADS", str(threads))
        self._moderngl = moderngl
        self.ctx = moderngl.create_standalone_context(backend="egl")
        self._programs: dict[int, object] = {}
        self._scene_program = self.ctx.program(vertex_shader=_SCENE_VS, fragment_shader=_SCENE_FS)
        self._targets: dict[tuple[int, int], tuple] = {}
        self._bodies: dict[int, tuple] = {}
        self._body_vao = None
        self._skins: dict[int, object] = {}

    def _program(self, n_joints: int):
        if n_joints not in self._programs:
            self._programs[n_joints] = self.ctx.program(
                vertex_shader=_BODY_VS % {"J": n_joints},
                fragment_shader=_BODY_FS % {"P": len(PART_NAMES)},
            )
        return self._programs[n_joints]

    def _target(self, width: int, height: int):
        key = (width, height)
        if key not in self._targets:
            colour = self.ctx.renderbuffer(key, 4)
            z = self.ctx.renderbuffer(key, 1, dtype="f4")
            part = self.ctx.renderbuffer(key, 1, dtype="f1")
            depth = self.ctx.depth_renderbuffer(key)
            self._targets[key] = (self.ctx.framebuffer([colour, z, part], depth),)
        return self._targets[key][0]

    def set_body(self, body: Body) -> None:
        """Make ``body`` the one drawn; its vertex data is uploaded once and kept for the last
        ``MAX_BODIES`` bodies."""
        key = id(body)
        if key in self._bodies:
            self._bodies[key] = self._bodies.pop(key)  # most recently used last
        else:
            table, triangles = body_vertex_table(body)
            program = self._program(body.skeleton.n_joints)
            vbo = self.ctx.buffer(table.tobytes())
            ibo = self.ctx.buffer(triangles.tobytes())
            vao = self.ctx.vertex_array(
                program,
                [(vbo, "3f 3f 2f 4i 4f 1f 1f 1f", "in_pos", "in_normal", "in_uv", "in_bones",
                  "in_weights", "in_part", "in_along", "in_scalp")],
                ibo,
            )
            self._bodies[key] = (vao, vbo, ibo, program, body)  # body kept alive: its id is the key
            while len(self._bodies) > self.MAX_BODIES:
                old = self._bodies.pop(next(iter(self._bodies)))
                for resource in old[:3]:
                    resource.release()
        self._body_vao, _, _, self._body_program, _ = self._bodies[key]

    def _skin_texture(self, image: np.ndarray):
        key = id(image)
        if key not in self._skins:
            texture = self.ctx.texture((image.shape[1], image.shape[0]), 3, np.ascontiguousarray(image[::-1]).tobytes())
            texture.build_mipmaps()
            self._skins[key] = (texture, image)
        return self._skins[key][0]

    def render(self, camera: Camera, transforms: np.ndarray | None, appearance: Appearance | None = None,
               scene: np.ndarray | None = None, *, colour: bool = True, parts: bool = True,
               dark: bool = False) -> RenderOutput:
        """Render the current body posed by ``transforms (J, 3, 4)`` (``Body.bone_transforms``
        of one frame; None: no body) and ``scene`` triangles ``(N, 3, 3)`` metres world frame,
        seen by ``camera``. ``appearance`` is needed when ``colour`` is True; ``dark`` also
        reads which pixels show hair (dark in infrared: depth sensors lose them)."""
        fbo = self._target(camera.width, camera.height)
        fbo.use()
        ctx = self.ctx
        ctx.enable(self._moderngl.DEPTH_TEST)
        ctx.disable(self._moderngl.CULL_FACE)
        fbo.clear(0.0, 0.0, 0.0, 0.0, depth=1.0)
        view = camera.view_matrix().astype("f4")
        proj = projection_matrix(camera).astype("f4")
        if transforms is not None:
            program = self._body_program
            mats = np.zeros((len(transforms), 4, 4), dtype="f4")
            mats[:, :3, :] = transforms
            mats[:, 3, 3] = 1.0
            program["bones"].write(np.ascontiguousarray(mats.transpose(0, 2, 1)).tobytes())
            program["view"].write(np.ascontiguousarray(view.T).tobytes())
            program["proj"].write(np.ascontiguousarray(proj.T).tobytes())
            if colour or dark:
                if appearance is None:
                    raise ValueError("colour rendering needs an Appearance")
                self._skin_texture(appearance.skin).use(0)
                program["skin"].value = 0
                program["skin_tint"].value = tuple(float(x) for x in appearance.skin_tint)
                program["rules"].write(np.asarray(appearance.rules, dtype="f4").tobytes())
                program["colour_a"].write(np.asarray(appearance.colour_a, dtype="f4").tobytes())
                program["colour_b"].write(np.asarray(appearance.colour_b, dtype="f4").tobytes())
                program["pattern"].write(np.asarray(appearance.pattern, dtype="f4").tobytes())
                program["hair_colour"].value = tuple(float(x) for x in appearance.hair_colour)
                program["hair_on"].value = float(appearance.hair_on)
                program["light_dir"].value = tuple(float(x) for x in appearance.light_dir)
                program["light_colour"].value = tuple(float(x) for x in appearance.light_colour)
                program["ambient"].value = float(appearance.ambient)
                program["waist"].value = float(appearance.waist)
                program["collar"].value = float(appearance.collar)
            self._body_vao.render()
        if scene is not None and len(scene):
            sp = self._scene_program
            sp["view"].write(np.ascontiguousarray(view.T).tobytes())
            sp["proj"].write(np.ascontiguousarray(proj.T).tobytes())
            vbo = ctx.buffer(np.asarray(scene, dtype="f4").tobytes())
            vao = ctx.vertex_array(sp, [(vbo, "3f", "in_pos")])
            vao.render()
            vao.release()
            vbo.release()
        w, h = camera.width, camera.height
        z = np.frombuffer(fbo.read(attachment=1, components=1, dtype="f4"), dtype=np.float32).reshape(h, w)[::-1]
        depth = np.where(z > 0.0, z, np.nan).astype(np.float32)
        rgb = labels = None
        if colour:
            rgb = np.frombuffer(fbo.read(attachment=0, components=3), dtype=np.uint8).reshape(h, w, 3)[::-1]
        if parts:
            raw = np.frombuffer(fbo.read(attachment=2, components=1), dtype=np.uint8).reshape(h, w)[::-1]
            labels = np.where(np.isnan(depth), BACKGROUND_LABEL, raw).astype(np.uint8)
        dark_mask = None
        if dark:
            rgba = np.frombuffer(fbo.read(attachment=0, components=4), dtype=np.uint8).reshape(h, w, 4)[::-1]
            dark_mask = (rgba[..., 3] > 64) & (rgba[..., 3] < 192)
        return RenderOutput(colour=rgb, depth=depth, parts=labels, dark=dark_mask)
