"""The MuJoCo tabletop arm world of the ABA paper's robot-arm tasks.

Copyright (c) 2026 the askloop authors. Original work, MIT licence.
"""

from sim.arm.expert import ArmExpert
from sim.arm.tasks import ArmTaskError
from sim.arm.world import ArmWorld

__all__ = ["ArmExpert", "ArmTaskError", "ArmWorld"]
