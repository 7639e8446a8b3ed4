"""Matrix Lie groups. Every map broadcasts over leading axes."""

from homtrack.groups.so import (
    expm_skew,
    hat,
    skew,
    so3_exp,
    so3_log,
    unskew,
    vee,
)

__all__ = ["hat", "vee", "skew", "unskew", "so3_exp", "so3_log", "expm_skew"]
