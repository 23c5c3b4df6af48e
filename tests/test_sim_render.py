"""tempovla.sim.render: the cheap offscreen settings, mesh clustering, the GL backend chooser, and (slow, on the real
simulator) a LIBERO env rendering through them, across a hard reset too."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

pytest.importorskip("mujoco", reason="needs the sim extra: pip install -e '.[sim]'")

import mujoco

from tempovla.sim import render
from tempovla.sim.render import (
    cluster_faces,
    gl_environment,
    offscreen_settings,
    patch_visual_xml,
    pick_gl_backend,
    render_model,
)

CHEAP = {"offwidth": 128, "offheight": 128, "offsamples": 0, "shadowsize": 0}


def sphere_xml(n: int = 24, radius: float = 0.05) -> str:
    """A textured latitude-longitude sphere mesh (indexed: vertices shared between triangles)."""
    theta = np.linspace(0, np.pi, n + 1)[1:-1]
    phi = np.linspace(0, 2 * np.pi, 2 * n, endpoint=False)
    ring = [(np.sin(t) * np.cos(p), np.sin(t) * np.sin(p), np.cos(t)) for t in theta for p in phi]
    verts = radius * np.array([(0, 0, 1), *ring, (0, 0, -1)])
    m, south = 2 * n, len(verts) - 1
    faces = [(0, 1 + j, 1 + (j + 1) % m) for j in range(m)]
    for i in range(n - 2):
        for j in range(m):
            a, b = 1 + i * m + j, 1 + i * m + (j + 1) % m
            faces += [(a, a + m, b), (b, a + m, b + m)]
    last = 1 + (n - 2) * m
    faces += [(south, last + (j + 1) % m, last + j) for j in range(m)]
    uv = verts[:, :2] * 5 + 0.5

    def fmt(a: np.ndarray) -> str:
        return " ".join(f"{x:.6g}" for x in np.ravel(a))

    return (
        f'<mujoco><asset><mesh name="s" vertex="{fmt(verts)}" face="{fmt(np.array(faces))}" texcoord="{fmt(uv)}"/>'
        '</asset><worldbody><geom type="mesh" mesh="s" group="1"/></worldbody></mujoco>'
    )


@pytest.fixture(scope="module")
def sphere() -> mujoco.MjModel:
    return mujoco.MjModel.from_xml_string(sphere_xml())


def test_the_patched_visual_element_reaches_the_compiled_model() -> None:
    xml = '<mujoco><visual><map znear="0.001"/></visual><worldbody><geom size="1"/></worldbody></mujoco>'
    model = mujoco.MjModel.from_xml_string(patch_visual_xml(xml, 128))
    assert offscreen_settings(model) == CHEAP
    assert model.vis.map.znear == pytest.approx(0.001)  # what was there stays
    bare = mujoco.MjModel.from_xml_string(patch_visual_xml("<mujoco/>", 96, samples=2))  # no <visual> yet
    assert offscreen_settings(bare) == {"offwidth": 96, "offheight": 96, "offsamples": 2, "shadowsize": 0}
    defaults = offscreen_settings(mujoco.MjModel.from_xml_string(xml))
    assert defaults == {"offwidth": 640, "offheight": 480, "offsamples": 4, "shadowsize": 4096}  # what robosuite gets


def test_a_tiny_cell_keeps_every_triangle_and_texcoord(sphere) -> None:
    kept, uv = cluster_faces(sphere, [0], 1e-7)[0]
    assert kept.shape == (sphere.nmeshface, 3, 3) and kept.dtype == np.int32
    np.testing.assert_array_equal(kept[:, :, 0], sphere.mesh_face)
    np.testing.assert_allclose(uv, sphere.mesh_texcoord[sphere.mesh_facetexcoord], atol=1e-7)


def test_clustering_drops_triangles_and_moves_no_vertex_beyond_its_cell(sphere) -> None:
    cell = 0.01
    kept, uv = cluster_faces(sphere, [0], cell)[0]
    assert 0 < len(kept) < sphere.nmeshface / 2
    assert kept[:, :, 0].max() < sphere.nmeshvert and uv is not None and np.isfinite(uv).all()
    corners = kept[:, :, 0]
    assert (corners[:, 0] != corners[:, 1]).all() and (corners[:, 1] != corners[:, 2]).all()
    # each kept corner's vertex is the representative of its original vertex's cell: never further than a diagonal
    # from the original position (the original vertex of a corner is its normal's index in this indexed mesh)
    moved = sphere.mesh_vert[corners] - sphere.mesh_vert[kept[:, :, 1]]
    assert np.linalg.norm(moved, axis=-1).max() <= cell * np.sqrt(3) + 1e-9


def test_the_settings_record_is_plain_json() -> None:
    settings = render.FastSettings(96, 0.01, True, 0, ("robot0_eye_in_hand",))
    record = json.loads(json.dumps(settings.record()))
    assert record["offscreen_size"] == 96 and record["mesh_cell_m"] == 0.01 and record["shadowsize"] == 0
    assert record["near_cell_scale"] == render.NEAR_CELL and record["near_cameras"] == ["robot0_eye_in_hand"]
    assert render.FastSettings(96, None, False, 4).record()["near_cell_scale"] is None  # no clustering, no finer cell


def test_the_render_model_is_a_simplified_copy(sphere) -> None:
    option = mujoco.MjvOption()  # geom groups 0-2 visible, as robosuite's render context has them
    copy = render_model(sphere, option, 0.01)
    assert copy is not sphere and copy.mesh_facenum[0] < sphere.mesh_facenum[0]
    assert sphere.mesh_facenum[0] == 2208  # the simulated model is untouched
    hidden = mujoco.MjvOption()
    hidden.geomgroup[1] = 0
    assert render_model(sphere, hidden, 0.01).mesh_facenum[0] == 2208  # an invisible mesh is left alone
    assert render_model(sphere, option, None).mesh_facenum[0] == 2208


def test_no_backend_names_the_missing_libraries(monkeypatch) -> None:
    monkeypatch.setattr(render.ctypes.util, "find_library", lambda name: None)
    with pytest.raises(RuntimeError, match=r"egl: libEGL not found; osmesa: libOSMesa not found") as err:
        pick_gl_backend()
    assert "\n" not in str(err.value)
    with pytest.raises(RuntimeError, match=r"^no offscreen OpenGL backend works \(osmesa: libOSMesa not found\)"):
        pick_gl_backend(("osmesa",))


def test_gl_environment() -> None:
    assert gl_environment("osmesa") == {"MUJOCO_GL": "osmesa", "PYOPENGL_PLATFORM": "osmesa"}
    with pytest.raises(ValueError, match="unknown GL backend 'glx'"):
        gl_environment("glx")


# ------------------------------------------------------------------------------------------- the real simulator
def _libero():
    pytest.importorskip("libero.libero", reason="needs the sim extra: pip install -e '.[sim]'")
    os.environ.setdefault("MUJOCO_GL", "egl")  # read by robosuite when it is first imported
    from tempovla.sim.env import init_states, make_env

    return make_env, init_states("libero_object", 0)[0]


@pytest.mark.sim
@pytest.mark.slow
def test_a_fast_libero_env_renders_upright_cameras_and_culling_changes_no_pixel() -> None:
    make_env, init = _libero()
    with make_env("libero_object", 0, images=True) as env:
        render.fast_offscreen(env)
        assert offscreen_settings(env.sim.model) == CHEAP
        record = env.env_args()["render"]  # what the data files say about how their images were made
        assert (record["offscreen_size"], record["offsamples"], record["mesh_cell_m"]) == (128, 0, render.DEFAULT_CELL)
        assert record["frustum_cull"] and "robot0_eye_in_hand" in record["near_cameras"]
        ctx = env.sim._render_context_offscreen
        assert (ctx.con.offWidth, ctx.con.offHeight, ctx.con.offSamples) == (128, 128, 0)
        before, after = ctx._tempovla_triangles
        assert after < before / 4
        obs = env.reset(init)  # a soft reset keeps the context
        assert env.sim._render_context_offscreen is ctx
        for key in ("agentview_rgb", "eye_in_hand_rgb"):
            assert obs[key].shape == (128, 128, 3) and obs[key].dtype == np.uint8
            assert obs[key].std() > 10  # a scene, not a blank buffer
        culled = env.sim.render(camera_name="robot0_eye_in_hand", width=128, height=128)
        render.fast_offscreen(env, cull=False)
        whole = env.sim.render(camera_name="robot0_eye_in_hand", width=128, height=128)
        np.testing.assert_array_equal(culled, whole)


@pytest.mark.sim
@pytest.mark.slow
def test_the_settings_survive_a_hard_reset() -> None:
    _libero()
    from libero.libero.envs.env_wrapper import OffScreenRenderEnv

    from tempovla.sim.env import task_info

    bddl = task_info("libero_object", 0).bddl_file
    env = OffScreenRenderEnv(bddl_file_name=bddl, camera_heights=64, camera_widths=64)
    try:
        assert env.env.hard_reset  # LIBERO's default: every reset compiles a new model and a new render context
        render.fast_offscreen(env)
        sim = env.sim
        assert 'offsamples="0"' in env.env._xml_processor(env.env.model.get_xml())
        obs = env.reset()
        assert env.sim is not sim
        assert offscreen_settings(env.sim.model) == {**CHEAP, "offwidth": 64, "offheight": 64}
        fast = env.sim._render_context_offscreen._tempovla_fast
        assert (fast.size, fast.cell) == (64, render.DEFAULT_CELL)
        assert obs["agentview_image"].shape == (64, 64, 3) and obs["agentview_image"].std() > 10
    finally:
        env.close()


@pytest.mark.sim
@pytest.mark.slow
def test_rendering_on_request_changes_no_image_and_no_state() -> None:
    """Steps without the cameras leave physics and every later image exactly as rendering each step does."""
    make_env, init = _libero()
    rng = np.random.default_rng(0)
    actions = np.clip(rng.normal(0.0, 0.5, size=(12, 7)), -1.0, 1.0)
    asked = {3, 4, 11}  # the steps whose images are read
    with make_env("libero_object", 0, images=True) as env:

        def run(render) -> list[dict]:
            env.reset(init, settle_steps=2)
            return [{**env.step(a, render=render(t))[0], "sim": env.get_sim_state()} for t, a in enumerate(actions)]

        full = run(lambda t: True)
        part = run(lambda t: t in asked)
    for t, (a, b) in enumerate(zip(full, part, strict=True)):
        np.testing.assert_array_equal(b["sim"], a["sim"], err_msg=f"simulator state at step {t}")
        np.testing.assert_array_equal(b["state"], a["state"])
        for key in ("agentview_rgb", "eye_in_hand_rgb"):
            if t in asked:
                np.testing.assert_array_equal(b[key], a[key], err_msg=f"{key} at step {t}")
            else:
                assert key not in b
