"""The one error type of the wire format and key scheme: a rejection with a machine-readable reason."""

from __future__ import annotations


class WireError(ValueError):
    """A payload or key expression was rejected.

    `reason` is a short machine-readable word (a counter name: ``malformed``, ``oversized``,
    ``version``, ``non_finite``, ``implausible``, ``sysid_mismatch``, ``kind_mismatch``,
    ``bad_key``, ...); `detail` says which field and why, for logs.
    """

    def __init__(self, reason: str, detail: str = "") -> None:
        self.reason = reason
        self.detail = detail
        super().__init__(f"{reason}: {detail}" if detail else reason)
