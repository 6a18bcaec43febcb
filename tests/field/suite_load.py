"""Judging a real field run inside the suite.

There two other pytest-xdist workers share the machine's two cores with the run's agents, so
late steps measure the test run, not the swarm: the end-to-end tests accept a failing
`deadlines` check (and the exit status 1 it brings) and no other. Step deadlines are judged by
.ci/run's own quick run, alone on the machine after the suite, and by the full fault matrix."""

from __future__ import annotations

from typing import Any

LOAD_BOUND = frozenset({"deadlines"})
"""The checks a run inside the suite may fail because the suite loads the machine."""


def failed_checks(summary: dict[str, Any]) -> set[str]:
    """The names of the checks of a summary.json's verdict that failed."""
    return {name for name, check in summary["verdict"].items() if not check["ok"]}
