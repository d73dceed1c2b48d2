"""One COMPLETE trial per (cell, seed) whatever the order in which two processes store a result.

The claim protocol (`harness.sweep.study.SweepStudy`) stores a result in steps (`SweepStudy._storing`, a generator
that yields between two storage calls). These tests drive the stores of two "hosts" (two `SweepStudy` objects on
one study, each with its own storage object where the storage allows it, as two processes have) step by step in
one process, and run every order of their steps (a depth-first search over the choice of who steps next), on
Optuna's in-memory storage; chosen orders also run on the journal file, an SQLite RDB and, when
``GRIDNAV_TEST_PG_URL`` names one, a real PostgreSQL server.

The scene is the one a long sweep met on PostgreSQL: host A's run finished while the server was away past the
retry bound, so its result waited in ``pending-results/``; host B failed A's trial by its heartbeat and ran the
pair again; A came back while B's re-run was in flight, and the pair ended with two COMPLETE trials.
"""

from __future__ import annotations

import itertools
import os
import uuid
import warnings
from collections.abc import Callable, Generator
from dataclasses import dataclass
from pathlib import Path

import optuna
import pytest
from optuna.storages import BaseStorage, InMemoryStorage, RDBStorage
from optuna.trial import FrozenTrial, TrialState

from harness.sweep.result_store import Settled
from harness.sweep.storage import Timing, open_storage
from harness.sweep.study import SweepStudy, fail_trial
from harness.sweep.trial_state import BLOCKED, COMPLETING_ATTR, pair_of

PAIR = (0, 0)
TIMING = Timing(heartbeat_seconds=1, grace_seconds=60, retry_seconds=5)
Actor = Generator[str | None, None, Settled | None]


# --- two hosts on one study -------------------------------------------------------------------------------------

@dataclass
class Hosts:
    """Host A and host B's views of one study, and what to close afterwards."""

    a: SweepStudy
    b: SweepStudy
    close: Callable[[], None]

    def trials(self) -> list[FrozenTrial]:
        return [t for t in self.b.study.get_trials(deepcopy=False) if pair_of(t) == PAIR]


def in_memory(_: Path, name: str) -> Hosts:
    storage = InMemoryStorage()  # one object: the storage is the process's memory
    return _hosts(name, lambda: storage, None, Path("/nonexistent"), lambda: None)


def journal(folder: Path, name: str) -> Hosts:
    return _hosts(name, lambda: open_storage(None, folder, timing=TIMING), None, folder, lambda: None)


def sqlite(folder: Path, name: str) -> Hosts:
    # One database file for the module: creating Optuna's tables costs a second a time.
    url = f"sqlite:///{SQLITE_FOLDER[0] if SQLITE_FOLDER else folder}/study.db"
    SQLITE_FOLDER[:] = [url.removeprefix("sqlite:///").removesuffix("/study.db")]
    made: list[RDBStorage] = []

    def storage() -> RDBStorage:
        with warnings.catch_warnings():  # heartbeats are "experimental" in Optuna
            warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
            made.append(RDBStorage(url, heartbeat_interval=TIMING.heartbeat_seconds,
                                   grace_period=TIMING.grace_seconds))
        return made[-1]

    return _hosts(name, storage, url, folder, lambda: [s.engine.dispose() for s in made])


SQLITE_FOLDER: list[str] = []


def postgres(folder: Path, name: str) -> Hosts:
    url = os.environ["GRIDNAV_TEST_PG_URL"]
    made: list[BaseStorage] = []

    def storage() -> BaseStorage:
        made.append(open_storage(url, folder, timing=TIMING))
        return made[-1]

    def close() -> None:
        optuna.delete_study(study_name=name, storage=made[0])
        for each in made:
            each.engine.dispose()  # type: ignore[attr-defined]

    return _hosts(name, storage, url, folder, close)


