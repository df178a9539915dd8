"""Every SQL statement, a module per aggregate: episodes, questions, volunteers, review, runs and the open world.

Services call these; routes call services, never a store module.
"""
