"""The external cameras' images: `SimConfig(external_rgb=True)` / `sphinx-lab generate --store-external-rgb`
and the optional `rgb_<camera>` fields of the hybrid dataset (docs/dataset_format.md)."""

import shutil

import h5py
import numpy as np
import pytest

from sphinx_lab import generate, tasks
from sphinx_lab.data.format import STEP_FIELDS, validate_episode_arrays
from sphinx_lab.data.reader import HybridDataset
from sphinx_lab.data.synthetic import synthetic_episode
from sphinx_lab.data.writer import DatasetWriter
from sphinx_lab.errors import ConfigError, DatasetError
from sphinx_lab.sim.base import SimConfig, make_backend

CAMS = ("cam_left", "cam_right")


def _episode(T_images=None, side=16, **images):
    e = synthetic_episode(0, num_points=16, seg_len=2, settle=1)
    T = e.num_steps if T_images is None else T_images
    for cam in CAMS:
        e.steps[f"rgb_{cam}"] = np.random.default_rng(1).integers(0, 256, (T, side, side + 2, 3), dtype=np.uint8)
    e.steps.update(images)
    return e


# ---- the format: optional fields, written, read and validated ------------------------------------


def test_optional_fields_round_trip_exactly_and_old_files_stay_valid(tmp_path):
    path = str(tmp_path / "d.h5")
    w = DatasetWriter(path, task="synthetic", task_spec_hash="s", backend="synthetic")
    e = _episode()
    w.append(e)
    w.append(synthetic_episode(1, num_points=16, seg_len=2, settle=1))  # an episode without them
    ds = HybridDataset(path)
    ds.check()
    ds.validate()
    assert ds.extra_fields == [["rgb_cam_left", "rgb_cam_right"], []]
    assert ds.external_cameras(0) == list(CAMS) and ds.external_cameras(1) == []
    a = ds.load(0)
    assert set(a.steps) == set(STEP_FIELDS) | {"rgb_cam_left", "rgb_cam_right"}
    for cam in CAMS:
        assert a[f"rgb_{cam}"].dtype == np.uint8 and np.array_equal(a[f"rgb_{cam}"], e[f"rgb_{cam}"])
    assert set(ds.load(1).steps) == set(STEP_FIELDS)
    assert set(ds.load(0, fields=["mode", "rgb_cam_left"]).steps) == {"mode", "rgb_cam_left"}
    with h5py.File(path) as f:
        assert int(f.attrs["schema_version"]) == 1
        assert f["episodes/ep_000000/rgb_cam_left"].chunks == (1, 16, 18, 3)  # one step per chunk, as the other images


@pytest.mark.parametrize(
    "bad,msg",
    [
        (dict(T_images=5), "expected"),  # wrong number of steps
        (dict(rgb_cam_left=np.zeros((1, 8, 8, 4), np.uint8)), "expected (T, H, W, 3)"),  # 4 channels (T fixed below)
        (dict(rgb_cam_left=np.zeros((1, 8, 8), np.uint8)), "expected (T, H, W, 3)"),
        (dict(rgb_cam_left=np.zeros((1, 0, 8, 3), np.uint8)), "expected (T, H, W, 3)"),
        (dict(rgb_cam_left=np.full((1, 8, 8, 3), 0.5)), "non-integer values"),
        (dict(rgb_cam_left=np.full((1, 8, 8, 3), 300)), "outside 0..255"),
        (dict(**{"rgb_cam-left": np.zeros((1, 8, 8, 3), np.uint8)}), "not a valid optional field name"),
    ],
)
def test_a_wrong_external_image_is_rejected_naming_the_field(tmp_path, bad, msg):
    e = _episode(**{k: v for k, v in bad.items() if k == "T_images"})
    T = e.num_steps
    for k, v in bad.items():
        if k != "T_images":
            e.steps[k] = np.repeat(v, T, axis=0)
    field = next((k for k in bad if k != "T_images"), "rgb_cam_left")
    path = str(tmp_path / "d.h5")
    w = DatasetWriter(path, task="synthetic", task_spec_hash="s", backend="synthetic")
    with pytest.raises(DatasetError, match="rgb_cam") as ei:
        w.append(e)
    assert msg in str(ei.value) and field in str(ei.value)
    assert len(HybridDataset(path)) == 0  # nothing written


def test_validation_rejects_a_wrong_shape_rgb_cam_left_in_memory_and_on_read(tmp_path):
    e = _episode()
    validate_episode_arrays(e.steps, strict_dtype=True)
    steps = dict(e.steps, rgb_cam_left=e["rgb_cam_left"][:, :, :, :2])
    with pytest.raises(DatasetError, match=r"rgb_cam_left.*expected \(T, H, W, 3\)"):
        validate_episode_arrays(steps)
    path = str(tmp_path / "d.h5")
    DatasetWriter(path, task="synthetic", task_spec_hash="s", backend="synthetic").append(e)
    with h5py.File(path, "a") as f:  # an edited file: a wrong shape, then a wrong dtype
        g = f["episodes/ep_000000"]
        del g["rgb_cam_left"]
        g["rgb_cam_left"] = np.zeros((e.num_steps, 8, 8), np.uint8)
    with pytest.raises(DatasetError, match="rgb_cam_left"):
        HybridDataset(path).check()
    with h5py.File(path, "a") as f:
        g = f["episodes/ep_000000"]
        del g["rgb_cam_left"]
        g["rgb_cam_left"] = np.zeros((e.num_steps, 8, 8, 3), np.uint16)
    with pytest.raises(DatasetError, match="rgb_cam_left.*dtype uint16, expected uint8"):
        HybridDataset(path).check()
    with pytest.raises(DatasetError, match="rgb_cam_left"):
        HybridDataset(path).load(0)


