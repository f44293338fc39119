"""The batch engine (racfmu.cosim.batch.run_batch), on a real local dask cluster.

Every run of a batch ends once, whatever the count against the window; and the runs go out
in blocks, one message to the scheduler per block, with dask's key cache emptied as the runs
go. Both are the finding of the campaign soak: dask's scheduler kept a record of every
``submit`` (about 200 bytes each in the default span) and its key cache every key, so the
driver grew about 900 bytes a run over 10^5 runs.
"""

from __future__ import annotations

import dask.utils
import pytest
from distributed.diagnostics.plugin import SchedulerPlugin
from racfmu.cosim import batch

#: update_graph messages the scheduler received (the scheduler runs in this process).
GRAPHS: list[int] = []


class CountGraphs(SchedulerPlugin):
    """Counts the scheduler's update_graph calls and the tasks in each."""

    name = "count-graphs"

    def update_graph(self, scheduler, *, keys, **kwargs) -> None:  # noqa: ANN001
        GRAPHS.append(len(keys))


@pytest.fixture(scope="module")
def client():
    with batch.batch_client(1, None) as c:
        yield c


@pytest.mark.parametrize("n", [0, 1, 6, 20, 21, 57])
def test_every_run_ends_once_whatever_the_count(client, n):
    """Fewer runs than the window, a block's worth, the window, one more, many."""
    got: list[tuple[int, int]] = []
    done = batch.run_batch(client, divmod, ((f"t{n}-{i}", (i, 7)) for i in range(n)),
                           got.append)
    assert done == n
    assert sorted(got) == sorted(divmod(i, 7) for i in range(n))


def test_the_runs_go_out_in_blocks_and_the_key_cache_is_emptied(client, monkeypatch):
    monkeypatch.setattr(batch, "KEY_CACHE_EVERY", 25)
    client.register_plugin(CountGraphs())
    GRAPHS.clear()
    n = 200
    window = batch.WINDOW_PER_WORKER * 1 + 4
    batch.run_batch(client, abs, ((f"blocks-{i}", (-i,)) for i in range(n)), lambda _: None)
    assert sum(GRAPHS) == n
    # (one message for the first window, then one per half window)
    assert len(GRAPHS) <= 1 + n // (window // 2) + 1, GRAPHS
    assert max(GRAPHS) > 1
    assert dask.utils.key_split.cache_info().currsize < 25 + window


def test_the_workers_keep_glibc_malloc_as_it_is(client):
    """dask's nanny gives its workers MALLOC_TRIM_THRESHOLD_=65536, which turns off glibc's
    dynamic mmap threshold: every array of a run's record and metrics a fresh mmap (the
    campaign's metrics 3x slower). Ours start without it, and the driver's environment is
    left as it was (the nanny writes it into os.environ before each spawn)."""
    import os

    assert batch._TRIM_AT_START is None  # (the suite's environment does not set it)
    assert set(client.run(os.environ.get, batch.MALLOC_TRIM).values()) == {None}
    assert batch.MALLOC_TRIM not in os.environ
