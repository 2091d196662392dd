"""Driving a robot through a world and recording what its sensors see."""

from pcslam.simulate.robot import PurePursuit, Trajectory
from pcslam.simulate.run import SimulatedRun, simulate

__all__ = ["PurePursuit", "SimulatedRun", "Trajectory", "simulate"]
