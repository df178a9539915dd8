"""The worlds: the household text world (``"alfworld"``), the MuJoCo tabletop arm (``"arm"``) and the real
world through a person (``"open"``).

``askloop.sim.make(env_id, **options)`` builds one (see ``registry``).
"""

from askloop.sim.registry import UnknownWorldError, make, make_world, register, spec, world_ids

__all__ = ["UnknownWorldError", "make", "make_world", "register", "spec", "world_ids"]
