"""Cheap offscreen rendering of LIBERO's cameras on CPU (Mesa's llvmpipe through EGL or OSMesa).

robosuite 1.4 renders each camera by its own ``sim.render`` call, once per env step (no depth or segmentation unless
asked for, and LIBERO asks for neither), into an ``MjRenderContext`` (``robosuite/utils/binding_utils.py``) whose
``mujoco.MjrContext`` is made from the model's ``<visual>`` settings: a 640x480 offscreen buffer with 4x multisampling
and a 4096x4096 shadow map, whatever the camera size. A LIBERO frame then costs 40 to 90 ms on a software rasterizer.
The buffer size and the shadow map cost nothing measurable (only the viewport is drawn, and no light of LIBERO's scenes
casts shadows: the image does not change either); multisampling doubles the frame; the rest is geometry, about 300,000
mesh triangles a frame (scanned objects, the Panda's visual meshes).

:func:`fast_offscreen` makes a live env render cheaply and keeps it so across resets:

* ``offsamples = 0`` (edges lose their anti-aliasing: a mean absolute difference of about 2/255 from robosuite's
  image), ``offwidth`` / ``offheight`` = the camera size, ``shadowsize = 0``;
* the visual meshes drawn from a copy of the model whose triangles are simplified by vertex clustering
  (:func:`cluster_faces`; the default 12 mm cell leaves a small fraction of a frame's triangles), the
  meshes a rendered camera carries (the gripper, a few centimetres from the wrist camera) with a 4x finer cell; the
  physics keeps the original model;
* geoms wholly outside a camera's view frustum skipped before they are drawn (the same image, bit for bit).

``benchmarks/bench_render.py`` measures it: the rendering time per env step with robosuite's settings and with these,
and how far the images are from robosuite's (mean absolute difference), in the same orientation.
:func:`pick_gl_backend` chooses EGL or OSMesa by opening a tiny context in a subprocess. Only numpy and mujoco are
imported here; robosuite's and LIBERO's objects are handled, never imported.
"""

from __future__ import annotations

import copy
import ctypes.util
import hashlib
import os
import subprocess
import sys
import types
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from typing import Any

import mujoco
import numpy as np

#: Default clustering cell in metres: two pixels of agentview at 1 m (fovy 45 degrees, 128 px). 0.008 looks closer
#: to robosuite's image (mean absolute difference 2.6 instead of 3.1) at about 1.5x the cost (bench_render.py --cell).
DEFAULT_CELL = 0.012
#: The cell of the meshes a rendered camera carries (:func:`carried_meshes`), as a fraction of the cell (0: whole).
NEAR_CELL = 0.25
#: The backends tried by :func:`pick_gl_backend`, in order, and the shared library each needs.
GL_LIBRARIES = {"egl": "EGL", "osmesa": "OSMesa"}
_PROBE = """
import mujoco
ctx = mujoco.GLContext(8, 8)
ctx.make_current()
model = mujoco.MjModel.from_xml_string("<mujoco><worldbody><geom size='1'/></worldbody></mujoco>")
mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_100).free()
ctx.free()
"""
_FACE_CACHE: dict[tuple[Any, ...], dict[int, tuple[np.ndarray, np.ndarray | None]]] = {}


def gl_environment(backend: str) -> dict[str, str]:
    """The environment variables that select ``backend`` for mujoco, robosuite and PyOpenGL (set them before any of
    those is imported: each reads them once)."""
    if backend not in GL_LIBRARIES:
        raise ValueError(f"unknown GL backend {backend!r}; valid: {', '.join(GL_LIBRARIES)}")
    return {"MUJOCO_GL": backend, "PYOPENGL_PLATFORM": backend}


