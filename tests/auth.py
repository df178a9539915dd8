"""The researcher token the tests' servers run with, and the header that carries it."""

from askloop.backend.core.config import DEV_RESEARCHER_TOKEN

RESEARCHER_TOKEN = DEV_RESEARCHER_TOKEN
RESEARCHER_HEADERS = {"Authorization": f"Bearer {RESEARCHER_TOKEN}"}