def _hosts(name: str, storage: Callable[[], BaseStorage], url: str | None, folder: Path,
           close: Callable[[], None]) -> Hosts:
    first = optuna.create_study(study_name=name, storage=storage(), direction="minimize")
    second = optuna.load_study(study_name=name, storage=storage())
    return Hosts(SweepStudy(first, url, folder, TIMING), SweepStudy(second, url, folder, TIMING), close)


def storages() -> list[object]:
    found = [pytest.param(journal, id="journal"), pytest.param(sqlite, id="sqlite")]
    reason = "GRIDNAV_TEST_PG_URL names no PostgreSQL server"
    found.append(pytest.param(postgres, id="postgresql", marks=pytest.mark.skipif(
        not os.environ.get("GRIDNAV_TEST_PG_URL"), reason=reason)))
    return found


# --- the scene --------------------------------------------------------------------------------------------------

@dataclass
class Scene:
    hosts: Hosts
    actors: list[Actor]
    settled: dict[str, Settled | None]


def store(study: SweepStudy, number: int, trial_id: int, run: str, settled: dict[str, Settled | None]) -> Actor:
    """One host's store of its run's result (``run``: whose result it is, stored as the ``run`` attribute)."""
    result = yield from study._storing(number, trial_id, PAIR, 5.0 if run == "A" else 7.0, {"run": run}, {}, {})
    settled[run] = result
    return result


def rerun(hosts: Hosts, settled: dict[str, Settled | None], *, fail_first: int | None = None) -> Actor:
    """Host B: (first fail A's trial ``fail_first``, as its stale-trial check does once A's heartbeats stopped
    past the grace), claim the pair's waiting trial, train, store its result."""
    if fail_first is not None:
        a_trial = next(t for t in hosts.b.study.get_trials(deepcopy=False) if t.number == fail_first)
        fail_trial(hosts.b.study._storage, a_trial, {})
        hosts.b.enqueue_missing([PAIR], retry_failed=False)
        yield None
    claim = hosts.b.claim()
    if claim is None:  # dropped at its claim: the pair is stored, or being stored
        settled["B"] = None
        return None
    yield None
    return (yield from store(hosts.b, claim.number, claim.trial_id, "B", settled))


def a_claims(hosts: Hosts) -> FrozenTrial:
    """Host A enqueues the pair, claims it and runs it: trial 0, RUNNING, A's."""
    hosts.a.enqueue_missing([PAIR], retry_failed=False)
    claim = hosts.a.claim()
    assert claim is not None and claim.number == 0
    return hosts.a.trials()[0]


def scene_late(hosts: Hosts) -> Scene:
    """A's trial was failed while A waited out the outage; B enqueued the pair again. A stores its result late
    (on a new trial) while B claims, runs and stores the re-run."""
    trial = a_claims(hosts)
    fail_trial(hosts.b.study._storage, trial, {})
    hosts.b.enqueue_missing([PAIR], retry_failed=False)
    settled: dict[str, Settled | None] = {}
    return Scene(hosts, [store(hosts.a, 0, trial._trial_id, "A", settled), rerun(hosts, settled)], settled)


def scene_failed_while_storing(hosts: Hosts) -> Scene:
    """A stores its result on its own trial while B, at any step of it, fails that trial and runs the pair
    again."""
    trial = a_claims(hosts)
    settled: dict[str, Settled | None] = {}
    return Scene(hosts, [store(hosts.a, 0, trial._trial_id, "A", settled), rerun(hosts, settled, fail_first=0)],
                 settled)


def scene_two_late(hosts: Hosts) -> Scene:
    """Two hosts each kept a result of the pair (both were cut off past the grace, one after the other) and store
    them late at once."""
    first = a_claims(hosts)
    fail_trial(hosts.b.study._storage, first, {})
    hosts.b.enqueue_missing([PAIR], retry_failed=False)
    claim = hosts.b.claim()
    assert claim is not None
    second = next(t for t in hosts.trials() if t.number == claim.number)
    fail_trial(hosts.a.study._storage, second, {})
    settled: dict[str, Settled | None] = {}
    return Scene(hosts, [store(hosts.a, 0, first._trial_id, "A", settled),
                         store(hosts.b, claim.number, claim.trial_id, "B", settled)], settled)


