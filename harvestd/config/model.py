"""The whole YAML file as one model. With no file, every default is the paper's robot on the
simulated drivers."""

from __future__ import annotations

from harvestd.config.arm import ArmConfig
from harvestd.config.base import Section
from harvestd.config.calibration import CalibrationConfig
from harvestd.config.camera import CameraConfig
from harvestd.config.control import ControlConfig
from harvestd.config.daemon import DaemonConfig
from harvestd.config.drivers import DriversConfig
from harvestd.config.marker import MarkerConfig
from harvestd.config.perception import PerceptionConfig
from harvestd.config.pick import PickConfig
from harvestd.config.planner import PlannerConfig
from harvestd.config.sim import SimConfig
from harvestd.config.supervisor import SupervisorConfig
from harvestd.config.vision import VisionConfig


class HarvestdConfig(Section):
    """Root of ``configs/*.yaml``."""

    arm: ArmConfig = ArmConfig()
    control: ControlConfig = ControlConfig()
    pick: PickConfig = PickConfig()
    planner: PlannerConfig = PlannerConfig()
    supervisor: SupervisorConfig = SupervisorConfig()
    camera: CameraConfig = CameraConfig()
    marker: MarkerConfig = MarkerConfig()
    calibration: CalibrationConfig = CalibrationConfig()
    perception: PerceptionConfig = PerceptionConfig()
    vision: VisionConfig = VisionConfig()
    drivers: DriversConfig = DriversConfig()
    sim: SimConfig = SimConfig()
    daemon: DaemonConfig = DaemonConfig()
