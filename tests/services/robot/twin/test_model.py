"""The twin's model (physics settings, UR10e kinematics, Menagerie switch) and its scenarios (validation,
reproducible random draws)."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")  # before mujoco is first imported (it picks its GL platform then)

import logging
import math
from pathlib import Path

import mujoco
import numpy as np
import pytest
from numpy.typing import NDArray
from pydantic import ValidationError

from vlacell.contracts.scenario import (
    BOX_GEOMETRY,
    CUBE_AREA_M,
    DEFAULT_START_JOINTS_RAD,
    MIN_CUBE_SPACING_M,
    BoxSpec,
    CubeSpec,
    Scenario,
)
from vlacell.robot.twin import model as tm
from vlacell.robot.twin.model import TwinModelConfig, build_model

# UR10e standard DH parameters (m, rad)
DH_D = (0.1807, 0.0, 0.0, 0.17415, 0.11985, 0.11655)
DH_A = (0.0, -0.6127, -0.57155, 0.0, 0.0, 0.0)
DH_ALPHA = (math.pi / 2, 0.0, 0.0, math.pi / 2, -math.pi / 2, 0.0)


def dh_flange(q: NDArray[np.float64]) -> NDArray[np.float64]:
    """The UR10e flange (tool0) pose in the base frame from the published DH parameters."""
    pose = np.eye(4)
    for i in range(6):
        ct, st = math.cos(q[i]), math.sin(q[i])
        ca, sa = math.cos(DH_ALPHA[i]), math.sin(DH_ALPHA[i])
        pose = pose @ np.array(
            [
                [ct, -st * ca, st * sa, DH_A[i] * ct],
                [st, ct * ca, -ct * sa, DH_A[i] * st],
                [0.0, sa, ca, DH_D[i]],
                [0.0, 0.0, 0.0, 1.0],
            ]
        )
    return pose


def test_physics_and_visual_options_are_the_ones_that_give_honest_grasps() -> None:
    m = build_model()
    assert m.opt.timestep == 0.002
    assert m.opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    assert m.opt.cone == mujoco.mjtCone.mjCONE_ELLIPTIC
    assert m.opt.impratio == 10
    assert m.vis.quality.offsamples == 0
    assert not any(m.light_castshadow)
    moving = [m.body(i).name for i in range(m.nbody) if m.body(i).name.startswith(("arm/", "hand/"))]
    assert all(m.body_gravcomp[m.body(name).id] == 1 for name in moving if name != "arm/base")
    for pad in tm.PADS:
        assert m.geom(pad).priority == 1 and m.geom(pad).condim == 4 and m.geom(pad).solref[0] <= 0.004
    cube = m.geom("cube_green")
    assert cube.condim == 4 and cube.friction[0] == pytest.approx(1.0)
    assert m.body("cube_green").mass == pytest.approx(0.05)
    assert set(tm.CAMERA_IDS.values()) <= {m.camera(i).name for i in range(m.ncam)}


def test_the_model_steps_one_second_without_warnings() -> None:
    m = build_model()
    d = mujoco.MjData(m)
    mujoco.mj_step(m, d, nstep=500)
    assert [int(w.number) for w in d.warning] == [0] * len(d.warning)


def test_the_builtin_arm_matches_the_ur10e_dh_kinematics() -> None:
    m = build_model()
    d = mujoco.MjData(m)
    qadr = [m.jnt_qposadr[m.joint(j).id] for j in tm.ARM_JOINTS]
    site = m.site(tm.ARM_PREFIX + "attachment_site").id
    rng = np.random.default_rng(7)
    for q in [np.zeros(6), *rng.uniform(-3.0, 3.0, size=(5, 6))]:
        d.qpos[qadr] = q
        mujoco.mj_kinematics(m, d)
        want = dh_flange(q)
        np.testing.assert_allclose(d.site_xpos[site], want[:3, 3], atol=1e-9)
        np.testing.assert_allclose(d.site_xmat[site].reshape(3, 3), want[:3, :3], atol=1e-9)
    assert m.jnt_range[m.joint(tm.ARM_JOINTS[2]).id][1] == pytest.approx(math.pi)
    assert m.jnt_range[m.joint(tm.ARM_JOINTS[0]).id][1] == pytest.approx(2 * math.pi)


def test_the_offscreen_buffer_fits_the_largest_camera() -> None:
    config = TwinModelConfig(camera_sizes={"top": (640, 480), "side": (320, 240), "wrist": (200, 600)})
    m = build_model(config)
    assert (m.vis.global_.offwidth, m.vis.global_.offheight) == (640, 600)


def test_a_menagerie_checkout_replaces_the_builtin_arm(tmp_path: Path) -> None:
    # A stand-in checkout: the built-in arm under Menagerie's file name, with a mesh from its meshdir (as
    # Menagerie's visual meshes are) and a marked collision geom, so we can tell it was used.
    folder = tmp_path / "universal_robots_ur10e"
    (folder / "assets").mkdir(parents=True)
    (folder / "assets" / "blob.obj").write_text(
        "v 0 0 0\nv 0.05 0 0\nv 0 0.05 0\nv 0 0 0.05\nf 1 3 2\nf 1 2 4\nf 1 4 3\nf 2 3 4\n"
    )
    xml = tm._ARM_XML.replace(
        '<compiler angle="radian" autolimits="true"/>',
        '<compiler angle="radian" autolimits="true" meshdir="assets"/><asset><mesh file="blob.obj"/></asset>',
    ).replace(
        '<geom name="base_geom"',
        '<geom type="mesh" mesh="blob" contype="0" conaffinity="0" group="2"/><geom name="menagerie_marker"',
    )
    (folder / "ur10e.xml").write_text(xml)
    m = build_model(TwinModelConfig(menagerie_path=tmp_path))
    assert m.nmesh == 1
    assert (
        m.geom(tm.ARM_PREFIX + "menagerie_marker").contype,
        m.geom(tm.ARM_PREFIX + "menagerie_marker").conaffinity,
    ) == (2, 0)
    assert m.body_gravcomp[m.body(tm.ARM_PREFIX + "wrist_3_link").id] == 1
    d = mujoco.MjData(m)
    mujoco.mj_step(m, d, nstep=100)
    assert [int(w.number) for w in d.warning] == [0] * len(d.warning)


def test_a_menagerie_path_without_the_ur10e_falls_back_with_a_warning(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    with caplog.at_level(logging.WARNING):
        m = build_model(TwinModelConfig(menagerie_path=tmp_path))
    assert m.geom(tm.ARM_PREFIX + "base_geom") is not None
    assert "built-in" in caplog.text


# -- scenarios -------------------------------------------------------------------------------------------------


def test_the_default_scenario_is_the_reference_task() -> None:
    s = Scenario.default()
    assert [c.color for c in s.cubes] == ["green"]
    assert (s.box.color, s.box.shape) == ("blue", "square")
    assert s.start_joints_rad == DEFAULT_START_JOINTS_RAD


@pytest.mark.parametrize(
    ("build", "message"),
    [
        (lambda: CubeSpec(color="green", position_m=(1.5, 0.0)), "off the table"),
        (lambda: CubeSpec(color="green", position_m=(0.1, 0.05)), "out of reach"),
        (lambda: BoxSpec(color="blue", shape="square", position_m=(1.0, 0.5)), "out of reach"),
        (lambda: CubeSpec(color="purple", position_m=(0.5, 0.0)), "green"),
        (
            lambda: Scenario(
                cubes=(
                    CubeSpec(color="green", position_m=(0.5, 0.0)),
                    CubeSpec(color="blue", position_m=(0.53, 0.0)),
                ),
                box=BoxSpec(color="blue", shape="square", position_m=(0.6, 0.4)),
            ),
            "cubes green and blue overlap",
        ),
        (
            lambda: Scenario(
                cubes=(CubeSpec(color="green", position_m=(0.6, 0.33)),),
                box=BoxSpec(color="blue", shape="round", position_m=(0.6, 0.4)),
            ),
            "overlaps the round box",
        ),
        (
            lambda: Scenario(
                cubes=(
                    CubeSpec(color="green", position_m=(0.5, 0.0)),
                    CubeSpec(color="green", position_m=(0.7, 0.0)),
                ),
                box=BoxSpec(color="blue", shape="square", position_m=(0.6, 0.4)),
            ),
            "unique, repeated: green",
        ),
        (
            lambda: Scenario(
                cubes=(CubeSpec(color="green", position_m=(0.5, 0.0)),),
                box=BoxSpec(color="blue", shape="square", position_m=(0.6, 0.4)),
                start_joints_rad=(0.0, 0.0, 3.5, 0.0, 0.0, 0.0),
            ),
            r"start_joints_rad\[2\] = 3.5000 rad is outside",
        ),
        (
            lambda: Scenario(cubes=(), box=BoxSpec(color="blue", shape="square", position_m=(0.6, 0.4))),
            "at least 1",
        ),
    ],
)
def test_invalid_scenarios_are_refused_with_a_clear_message(build: object, message: str) -> None:
    with pytest.raises(ValidationError, match=message):
        build()  # type: ignore[operator]


def test_random_scenarios_are_reproducible_and_differ_across_seeds() -> None:
    assert Scenario.random(3) == Scenario.random(3)
    assert Scenario.random(3, n_cubes=4) == Scenario.random(3, n_cubes=4)
    draws = {Scenario.random(seed).model_dump_json() for seed in range(20)}
    assert len(draws) == 20
    assert Scenario.random(5).seed == 5


def test_random_scenarios_respect_the_options_and_the_layout() -> None:
    zones: set[tuple[int, int]] = set()
    for seed in range(60):
        s = Scenario.random(seed, n_cubes=1 + seed % 5, box_shape="cardboard", box_color="black")
        assert len(s.cubes) == 1 + seed % 5
        assert (s.box.shape, s.box.color) == ("cardboard", "black")
        (x0, x1), (y0, y1) = CUBE_AREA_M
        for c in s.cubes:
            assert x0 - 0.02 <= c.position_m[0] <= x1 + 0.02 and y0 - 0.02 <= c.position_m[1] <= y1 + 0.02
        zones.add((round(s.box.position_m[0] * 10), round(s.box.position_m[1] * 10)))
    assert len(zones) >= 8  # the box visits (nearly) all 9 zones
    fixed = Scenario.random(1, n_cubes=2, cube_colors=["orange", "gray"])
    assert [c.color for c in fixed.cubes] == ["orange", "gray"]
    with pytest.raises(ValueError, match="distinct colours"):
        Scenario.random(1, n_cubes=3, cube_colors=["green", "blue"])
    with pytest.raises(ValueError, match="n_cubes"):
        Scenario.random(1, n_cubes=6)


def test_box_geometry_helpers() -> None:
    square, round_ = BOX_GEOMETRY["square"], BOX_GEOMETRY["round"]
    assert square.inside(0.05, 0.05) and not square.inside(0.08, 0.0)
    assert round_.inside(0.05, 0.05) and not round_.inside(0.07, 0.07)
    assert square.covers(0.1, 0.0, margin_m=MIN_CUBE_SPACING_M / 2)
