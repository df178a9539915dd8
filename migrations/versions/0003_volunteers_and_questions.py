"""Volunteers answering agents' questions: volunteers and their connections, questions, offers (leases) and answers.

Turns get the anonymous id of the volunteer who answered them.

Revision ID: 0003
Revises: 0002
Create Date: 2026-12-15
"""

import sqlalchemy as sa
from alembic import op

revision = "0003"
down_revision = "0002"
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table("episodes") as batch:  # room for "volunteer_then_model"
        batch.alter_column("answerer", existing_type=sa.String(16), type_=sa.String(32), existing_nullable=False)
    with op.batch_alter_table("turns") as batch:
        batch.add_column(sa.Column("volunteer", sa.String(32), nullable=True))
    op.create_table(
        "volunteers",
        sa.Column("id", sa.Integer(), primary_key=True),
        sa.Column("anonymous_id", sa.String(32), nullable=False, unique=True),
        sa.Column("session_hash", sa.String(64), nullable=False, unique=True),
        sa.Column("display_name", sa.String(64), nullable=True),
        sa.Column("consent_version", sa.String(32), nullable=False),
        sa.Column("consented_at", sa.DateTime(timezone=True), nullable=False),
    )
    op.create_table(
        "volunteer_connections",
        sa.Column("id", sa.Integer(), primary_key=True),
        sa.Column(
            "volunteer_id", sa.Integer(), sa.ForeignKey("volunteers.id", ondelete="CASCADE"), nullable=False, index=True
        ),
        sa.Column("connected_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("disconnected_at", sa.DateTime(timezone=True), nullable=True),
    )
    op.create_table(
        "questions",
        sa.Column("id", sa.Integer(), primary_key=True),
        sa.Column(
            "episode_id", sa.Integer(), sa.ForeignKey("episodes.id", ondelete="CASCADE"), nullable=False, index=True
        ),
        sa.Column("index", sa.Integer(), nullable=False),
        sa.Column("text", sa.Text(), nullable=False),
        sa.Column("briefing", sa.Text(), nullable=False),
        sa.Column("status", sa.String(16), nullable=False, index=True),
        sa.Column("model_after", sa.DateTime(timezone=True), nullable=True),
        sa.Column("result", sa.JSON(), nullable=True),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("answered_at", sa.DateTime(timezone=True), nullable=True),
        sa.UniqueConstraint("episode_id", "index", name="uq_question_episode_index"),
    )
    op.create_table(
        "offers",
        sa.Column("id", sa.Integer(), primary_key=True),
        sa.Column(
            "question_id", sa.Integer(), sa.ForeignKey("questions.id", ondelete="CASCADE"), nullable=False, index=True
        ),
        sa.Column(
            "volunteer_id", sa.Integer(), sa.ForeignKey("volunteers.id", ondelete="CASCADE"), nullable=False, index=True
        ),
        sa.Column("offered_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("lease_until", sa.DateTime(timezone=True), nullable=False),
        sa.Column("left_at", sa.DateTime(timezone=True), nullable=True),
        sa.Column("ended", sa.String(16), nullable=True, index=True),
        sa.Column("ended_at", sa.DateTime(timezone=True), nullable=True),
    )
    is_open = sa.text("ended IS NULL")
    for name, column in (("uq_offer_open_question", "question_id"), ("uq_offer_open_volunteer", "volunteer_id")):
        op.create_index(name, "offers", [column], unique=True, sqlite_where=is_open, postgresql_where=is_open)
    op.create_table(
        "answers",
        sa.Column("id", sa.Integer(), primary_key=True),
        sa.Column(
            "question_id", sa.Integer(), sa.ForeignKey("questions.id", ondelete="CASCADE"), nullable=False, index=True
        ),
        sa.Column(
            "volunteer_id", sa.Integer(), sa.ForeignKey("volunteers.id", ondelete="CASCADE"), nullable=False, index=True
        ),
        sa.Column("text", sa.Text(), nullable=False),
        sa.Column("seconds_to_answer", sa.Float(), nullable=False),
        sa.Column("late", sa.Boolean(), nullable=False),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
    )


def downgrade() -> None:
    for table in ("answers", "offers", "questions", "volunteer_connections", "volunteers"):
        op.drop_table(table)
    with op.batch_alter_table("turns") as batch:
        batch.drop_column("volunteer")
    with op.batch_alter_table("episodes") as batch:
        batch.alter_column("answerer", existing_type=sa.String(32), type_=sa.String(16), existing_nullable=False)
