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