# --- every order of the steps -----------------------------------------------------------------------------------

def run_order(scene: Scene, order: list[int]) -> tuple[list[int], list[list[int]]]:
    """Step the scene's actors: the i-th step is actor ``order[i]``'s, then actor 0's (or the first that may
    step) once ``order`` is used up. An actor that yielded `BLOCKED` may step again only once another actor made
    a step that was not blocked. Returns the order taken and the orders that choose otherwise at one of the steps
    after ``order`` (the search's next branches)."""
    live, blocked, taken, branches = list(range(len(scene.actors))), set(), [], []
    while live:
        may = [i for i in live if i not in blocked]
        assert may, f"every store waits on another: {taken}"
        if len(taken) < len(order):
            pick = order[len(taken)]
            assert pick in may, (order, taken)
        else:
            pick = may[0]
            branches += [[*taken, other] for other in may[1:]]
        taken.append(pick)
        try:
            step = next(scene.actors[pick])
        except StopIteration:
            live.remove(pick)
            step = None
        if step == BLOCKED:
            blocked.add(pick)
        else:
            blocked.clear()
    return taken, branches


def check_one_complete(scene: Scene, order: list[int]) -> None:
    """The pair has one COMPLETE trial, nothing of it is left RUNNING, every other trial of it is A's failed one or
    withdrawn naming a trial of the pair, and the stores' outcomes say which result was kept."""
    trials = scene.hosts.trials()
    by_number = {t.number: t for t in trials}
    complete = [t for t in trials if t.state == TrialState.COMPLETE]
    assert len(complete) == 1, (order, [(t.number, t.state.name, t.user_attrs) for t in trials])
    kept = complete[0]
    assert not [t for t in trials if t.state in (TrialState.RUNNING, TrialState.WAITING)], order
    for trial in trials:
        if trial.state == TrialState.PRUNED:
            assert pair_of(by_number[trial.user_attrs["duplicate_of"]]) == PAIR, order
        elif trial.state == TrialState.FAIL:
            assert "error" not in trial.user_attrs and trial.number in (0, 1), order
    stored = [run for run, settled in scene.settled.items() if settled is not None and settled.stored]
    assert stored == [kept.user_attrs["run"]], (order, scene.settled)
    assert kept.value == (5.0 if stored == ["A"] else 7.0)
    assert kept.user_attrs[COMPLETING_ATTR] is True
    for run, settled in scene.settled.items():
        if settled is not None and not settled.stored:
            assert pair_of(by_number[settled.number]) == PAIR, (order, run)
    assert scene.hosts.a.completed([PAIR])[PAIR].number == kept.number


def every_order(make: Callable[[Hosts], Scene], tmp_path: Path) -> list[list[int]]:
    """Run the scene in every order of its actors' steps (in-memory storage); returns the orders."""
    todo: list[list[int]] = [[]]
    seen: list[list[int]] = []
    for count in itertools.count():
        if not todo:
            break
        order = todo.pop()
        scene = make(in_memory(tmp_path, f"every-{count}"))
        taken, branches = run_order(scene, order)
        check_one_complete(scene, taken)
        todo += branches
        seen.append(taken)
    return seen


@pytest.mark.parametrize("make", [scene_late, scene_failed_while_storing, scene_two_late],
                         ids=["late-result-and-rerun", "failed-while-storing", "two-late-results"])
def test_every_order_of_two_stores_leaves_one_complete_trial_per_pair(make: Callable[[Hosts], Scene],
                                                                      tmp_path: Path) -> None:
    orders = every_order(make, tmp_path)
    assert len(orders) == len({tuple(o) for o in orders}) > 20
    # both outcomes occur: sometimes A's result is kept, sometimes B's
    kept = set()
    for order in orders:
        scene = make(in_memory(tmp_path, "again"))
        run_order(scene, order)
        kept.add(next(t.user_attrs["run"] for t in scene.hosts.trials() if t.state == TrialState.COMPLETE))
    assert kept == {"A", "B"}