def _probe(backend: str, timeout: float) -> str | None:
    """``None`` when a context of ``backend`` opens in a fresh process, else a one-line reason."""
    lib = GL_LIBRARIES[backend]
    if ctypes.util.find_library(lib) is None:
        return f"lib{lib} not found"
    env = {**os.environ, **gl_environment(backend)}
    try:
        # a subprocess: a backend that fails can leave PyOpenGL half-initialised, or crash, in the process that tried
        res = subprocess.run([sys.executable, "-c", _PROBE], env=env, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return f"lib{lib}: no context within {timeout:g} s"
    if res.returncode == 0:
        return None
    lines = [line for line in res.stderr.strip().splitlines() if line.strip()]
    return f"lib{lib}: {lines[-1] if lines else f'exit status {res.returncode}'}"


def pick_gl_backend(
    candidates: tuple[str, ...] = ("egl", "osmesa"), *, apply: bool = False, timeout: float = 60.0
) -> str:
    """The first of ``candidates`` that opens an offscreen OpenGL context (``$MUJOCO_GL`` first when it is one of them).

    Args:
        candidates: backends to try, from :data:`GL_LIBRARIES`.
        apply: also set :func:`gl_environment` of the chosen backend in ``os.environ`` (only effective before mujoco's
            GL module, robosuite and PyOpenGL are imported).
        timeout: seconds one probe may take.

    Returns:
        ``"egl"`` or ``"osmesa"``.

    Raises:
        RuntimeError: none works; the one-line message names each backend's missing library or error.
    """
    current = os.environ.get("MUJOCO_GL", "").lower()
    order = ([current] if current in candidates else []) + [c for c in candidates if c != current]
    reasons = []
    for backend in order:
        reason = _probe(backend, timeout)
        if reason is None:
            if apply:
                os.environ.update(gl_environment(backend))
            return backend
        reasons.append(f"{backend}: {reason}")
    raise RuntimeError(
        "no offscreen OpenGL backend works (" + "; ".join(reasons) + "); install one: apt-get install -y libegl1 "
        "(libEGL) or libosmesa6 (libOSMesa)"
    )


def patch_visual_xml(xml: str, size: int, samples: int = 0) -> str:
    """``xml`` (an MJCF model) with the cheap offscreen settings in its ``<visual>`` element (created if missing)."""
    root = ET.fromstring(xml)
    visual = root.find("visual")
    if visual is None:
        visual = ET.SubElement(root, "visual")
    for tag, attrs in (
        ("global", {"offwidth": str(size), "offheight": str(size)}),
        ("quality", {"offsamples": str(samples), "shadowsize": "0"}),
    ):
        elem = visual.find(tag)
        if elem is None:
            elem = ET.SubElement(visual, tag)
        for key, value in attrs.items():
            elem.set(key, value)
    return ET.tostring(root, encoding="unicode")


def offscreen_settings(model: Any) -> dict[str, int]:
    """The model's offscreen settings that ``mujoco.MjrContext`` reads (a ``mujoco.MjModel`` or robosuite's wrapper)."""
    m = getattr(model, "_model", model)
    return {
        "offwidth": int(m.vis.global_.offwidth),
        "offheight": int(m.vis.global_.offheight),
        "offsamples": int(m.vis.quality.offsamples),
        "shadowsize": int(m.vis.quality.shadowsize),
    }


def cluster_faces(
    model: mujoco.MjModel, mesh_ids: list[int], cell: float
) -> dict[int, tuple[np.ndarray, np.ndarray | None]]:
    """Vertex clustering of meshes: ``{mesh id: (slots, uv)}``, per kept triangle and corner the vertex, normal and
    texcoord index (``slots``, ``(k, 3, 3)`` int32: ``mesh_face`` / ``mesh_facenormal`` / ``mesh_facetexcoord`` rows)
    and, for a textured mesh, the corner's new texcoord (``uv``, ``(k, 3, 2)`` float32, else ``None``).

    Every vertex snaps to the original vertex nearest its cell's mean (cells of ``cell`` metres in the mesh frame);
    triangles whose corners fall into fewer than three cells vanish, duplicates are dropped. A corner keeps its own
    normal (creases stay sharp); its texcoord follows the snap along its own triangle's texture mapping, so a label
    printed on a face slides with it instead of smearing (a corner's own texcoord would stretch the texture by up to a
    cell).
    """
    out: dict[int, tuple[np.ndarray, np.ndarray | None]] = {}
    for i in mesh_ids:
        va, nv = int(model.mesh_vertadr[i]), int(model.mesh_vertnum[i])
        fa, nf = int(model.mesh_faceadr[i]), int(model.mesh_facenum[i])
        verts = model.mesh_vert[va : va + nv].astype(np.float64)
        slots = np.stack(
            [model.mesh_face[fa : fa + nf], model.mesh_facenormal[fa : fa + nf], model.mesh_facetexcoord[fa : fa + nf]],
            axis=2,
        ).astype(np.int32)
        _, cluster = np.unique(np.floor(verts / cell).astype(np.int64), axis=0, return_inverse=True)
        cluster = cluster.ravel()
        count = np.bincount(cluster)
        mean = np.stack([np.bincount(cluster, verts[:, k]) for k in range(3)], axis=1) / count[:, None]
        dist = np.linalg.norm(verts - mean[cluster], axis=1)
        order = np.lexsort((dist, cluster))  # per cluster, its vertex nearest the mean first
        first = np.ones(len(order), bool)
        first[1:] = cluster[order[1:]] != cluster[order[:-1]]
        rep = np.empty(len(count), np.int32)
        rep[cluster[order[first]]] = order[first]
        c = cluster[slots[:, :, 0]]
        keep = (c[:, 0] != c[:, 1]) & (c[:, 1] != c[:, 2]) & (c[:, 0] != c[:, 2])
        idx = np.flatnonzero(keep)
        c = c[idx]
        # the same triangle twice (also rotated), but both sides of a thin sheet kept: dedupe on the rotation that
        # puts the smallest cluster first
        r = np.argmin(c, axis=1)
        rows = np.arange(len(c))
        key = np.stack([c[rows, (r + j) % 3] for j in range(3)], axis=1)
        _, first = np.unique(key, axis=0, return_index=True)
        idx = idx[np.sort(first)]
        kept = slots[idx]
        kept[:, :, 0] = rep[cluster[kept[:, :, 0]]]
        uv = None
        ta, nt = int(model.mesh_texcoordadr[i]), int(model.mesh_texcoordnum[i])
        if nt and ta >= 0:
            # the triangle's texture map as a 2x3 Jacobian (least squares on its two edges), applied to the snap
            p = verts[slots[idx, :, 0]]
            t = model.mesh_texcoord[ta + slots[idx, :, 2]].astype(np.float64)
            e = np.stack([p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]], axis=2)  # (k, 3, 2)
            d = np.stack([t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]], axis=2)  # (k, 2, 2)
            gram = np.einsum("kji,kjl->kil", e, e)
            det = gram[:, 0, 0] * gram[:, 1, 1] - gram[:, 0, 1] * gram[:, 1, 0]
            ok = np.abs(det) > 1e-30
            inv = np.zeros_like(gram)
            inv[ok] = np.linalg.inv(gram[ok])
            jac = np.einsum("kab,kbc,kdc->kad", d, inv, e)  # (k, 2, 3): T (E^T E)^-1 E^T
            shift = verts[kept[:, :, 0]] - p
            uv = (t + np.einsum("kad,kcd->kca", jac, shift)).astype(np.float32)
        out[i] = (kept, uv)
    return out


