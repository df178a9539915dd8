"""Access: evaluator API keys, volunteers' invitations, episodes' public ids and owners, and the facts of each question.

Old episodes get a random public id, no owner (only researchers see them), and count as
server-seeded (their seed is shown to researchers only). Seeds get 64 bits: the server now picks
them from 2**53, too many to search for the one behind an episode.

Revision ID: 0004
Revises: 0003
Create Date: 2026-12-15
"""

import secrets

import sqlalchemy as sa
from alembic import op

revision = "0004"
down_revision = "0003"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table(
        "api_keys",
        sa.Column("id", sa.Integer(), primary_key=True),
        sa.Column("name", sa.String(64), nullable=False),
        sa.Column("key_hash", sa.String(64), nullable=False, unique=True),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("revoked_at", sa.DateTime(timezone=True), nullable=True),
    )
    op.create_table(
        "invitations",
        sa.Column("id", sa.Integer(), primary_key=True),
        sa.Column("code_hash", sa.String(64), nullable=False, unique=True),
        sa.Column("max_uses", sa.Integer(), nullable=True),
        sa.Column("uses", sa.Integer(), nullable=False),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
    )
    with op.batch_alter_table("episodes") as batch:
        batch.alter_column("seed", existing_type=sa.Integer(), type_=sa.BigInteger(), existing_nullable=False)
        batch.add_column(sa.Column("public_id", sa.String(32), nullable=True))
        batch.add_column(sa.Column("owner_key_id", sa.Integer(), nullable=True))
        batch.add_column(sa.Column("seed_chosen", sa.Boolean(), nullable=False, server_default=sa.false()))
    episodes = sa.table("episodes", sa.column("id", sa.Integer()), sa.column("public_id", sa.String()))
    connection = op.get_bind()
    for (episode_id,) in connection.execute(sa.select(episodes.c.id)).all():
        connection.execute(
            episodes.update().where(episodes.c.id == episode_id).values(public_id=secrets.token_urlsafe(12))
        )
    with op.batch_alter_table("episodes") as batch:
        batch.alter_column("public_id", existing_type=sa.String(32), nullable=False)
        batch.alter_column("seed_chosen", existing_type=sa.Boolean(), server_default=None)
        batch.create_unique_constraint("uq_episodes_public_id", ["public_id"])
        batch.create_foreign_key("fk_episodes_owner_key_id", "api_keys", ["owner_key_id"], ["id"])
        batch.create_index("ix_episodes_owner_key_id", ["owner_key_id"])
    with op.batch_alter_table("turns") as batch:
        batch.add_column(sa.Column("facts", sa.Text(), nullable=True))
    with op.batch_alter_table("volunteers") as batch:
        batch.add_column(sa.Column("invitation_id", sa.Integer(), nullable=True))
        batch.create_foreign_key("fk_volunteers_invitation_id", "invitations", ["invitation_id"], ["id"])


def downgrade() -> None:
    with op.batch_alter_table("volunteers") as batch:
        batch.drop_constraint("fk_volunteers_invitation_id", type_="foreignkey")
        batch.drop_column("invitation_id")
    with op.batch_alter_table("turns") as batch:
        batch.drop_column("facts")
    with op.batch_alter_table("episodes") as batch:
        batch.drop_index("ix_episodes_owner_key_id")
        batch.drop_constraint("fk_episodes_owner_key_id", type_="foreignkey")
        batch.drop_constraint("uq_episodes_public_id", type_="unique")
        batch.drop_column("seed_chosen")
        batch.drop_column("owner_key_id")
        batch.drop_column("public_id")
        batch.alter_column("seed", existing_type=sa.BigInteger(), type_=sa.Integer(), existing_nullable=False)
    op.drop_table("invitations")
    op.drop_table("api_keys")
