"""Every SQL statement, a module per aggregate (episodes, questions, volunteers, review, runs, the open world,
invitations, access: keys and review sessions), beside the episode filters and the exports' statements.

Services call these; routes call services, never a store module.
"""
