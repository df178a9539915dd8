"""Evaluation runs: a run (the agent's configuration, the rooms and seeds), its items (one episode each, claimed by
worker processes under a lease), and the run each episode belongs to.

Revision ID: 0006
Revises: 0005
Create Date: 2026-12-15
"""

import sqlalchemy as sa
from alembic import op

revision = "0006"
down_revision = "0005"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table(
        "runs",
        sa.Column("id", sa.String(32), primary_key=True),
        sa.Column("status", sa.String(16), nullable=False, index=True),
        sa.Column("agent_name", sa.String(64), nullable=False),
        sa.Column("agent_config", sa.JSON(), nullable=False),
        sa.Column("agent_options", sa.JSON(), nullable=False),
        sa.Column("episode", sa.JSON(), nullable=False),
        sa.Column("rooms", sa.JSON(), nullable=False),
        sa.Column("seeds", sa.JSON(), nullable=False),
        sa.Column("examples_sha256", sa.String(64), nullable=True),
        sa.Column("code_version", sa.String(80), nullable=False),
        sa.Column("error", sa.Text(), nullable=True),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("started_at", sa.DateTime(timezone=True), nullable=True),
        sa.Column("ended_at", sa.DateTime(timezone=True), nullable=True),
        sa.Column("owner_key_id", sa.Integer(), sa.ForeignKey("api_keys.id"), nullable=True, index=True),
    )
    with op.batch_alter_table("episodes") as batch:
        batch.add_column(sa.Column("run_id", sa.String(32), nullable=True))
        batch.create_foreign_key("fk_episodes_run_id_runs", "runs", ["run_id"], ["id"], ondelete="SET NULL")
        batch.create_index("ix_episodes_run_id", ["run_id"])
    op.create_table(
        "run_items",
        sa.Column("id", sa.Integer(), primary_key=True),
        sa.Column("run_id", sa.String(32), sa.ForeignKey("runs.id", ondelete="CASCADE"), nullable=False, index=True),
        sa.Column("number", sa.Integer(), nullable=False),
        sa.Column("room", sa.Integer(), nullable=False),
        sa.Column("seed", sa.Integer(), nullable=False),
        sa.Column("status", sa.String(16), nullable=False, index=True),
        sa.Column("episode_id", sa.Integer(), sa.ForeignKey("episodes.id", ondelete="SET NULL"), nullable=True),
        sa.Column("worker", sa.String(96), nullable=True),
        sa.Column("lease_until", sa.DateTime(timezone=True), nullable=True),
        sa.Column("attempts", sa.Integer(), nullable=False),
        sa.Column("error", sa.Text(), nullable=True),
        sa.Column("ended_at", sa.DateTime(timezone=True), nullable=True),
        sa.UniqueConstraint("run_id", "number", name="uq_run_item_number"),
    )


def downgrade() -> None:
    op.drop_table("run_items")
    with op.batch_alter_table("episodes") as batch:
        batch.drop_index("ix_episodes_run_id")
        batch.drop_constraint("fk_episodes_run_id_runs", type_="foreignkey")
        batch.drop_column("run_id")
    op.drop_table("runs")