def _visible_geoms(model: mujoco.MjModel, vopt: mujoco.MjvOption) -> np.ndarray:
    groups = np.asarray(vopt.geomgroup, bool)
    geoms = (model.geom_type == mujoco.mjtGeom.mjGEOM_MESH) & (model.geom_dataid >= 0)
    return geoms & groups[np.clip(model.geom_group, 0, len(groups) - 1)] & (model.geom_rgba[:, 3] > 0)


def _visible_meshes(model: mujoco.MjModel, vopt: mujoco.MjvOption) -> list[int]:
    return sorted({int(d) for d in model.geom_dataid[_visible_geoms(model, vopt)]})


def carried_meshes(model: mujoco.MjModel, cameras: tuple[str, ...]) -> frozenset[int]:
    """The meshes of the geoms that the named cameras carry (on the camera's body or below it, the world's cameras
    carry nothing): the wrist camera sees the gripper's fingers from a few centimetres in every frame, where a
    clustering cell is many pixels wide."""
    names = {model.camera(i).name: i for i in range(model.ncam)}
    roots = {int(model.cam_bodyid[names[c]]) for c in cameras if c in names} - {0}
    if not roots:
        return frozenset()
    carried = np.zeros(model.nbody, bool)
    for body in range(1, model.nbody):  # parents come before their children
        carried[body] = body in roots or carried[model.body_parentid[body]]
    geoms = carried[model.geom_bodyid] & (model.geom_type == mujoco.mjtGeom.mjGEOM_MESH)
    return frozenset(int(d) for d in model.geom_dataid[geoms] if d >= 0)


