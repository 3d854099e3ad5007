"""Rover assets, menagerie model-test habits: compile, one noisy second without warnings, names, groups."""

import json
from pathlib import Path

import mujoco
import numpy as np
import pytest

from twin.world.rover_model import (
    ASSET_DIR,
    DEFAULT_NUM_ROLLERS,
    GROUP_ROVER_COLLISION,
    GROUP_ROVER_VISUAL,
    INERTIALS_FILE,
    RoverDesign,
    rover_xml,
    scene_xml,
)
from twin.world.scene import ArenaConfig, SceneConfig, compile_scene

SCENES = {"rollers": ASSET_DIR / "scene.xml", "fast": ASSET_DIR / "scene_fast.xml"}
OBJECTS = [
    (mujoco.mjtObj.mjOBJ_BODY, "nbody"), (mujoco.mjtObj.mjOBJ_JOINT, "njnt"), (mujoco.mjtObj.mjOBJ_GEOM, "ngeom"),
    (mujoco.mjtObj.mjOBJ_SITE, "nsite"), (mujoco.mjtObj.mjOBJ_ACTUATOR, "nu"), (mujoco.mjtObj.mjOBJ_SENSOR, "nsensor"),
    (mujoco.mjtObj.mjOBJ_MESH, "nmesh"), (mujoco.mjtObj.mjOBJ_MATERIAL, "nmat"), (mujoco.mjtObj.mjOBJ_KEY, "nkey"),
]


def composed_models():
    for wheels in ("rollers", "fast"):
        yield wheels, compile_scene(SceneConfig(wheels=wheels, num_pedestrians=3, arena=ArenaConfig(walls=True)))


def noisy_second(model, seed=0):
    """Simulate 1 s under deterministic random torques; return the MuJoCo warning counters."""
    data = mujoco.MjData(model)
    if model.nkey:
        mujoco.mj_resetDataKeyframe(model, data, 0)
    rng = np.random.default_rng(seed)
    lo, hi = model.actuator_ctrlrange[:, 0], model.actuator_ctrlrange[:, 1]
    limited = model.actuator_ctrllimited.astype(bool)
    for _ in range(round(1.0 / model.opt.timestep)):
        u = rng.normal(0.0, 0.5, model.nu)
        data.ctrl[:] = np.where(limited, lo + (hi - lo) * (0.5 + 0.5 * np.tanh(u)), u)
        mujoco.mj_step(model, data)
    assert np.all(np.isfinite(data.qpos)) and np.all(np.isfinite(data.qvel))
    return np.array(data.warning.number)


@pytest.mark.parametrize("wheels", SCENES)
def test_scene_compiles_and_has_home_keyframe(wheels):
    model = mujoco.MjModel.from_xml_path(str(SCENES[wheels]))
    key = model.key("home")
    assert key.qpos.shape == (model.nq,)
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, key.id)
    mujoco.mj_forward(model, data)
    # The home pose rests on the floor: wheels touch it, the chassis does not.
    assert data.ncon >= 4


@pytest.mark.parametrize("wheels", SCENES)
def test_one_noisy_second_without_warnings(wheels):
    warnings = noisy_second(mujoco.MjModel.from_xml_path(str(SCENES[wheels])))
    assert not warnings.any(), {mujoco.mjtWarning(i).name: int(n) for i, n in enumerate(warnings) if n}


def test_composed_scenes_noisy_second_without_warnings():
    for wheels, model in composed_models():
        warnings = noisy_second(model, seed=1)
        assert not warnings.any(), (wheels, warnings)


def test_every_element_is_named():
    models = [mujoco.MjModel.from_xml_path(str(p)) for p in SCENES.values()] + [m for _, m in composed_models()]
    for model in models:
        for objtype, count in OBJECTS:
            for i in range(getattr(model, count)):
                if objtype == mujoco.mjtObj.mjOBJ_BODY and i == 0:
                    continue  # the world body
                name = mujoco.mj_id2name(model, objtype, i)
                assert name, f"unnamed {objtype.name} #{i} in {model.names[:30]!r}"


def test_rover_geoms_in_rover_groups_only():
    for _, model in composed_models():
        for g in range(model.ngeom):
            name = model.geom(g).name
            group = int(model.geom_group[g])
            is_rover = name.startswith("rover/")
            assert (group in (GROUP_ROVER_VISUAL, GROUP_ROVER_COLLISION)) == is_rover, (name, group)
            if name.startswith("pedestrian_"):
                assert model.geom_rgba[g, 3] > 0  # rays skip transparent geoms


