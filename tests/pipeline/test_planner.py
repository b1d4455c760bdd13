"""The planner pipeline: its potential map equals the OpenCV dataset path applied to G's mask
and the LiDAR; streaming (cached features + one new frame) equals encoding all K maps; exact
derivatives equal finite differences; bad sensor inputs name the input."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cict_jax import geometry
from cict_jax import potential_map as pm
from cict_jax.config import preset
from cict_jax.io.input_pipeline import decode_past_maps
from cict_jax.models import trajectory_api as traj
from cict_jax.pipeline import CICTParams, planner
from cict_jax.train.tasks import create_cict_state
from data_pipelines import build

NAME = "synthetic_driving/tiny"


@pytest.fixture(scope="module")
def sample(synthetic_tiny_dir):
    return build.data_source(NAME, "test", synthetic_tiny_dir)[2]


@pytest.fixture(scope="module")
def setup():
    config = preset("tiny")
    state = create_cict_state(config)
    params = CICTParams(state.gan.generator.params, state.trajectory.params)
    return config, params, jax.jit(planner.make_plan_fn(config))


def _past_maps(example):
    return decode_past_maps(example)


def _plan(setup, sample, **kw):
    config, params, fn = setup
    return planner.plan_from_sensors(
        params, config, sample["image"], sample["route_map"], sample["lidar"],
        float(sample["v0"]), plan_fn=fn, **kw,
    )


def test_potential_map_equals_the_opencv_path_on_gs_mask(setup, sample):
    out = _plan(setup, sample)
    camera = geometry.carla_camera()
    # G's own mask in (0, 1) through the dataset's NumPy/OpenCV path (same supersampling).
    mask = out["intention"].astype(np.float32) / 255.0
    expected = pm.potential_map_from_sensors(mask, sample["lidar"], camera, supersample=2)
    diff = np.abs(out["potential_map"].astype(np.int32) - expected.astype(np.int32))
    np.testing.assert_array_equal(out["potential_map"] == 0, expected == 0)
    assert np.median(diff) <= 1 and np.mean(diff > 8) < 0.01


def test_streaming_equals_encoding_all_k_maps(setup, sample):
    config, params, fn = setup
    past = _past_maps(sample)[:-1]
    times = np.linspace(0.0, 3.0, 33, dtype=np.float32)
    out = _plan(setup, sample, past_maps=past, times=times)
    # Independent: the batch encoder over the K maps (past ones + the plan's current map).
    obstacles = planner.obstacles_from_lidar(sample["lidar"])
    raw = fn(params, sample["image"], sample["route_map"], obstacles,
             planner.past_frame_features(params, past, config), np.float32(sample["v0"]), times)
    maps = jnp.concatenate(
        [jnp.asarray(pm.to_network_input(past)), raw["potential_map"][None]], axis=0
    )[None]

    @jax.jit
    def encode_all(maps):
        cond = traj.encode(params.trajectory, maps, jnp.asarray([sample["v0"]]),
                           config.trajectory)
        return traj.kinematics(params.trajectory, cond[0], jnp.asarray(times), config.trajectory)

    kin = encode_all(maps)
    np.testing.assert_allclose(out["positions"], np.asarray(kin.position), rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(out["jerk"], np.asarray(kin.jerk), rtol=1e-3, atol=1e-3)
    # Without a history the new frame fills the K slots: a different plan.
    alone = _plan(setup, sample, times=times)
    assert np.abs(alone["positions"] - out["positions"]).max() > 1e-6


def test_derivatives_match_finite_differences(setup, sample):
    t = np.linspace(0.0, 3.0, 301, dtype=np.float32)
    out = _plan(setup, sample, times=t)
    for lower, higher in (("positions", "velocities"), ("velocities", "accelerations"),
                          ("accelerations", "jerk")):
        fd = np.gradient(out[lower].astype(np.float64), t.astype(np.float64), axis=0)[2:-2]
        exact = out[higher][2:-2]
        assert np.abs(fd - exact).max() < 0.02 * (np.abs(exact).max() + 1e-2), (lower, higher)


def test_batched_plan_equals_planning_each_car_alone(setup, sample):
    config, params, fn = setup
    times = np.linspace(0.0, 3.0, 9, dtype=np.float32)
    obstacles = planner.obstacles_from_lidar(sample["lidar"])
    # Three different cars: the sample, its mirror image with no obstacles, a darker copy.
    cameras = np.stack([sample["image"], sample["image"][:, ::-1], sample["image"] // 2])
    routes = np.stack([sample["route_map"], sample["route_map"][:, ::-1], sample["route_map"]])
    obst = np.stack([obstacles, np.zeros_like(obstacles), obstacles])
    v0 = np.array([float(sample["v0"]), 0.0, 7.5], np.float32)
    past = np.stack([np.asarray(planner.past_frame_features(
        params, _past_maps(sample)[:-1], config))] * 3)
    past[1] *= 0.5
    # Slices of 2 over 3 cars: one full slice and one short one.
    batched = jax.jit(planner.make_batched_plan_fn(config, generator_chunk=2))
    for history in (past, None):
        out = batched(params, cameras, routes, obst, history, v0, times)
        for i in range(3):
            alone = fn(params, cameras[i], routes[i], obst[i],
                       None if history is None else history[i], v0[i], times)
            np.testing.assert_allclose(out["intention"][i], alone["intention"], atol=1e-5)
            np.testing.assert_allclose(out["condition"][i], alone["condition"],
                                       rtol=1e-4, atol=1e-5)
            np.testing.assert_allclose(out["kinematics"].position[i],
                                       alone["kinematics"].position, rtol=1e-4, atol=1e-4)
    assert np.abs(out["condition"][0] - out["condition"][1]).max() > 1e-4
    # Planning from a given intention skips G (the oracle ablation's path).
    from_mask = jax.jit(planner.make_batched_plan_fn(config, from_intention=True))
    masks = np.asarray(out["intention"])
    got = from_mask(params, masks, None, obst, None, v0, times)
    want = jax.jit(planner.make_plan_from_intention_fn(config))(
        params, masks[2], obst[2], None, v0[2], times)
    np.testing.assert_allclose(got["condition"][2], want["condition"], rtol=1e-4, atol=1e-5)
    with pytest.raises(ValueError, match="generator_chunk"):
        planner.make_batched_plan_fn(config, generator_chunk=0)


def test_bad_sensor_inputs_name_the_input(setup, sample):
    config, params, fn = setup
    args = dict(camera=sample["image"], route=sample["route_map"], lidar=sample["lidar"],
                v0=float(sample["v0"]))

    def run(**change):
        kw = {**args, **change}
        return planner.plan_from_sensors(params, config, kw["camera"], kw["route"], kw["lidar"],
                                         kw["v0"], plan_fn=fn)

    with pytest.raises(planner.PlannerInputError, match=r"camera.*\(128, 256, 3\)"):
        run(camera=sample["image"][..., :1])
    with pytest.raises(planner.PlannerInputError, match=r"camera.*\(128, 256, 3\)"):
        run(camera=sample["image"][:, :128])
    with pytest.raises(planner.PlannerInputError, match="route: missing"):
        run(route=None)
    bad = np.array(sample["lidar"])
    bad[5, 2] = np.nan
    with pytest.raises(planner.PlannerInputError, match=r"lidar.*not finite.*\[5\]"):
        run(lidar=bad)
    with pytest.raises(planner.PlannerInputError, match="v0"):
        run(v0=float("nan"))
    with pytest.raises(planner.PlannerInputError, match="past_maps"):
        planner.plan_from_sensors(params, config, **args, past_maps=_past_maps(sample),
                                  plan_fn=fn)


def test_the_acceleration_at_t0_is_required_exactly_where_the_model_reads_it(setup, sample):
    from cict_jax import config as config_lib

    config, params, _ = setup
    anchored = config_lib.replace(config, {"trajectory.anchor": "origin_acceleration",
                                           "trajectory.accel0_source": "history"})
    params_a = params.replace(trajectory=traj.init(jax.random.key(4), anchored.trajectory))
    inputs = (sample["image"], sample["route_map"], sample["lidar"], float(sample["v0"]))
    out = planner.plan_from_sensors(params_a, anchored, *inputs, accel0=[0.4, -0.7])
    np.testing.assert_allclose(out["accelerations"][0], [0.4, -0.7], atol=1e-3)
    with pytest.raises(planner.PlannerInputError, match="accel0: missing"):
        planner.plan_from_sensors(params_a, anchored, *inputs)
    with pytest.raises(planner.PlannerInputError, match=r"accel0: expected a finite \(2,\)"):
        planner.plan_from_sensors(params_a, anchored, *inputs, accel0=[0.4, float("nan")])
    with pytest.raises(planner.PlannerInputError, match=r"accel0: expected a finite \(2,\)"):
        planner.plan_from_sensors(params_a, anchored, *inputs, accel0=[0.4])
    with pytest.raises(planner.PlannerInputError, match="does not read"):
        planner.plan_from_sensors(params, config, *inputs, accel0=[0.4, -0.7])


def test_the_camera_travels_with_the_data_and_a_mismatch_is_refused(synthetic_tiny_dir):
    """Two cameras: the synthetic dataset's CARLA rig (recorded in its metadata) and a lower,
    narrower one. The IPM grid follows the config's camera, and a plan on images of the other
    camera is refused before anything runs."""
    from cict_jax import config as config_lib
    from cict_jax import potential_map as pm
    from cict_jax.pipeline import predict

    carla = geometry.carla_camera()
    recorded = build.dataset_camera(NAME, synthetic_tiny_dir)
    assert recorded == config_lib.CameraConfig.from_camera(carla, 2)
    np.testing.assert_allclose(recorded.to_camera().K, carla.K)
    low = geometry.carla_camera(fov_deg=90.0, z=1.6)
    config_carla = preset("tiny")
    config_low = config_lib.replace(config_carla, {
        "camera.intrinsics": np.ravel(low.K).tolist(),
        "camera.translation": low.t.tolist(),
        "camera.ipm_supersample": 1,
    })
    for config, camera, supersample in ((config_carla, carla, 2), (config_low, low, 1)):
        grid = predict.camera_ipm_grid(config)
        expected = pm.make_ipm_grid(camera, supersample)
        np.testing.assert_array_equal(np.asarray(grid.dst), np.asarray(expected.dst))
        np.testing.assert_allclose(np.asarray(grid.weight), np.asarray(expected.weight))
        planner.check_camera(camera, config)  # its own camera passes
    with pytest.raises(planner.PlannerInputError, match=r"camera_model.*differs.*\(K"):
        planner.check_camera(carla, config_low)
    with pytest.raises(planner.PlannerInputError, match=r"camera_model.*differs.*\(t"):
        planner.check_camera(geometry.carla_camera(z=1.6), config_carla)
    # The same camera at another image size is the same camera.
    planner.check_camera(carla.resized(256, 512), config_carla)
    with pytest.raises(planner.PlannerInputError, match="camera_model"):
        planner.plan_from_sensors(None, config_low, np.zeros((128, 256, 3), np.uint8),
                                  np.zeros((128, 256, 3), np.uint8), np.zeros((1, 4)), 1.0,
                                  camera_model=carla)
    # A checkpoint's config (JSON) carries its camera.
    saved = config_lib.from_dict(config_lib.CICTTrainConfig, config_lib.to_dict(config_low))
    assert saved.camera == config_low.camera and saved.camera != config_carla.camera


def test_auto_precision_is_bfloat16_only_where_the_hardware_multiplies_it():
    amx = frozenset({"sse2", "avx2", "amx_bf16", "amx_tile"})
    avx2 = frozenset({"sse2", "avx2", "fma"})
    assert planner.resolve_precision("auto", platform="cpu", flags=amx) == "bfloat16"
    assert planner.resolve_precision("auto", platform="cpu",
                                     flags=avx2 | {"avx512_bf16"}) == "bfloat16"
    assert planner.resolve_precision("auto", platform="cpu", flags=avx2) == "float32"
    assert planner.resolve_precision("auto", platform="gpu", flags=frozenset()) == "bfloat16"
    for explicit in ("bfloat16", "float32"):
        assert planner.resolve_precision(explicit, platform="cpu", flags=avx2) == explicit
    with pytest.raises(ValueError, match="precision: expected one of auto, bfloat16, float32"):
        planner.resolve_precision("float16")
    from cict_jax.commands import arguments

    assert arguments.PRECISIONS == planner.PRECISIONS


def test_cpu_flags_are_read_from_the_first_flags_line(tmp_path):
    info = tmp_path / "cpuinfo"
    info.write_text("processor\t: 0\nmodel name\t: X\nflags\t\t: fpu sse2 avx2 amx_bf16\n"
                    "processor\t: 1\nflags\t\t: fpu\n")
    assert planner.cpu_flags(str(info)) == {"fpu", "sse2", "avx2", "amx_bf16"}
    assert planner.cpu_flags(str(tmp_path / "missing")) == frozenset()
    # This machine: auto follows its own flags on the CPU backend.
    expected = "bfloat16" if planner.cpu_flags() & planner.BF16_CPU_FLAGS else "float32"
    assert planner.resolve_precision("auto", platform="cpu") == expected
