"""An episode's public settings, stored when it is created.

Reading an old episode then never depends on today's request schema. Old rows are filled here
by the rule that held when they were written: a household episode's custom room (``layout`` or
``alfworld_game``) is replaced by ``"room"`` naming which it was; an arm episode's settings are
all public.

Revision ID: 0002
Revises: 0001
Create Date: 2026-12-15
"""

from typing import Any

import sqlalchemy as sa
from alembic import op

revision = "0002"
down_revision = "0001"
branch_labels = None
depends_on = None

PRIVATE_ROOMS = ("layout", "alfworld_game")


def public_settings(env: str, config: dict[str, Any]) -> dict[str, Any]:
    settings = dict(config)
    if env == "alfworld":
        for private in PRIVATE_ROOMS:
            if settings.pop(private, None) is not None:
                settings["room"] = private
    return settings


def upgrade() -> None:
    with op.batch_alter_table("episodes") as batch:
        batch.add_column(sa.Column("public_settings", sa.JSON(), nullable=True))
    episodes = sa.table(
        "episodes",
        sa.column("id", sa.Integer()),
        sa.column("env", sa.String()),
        sa.column("config", sa.JSON()),
        sa.column("public_settings", sa.JSON()),
    )
    connection = op.get_bind()
    rows = connection.execute(sa.select(episodes.c.id, episodes.c.env, episodes.c.config)).all()
    for row in rows:
        connection.execute(
            episodes.update()
            .where(episodes.c.id == row.id)
            .values(public_settings=public_settings(row.env, row.config))
        )
    with op.batch_alter_table("episodes") as batch:
        batch.alter_column("public_settings", existing_type=sa.JSON(), nullable=False)


def downgrade() -> None:
    with op.batch_alter_table("episodes") as batch:
        batch.drop_column("public_settings")
