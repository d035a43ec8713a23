"""Heat table (capacity, replacement order) and the task state machine and queue."""

import threading

import pytest

from farm.heat import HeatTable
from farm.tasks import DONE, FAILED, MAX_RETRIES, QUEUED, RUNNING, Task, TaskQueue, TransitionError


def test_heat_table_keeps_the_hottest_within_capacity():
    table = HeatTable(2)
    assert table.offer(10, 1, "a", "p10") and table.offer(11, 5, "a", "p11")
    assert not table.offer(12, 1, "a", "p12")  # not hotter than the coldest (10, heat 1)
    assert table.offer(13, 3, "a", "p13")      # hotter: replaces 10
    assert 10 not in table and 13 in table and len(table) == 2
    assert table.peek(13, "a") == "p13" and table.peek(13, "b") is None  # per light key
    table.bump(13)  # a hit (the map tree peeks, then counts)
    table.miss()
    assert table.hits == 1 and table.misses == 1 and table.hit_rate == 0.5
    # The hit raised 13's heat to 4: an offer at 4 is not hotter than the coldest, one at 5 is.
    assert not table.offer(14, 4, "a", "p14") and table.offer(14, 5, "a", "p14")
    assert 13 not in table and 11 in table


def test_heat_table_invalidates_other_light_keys_and_zero_capacity():
    table = HeatTable(3)
    table.offer(1, 1, "old", 1)
    table.offer(2, 1, "new", 2)
    table.invalidate("new")
    assert 1 not in table and 2 in table
    assert not HeatTable(0).offer(1, 100, "a", 1)
    with pytest.raises(ValueError):
        HeatTable(-1)


def test_task_state_machine():
    t = Task(9, "a" * 16, 1.0, (0, 0, 0))
    with pytest.raises(TransitionError):
        t.move(DONE)
    t.move(RUNNING)
    for _ in range(MAX_RETRIES):
        assert t.retry_or_fail() == QUEUED
        t.move(RUNNING)
    assert t.retry_or_fail() == FAILED and t.attempts == MAX_RETRIES + 1
    with pytest.raises(TransitionError):
        t.move(RUNNING)


def test_queue_orders_merges_and_drops():
    q = TaskQueue()
    q.put(Task(1, "k", 1.0, (0, 0, 0)))
    q.put(Task(2, "k", 3.0, (0, 0, 0)))
    merged = q.put(Task(1, "k", 5.0, (0, 0, 0)))  # duplicate: merges, priority rises
    assert len(q) == 2 and merged.priority == 5.0
    assert q.take(timeout=0).key == 1
    q.put(Task(3, "old", 9.0, (0, 0, 0)))
    task = q.take(wanted=lambda t: t.light_key == "k", timeout=0)
    assert task.key == 2 and q.dropped == 1
    assert q.take(timeout=0) is None


def test_queue_take_blocks_until_a_task_arrives():
    q = TaskQueue()
    got = []
    t = threading.Thread(target=lambda: got.append(q.take(timeout=5)))
    t.start()
    q.put(Task(7, "k", 1.0, (0, 0, 0)))
    t.join(5)
    assert got and got[0].key == 7


def test_finished_tasks_can_be_queued_again():
    q = TaskQueue()
    q.put(Task(1, "k", 1.0, (0, 0, 0)))
    t = q.take(timeout=0)
    t.move(DONE)
    q.finish(t)
    assert q.put(Task(1, "k", 1.0, (0, 0, 0))) is not t and len(q) == 1


def test_a_task_asked_for_while_it_is_judged_is_kept_not_dropped():
    q = TaskQueue()
    q.put(Task(1, "k", 1.0, (0, 0, 0)))

    judged = []

    def nobody_near(task):
        judged.append(task)
        if len(judged) == 1:  # nobody near yet, but someone asks meanwhile (another thread)
            q.put(Task(1, "k", 2.0, (0, 0, 0)))
            return False
        return True  # the one who asked is near by the time their task is judged

    taken = q.take(wanted=nobody_near, timeout=0)
    assert taken.key == 1 and taken is judged[1] is not judged[0]  # the request, queued anew
    assert q.dropped == 1 and len(q) == 0  # the first judged task went, the request stayed

    def near(task):  # judged wanted, and asked for meanwhile: one task, never two renders
        q.put(Task(3, "k", 2.0, (0, 0, 0)))
        return True

    q.put(Task(3, "k", 1.0, (0, 0, 0)))
    taken = q.take(wanted=near, timeout=0)
    assert taken.key == 3 and len(q) == 0 and q.take(timeout=0) is None
    # Not asked for again: an unwanted task is dropped.
    q.put(Task(2, "k", 1.0, (0, 0, 0)))
    assert q.take(wanted=lambda t: False, timeout=0) is None
    assert (2, "k") not in q and q.dropped == 2


def test_visitors_work_is_taken_between_a_light_changes_refreshes():
    from farm.tasks import REFRESH_RUN
    q = TaskQueue()
    for key in range(10, 16):  # a light change: the whole tree again, hotter than any visitor
        q.put(Task(key, "k", 10.0 - key * 0.1, (0, 0, 0), refresh=True))
    for key in (100, 101):  # two new places visitors stand in
        q.put(Task(key, "k", 0.5, (0, 0, 0)))
    order = [q.take(timeout=0).key for _ in range(8)]
    assert REFRESH_RUN == 1 and order == [10, 100, 11, 101, 12, 13, 14, 15]
    assert q.take(timeout=0) is None and q.refreshes == 0


def test_a_refresh_a_visitor_asks_for_becomes_their_work():
    q = TaskQueue()
    q.put(Task(1, "k", 9.0, (0, 0, 0), refresh=True))
    q.put(Task(2, "k", 8.0, (0, 0, 0), refresh=True))
    assert q.refreshes == 2
    q.put(Task(2, "k", 0.1, (0, 0, 0)))  # someone stands in node 2's space now
    assert q.refreshes == 1 and len(q) == 2
    assert [q.take(timeout=0).key for _ in range(2)] == [1, 2]  # by priority, 2 kept its own