def visible_triangles(model: mujoco.MjModel, vopt: mujoco.MjvOption) -> int:
    """Mesh triangles a frame that sees every geom draws: the visible mesh geoms' (``vopt``'s groups, not fully
    transparent) ``mesh_facenum``, a mesh counted once per geom that uses it."""
    return int(model.mesh_facenum[model.geom_dataid[_visible_geoms(model, vopt)]].sum())


def _mesh_key(model: mujoco.MjModel, meshes: list[int], cell: float) -> tuple[Any, ...]:
    digest = hashlib.blake2b(digest_size=16)
    for arr in (model.mesh_vert, model.mesh_face, model.mesh_vertadr, model.mesh_faceadr, np.asarray(meshes)):
        digest.update(np.ascontiguousarray(arr).tobytes())
    return digest.hexdigest(), cell


def render_model(
    model: mujoco.MjModel, vopt: mujoco.MjvOption, cell: float | None, near: frozenset[int] = frozenset()
) -> mujoco.MjModel:
    """A copy of ``model`` whose visible meshes (``vopt``'s geom groups) are :func:`cluster_faces`-simplified, those
    in ``near`` with a cell :data:`NEAR_CELL` times as large, for a ``mujoco.MjrContext`` only (its BVHs no longer
    match the faces: never simulate or ray-cast with it).

    The simplified faces are cached per mesh content and cell, so a hard reset (a fresh, identical model) costs only the
    copy."""
    out = copy.copy(model)
    if not cell:
        return out
    visible = _visible_meshes(model, vopt)
    far, close = [i for i in visible if i not in near], [i for i in visible if i in near]
    key = _mesh_key(model, [*far, -1, *close], cell)
    faces = _FACE_CACHE.get(key)
    if faces is None:
        faces = cluster_faces(model, far, cell)
        if NEAR_CELL:
            faces.update(cluster_faces(model, close, cell * NEAR_CELL))
        _FACE_CACHE.clear()  # one scene at a time: the arrays of a scene run to megabytes
        _FACE_CACHE[key] = faces
    for i, (kept, uv) in faces.items():
        fa, k = int(out.mesh_faceadr[i]), len(kept)
        out.mesh_face[fa : fa + k] = kept[:, :, 0]
        out.mesh_facenormal[fa : fa + k] = kept[:, :, 1]
        if uv is None:
            out.mesh_facetexcoord[fa : fa + k] = kept[:, :, 2]
        else:  # the corners' fresh texcoords, written over the mesh's own (its kept corners no longer need them)
            values, index = np.unique(uv.reshape(-1, 2), axis=0, return_inverse=True)
            if len(values) <= out.mesh_texcoordnum[i]:
                ta = int(out.mesh_texcoordadr[i])
                out.mesh_texcoord[ta : ta + len(values)] = values
                out.mesh_facetexcoord[fa : fa + k] = index.reshape(k, 3)
            else:  # more than the mesh has room for (an indexed mesh barely simplified): the corners' own
                out.mesh_facetexcoord[fa : fa + k] = kept[:, :, 2]
        out.mesh_facenum[i] = k
    return out


def _cull(ctx: Any, camera_id: int, aspect: float) -> None:
    """Skip the scene's geoms that lie wholly outside the fixed camera's frustum (by their bounding spheres)."""
    scn, model, data = ctx.scn, ctx.model._model, ctx.data._data
    geoms = [scn.geoms[i] for i in range(scn.ngeom)]
    if any(g.reflectance > 0 for g in geoms):
        return  # a mirror shows what lies outside the frustum
    ids = np.array([g.objid if g.objtype == mujoco.mjtObj.mjOBJ_GEOM else -1 for g in geoms])
    cand = np.flatnonzero(ids >= 0)
    if not len(cand):
        return
    radius = model.geom_rbound[ids[cand]]
    centre = np.array([geoms[i].pos for i in cand]) - data.cam_xpos[camera_id]
    local = centre @ data.cam_xmat[camera_id].reshape(3, 3)  # camera frame: x right, y up, looking along -z
    depth = -local[:, 2]
    ty = np.tan(np.radians(model.cam_fovy[camera_id]) / 2)
    tx = ty * aspect
    outside = depth + radius < model.vis.map.znear * model.stat.extent
    outside |= (np.abs(local[:, 0]) - tx * depth) / np.hypot(1, tx) > radius
    outside |= (np.abs(local[:, 1]) - ty * depth) / np.hypot(1, ty) > radius
    outside &= radius > 0  # planes (radius 0) are everywhere
    for i in cand[outside]:
        geoms[i].type = mujoco.mjtGeom.mjGEOM_NONE  # mjr_render draws nothing for it


