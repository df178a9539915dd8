"""Indexes for the review table's filters, sorting and dialogue search.

Plain indexes (in the models too) for the columns the table filters and sorts on; indexes on the
expressions ``askloop.backend.store.filters`` reads the variant, task and split with
(written here exactly as it writes them, so that each database uses them); and a trigram index of
every turn's text and reply: on SQLite an FTS5 table kept by triggers, on PostgreSQL ``pg_trgm``
GIN indexes. These last two kinds are per database and so not in the models.

Keep this migration after every one that alters ``episodes`` or ``turns``: SQLite's batch mode
recreates a table it alters, and drops what it cannot reflect (expression indexes, triggers).

Revision ID: 0009
Revises: 0008
Create Date: 2026-12-15
"""

import sqlalchemy as sa
from alembic import op

revision = "0009"
down_revision = "0008"
branch_labels = None
depends_on = None

FILTERED = ("env", "agent", "answerer", "outcome")
"""Each with the table's default order (newest first), so that a filtered page reads only its rows."""
PLAIN = (
    ("ix_episodes_created_at", "episodes", ["created_at"]),
    *((f"ix_episodes_{name}_created_at", "episodes", [name, "created_at"]) for name in FILTERED),
    ("ix_episodes_total_reward", "episodes", ["total_reward"]),
    ("ix_turns_volunteer", "turns", ["volunteer"]),
)
CONFIG_FIELDS = ("variant", "task", "split")
SQLITE_SEARCH = (
    "CREATE VIRTUAL TABLE turns_search USING fts5(text, reply, content='turns', content_rowid='id', "
    "tokenize='trigram')",
    "CREATE TRIGGER turns_search_insert AFTER INSERT ON turns BEGIN "
    "INSERT INTO turns_search(rowid, text, reply) VALUES (new.id, new.text, new.reply); END",
    "CREATE TRIGGER turns_search_delete AFTER DELETE ON turns BEGIN "
    "INSERT INTO turns_search(turns_search, rowid, text, reply) VALUES ('delete', old.id, old.text, old.reply); END",
    "CREATE TRIGGER turns_search_update AFTER UPDATE OF text, reply ON turns BEGIN "
    "INSERT INTO turns_search(turns_search, rowid, text, reply) VALUES ('delete', old.id, old.text, old.reply); "
    "INSERT INTO turns_search(rowid, text, reply) VALUES (new.id, new.text, new.reply); END",
    "INSERT INTO turns_search(turns_search) VALUES ('rebuild')",
)


def upgrade() -> None:
    for name, table, columns in PLAIN:
        op.create_index(name, table, columns)
    sqlite = op.get_bind().dialect.name == "sqlite"
    for field in CONFIG_FIELDS:
        expression = f"json_extract(config, '$.{field}')" if sqlite else f"(config ->> '{field}')"
        op.create_index(f"ix_episodes_config_{field}", "episodes", [sa.text(expression), sa.text("created_at")])
    if sqlite:
        for statement in SQLITE_SEARCH:
            op.execute(statement)
        return
    op.execute("CREATE EXTENSION IF NOT EXISTS pg_trgm")
    for column in ("text", "reply"):
        op.execute(f"CREATE INDEX ix_turns_{column}_trigram ON turns USING gin ({column} gin_trgm_ops)")


def downgrade() -> None:
    if op.get_bind().dialect.name == "sqlite":
        for trigger in ("insert", "delete", "update"):
            op.execute(f"DROP TRIGGER turns_search_{trigger}")
        op.execute("DROP TABLE turns_search")
    else:
        for column in ("text", "reply"):
            op.drop_index(f"ix_turns_{column}_trigram", "turns")
    for field in CONFIG_FIELDS:
        op.drop_index(f"ix_episodes_config_{field}", "episodes")
    for name, table, _columns in reversed(PLAIN):
        op.drop_index(name, table)
