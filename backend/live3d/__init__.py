"""Live 3D: the MuJoCo arm streamed to the browser with viser, through the API's own port.

``bridge`` builds a model's viser scene once and then assigns body poses; ``player`` plays
recorded motion at real speed; ``viewer`` is one episode's viser servers; ``hub`` follows
episodes and owns their viewers; ``relay`` serves them at ``/viser/{episode_id}/``.

Copyright (c) 2026 the askloop authors. Original work, MIT licence.
"""

from askloop.backend.live3d.hub import Live3DHub

__all__ = ["Live3DHub"]
