"""Request and response bodies of the REST API, a module per area (``schemas.episodes``, ``schemas.runs``, ...).

ORM rows are never returned raw. Each body is imported from its module, so that reading one area's
bodies loads no other.
"""