def test_lidar_site_at_scan_height():
    design = RoverDesign()
    for path in SCENES.values():
        model = mujoco.MjModel.from_xml_path(str(path))
        data = mujoco.MjData(model)
        mujoco.mj_resetDataKeyframe(model, data, 0)
        mujoco.mj_forward(model, data)
        expected = design.lidar_scan_height_m - design.rest_sink_m
        assert data.site("lidar").xpos[2] == pytest.approx(expected, abs=1e-9)


def test_shipped_xml_is_generated_from_design():
    assert (ASSET_DIR / "rover.xml").read_text() == rover_xml("rollers", DEFAULT_NUM_ROLLERS)
    assert (ASSET_DIR / "rover_fast.xml").read_text() == rover_xml("fast", DEFAULT_NUM_ROLLERS)
    assert (ASSET_DIR / "scene.xml").read_text() == scene_xml("rollers", DEFAULT_NUM_ROLLERS)
    assert (ASSET_DIR / "scene_fast.xml").read_text() == scene_xml("fast", DEFAULT_NUM_ROLLERS)


def test_wheels_touch_only_the_floor():
    for wheels, model in composed_models():
        data = mujoco.MjData(model)
        data.qpos[2] = -RoverDesign().rest_sink_m
        mujoco.mj_forward(model, data)
        names = {tuple(sorted((model.geom(int(c.geom1)).name, model.geom(int(c.geom2)).name)))
                 for c in data.contact[: data.ncon]}
        wheel_pairs = [pair for pair in names if any("roller" in n or "wheel" in n for n in pair)]
        assert len(wheel_pairs) >= 4, (wheels, names)
        assert all(pair[0] == "floor" for pair in wheel_pairs), wheel_pairs


def test_mass_and_inertia_from_meshes():
    design = RoverDesign()
    model = mujoco.MjModel.from_xml_path(str(SCENES["rollers"]))
    total = design.chassis_mass_kg + design.mast_mass_kg + design.lidar_mass_kg
    total += 4 * (design.hub_mass_kg + design.rollers_mass_kg)
    assert model.body_subtreemass[model.body("chassis").id] == pytest.approx(total, rel=1e-6)
    inertials = json.loads(Path(INERTIALS_FILE).read_text())
    # A chassis box of 0.44 x 0.28 x 0.09 m: Izz ~ m (a^2 + b^2) / 12 give or take the mast and LiDAR.
    box_izz = design.chassis_mass_kg * (0.44**2 + 0.28**2) / 12
    assert inertials["chassis"]["fullinertia"][2] == pytest.approx(box_izz, rel=0.1)


def test_footprint_fits_training_radius():
    design = RoverDesign()
    model = mujoco.MjModel.from_xml_path(str(SCENES["rollers"]))
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, 0)
    mujoco.mj_forward(model, data)
    for g in range(model.ngeom):
        if model.geom(g).name.endswith("_collision"):
            # Every collision geom (roller spheres, bumper box corners) stays within the footprint.
            centre = data.geom_xpos[g][:2]
            reach = np.linalg.norm(centre) + (model.geom_size[g, 0] if model.geom_type[g] == 2 else 0.0)
            assert reach <= design.footprint_radius_m + 1e-6, model.geom(g).name


@pytest.mark.parametrize("field", ["wheel_radius_m", "motor_torque_limit_nm"])
def test_design_validation_names_field(field):
    with pytest.raises(ValueError, match=field):
        RoverDesign(**{field: -1.0})


@pytest.mark.parametrize("name", ["rover.xml", "rover_fast.xml"])
def test_rover_alone_compiles(name):
    model = mujoco.MjModel.from_xml_path(str(ASSET_DIR / name))
    assert model.nu == 4 and model.nkey == 1
    assert model.body("chassis").id == 1


@pytest.mark.parametrize("wheels", ["rollers", "fast"])
def test_mass_scale_scales_every_rover_body_and_nothing_else(wheels):
    from twin.world.rover_model import RoverDesign
    from twin.world.scene import SceneConfig, compile_scene

    base = compile_scene(SceneConfig(wheels=wheels, num_pedestrians=2))
    heavy = compile_scene(SceneConfig(wheels=wheels, num_pedestrians=2, design=RoverDesign(mass_scale=1.5)))
    rover = np.array([base.body(i).name.startswith("rover/") for i in range(base.nbody)])
    assert rover.sum() > 3
    np.testing.assert_allclose(heavy.body_mass[rover], 1.5 * base.body_mass[rover], rtol=1e-5)
    np.testing.assert_allclose(heavy.body_inertia[rover], 1.5 * base.body_inertia[rover], rtol=1e-4)
    np.testing.assert_array_equal(heavy.body_mass[~rover], base.body_mass[~rover])  # world, pedestrians
    with pytest.raises(ValueError, match="mass_scale"):
        RoverDesign(mass_scale=0.0)