# ---- the PyBullet backend and the generator ------------------------------------------------------


@pytest.mark.sim
def test_pybullet_capture_returns_the_rendered_images_only_when_asked():
    spec = tasks.get("can")
    plain, rgb = (make_backend("pybullet", spec, SimConfig(external_rgb=x)) for x in (False, True))
    try:
        for sim in (plain, rgb):
            sim.reset(3)
        for _ in range(2):
            a, b = plain.capture(), rgb.capture()
            assert a.external_rgb is None
            assert sorted(b.external_rgb) == sorted(c.name for c in spec.scene().external_cameras()) == list(CAMS)
            for cam, img in b.external_rgb.items():
                info = rgb.camera_info()[cam]
                assert img.shape == (info["height"], info["width"], 3) and img.dtype == np.uint8
                assert np.array_equal(img, rgb.render_rgb(cam))  # the very image of the camera now
            for k in ("points_xyz", "points_rgb", "points_count", "wrist_rgb"):
                assert np.array_equal(getattr(a, k), getattr(b, k)), k  # the cloud is unchanged
            st = plain.get_state()
            plain.apply(st.ee_pose, 0.0)
            rgb.apply(st.ee_pose, 0.0)
    finally:
        plain.close()
        rgb.close()


@pytest.fixture(scope="module")
def generated(tmp_path_factory):
    d = tmp_path_factory.mktemp("xrgb")
    out = {}
    for flag in (True, False):
        path = str(d / f"can_{flag}.h5")
        cfg = generate.GenerateConfig(
            task="can", backend="pybullet", episodes=2, seed=0, out=path, store_external_rgb=flag, progress=False
        )
        s = generate.run(cfg)
        assert s["complete"] and s["stored"] == 2
        out[flag] = path
    return out


@pytest.mark.sim
def test_generate_store_external_rgb_on_pybullet(generated):
    ds, plain = HybridDataset(generated[True]), HybridDataset(generated[False])
    ds.validate()
    assert ds.extra_fields == [["rgb_cam_left", "rgb_cam_right"]] * 2
    assert plain.extra_fields == [[], []]
    with h5py.File(generated[False]) as f:
        assert not [k for n in f["episodes"] for k in f["episodes"][n] if k.startswith("rgb_")]
    spec = tasks.get("can")
    sim = make_backend("pybullet", spec, SimConfig())
    try:
        for i in range(2):
            e, p = ds.load(i), plain.load(i)
            assert e.seed == p.seed
            for cam in CAMS:
                c = e.cameras[cam]
                assert e[f"rgb_{cam}"].shape == (e.num_steps, c["height"], c["width"], 3)
            # the default dataset is bit-identical with or without the flag (the images are only added)
            assert set(e.steps) - set(p.steps) == {"rgb_cam_left", "rgb_cam_right"}
            for k in STEP_FIELDS:
                assert np.array_equal(e[k], p[k], equal_nan=True), (i, k)
            assert {k: v for k, v in ds.meta[i].items() if k != "name"} == {k: v for k, v in plain.meta[i].items() if k != "name"}
            # step 0 is the state right after reset(seed), which a rebuilt scene reproduces exactly
            sim.reset(e.seed)
            for cam in CAMS:
                assert np.array_equal(e[f"rgb_{cam}"][0], sim.render_rgb(cam)), (i, cam)
            # and later steps agree with the cloud: every point's colour is a pixel of that step's images
            t = e.num_steps // 2
            pixels = {tuple(x) for c in CAMS for x in e[f"rgb_{c}"][t].reshape(-1, 3).tolist()}
            assert all(tuple(x) in pixels for x in e["points_rgb"][t].tolist())
            assert not np.array_equal(e["rgb_cam_left"][t], e["rgb_cam_left"][0])  # the scene moved
    finally:
        sim.close()


@pytest.mark.sim
def test_resuming_with_another_store_external_rgb_setting_is_refused(generated, tmp_path):
    for flag in (True, False):
        path = str(tmp_path / f"r_{flag}.h5")
        shutil.copy(generated[flag], path)
        cfg = generate.GenerateConfig(
            task="can", backend="pybullet", episodes=3, out=path, store_external_rgb=not flag, progress=False
        )
        with pytest.raises(ConfigError, match="resume it with the same setting"):
            generate.run(cfg)
        assert len(HybridDataset(path)) == 2


def test_store_external_rgb_is_off_by_default():
    assert generate.GenerateConfig().store_external_rgb is False and SimConfig().external_rgb is False


# ---- ManiSkill (where it can render) -------------------------------------------------------------


@pytest.mark.sim
def test_maniskill_capture_returns_the_rendered_images_only_when_asked():
    from sphinx_lab.sim import render_device

    dev = render_device.detect()
    if not dev.usable:
        pytest.skip(f"ManiSkill rendering is unavailable: {dev.detail}")
    sim = make_backend("maniskill", tasks.get("can"), SimConfig(external_rgb=True, camera_size=64))
    try:
        sim.reset(2)
        o = sim.capture()
        assert sorted(o.external_rgb) == list(CAMS)
        for cam, img in o.external_rgb.items():
            assert img.shape == (64, 64, 3) and img.dtype == np.uint8
            assert np.array_equal(img, sim.render_rgb(cam))
        sim.cfg.external_rgb = False
        assert sim.capture().external_rgb is None
    finally:
        sim.close()
