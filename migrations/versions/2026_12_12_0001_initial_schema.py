"""Initial schema: roads, APs, subgrids, calibrations and fix history.

Revision ID: 0001
Revises:
Create Date: 2026-12-12 17:30:00
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0001"
down_revision: str | None = None
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

_BigId = sa.BigInteger().with_variant(sa.Integer(), "sqlite")


def upgrade() -> None:
    op.create_table(
        "roads",
        sa.Column("id", sa.String(64), nullable=False),
        sa.Column("name", sa.String(200), nullable=False),
        sa.Column("origin_x", sa.Double(), nullable=False),
        sa.Column("origin_y", sa.Double(), nullable=False),
        sa.Column("heading_deg", sa.Double(), nullable=False),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_roads")),
    )
    op.create_table(
        "aps",
        sa.Column("id", sa.String(64), nullable=False),
        sa.Column("mac", sa.String(17), nullable=False),
        sa.Column("road_id", sa.String(64), nullable=False),
        sa.Column("x", sa.Double(), nullable=False),
        sa.Column("y", sa.Double(), nullable=False),
        sa.ForeignKeyConstraint(
            ["road_id"], ["roads.id"], name=op.f("fk_aps_road_id_roads"), ondelete="RESTRICT"
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_aps")),
        sa.UniqueConstraint("mac", name=op.f("uq_aps_mac")),
    )
    op.create_index(op.f("ix_aps_road_id"), "aps", ["road_id"])
    op.create_table(
        "subgrids",
        sa.Column("id", sa.String(64), nullable=False),
        sa.Column("road_id", sa.String(64), nullable=False),
        sa.Column("ap_a", sa.String(64), nullable=False),
        sa.Column("ap_b", sa.String(64), nullable=False),
        sa.Column("ap_c", sa.String(64), nullable=False),
        sa.Column("ap_d", sa.String(64), nullable=False),
        sa.Column("reference", sa.String(1), nullable=False),
        sa.Column("a_dbm", sa.Double(), nullable=False),
        sa.Column("lambda0", sa.Double(), nullable=False),
        sa.Column("lambda_current", sa.Double(), nullable=True),
        sa.Column("lambda_updated_at", sa.Double(), nullable=True),
        sa.Column("ordinal", sa.Integer(), nullable=False),
        sa.CheckConstraint("reference IN ('A', 'B', 'C', 'D')", name=op.f("ck_subgrids_reference")),
        sa.CheckConstraint("lambda0 > 0", name=op.f("ck_subgrids_lambda0_positive")),
        sa.ForeignKeyConstraint(
            ["road_id"], ["roads.id"], name=op.f("fk_subgrids_road_id_roads"), ondelete="RESTRICT"
        ),
        sa.ForeignKeyConstraint(
            ["ap_a"], ["aps.id"], name=op.f("fk_subgrids_ap_a_aps"), ondelete="RESTRICT"
        ),
        sa.ForeignKeyConstraint(
            ["ap_b"], ["aps.id"], name=op.f("fk_subgrids_ap_b_aps"), ondelete="RESTRICT"
        ),
        sa.ForeignKeyConstraint(
            ["ap_c"], ["aps.id"], name=op.f("fk_subgrids_ap_c_aps"), ondelete="RESTRICT"
        ),
        sa.ForeignKeyConstraint(
            ["ap_d"], ["aps.id"], name=op.f("fk_subgrids_ap_d_aps"), ondelete="RESTRICT"
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_subgrids")),
    )
    for column in ("road_id", "ap_a", "ap_b", "ap_c", "ap_d"):
        op.create_index(op.f(f"ix_subgrids_{column}"), "subgrids", [column])
    op.create_table(
        "calibrations",
        sa.Column("id", _BigId, autoincrement=True, nullable=False),
        sa.Column("subgrid_id", sa.String(64), nullable=False),
        sa.Column("at", sa.Double(), nullable=False),
        sa.Column("trigger", sa.String(16), nullable=False),
        sa.Column("accepted", sa.Boolean(), nullable=False),
        sa.Column("lam", sa.Double(), nullable=True),
        sa.Column("lambda_in_force", sa.Double(), nullable=False),
        sa.Column("a_dbm", sa.Double(), nullable=False),
        sa.Column("reference", sa.String(1), nullable=False),
        sa.Column("reason", sa.String(500), nullable=True),
        sa.Column("peers", sa.JSON(), nullable=False),
        sa.ForeignKeyConstraint(
            ["subgrid_id"],
            ["subgrids.id"],
            name=op.f("fk_calibrations_subgrid_id_subgrids"),
            ondelete="CASCADE",
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_calibrations")),
    )
    op.create_index("ix_calibrations_subgrid_at", "calibrations", ["subgrid_id", "at"])
    op.create_table(
        "fixes",
        sa.Column("id", _BigId, autoincrement=True, nullable=False),
        sa.Column("mac", sa.String(64), nullable=False),
        sa.Column("ts", sa.Double(), nullable=False),
        sa.Column("method", sa.String(32), nullable=False),
        sa.Column("road_id", sa.String(64), nullable=False),
        sa.Column("subgrid_id", sa.String(64), nullable=False),
        sa.Column("k", sa.Integer(), nullable=False),
        sa.Column("case", sa.String(32), nullable=False),
        sa.Column("x", sa.Double(), nullable=True),
        sa.Column("y", sa.Double(), nullable=True),
        sa.Column("s", sa.Double(), nullable=True),
        sa.Column("t", sa.Double(), nullable=True),
        sa.Column("lam", sa.Double(), nullable=False),
        sa.Column("a_dbm", sa.Double(), nullable=False),
        sa.Column("aps", sa.JSON(), nullable=False),
        sa.Column("filtered", sa.JSON(), nullable=True),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_fixes")),
    )
    op.create_index(op.f("ix_fixes_ts"), "fixes", ["ts"])
    op.create_index("ix_fixes_mac_ts", "fixes", ["mac", "ts"])


def downgrade() -> None:
    op.drop_table("fixes")
    op.drop_table("calibrations")
    op.drop_table("subgrids")
    op.drop_table("aps")
    op.drop_table("roads")
