"""The old home of the worlds' request schemas, kept while ``backend/services/`` imports them from here.

They are ``askloop.backend.schemas.worlds`` now, and ``options_for`` is ``askloop.backend.services.worlds``'s;
this module goes once the services' import lines follow them.
"""

from askloop.backend.schemas.worlds import (
    ArmEpisodeCreate,
    HouseholdEpisodeCreate,
    InvalidWorldError,
    OpenEpisodeCreate,
    WorldOptions,
)
from askloop.backend.services.worlds import options_for

__all__ = [
    "ArmEpisodeCreate",
    "HouseholdEpisodeCreate",
    "InvalidWorldError",
    "OpenEpisodeCreate",
    "WorldOptions",
    "options_for",
]
