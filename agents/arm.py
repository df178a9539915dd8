"""The arm's scripted expert as a registered agent."""

from __future__ import annotations

from askloop.agents.base import register
from askloop.sim.arm import ArmExpert


@register("arm-expert")
class ArmExpertAgent:
    """Asks which block and which colours, then ``move_to``s them (``sim.arm.ArmExpert``)."""

    name = "arm-expert"

    def __init__(self) -> None:
        self.expert = ArmExpert()

    def reset(self, observation: str) -> None:
        self.expert.reset()

    def act(self, observation: str) -> str:
        return self.expert(observation)