# --- chosen orders on the real storages -------------------------------------------------------------------------

A, B = 0, 1
#: Orders of `scene_late` (A: try its own trial, look for a COMPLETE trial of the pair, add its late trial, read,
#: complete or withdraw; B: claim, mark its trial completing, read, complete or withdraw), by what happens, with
#: whose result the pair keeps.
LATE_ORDERS = {
    "late-store-before-the-rerun-claims": ([A, A, A, A, A, B], "A"),
    "late-store-while-the-rerun-trains": ([B, A, A, A, A, A, B, B, B], "A"),
    "late-store-after-the-rerun-finished": ([B, B, B, B, A], "B"),
    "rerun-marks-after-the-late-one-read": ([B, A, A, A, A, B, B, A, B, B], "A"),
    "both-marked-the-rerun-reads-first": ([B, B, A, A, A, B, A, A, B, B], "B"),
    "both-marked-the-late-one-reads-first": ([B, B, A, A, A, A, B, A, B, B], "B"),
    "rerun-completes-between-the-late-ones-look-and-add": ([B, B, B, A, A, B, A, A, A], "B"),
    "late-one-withdraws-after-the-rerun-read": ([B, B, B, A, A, A, A, B, A], "B"),
}


@pytest.mark.parametrize("make_hosts", storages())
@pytest.mark.parametrize("name", list(LATE_ORDERS))
def test_a_late_result_and_a_rerun_keep_one_complete_trial_on_every_storage(
        make_hosts: Callable[[Path, str], Hosts], name: str, tmp_path: Path) -> None:
    order, keeps = LATE_ORDERS[name]
    hosts = make_hosts(tmp_path, f"exactly-once-{uuid.uuid4().hex[:12]}")
    try:
        scene = scene_late(hosts)
        taken, _ = run_order(scene, order)
        check_one_complete(scene, taken)
        kept = next(t for t in hosts.trials() if t.state == TrialState.COMPLETE)
        assert kept.user_attrs["run"] == keeps, taken
        assert ("stored_late_for" in kept.user_attrs) == (keeps == "A")
    finally:
        hosts.close()


def test_a_store_that_waits_on_another_completes_once_that_one_withdraws(tmp_path: Path) -> None:
    """The lower-numbered of two overlapping stores waits (`BLOCKED`) while the higher one is completing; the
    higher one, once it reads, sees the lower one and withdraws naming it."""
    scene = scene_late(in_memory(tmp_path, "wait"))
    late, again = scene.actors
    assert [next(again), next(again)] == [None, None]  # B claims trial 1 and marks it completing
    assert [next(late), next(late), next(late)] == [None, None, None]  # A adds trial 2, marked completing
    assert next(again) == BLOCKED  # B reads: trial 2, higher, is completing
    assert next(again) == BLOCKED  # and again, as long as nothing changed
    assert list(late) == [None]  # A reads: trial 1, lower, is completing; A withdraws
    assert list(again) == [None]  # B reads again and completes
    trials = {t.number: t for t in scene.hosts.trials()}
    assert [(n, t.state) for n, t in sorted(trials.items())] == [
        (0, TrialState.FAIL), (1, TrialState.COMPLETE), (2, TrialState.PRUNED)]
    assert trials[2].user_attrs["duplicate_of"] == 1 and trials[2].user_attrs["stored_late_for"] == 0
    assert scene.settled == {"A": Settled(False, 1), "B": Settled(True, 1)}


def test_a_report_of_an_old_study_with_two_complete_trials_of_a_pair_takes_the_lowest_numbered(
        tmp_path: Path) -> None:
    hosts = in_memory(tmp_path, "old")
    for run, value in (("late", 3.0), ("rerun", 4.0)):
        hosts.a.study.add_trial(optuna.trial.create_trial(value=value, user_attrs={"cell": 0, "seed": 0,
                                                                                   "run": run}))
    assert hosts.a.completed([PAIR])[PAIR].number == 0
    assert hosts.b.completed([PAIR])[PAIR].user_attrs["run"] == "late"
