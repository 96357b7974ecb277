"""The task store: survives close/reopen, a second connection, and a process killed mid-write."""

from __future__ import annotations

import os
import signal
import sqlite3
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from common.errors import InvalidInputError, UnknownNameError
from coordinator.phases import Phase
from coordinator.store import StoreError, TaskStore, default_db_path

REPO = Path(__file__).resolve().parents[2]


def test_default_path_follows_xdg_data_home(tmp_path: Path) -> None:
    assert default_db_path({"XDG_DATA_HOME": str(tmp_path)}) == tmp_path / "comanip" / "tasks.db"
    assert default_db_path({}) == Path.home() / ".local" / "share" / "comanip" / "tasks.db"
    assert default_db_path({"XDG_DATA_HOME": "relative/dir"}).is_absolute()


def test_tasks_and_history_survive_close_and_reopen(tmp_path: Path) -> None:
    db = tmp_path / "nested" / "tasks.db"
    with TaskStore(db) as store:
        t = store.create_task({"object": "box1", "to": [2.0, 1.0, 0.0]}, now=1.0, task_id="t1")
        assert t.status == "pending" and t.phase == Phase.PENDING
        store.record_phase("t1", "approach", 2.0, "assigned d1, d2", data={"robots": ["d1", "d2"]})
        store.record_phase("t1", Phase.PRE_GRASP, 3.0, "every ee at pre-grasp")
        store.create_task({"object": "box2"}, now=4.0, task_id="t2")
        store.record_phase("t2", "approach", 5.0)
        store.record_phase("t2", "done", 6.0, "placed")
    with TaskStore(db) as store:
        assert store.integrity_ok()
        t1 = store.get("t1")
        assert t1.phase == Phase.PRE_GRASP and t1.status == "active" and t1.revision == 2
        assert t1.data == {"robots": ["d1", "d2"]} and t1.spec["to"] == [2.0, 1.0, 0.0]
        assert [h.phase for h in store.history("t1")] == [
            Phase.PENDING,
            Phase.APPROACH,
            Phase.PRE_GRASP,
        ]
        assert store.get("t2").finished
        # pre_grasp resumes from a fresh synchronized approach; done tasks are not resumed.
        assert [(t.task_id, p) for t, p in store.resume_points()] == [("t1", Phase.APPROACH)]
        assert [t.task_id for t in store.list_tasks("done")] == ["t2"]


def test_finished_tasks_take_no_more_phases_and_errors_are_clear(tmp_path: Path) -> None:
    with TaskStore(tmp_path / "tasks.db") as store:
        store.create_task({}, now=0.0, task_id="t1")
        with pytest.raises(InvalidInputError, match="already exists"):
            store.create_task({}, now=0.0, task_id="t1")
        with pytest.raises(InvalidInputError, match="task id"):
            store.create_task({}, now=0.0, task_id="bad/id")
        with pytest.raises(InvalidInputError, match="phase 'flying'"):
            store.record_phase("t1", "flying", 1.0)
        with pytest.raises(UnknownNameError, match="t9"):
            store.get("t9")
        with pytest.raises(InvalidInputError, match="JSON"):
            store.create_task({"x": object()}, now=0.0)
        store.cancel("t1", 2.0)
        assert store.get("t1").status == "cancelled" and store.unfinished() == []
        with pytest.raises(InvalidInputError, match="cancelled"):
            store.record_phase("t1", "approach", 3.0)
        with pytest.raises(InvalidInputError, match="already cancelled"):
            store.cancel("t1", 3.0)
        t = store.create_task({}, now=4.0)
        assert t.task_id.startswith("t-")
        assert store.update_data(t.task_id, {"arrive_at": 9.0}, 5.0).data == {"arrive_at": 9.0}


def test_a_second_connection_sees_committed_changes(tmp_path: Path) -> None:
    db = tmp_path / "tasks.db"
    with TaskStore(db) as a, TaskStore(db) as b:
        a.create_task({}, now=0.0, task_id="t1")
        a.record_phase("t1", "carry", 1.0)
        assert b.get("t1").phase == Phase.CARRY
        b.record_phase("t1", "place", 2.0)
        assert a.get("t1").phase == Phase.PLACE


def _child(db: Path, body: str) -> subprocess.Popen[str]:
    code = textwrap.dedent(f"""
        import sqlite3, sys, time
        from coordinator.store import TaskStore
        store = TaskStore({str(db)!r})
    """) + textwrap.dedent(body)
    return subprocess.Popen(
        [sys.executable, "-c", code],
        cwd=REPO,
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONPATH": str(REPO)},
    )


def test_a_process_killed_mid_transaction_loses_nothing_committed(tmp_path: Path) -> None:
    db = tmp_path / "tasks.db"
    with TaskStore(db) as store:
        store.create_task({"object": "box1"}, now=0.0, task_id="t1")
        store.record_phase("t1", "lift", 1.0)
    # The child commits one phase, then starts another transaction and is killed inside it.
    child = _child(
        db,
        """
        store.record_phase("t1", "carry", 2.0, "lifted")
        cur = store._db.cursor()
        cur.execute("BEGIN IMMEDIATE")
        cur.execute("INSERT INTO phase_history (task_id, phase, status, stamp) VALUES ('t1', 'place', 'active', 3.0)")
        cur.execute("UPDATE tasks SET phase = 'place' WHERE task_id = 't1'")
        print("in-transaction", flush=True)
        sys.stdin.readline()
    """,
    )
    assert child.stdout is not None
    assert child.stdout.readline().strip() == "in-transaction"
    child.send_signal(signal.SIGKILL)
    child.wait(timeout=30)
    with TaskStore(db) as store:
        assert store.integrity_ok()
        t = store.get("t1")
        assert t.phase == Phase.CARRY and t.reason == "lifted"
        assert [h.phase for h in store.history("t1")][-1] == Phase.CARRY
        assert [(r.task_id, p) for r, p in store.resume_points()] == [("t1", Phase.CARRY)]
        store.record_phase("t1", "place", 4.0)  # the killed writer's lock is gone
        assert store.get("t1").phase == Phase.PLACE


def test_a_process_killed_after_commit_keeps_the_change(tmp_path: Path) -> None:
    db = tmp_path / "tasks.db"
    child = _child(
        db,
        """
        store.create_task({"object": "box1"}, now=0.0, task_id="t1")
        store.record_phase("t1", "approach", 1.0)
        print("committed", flush=True)
        sys.stdin.readline()
    """,
    )
    assert child.stdout is not None
    assert child.stdout.readline().strip() == "committed"
    child.send_signal(signal.SIGKILL)
    child.wait(timeout=30)
    with TaskStore(db) as store:
        assert store.get("t1").phase == Phase.APPROACH


def test_unreadable_store_raises_store_error(tmp_path: Path) -> None:
    bad = tmp_path / "not_a_db"
    bad.write_bytes(b"this is not sqlite" * 100)
    with pytest.raises(StoreError, match="not_a_db"):
        TaskStore(bad)
    newer = tmp_path / "newer.db"
    con = sqlite3.connect(newer)
    con.execute("PRAGMA user_version=99")
    con.close()
    with pytest.raises(StoreError, match="schema 99"):
        TaskStore(newer)