def _render(self: Any, width: int, height: int, camera_id: int | None = None, segmentation: bool = False) -> None:
    """robosuite's ``MjRenderContext.render`` with frustum culling between scene update and drawing."""
    viewport = mujoco.MjrRect(0, 0, width, height)
    if width > self.con.offWidth or height > self.con.offHeight:
        self.update_offscreen_size(
            max(width, self.model.vis.global_.offwidth), max(height, self.model.vis.global_.offheight)
        )
    if camera_id is not None:
        self.cam.type = mujoco.mjtCamera.mjCAMERA_FREE if camera_id == -1 else mujoco.mjtCamera.mjCAMERA_FIXED
        self.cam.fixedcamid = camera_id
    mujoco.mjv_updateScene(
        self.model._model, self.data._data, self.vopt, self.pert, self.cam, mujoco.mjtCatBit.mjCAT_ALL, self.scn
    )
    flags = (mujoco.mjtRndFlag.mjRND_SEGMENT, mujoco.mjtRndFlag.mjRND_IDCOLOR)
    if segmentation:
        for flag in flags:
            self.scn.flags[flag] = 1
    if self.cam.type == mujoco.mjtCamera.mjCAMERA_FIXED:
        _cull(self, self.cam.fixedcamid, width / height)
    mujoco.mjr_render(viewport=viewport, scn=self.scn, con=self.con)
    if segmentation:
        for flag in flags:
            self.scn.flags[flag] = 0


@dataclass(frozen=True)
class FastSettings:
    """What :func:`fast_offscreen` applies (kept on the env, read again after every reset)."""

    size: int
    cell: float | None
    cull: bool
    samples: int
    #: cameras whose carried meshes get the finer cell (:func:`carried_meshes`, :data:`NEAR_CELL`)
    cameras: tuple[str, ...] = ()

    def record(self) -> dict[str, Any]:
        """The settings as plain JSON values, for the ``env_args`` of the files whose images they rendered."""
        return {
            "offscreen_size": self.size,
            "offsamples": self.samples,
            "shadowsize": 0,
            "mesh_cell_m": self.cell,
            "near_cell_scale": NEAR_CELL if self.cell else None,
            "near_cameras": list(self.cameras),
            "frustum_cull": self.cull,
            "gl": os.environ.get("MUJOCO_GL"),
        }


def _apply(sim: Any, settings: FastSettings) -> None:
    """Put the cheap settings into ``sim``'s model and rebuild its offscreen context from them (once per context)."""
    model = sim.model._model
    model.vis.global_.offwidth = model.vis.global_.offheight = settings.size
    model.vis.quality.offsamples = settings.samples
    model.vis.quality.shadowsize = 0
    ctx = sim._render_context_offscreen
    if ctx is None:  # no offscreen renderer (yet): robosuite builds it from the settings above
        return
    if getattr(ctx, "_tempovla_fast", None) == settings:
        return  # a soft reset keeps the context

    def make_context(self: Any) -> None:
        # robosuite's own _set_mujoco_context_and_buffers, on the simplified copy (also when a bigger camera grows
        # the buffer through update_offscreen_size, which writes the new size into the real model first)
        self.gl_ctx.make_current()
        real = self.model._model
        rmodel = render_model(real, self.vopt, settings.cell, near=carried_meshes(real, settings.cameras))
        self.con = mujoco.MjrContext(rmodel, mujoco.mjtFontScale.mjFONTSCALE_150)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self.con)
        #: (triangles before, after) for a report (benchmarks/bench_render.py)
        self._tempovla_triangles = (visible_triangles(real, self.vopt), visible_triangles(rmodel, self.vopt))

    ctx.gl_ctx.make_current()  # robosuite never re-binds: another env's context may be current
    ctx.con.free()
    ctx._set_mujoco_context_and_buffers = types.MethodType(make_context, ctx)
    ctx._set_mujoco_context_and_buffers()
    if settings.cull:
        ctx.render = types.MethodType(_render, ctx)
    else:
        vars(ctx).pop("render", None)  # robosuite's own
    ctx._tempovla_fast = settings


