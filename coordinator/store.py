"""The task store: tasks and their phase history in SQLite, so a restarted coordinator resumes.

    >>> from coordinator.store import TaskStore
    >>> with TaskStore("/tmp/tasks.db") as store:                 # doctest: +SKIP
    ...     task = store.create_task({"object": "box1", "to": [2, 0, 0]}, now=0.0)
    ...     store.record_phase(task.task_id, "approach", stamp=1.0, reason="assigned d1, d2")
    ...     [(t.task_id, phase) for t, phase in store.resume_points()]

* The default path is ``$XDG_DATA_HOME/comanip/tasks.db`` (``~/.local/share/comanip/tasks.db``
  without XDG_DATA_HOME); ``comanip coordinator --db PATH`` overrides it.
* Durability: WAL journal, ``synchronous=FULL``, and every change is one ``BEGIN IMMEDIATE``
  transaction (a phase change writes the history row and the task row together), so a crash
  at any point leaves either the old or the new state, never half of one, and a committed
  change survives a process kill.
* Resume: :meth:`TaskStore.resume_points` gives every unfinished task (status ``pending``,
  ``active`` or ``held``) with the phase to resume from (:func:`coordinator.phases.resume_phase`
  of its last recorded phase).
* One store per process; a second connection (another process) sees committed changes. Each
  instance guards its connection with a lock, so threads may share it.
"""

from __future__ import annotations

import json
import os
import sqlite3
import threading
import uuid
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, Protocol, get_args

from common.errors import ComanipError, InvalidInputError, UnknownNameError
from common.keys import check_name
from coordinator.phases import Phase, parse_phase, resume_phase

SCHEMA_VERSION = 1
Status = Literal["pending", "active", "held", "done", "failed", "cancelled"]
STATUSES: tuple[str, ...] = get_args(Status)
UNFINISHED: tuple[str, ...] = ("pending", "active", "held")

_SCHEMA = """
CREATE TABLE IF NOT EXISTS tasks (
    task_id    TEXT PRIMARY KEY,
    spec       TEXT NOT NULL,
    status     TEXT NOT NULL,
    phase      TEXT NOT NULL,
    reason     TEXT NOT NULL DEFAULT '',
    data       TEXT NOT NULL DEFAULT '{}',
    created_at REAL NOT NULL,
    updated_at REAL NOT NULL,
    revision   INTEGER NOT NULL DEFAULT 0
);
CREATE TABLE IF NOT EXISTS phase_history (
    id       INTEGER PRIMARY KEY AUTOINCREMENT,
    task_id  TEXT NOT NULL REFERENCES tasks(task_id),
    phase    TEXT NOT NULL,
    status   TEXT NOT NULL,
    stamp    REAL NOT NULL,
    reason   TEXT NOT NULL DEFAULT '',
    data     TEXT NOT NULL DEFAULT '{}'
);
CREATE INDEX IF NOT EXISTS phase_history_task ON phase_history(task_id, id);
CREATE INDEX IF NOT EXISTS tasks_status ON tasks(status);
"""


class StoreError(ComanipError):
    """The task store cannot be opened or written. The message names the file."""


def default_db_path(environ: Mapping[str, str] | None = None) -> Path:
    """``$XDG_DATA_HOME/comanip/tasks.db``, or ``~/.local/share/comanip/tasks.db``."""
    env = os.environ if environ is None else environ
    base = env.get("XDG_DATA_HOME") or ""
    root = Path(base) if base and Path(base).is_absolute() else Path.home() / ".local" / "share"
    return root / "comanip" / "tasks.db"


@dataclass(frozen=True)
class TaskRecord:
    """A task as stored: its submitted ``spec`` (JSON object), status, current phase, the reason
    of the last change, coordinator ``data`` (e.g. the assignment, JSON object), times [s]."""

    task_id: str
    spec: dict[str, Any]
    status: Status
    phase: Phase
    reason: str
    data: dict[str, Any]
    created_at: float
    updated_at: float
    revision: int

    @property
    def finished(self) -> bool:
        return self.status not in UNFINISHED


@dataclass(frozen=True)
class PhaseRecord:
    seq: int
    task_id: str
    phase: Phase
    status: Status
    stamp: float
    reason: str
    data: dict[str, Any]


def _json(value: Mapping[str, Any] | None, what: str) -> str:
    try:
        return json.dumps(dict(value or {}), sort_keys=True, allow_nan=False)
    except (TypeError, ValueError) as exc:
        raise InvalidInputError(
            f"{what} is not JSON-serialisable ({exc}); give a mapping of "
            "strings, numbers, lists and mappings"
        ) from None


def _status_of(phase: Phase) -> Status:
    if phase == Phase.DONE:
        return "done"
    if phase == Phase.FAILED:
        return "failed"
    if phase == Phase.HELD:
        return "held"
    if phase == Phase.PENDING:
        return "pending"
    return "active"


