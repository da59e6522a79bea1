"""Real-time scheduling request: SCHED_FIFO where permitted, a one-line reason where not."""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys

import pytest

from common.realtime import policy_name, priority_arg, request_fifo

CHILD = """
import json, os, sys, threading
from common.realtime import policy_name, request_fifo
problem = request_fifo(int(sys.argv[1]))
seen = {}
t = threading.Thread(target=lambda: seen.update(thread=policy_name()))  \
# started afterwards: inherits
t.start(); t.join()
print(json.dumps({"problem": problem, "main": policy_name(), "thread": seen["thread"]}))
"""


def _child(priority: int) -> dict[str, object]:
    out = subprocess.run(
        [sys.executable, "-c", CHILD, str(priority)],
        capture_output=True,
        text=True,
        timeout=60,
        check=True,
    )
    result: dict[str, object] = json.loads(out.stdout.strip().splitlines()[-1])
    return result


def _may_use_fifo() -> bool:
    """Whether this host lets an unprivileged change to SCHED_FIFO through (root / CAP_SYS_NICE)."""
    probe = "import os; os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))"
    return (
        subprocess.run([sys.executable, "-c", probe], capture_output=True, timeout=60).returncode
        == 0
    )


def test_fifo_is_set_for_the_process_and_inherited_by_later_threads_or_refused_with_a_reason() -> (
    None
):
    result = _child(7)
    if _may_use_fifo():
        assert result == {"problem": None, "main": "fifo7", "thread": "fifo7"}
    else:
        assert result["main"] == result["thread"] == "other"
        assert "not permitted" in str(result["problem"]) and "CAP_SYS_NICE" in str(
            result["problem"]
        )


def test_priority_zero_leaves_the_default_policy() -> None:
    assert _child(0) == {"problem": None, "main": "other", "thread": "other"}


def test_out_of_range_priorities_are_refused_before_any_syscall() -> None:
    before = policy_name()
    assert "outside 1..99" in str(request_fifo(100))
    assert policy_name() == before  # no change was attempted
    for bad in ("100", "-1", "x"):
        with pytest.raises(argparse.ArgumentTypeError):
            priority_arg(bad)
    assert priority_arg("0") == 0 and priority_arg("99") == 99


@pytest.mark.parametrize("cli", [["simulator-pc", "run"], ["system-pc", "run"]])
def test_the_processes_reject_a_bad_priority_clearly(cli: list[str]) -> None:
    module = {"simulator-pc": "simulator_pc.cli", "system-pc": "system_pc.cli"}[cli[0]]
    out = subprocess.run(
        [sys.executable, "-m", module, *cli[1:], "--rt-priority", "150"],
        capture_output=True,
        text=True,
        timeout=60,
        env={**os.environ},
    )
    assert out.returncode == 2
    assert "--rt-priority" in out.stderr and "1..99" in out.stderr and "Traceback" not in out.stderr
