import numpy as np

from drivers.sim.config import SimConfig
from drivers.sim.dataset import write_dataset
from drivers.sim.rig import ReplayRig, SimulatedRig
from drivers.sim.run import SimRun
from slam.types import ImuSample, RgbdFrame, WheelTicks


def _check_order(events):
    stamps = [e.stamp_ns for e in events]
    assert stamps == sorted(stamps)


def test_simulated_rig_yields_every_sample_in_time_order():
    cfg = SimConfig(world="lab", scale=0.25, seed=4, max_duration_s=1.0)
    rig = SimulatedRig(cfg, realtime=False)
    events = list(rig.events())
    _check_order(events)
    frames = [e for e in events if isinstance(e, RgbdFrame)]
    ticks = [e for e in events if isinstance(e, WheelTicks)]
    imu = [e for e in events if isinstance(e, ImuSample)]
    run = SimRun.plan(cfg)
    assert (len(frames), len(ticks), len(imu)) == (run.n_frames, len(run.drive.times_s), len(run.imu.times_s))
    assert rig.dropped_frames == 0
    assert np.array_equal(frames[3].depth, run.render_frame(3).depth)
    assert frames[0].depth_scale == 5000.0 and frames[0].intrinsics == rig.intrinsics


def test_replay_rig_reads_back_what_was_written(tmp_path):
    cfg = SimConfig(world="lab", scale=0.25, seed=4, max_duration_s=0.5)
    write_dataset(cfg, tmp_path / "ds")
    live = list(SimulatedRig(cfg, realtime=False).events())
    replay_rig = ReplayRig(tmp_path / "ds", realtime=False)
    replay = list(replay_rig.events())
    _check_order(replay)
    assert [type(e) for e in replay] == [type(e) for e in live]
    assert [e.stamp_ns for e in replay] == [e.stamp_ns for e in live]
    for a, b in zip(live, replay):
        if isinstance(a, RgbdFrame):
            assert np.array_equal(a.depth, b.depth) and np.array_equal(a.colour, b.colour)
        elif isinstance(a, WheelTicks):
            assert (a.left, a.right) == (b.left, b.right)
        else:
            assert np.allclose(a.gyro, b.gyro, atol=1e-9) and np.allclose(a.accel, b.accel, atol=1e-9)
    assert replay_rig.calibration == SimRun.plan(cfg).nominal_calibration


def test_real_time_pacing_keeps_order_and_accounts_for_every_frame():
    cfg = SimConfig(world="lab", scale=0.25, seed=4, max_duration_s=1.0)
    rig = SimulatedRig(cfg, realtime=True, speed=20.0)
    events = list(rig.events())
    _check_order(events)
    n_frames = sum(isinstance(e, RgbdFrame) for e in events)
    assert n_frames + rig.dropped_frames == SimRun.plan(cfg).n_frames
    assert sum(isinstance(e, WheelTicks) for e in events) == 101
