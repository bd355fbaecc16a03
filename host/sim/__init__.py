"""Simulator of the paper's 3-tendon continuum robot: configuration, compiled mechanics and the Plant wrapper."""

from host.sim.config import ConfigError, RobotConfig, load_config
from host.sim.robot import SimulatedRobot, home_cables

__all__ = ["ConfigError", "RobotConfig", "SimulatedRobot", "home_cables", "load_config"]
