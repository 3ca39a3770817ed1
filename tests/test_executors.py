"""One executor interface (meshprep/infra/executors.py): here, threads, worker processes and a
Dask cluster answer the same calls with the same results, each where it says it runs."""

import os
import threading
import time

import pytest

from meshprep.infra.executors import InProcess, Processes, Threads, local


def square(x):
    return x * x


def where(_):
    return os.getpid(), threading.get_ident()


def slow_where(x):
    time.sleep(0.05)
    return where(x)


def fails(x):
    raise ValueError(f"task {x} failed")


@pytest.fixture(params=["here", "threads", "processes", "cluster"])
def executor(request):
    if request.param == "cluster":
        from meshprep.infra.cluster import Cluster

        ex = Cluster("local:2")
    else:
        ex = {"here": InProcess, "threads": lambda: Threads(2), "processes": lambda: Processes(2)}[request.param]()
    try:
        yield request.param, ex
    finally:
        ex.close()


def test_every_executor_answers_the_same_calls(executor):
    kind, ex = executor
    assert ex.workers == (1 if kind == "here" else 2)
    assert ex.map(square, range(40)) == [x * x for x in range(40)]  # in the items' order
    assert ex.submit(pow, 2, 10).result() == 1024
    with pytest.raises(ValueError, match="task 3 failed"):  # a task's error reaches the caller
        ex.submit(fails, 3).result()


def test_each_runs_where_it_says(executor):
    kind, ex = executor
    me = os.getpid(), threading.get_ident()
    places = set(ex.map(slow_where, range(8)))
    if kind == "here":
        assert places == {me}
    elif kind == "threads":
        assert {p for p, _ in places} == {me[0]} and me[1] not in {t for _, t in places} and len(places) == 2
    else:  # other processes: two of them
        assert me[0] not in {p for p, _ in places} and len({p for p, _ in places}) == 2


def test_imap_yields_in_order_as_tasks_finish():
    with Threads(2) as ex:
        t = time.perf_counter()
        it = ex.imap(lambda x: (time.sleep(0.2 if x == 0 else 0.0), x)[1], range(6))
        assert next(it) == 0 and time.perf_counter() - t >= 0.19  # the first waits for the slow one
        assert list(it) == [1, 2, 3, 4, 5]
    assert list(InProcess().imap(square, range(4))) == [0, 1, 4, 9]


def test_local_gives_the_executor_for_a_thread_count():
    assert isinstance(local(None), InProcess) and isinstance(local(1, "processes"), InProcess)
    with local(2) as ex:
        assert isinstance(ex, Threads) and ex.workers == 2
    with local(2, "processes") as ex:
        assert isinstance(ex, Processes) and ex.workers == 2
    with pytest.raises(ValueError, match="unknown executor kind"):
        local(2, "gpus")