class TaskStoreLike(Protocol):
    """What the task supervisor writes through and reads: :class:`TaskStore`, or a stand-in."""

    def create_task(
        self, spec: Mapping[str, Any], now: float, task_id: str | None = None
    ) -> TaskRecord: ...

    def record_phase(
        self,
        task_id: str,
        phase: Phase | str,
        stamp: float,
        reason: str = "",
        data: Mapping[str, Any] | None = None,
    ) -> TaskRecord: ...

    def update_data(self, task_id: str, data: Mapping[str, Any], stamp: float) -> TaskRecord: ...

    def cancel(self, task_id: str, stamp: float, reason: str = ...) -> TaskRecord: ...

    def get(self, task_id: str) -> TaskRecord: ...

    def list_tasks(self, status: Status | None = None) -> list[TaskRecord]: ...

    def history(self, task_id: str) -> list[PhaseRecord]: ...

    def resume_points(self) -> list[tuple[TaskRecord, Phase]]: ...


class TaskStore:
    """Tasks in one SQLite file (``path``; default :func:`default_db_path`, ``":memory:"`` for a
    throw-away store). ``busy_timeout_s``: how long a write waits for another writer."""

    def __init__(
        self, path: str | os.PathLike[str] | None = None, *, busy_timeout_s: float = 5.0
    ) -> None:
        self.path = Path(path) if path is not None else default_db_path()
        self._lock = threading.RLock()
        try:
            if str(self.path) != ":memory:":
                self.path.parent.mkdir(parents=True, exist_ok=True)
            self._db = sqlite3.connect(
                str(self.path),
                timeout=busy_timeout_s,
                isolation_level=None,
                check_same_thread=False,
            )
            self._db.execute("PRAGMA journal_mode=WAL")
            self._db.execute("PRAGMA synchronous=FULL")
            self._db.execute("PRAGMA foreign_keys=ON")
            version = int(self._db.execute("PRAGMA user_version").fetchone()[0])
            if version > SCHEMA_VERSION:
                self._db.close()
                raise StoreError(
                    f"task store {self.path} has schema {version}; this build reads "
                    f"up to {SCHEMA_VERSION}"
                )
            with self._transaction() as cur:
                for stmt in _SCHEMA.split(";"):
                    if stmt.strip():
                        cur.execute(stmt)
                cur.execute(f"PRAGMA user_version={SCHEMA_VERSION}")
        except sqlite3.Error as exc:
            db = getattr(self, "_db", None)
            if db is not None:
                db.close()
            raise StoreError(f"cannot open the task store {self.path}: {exc}") from None

    # --- plumbing -----------------------------------------------------------------------
    def close(self) -> None:
        with self._lock:
            self._db.close()

    def __enter__(self) -> TaskStore:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @contextmanager
    def _transaction(self) -> Iterator[sqlite3.Cursor]:
        with self._lock:
            cur = self._db.cursor()
            try:
                cur.execute("BEGIN IMMEDIATE")
                yield cur
                cur.execute("COMMIT")
            except BaseException:
                if self._db.in_transaction:
                    self._db.execute("ROLLBACK")
                raise
            finally:
                cur.close()

    def _row(self, task_id: str) -> tuple[Any, ...]:
        row = self._db.execute(
            "SELECT task_id, spec, status, phase, reason, data, created_at, "
            "updated_at, revision FROM tasks WHERE task_id = ?",
            (task_id,),
        ).fetchone()
        if row is None:
            raise UnknownNameError(
                f"unknown task {task_id!r}; known tasks are "
                f"{[t.task_id for t in self.list_tasks()][:20]}"
            )
        return tuple(row)

    @staticmethod
    def _record(row: tuple[Any, ...]) -> TaskRecord:
        tid, spec, status, phase, reason, data, created, updated, rev = row
        return TaskRecord(
            tid,
            json.loads(spec),
            status,
            Phase(phase),
            reason,
            json.loads(data),
            float(created),
            float(updated),
            int(rev),
        )

    # --- tasks --------------------------------------------------------------------------
    def create_task(
        self, spec: Mapping[str, Any], now: float, task_id: str | None = None
    ) -> TaskRecord:
        """Store a new task in phase ``pending``. ``task_id`` (a key-safe name) defaults to a
        fresh ``t-<12 hex>``."""
        tid = check_name(task_id or f"t-{uuid.uuid4().hex[:12]}", "task id")
        body = _json(spec, f"task {tid!r} spec")
        try:
            with self._transaction() as cur:
                cur.execute(
                    "INSERT INTO tasks (task_id, spec, status, phase, reason, created_at, "
                    "updated_at) VALUES (?, ?, 'pending', 'pending', 'submitted', ?, ?)",
                    (tid, body, now, now),
                )
                cur.execute(
                    "INSERT INTO phase_history (task_id, phase, status, stamp, reason) "
                    "VALUES (?, 'pending', 'pending', ?, 'submitted')",
                    (tid, now),
                )
        except sqlite3.IntegrityError:
            raise InvalidInputError(f"task id {tid!r} already exists; choose another") from None
        return self.get(tid)

    def record_phase(
        self,
        task_id: str,
        phase: Phase | str,
        stamp: float,
        reason: str = "",
        data: Mapping[str, Any] | None = None,
    ) -> TaskRecord:
        """Move a task to ``phase`` (history row and task row in one transaction). ``data``,
        if given, replaces the task's coordinator data (e.g. the assignment)."""
        ph = parse_phase(str(phase))
        status = _status_of(ph)
        body = _json(data, f"task {task_id!r} data") if data is not None else None
        with self._transaction() as cur:
            row = cur.execute("SELECT status FROM tasks WHERE task_id = ?", (task_id,)).fetchone()
            if row is None:
                raise UnknownNameError(f"unknown task {task_id!r}")
            if row[0] not in UNFINISHED:
                raise InvalidInputError(
                    f"task {task_id!r} is {row[0]}; a finished task takes no "
                    f"more phases (asked: {ph.value})"
                )
            cur.execute(
                "INSERT INTO phase_history (task_id, phase, status, stamp, reason, data) "
                "VALUES (?, ?, ?, ?, ?, ?)",
                (task_id, ph.value, status, stamp, reason, body or "{}"),
            )
            cur.execute(
                "UPDATE tasks SET phase = ?, status = ?, reason = ?, updated_at = ?, "
                "revision = revision + 1, data = COALESCE(?, data) WHERE task_id = ?",
                (ph.value, status, reason, stamp, body, task_id),
            )
        return self.get(task_id)

    def update_data(self, task_id: str, data: Mapping[str, Any], stamp: float) -> TaskRecord:
        """Replace the task's coordinator data without a phase change (e.g. a re-timed schedule)."""
        body = _json(data, f"task {task_id!r} data")
        with self._transaction() as cur:
            n = cur.execute(
                "UPDATE tasks SET data = ?, updated_at = ?, revision = revision + 1 "
                "WHERE task_id = ?",
                (body, stamp, task_id),
            ).rowcount
            if n == 0:
                raise UnknownNameError(f"unknown task {task_id!r}")
        return self.get(task_id)

    def cancel(
        self, task_id: str, stamp: float, reason: str = "cancelled by the user"
    ) -> TaskRecord:
        """Cancel an unfinished task (its phase stays as it was, the status becomes cancelled)."""
        with self._transaction() as cur:
            row = cur.execute(
                "SELECT status, phase FROM tasks WHERE task_id = ?", (task_id,)
            ).fetchone()
            if row is None:
                raise UnknownNameError(f"unknown task {task_id!r}")
            if row[0] not in UNFINISHED:
                raise InvalidInputError(
                    f"task {task_id!r} is already {row[0]}; only pending, "
                    "active or held tasks can be cancelled"
                )
            cur.execute(
                "INSERT INTO phase_history (task_id, phase, status, stamp, reason) "
                "VALUES (?, ?, 'cancelled', ?, ?)",
                (task_id, row[1], stamp, reason),
            )
            cur.execute(
                "UPDATE tasks SET status = 'cancelled', reason = ?, updated_at = ?, "
                "revision = revision + 1 WHERE task_id = ?",
                (reason, stamp, task_id),
            )
        return self.get(task_id)

    def get(self, task_id: str) -> TaskRecord:
        with self._lock:
            return self._record(self._row(task_id))

    def list_tasks(self, status: Status | None = None) -> list[TaskRecord]:
        """Every task (or those with ``status``), oldest first."""
        if status is not None and status not in STATUSES:
            raise InvalidInputError(f"status {status!r} is not valid; use one of {STATUSES}")
        q = (
            "SELECT task_id, spec, status, phase, reason, data, created_at, updated_at, revision "
            "FROM tasks"
        )
        with self._lock:
            if status is None:
                rows = self._db.execute(q + " ORDER BY created_at, task_id").fetchall()
            else:
                rows = self._db.execute(
                    q + " WHERE status = ? ORDER BY created_at, task_id", (status,)
                ).fetchall()
        return [self._record(tuple(r)) for r in rows]

    def history(self, task_id: str) -> list[PhaseRecord]:
        """The task's phase changes, in order."""
        with self._lock:
            self._row(task_id)
            rows = self._db.execute(
                "SELECT id, task_id, phase, status, stamp, reason, data FROM "
                "phase_history WHERE task_id = ? ORDER BY id",
                (task_id,),
            ).fetchall()
        return [
            PhaseRecord(int(i), t, Phase(p), s, float(st), r, json.loads(d))
            for i, t, p, s, st, r, d in rows
        ]

    def unfinished(self) -> list[TaskRecord]:
        """Tasks that are pending, active or held, oldest first."""
        return [t for t in self.list_tasks() if t.status in UNFINISHED]

    def resume_points(self) -> list[tuple[TaskRecord, Phase]]:
        """Every unfinished task with the phase to resume it from (its last safe phase)."""
        return [(t, resume_phase(t.phase)) for t in self.unfinished()]

    def integrity_ok(self) -> bool:
        with self._lock:
            return bool(self._db.execute("PRAGMA integrity_check").fetchone()[0] == "ok")
