"""Simulated robot rig: worlds, depth cameras with noise, wheel encoders and an IMU.

``SimRun.plan(SimConfig(...))`` plans a run (motion, ticks, IMU, poses); ``write_dataset``
writes it as a TUM RGB-D folder with wheel/IMU logs (see FORMAT.md); ``SimulatedRig`` and
``ReplayRig`` deliver it live as ``RgbdFrame``, ``WheelTicks`` and ``ImuSample`` in time order.
"""

from drivers.sim.config import NoiseConfig, SimConfig, SimError
from drivers.sim.dataset import DatasetSummary, write_dataset
from drivers.sim.run import SimRun
from drivers.sim.worlds import CORRIDOR_DOOR_DISTANCE_M, WORLDS, World, make_world

__all__ = [
    "CORRIDOR_DOOR_DISTANCE_M", "DatasetSummary", "NoiseConfig", "SimConfig", "SimError", "SimRun",
    "WORLDS", "World", "make_world", "write_dataset",
]
