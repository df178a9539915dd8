"""The MuJoCo tabletop arm world of the ABA paper's robot-arm tasks.

Copyright (c) 2026 the askloop authors. Original work, MIT licence.
"""

from askloop.sim.arm.tasks import ArmTaskError
from askloop.sim.arm.world import ArmWorld

__all__ = ["ArmTaskError", "ArmWorld"]