def _robosuite_env(env: Any) -> Any:
    """The robosuite env inside a :class:`tempovla.sim.env.LiberoEnv` (``.raw``) or LIBERO's ``ControlEnv``
    (``.env``), or ``env`` itself."""
    for _ in range(4):
        if hasattr(env, "_reset_internal") and hasattr(env, "sim"):
            return env
        inner = getattr(env, "raw", None)
        env = inner if inner is not None else getattr(env, "env", None)
        if env is None:
            break
    raise TypeError("fast_offscreen needs a robosuite env, LIBERO's ControlEnv, a LiberoEnv or a robosuite MjSim")


def fast_offscreen(
    env: Any, size: int | None = None, *, cell: float | None = DEFAULT_CELL, cull: bool = True, samples: int = 0
) -> None:
    """Make ``env``'s offscreen camera rendering cheap, now and after every reset.

    ``env`` is a :class:`tempovla.sim.env.LiberoEnv`, LIBERO's ``ControlEnv`` / ``OffScreenRenderEnv``, a robosuite
    env, or a robosuite ``MjSim`` (then only now: call it again after a reset that rebuilds the simulator). For an env,
    the settings survive both resets: the XML processor puts them into every model a hard reset compiles
    (``_initialize_sim``), and a wrapper of ``_reset_internal`` (which creates a missing render context) rebuilds the
    context after it. Call it again to change the arguments.

    Args:
        env: what renders.
        size: offscreen buffer side in pixels; ``None``: the env's largest camera side (an MjSim: 128). A larger
            camera still renders (robosuite grows the buffer).
        cell: mesh clustering cell in metres (:func:`cluster_faces`); ``None`` or 0 keeps the meshes as they are. The
            meshes that an env's cameras carry (the gripper under the wrist camera) get a finer one (:data:`NEAR_CELL`).
        cull: skip geoms outside a fixed camera's frustum (the image is unchanged).
        samples: multisampling (MuJoCo's ``offsamples``; robosuite's default 4 smooths edges at about twice the cost).
    """
    if hasattr(env, "_render_context_offscreen"):  # a bare MjSim
        _apply(env, FastSettings(size or 128, cell, cull, samples))
        return
    raw = _robosuite_env(env)
    if size is None:
        sides = [*getattr(raw, "camera_heights", []), *getattr(raw, "camera_widths", [])]
        size = max(sides) if sides else 128
    cameras = tuple(getattr(raw, "camera_names", ()) or ())
    settings = FastSettings(int(size), cell or None, cull, int(samples), cameras)
    if getattr(raw, "_tempovla_fast_offscreen", None) is None:
        previous = raw._xml_processor
        reset_internal = raw._reset_internal  # the current one: LiberoEnv wraps it too

        def xml_processor(xml: str) -> str:
            xml = previous(xml) if previous is not None else xml
            return patch_visual_xml(xml, raw._tempovla_fast_offscreen.size, raw._tempovla_fast_offscreen.samples)

        def _reset_internal() -> None:
            reset_internal()
            _apply(raw.sim, raw._tempovla_fast_offscreen)

        raw.set_xml_processor(xml_processor)
        raw._reset_internal = _reset_internal
    raw._tempovla_fast_offscreen = settings
    _apply(raw.sim, settings)


def render_record(env: Any) -> dict[str, Any] | None:
    """What :func:`fast_offscreen` set on ``env`` (:meth:`FastSettings.record`), or ``None`` where it was not applied
    (robosuite's own settings)."""
    settings = getattr(_robosuite_env(env), "_tempovla_fast_offscreen", None)
    return None if settings is None else settings.record()
