import pytest

from app.settings import SettingsError, load_settings


def test_precedence_flags_over_environment_over_file(tmp_path, monkeypatch):
    f = tmp_path / "s.yaml"
    f.write_text("tracking:\n  method: intensity\n  depth_diff_m: 0.05\nmapping:\n  voxel_size_m: 0.02\n")
    s = load_settings(f)
    assert s.tracking.method == "intensity" and s.mapping.voxel_size_m == 0.02
    monkeypatch.setenv("FUSEMAP_TRACKING__METHOD", "hybrid")
    s = load_settings(f)
    assert s.tracking.method == "hybrid"  # environment beats the file
    assert s.tracking.depth_diff_m == 0.05  # the rest of the file's section survives
    s = load_settings(f, {"tracking": {"method": "point-to-plane"}})
    assert s.tracking.method == "point-to-plane"  # flags beat both


def test_invalid_values_and_unknown_keys_are_named(tmp_path):
    f = tmp_path / "s.yaml"
    f.write_text("tracking:\n  scale: 3\n")
    with pytest.raises(SettingsError, match="scale"):
        load_settings(f)
    f.write_text("traking:\n  scale: 0.5\n")
    with pytest.raises(SettingsError, match="traking"):
        load_settings(f)
    f.write_text("- just a list\n")
    with pytest.raises(SettingsError, match="mapping of sections"):
        load_settings(f)


def test_settings_round_trip_through_yaml(tmp_path):
    s = load_settings(None, {"device": "CUDA:0", "tracking": {"iterations": [4, 2, 1]}})
    f = tmp_path / "used.yaml"
    f.write_text(s.to_yaml())
    again = load_settings(f)
    assert again == s


def test_fusion_section_reaches_the_filter_and_unknown_names_are_refused(tmp_path):
    import numpy as np

    from slam.modes import make_prior
    from slam.rig import Rig
    from slam.types import InputError
    from slam.wheel_odometry import WheelCalibration

    f = tmp_path / "c.yaml"
    f.write_text("fusion: {map_keyframe_clones: 3, visual_floor_m: 0.004}\n")
    s = load_settings(f)
    rig = Rig(WheelCalibration(), np.eye(4), np.eye(4))
    prior = make_prior("fused", rig, fusion_settings=s.fusion)
    assert prior.config.map_keyframe_clones == 3 and prior.config.visual_floor_m == 0.004
    assert prior.config.wheel_noise_per_sqrt_m == rig.calibration.noise_per_sqrt_m  # the rig's, unless set
    with pytest.raises(InputError, match="unknown fusion setting"):
        make_prior("fused", rig, fusion_settings={"no_such_setting": 1})
