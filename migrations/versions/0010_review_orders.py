"""The review table reads its pages sorted by reward, or filtered by run, from one index each.

The table's order is the sort column, then the time created, then the id (keyset paging). The
plain index on ``total_reward`` gave PostgreSQL the first only, so every page sorted all the
episodes of one reward (a win or a loss: half of them); the one on ``run_id`` left a run's
episodes to be sorted by time on every page. Each becomes the column and ``created_at``, as the
other filters' indexes are. Plain indexes only, made and dropped without SQLite's batch mode, so
that 0009's expression indexes and search triggers stay.

Revision ID: 0010
Revises: 0009
Create Date: 2026-12-15
"""

from alembic import op

revision = "0010"
down_revision = "0009"
branch_labels = None
depends_on = None

COLUMNS = ("total_reward", "run_id")


def upgrade() -> None:
    for column in COLUMNS:
        op.drop_index(f"ix_episodes_{column}", "episodes")
        op.create_index(f"ix_episodes_{column}_created_at", "episodes", [column, "created_at"])


def downgrade() -> None:
    for column in COLUMNS:
        op.drop_index(f"ix_episodes_{column}_created_at", "episodes")
        op.create_index(f"ix_episodes_{column}", "episodes", [column])
