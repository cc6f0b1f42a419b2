"""pybullet orchard simulator with exact per-frame ground truth.

``OrchardSim`` builds procedural fruit-tree scenes from a seed and renders an eye-in-hand RGB-D
camera (optionally mounted on a Franka Panda, whose inverse kinematics refuses unreachable
poses) with visible / amodal masks, occlusion, truncation, 3-D centres and diameters per fruit.
pybullet (``pip install "fruitnet[sim]"``) is imported only when a simulator is created.
"""

from fruitnet.active.sim.camera import CameraPose
from fruitnet.active.sim.config import SimConfig
from fruitnet.active.sim.frame import FruitTruth, SimFrame
from fruitnet.active.sim.scene import SceneConfig, SceneDescription, make_scene
from fruitnet.active.sim.simulator import OrchardSim

__all__ = [
    "CameraPose",
    "FruitTruth",
    "OrchardSim",
    "SceneConfig",
    "SceneDescription",
    "SimConfig",
    "SimFrame",
    "make_scene",
]
