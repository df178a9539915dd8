"""The open world: pending items of a kind (question, look, action) that may stick to one volunteer, the holds by
which a volunteer keeps an episode, and the photos sent with what they saw.

Revision ID: 0005
Revises: 0004
Create Date: 2026-12-15
"""

import sqlalchemy as sa
from alembic import op

revision = "0005"
down_revision = "0004"
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table("questions") as batch:
        batch.add_column(sa.Column("kind", sa.String(8), nullable=False, server_default="question"))
        batch.add_column(sa.Column("sticky", sa.Boolean(), nullable=False, server_default=sa.text("false")))
    op.create_table(
        "episode_holds",
        sa.Column("id", sa.Integer(), primary_key=True),
        sa.Column(
            "episode_id", sa.Integer(), sa.ForeignKey("episodes.id", ondelete="CASCADE"), nullable=False, index=True
        ),
        sa.Column(
            "volunteer_id", sa.Integer(), sa.ForeignKey("volunteers.id", ondelete="CASCADE"), nullable=False, index=True
        ),
        sa.Column("taken_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("left_at", sa.DateTime(timezone=True), nullable=True),
        sa.Column("ended", sa.String(16), nullable=True),
        sa.Column("ended_at", sa.DateTime(timezone=True), nullable=True),
    )
    is_open = sa.text("ended IS NULL")
    for name, column in (("uq_hold_open_episode", "episode_id"), ("uq_hold_open_volunteer", "volunteer_id")):
        op.create_index(name, "episode_holds", [column], unique=True, sqlite_where=is_open, postgresql_where=is_open)
    op.create_table(
        "photos",
        sa.Column("id", sa.Integer(), primary_key=True),
        sa.Column(
            "episode_id", sa.Integer(), sa.ForeignKey("episodes.id", ondelete="CASCADE"), nullable=False, index=True
        ),
        sa.Column("index", sa.Integer(), nullable=False),
        sa.Column(
            "volunteer_id", sa.Integer(), sa.ForeignKey("volunteers.id", ondelete="CASCADE"), nullable=False, index=True
        ),
        sa.Column("media_type", sa.String(16), nullable=False),
        sa.Column("size", sa.Integer(), nullable=False),
        sa.Column("data", sa.LargeBinary(), nullable=False),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.UniqueConstraint("episode_id", "index", name="uq_photo_episode_index"),
    )


def downgrade() -> None:
    op.drop_table("photos")
    op.drop_table("episode_holds")
    with op.batch_alter_table("questions") as batch:
        batch.drop_column("sticky")
        batch.drop_column("kind")
