"""The terminal's progress bars (rich): the ETA of a bar that moves once per run."""

import io

import pytest
from rich.console import Console

from qdffdt_bench.util.progress import EtaColumn, make_progress


@pytest.mark.parametrize("started_at", [0, 50])
def test_eta_from_the_steps_done_when_rich_has_no_recent_rate(started_at):
    """A suite's "runs 2/3" bar moves every ten minutes: rich's own estimate (the updates of the last 30 s) is
    none, so it showed -:--:-- at 2 of 3 runs; ours: the time per step so far (2 in 20 minutes: 0:10:00 for the
    last), counted from where the bar started (a resumed run's bar starts at its checkpoint, here 50 of 53)."""
    clock = [1000.0]
    bars = make_progress(Console(file=io.StringIO(), force_terminal=True, width=120))
    bars.get_time = lambda: clock[0]
    total = 3 if started_at == 0 else 53
    tid = bars.add_task("toy qdffdt: runs", total=total, completed=started_at, info="")
    for _ in range(2):
        clock[0] += 600.0
        bars.update(tid, advance=1)
    task = bars.tasks[0]
    assert task.time_remaining is None  # rich alone: -:--:--
    column = next(c for c in bars.columns if isinstance(c, EtaColumn))
    assert column.render(task).plain == "0:10:00"
    bars.update(tid, advance=1)
    assert column.render(bars.tasks[0]).plain != "0:10:00"  # done: rich's own rendering again
