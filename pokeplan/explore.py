"""Safe-zone self-exploration (Kayser et al., section III-A).

The object is pushed at uniform random contact points on its contour, with
|beta| < beta_max and a uniform random distance. While the object's centre is
farther than ``safe_radius`` from the safe centre, a push is accepted only if
its world-frame direction points towards the centre (within
``return_cone`` radians of the direction from the object's centre to the
safe centre); past ``emergency_radius`` exploration stops.

Each worker owns a PyBullet world and an ``np.random.Generator``; with
several workers (or on Ray), workers send samples to the one writer (the
caller): local processes over pipes, or Ray actors (``backend="ray"``,
:mod:`pokeplan.backends`), which give the same samples.
Worker seeds come from ``np.random.SeedSequence([seed, run_index])``, so a
resumed run explores new pushes and the same command gives the same samples.

``samples`` is the total the file should hold: running the same call again
after a crash, a kill or an emergency stop finishes the job instead of
repeating it (``add=True`` adds ``samples`` more). A worker process that ends
without finishing stops the run ("worker_lost", ExplorationStopped; a Ray worker
is replaced instead, and the summary says so); SIGTERM
stops it like Ctrl-C ("interrupted"); the rows written are always kept.

Which push to make is the worker's *chooser* (``chooser(rng, pose) ->
(control, rule)`` and ``chooser.observe(features, displacement)`` after each
sample): :class:`RandomChooser` (:func:`sample_push`; rules "random" and
"homing") by default, or :class:`pokeplan.active.ActiveChooser` (``active=``,
one worker): the candidate an ensemble disagrees on most. Each sample records
its rule (:data:`pokeplan.dataset.RULES`).
"""

from __future__ import annotations

import math
import os
import signal
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass, field
from typing import Protocol

import numpy as np

from . import validate
from .backends import END, Lost, portable_ref
from .backends import backend as get_backend
from .dataset import RULES, Dataset, Sample
from .errors import DatasetError, ExplorationStopped, InvalidArgument, InvalidArgumentType, PokeplanError
from .objects import ObjectSpec, PushBounds
from . import se2
from .worlds import ObjectLost, ResetUnavailable, WorldConfig, check_world, load_factory

__all__ = ["SafeZone", "ExploreConfig", "ExploreSummary", "sample_push", "explore_worker", "explore",
           "PushChooser", "RandomChooser", "MAX_SAMPLES", "MAX_WORKERS", "MAX_SEED"]

MAX_SAMPLES = 1_000_000_000  # about 80 days at 140 pushes/s; SQLite's integers end at 2**63
MAX_WORKERS = 64  # one PyBullet process each
MAX_SEED = validate.MAX_SEED  # 2**63 - 1: stored in an SQLite INTEGER


@dataclass(frozen=True)
class SafeZone:
    """The region exploration keeps the object in (world frame, meters, radians)."""

    centre: tuple[float, float] = (0.0, 0.0)
    safe_radius: float = 0.12
    emergency_radius: float = 0.25
    return_cone: float = math.pi / 4

    def __post_init__(self):
        try:
            cx, cy = self.centre
        except (TypeError, ValueError):
            raise InvalidArgumentType(f"centre must be a point (x, y) in meters, got {self.centre!r:.40}") from None
        for name, v in (("centre x", cx), ("centre y", cy), ("safe_radius", self.safe_radius),
                        ("emergency_radius", self.emergency_radius), ("return_cone", self.return_cone)):
            validate.number(v, name)  # a number, finite
        if not (0 < self.safe_radius < self.emergency_radius):
            raise InvalidArgument(
                f"need 0 < safe_radius < emergency_radius, got {self.safe_radius} and {self.emergency_radius}"
            )
        if not (0 < self.return_cone <= math.pi / 2):
            raise InvalidArgument(f"return_cone must be in (0, pi/2] rad, got {self.return_cone}")

    def distance(self, pose) -> float:
        return float(math.hypot(pose[0] - self.centre[0], pose[1] - self.centre[1]))

    def points_home(self, spec: ObjectSpec, pose, controls):
        """True for controls (N, 3) whose world push direction lies within the return cone."""
        u = spec.push_directions(controls)
        c, s = math.cos(pose[2]), math.sin(pose[2])
        uw = np.column_stack([c * u[:, 0] - s * u[:, 1], s * u[:, 0] + c * u[:, 1]])
        home = np.array([self.centre[0] - pose[0], self.centre[1] - pose[1]])
        home /= max(np.linalg.norm(home), 1e-12)
        return uw @ home >= math.cos(self.return_cone)


def sample_push(rng: np.random.Generator, spec: ObjectSpec, pose, bounds: PushBounds, zone: SafeZone,
                batch: int = 64, max_tries: int = 100_000):
    """One exploration control (3,) at world ``pose`` and whether the zone restricted it.

    Inside the safe zone: uniform over the bounds. Outside: rejection-sampled
    until the push points home (always possible for a convex contour).
    """
    if zone.distance(pose) <= zone.safe_radius:
        return bounds.sample(rng, 1)[0], False
    for _ in range(max(1, max_tries // batch)):
        cand = bounds.sample(rng, batch)
        ok = np.flatnonzero(zone.points_home(spec, pose, cand))
        if len(ok):
            return cand[ok[0]], True
    raise PokeplanError("no push points back to the safe centre (return_cone too narrow?)")


class PushChooser(Protocol):
    """How a worker picks its pushes."""

    def __call__(self, rng: np.random.Generator, pose) -> tuple[np.ndarray, str]:
        """The control (3,) (s, beta, d) to execute at world pose (3,) and its rule (dataset.RULES)."""

    def observe(self, features, displacement) -> None:
        """A push was recorded: features (5,), displacement (3,) in the object frame (m, rad)."""


class RandomChooser:
    """Uniform random pushes, restricted to homing ones outside the safe zone (:func:`sample_push`)."""

    def __init__(self, spec: ObjectSpec, bounds: PushBounds, zone: SafeZone):
        self._spec, self._bounds, self._zone = spec, bounds, zone

    def __call__(self, rng, pose):
        control, homing = sample_push(rng, self._spec, pose, self._bounds, self._zone)
        return control, "homing" if homing else "random"

    def observe(self, features, displacement):
        pass


@dataclass(frozen=True)
class ExploreConfig:
    """Everything that defines an exploration run besides object, count and seed."""

    bounds: PushBounds = field(default_factory=PushBounds)
    zone: SafeZone = field(default_factory=SafeZone)
    world: WorldConfig = field(default_factory=WorldConfig)

    def __post_init__(self):
        for name, kind in (("bounds", PushBounds), ("zone", SafeZone), ("world", WorldConfig)):
            if not isinstance(getattr(self, name), kind):
                raise InvalidArgumentType(f"{name} must be a {kind.__name__}, got {getattr(self, name)!r:.60}")
        (x0, x1), (y0, y1), (cx, cy) = self.world.table_x, self.world.table_y, self.zone.centre
        if not (x0 < cx < x1 and y0 < cy < y1):
            raise InvalidArgument(f"zone.centre ({cx:g}, {cy:g}) lies off the table x {self.world.table_x}, "
                                  f"y {self.world.table_y} (m)")

    def to_dict(self) -> dict:
        return {"bounds": asdict(self.bounds), "zone": asdict(self.zone), "world": asdict(self.world)}


@dataclass(frozen=True)
class WorkerEvent:
    """What a worker reports: a sample, a skipped push, or its end."""

    kind: str  # "sample" | "skipped" | "done" | "stopped" | "error"; the writer's own: "lost"
    worker: int
    sample: Sample | None = None
    message: str = ""


MAX_SKIPPED_IN_A_ROW = 200  # pushes without a sample before a worker gives up (a broken world or config)
NO_CONTACT_TRANSLATION = 2e-4  # m: a push that moved the object less than this (and turned it
NO_CONTACT_ROTATION = 2e-3  # rad: less than this) did not touch it


def _pybullet_factory(config: ExploreConfig):
    """The default world factory, with the run's WorldConfig."""
    from .worlds.pybullet import PushWorld

    def factory(spec, scene=None, seed=0, gui=False):
        return PushWorld(spec, config.world, gui=gui)

    return factory


def explore_worker(spec: ObjectSpec, n: int, seed_seq: np.random.SeedSequence, worker: int,
                   config: ExploreConfig, gui: bool = False, world=None,
                   chooser: PushChooser | None = None, start_seq: int = 0) -> Iterator[WorkerEvent]:
    """Explore ``n`` valid samples in a world made by the factory ``world`` (default: PyBullet
    with ``config.world``); yields WorkerEvents. Their ``seq`` numbers start at ``start_seq``
    (a replacement worker goes on from its predecessor's last sample). ``chooser`` picks each push (default:
    :class:`RandomChooser`) and observes each sample before it is yielded.

    The library needs only the World protocol: the poses come from ``observe()``
    before and after each push, the displacement is their SE(2) difference in the
    object frame, and a push that did not move the object (no contact) is not
    recorded ("skipped"). A push whose object is lost (ObjectLost: tipped, off the
    table) is skipped and the object put back where it was with ``reset``; a world
    that cannot reset (a robot) stops the run with a message to put the object
    back and run the same command again.
    """
    rng = np.random.default_rng(seed_seq)
    seed_int = int(seed_seq.generate_state(1)[0])
    zone = config.zone
    start = (zone.centre[0], zone.centre[1], rng.uniform(-math.pi, math.pi))
    factory = _pybullet_factory(config) if world is None else load_factory(world)
    choose = RandomChooser(spec, config.bounds, zone) if chooser is None else chooser
    w = check_world(factory(spec, None, seed_int, gui))
    radius = float(getattr(w, "pusher_radius", config.world.pusher_radius))
    clearance = float(getattr(w, "clearance", config.world.clearance))
    try:
        try:
            w.reset(start)
        except ResetUnavailable:
            pass  # a robot: the object starts where it is
        pose = np.asarray(w.observe(), float)
        seq, skipped_in_a_row = start_seq, 0
        while seq < start_seq + n:
            if skipped_in_a_row >= MAX_SKIPPED_IN_A_ROW:
                yield WorkerEvent("stopped", worker, message=(
                    f"{skipped_in_a_row} pushes in a row gave no sample (the object did not move, or was lost): "
                    "check the push distances, the safe zone and the world"))
                return
            if zone.distance(pose) > zone.emergency_radius:
                yield WorkerEvent("stopped", worker, message=(
                    f"object at ({pose[0]:+.3f}, {pose[1]:+.3f}) m is {zone.distance(pose):.3f} m from the safe "
                    f"centre, past the emergency radius {zone.emergency_radius} m"))
                return
            control, rule = choose(rng, pose)
            before = pose
            try:
                w.execute(spec.push_at(before, control, radius, clearance))
            except ObjectLost as exc:
                try:
                    w.reset(before)
                except ResetUnavailable:
                    yield WorkerEvent("stopped", worker, message=(
                        f"{exc}; put the object back flat inside the safe zone and run the same command "
                        "again to resume"))
                    return
                pose = np.asarray(w.observe(), float)
                skipped_in_a_row += 1
                yield WorkerEvent("skipped", worker, message="lost")
                continue
            pose = np.asarray(w.observe(), float)
            disp = se2.relative(before, pose)
            if math.hypot(disp[0], disp[1]) < NO_CONTACT_TRANSLATION and abs(disp[2]) < NO_CONTACT_ROTATION:
                skipped_in_a_row += 1
                yield WorkerEvent("skipped", worker, message="no_contact")
                continue
            feats = spec.features(control[None])[0]
            yield WorkerEvent("sample", worker, Sample(
                worker=worker, seq=seq, seed=seed_int, s=float(control[0]), features=feats,
                displacement=disp, pose_before=before, pose_after=pose,
                homing=rule.endswith("homing"), timestamp=time.time(), rule=rule))
            choose.observe(feats, disp)  # after the writer has the sample: a refit that fails loses no push
            seq += 1
            skipped_in_a_row = 0
    finally:
        w.close()
    yield WorkerEvent("done", worker)


def _worker_stream(spec_dict, n, seed_seq, worker, config, world=None, start_seq=0):
    """A worker's events in small batches, for a backend's stream (a process or a Ray actor).

    Each batch ends with a sample or with the worker's last event ("done",
    "stopped", "error"); skipped pushes travel with the next batch. So a
    worker that dies loses at most the push in flight (and the skipped pushes
    since its last sample). An exception becomes an "error" event.
    """
    batch: list[WorkerEvent] = []
    try:
        spec = ObjectSpec.from_dict(spec_dict)
        for ev in explore_worker(spec, n, seed_seq, worker, config, world=world, start_seq=start_seq):
            batch.append(ev)
            if ev.kind != "skipped":
                yield batch
                batch = []
    except Exception as exc:  # reported to the writer, which stops the run
        batch.append(WorkerEvent("error", worker, message=f"{type(exc).__name__}: {exc}"))
        yield batch


@dataclass(frozen=True)
class ExploreSummary:
    """What an exploration run did.

    ``written``: samples this run wrote (counted in the file); ``requested``:
    how many it was to write; ``target``: the total the file was to reach.
    ``run_id`` is None when the file already held ``target`` samples (no run).
    ``homing``: samples the safe zone restricted ("homing" and "active_homing");
    ``rules``: this run's samples per rule (every rule of dataset.RULES);
    ``active``: the active settings (None for random exploration), ``refits``:
    ensembles trained and put to use, ``refit_wait_seconds``: how long the world
    waited for them. ``backend``: where the workers ran ("local", "ray");
    ``replaced``: the workers (Ray actors) that died and were replaced, each with
    how many samples it had written and how it ended (its push in flight was lost).
    """

    path: str
    object_name: str
    run_id: int | None
    written: int
    total_in_file: int
    homing: int
    skipped: int
    seconds: float
    status: str  # "complete" | "stopped" | "interrupted" | "worker_lost" | "error" (dataset.RUN_STATUSES)
    message: str = ""
    requested: int = 0
    target: int = 0
    interrupted_by: str = ""  # "SIGINT" (Ctrl-C) or "SIGTERM" when status is "interrupted"
    rules: dict = field(default_factory=lambda: dict.fromkeys(RULES, 0))
    active: dict | None = None
    refits: int = 0
    refit_wait_seconds: float = 0.0
    backend: str = "local"
    replaced: list = field(default_factory=list)  # lost workers replaced: {"worker", "after", "message"}

    @property
    def pushes_per_second(self) -> float:
        return (self.written + self.skipped) / self.seconds if self.seconds > 0 else 0.0

    @property
    def exit_code(self) -> int:
        """The CLI's: 0 complete, 130 interrupted (Ctrl-C or SIGTERM), 3 stopped early, 2 failed."""
        if self.status == "complete":
            return 0
        if self.status == "interrupted":
            return 130
        return 3 if self.status in ("stopped", "worker_lost") else 2

    def to_dict(self) -> dict:
        d = asdict(self)
        d["pushes_per_second"] = self.pushes_per_second
        return d


class _Terminated(KeyboardInterrupt):
    """SIGTERM, raised in the main thread so that it unwinds like Ctrl-C."""


def _split(n: int, workers: int) -> list[int]:
    return [n // workers + (1 if i < n % workers else 0) for i in range(workers)]


def explore(spec: ObjectSpec, samples: int, out, seed: int = 0, workers: int = 1,
            config: ExploreConfig | None = None, gui: bool = False,
            progress: Callable[[Sample | None, dict], None] | None = None, add: bool = False,
            world=None, active=None, backend=None, address: str | None = None) -> ExploreSummary:
    """Explore pushes of ``spec`` until the dataset at ``out`` holds ``samples`` samples.

    ``world`` is the world factory (see :mod:`pokeplan.worlds`): None for PyBullet
    (with ``config.world``), ``"module:function"``, ``"file.py:function"`` or a
    top-level function; each worker process calls it for its own world. A factory
    marked ``single_instance`` (one robot) allows one worker only.

    ``active`` (a :class:`pokeplan.active.ActiveOptions`, one worker) chooses each
    push by ensemble disagreement instead of at random (see :mod:`pokeplan.active`);
    a resumed file's samples are its first data.

    ``backend`` ("local", the default, or "ray"; see :mod:`pokeplan.backends`) runs the
    workers: local processes, or Ray actors on the cluster at ``address`` (None: a local
    Ray), each with its own world and the same seed stream as the local worker of that
    number, so both give the same samples for the same seed and workers. The samples
    stream back to this process, the file's one writer. A Ray worker that dies is
    replaced (it loses its push in flight; ``summary.replaced`` and the message say so).

    ``samples`` is the total to reach: a new file gets ``samples``; an
    existing file of the same object is resumed with a new run that adds
    what is missing, so calling again after a crash, a kill or a stop
    finishes the job, and a file that already holds ``samples`` is left as
    it is (status "complete", ``run_id`` None). With ``add=True``,
    ``samples`` more are added whatever the file holds.

    Args:
        spec: the object (an ObjectSpec, a built-in name or a TOML path).
            samples: the total to reach (``add=True``: the
            number to add), 1 to MAX_SAMPLES. out: dataset path.
        seed: run seed, 0 to 2**63 - 1. workers: processes, each with its own
            PyBullet world, 1 to MAX_WORKERS (the samples depend on both).
        progress: called once at the start with ``(None, counts)`` and after
            every event with the new sample (or None) and running counts
            ``{"written", "homing", "skipped", "requested", "existing"}``
            (``requested``: samples this run is to add; ``existing``: samples
            the file held before), and ``rules``: samples per rule.
    Returns the summary (status "complete", or "interrupted" after Ctrl-C or
    SIGTERM: the samples written are kept). The file is checked before
    anything is written; a damaged file, one of another object or one that
    another process is writing raises DatasetError and is left untouched.
    An emergency stop, or a worker process that ends without finishing (a
    kill), stops the run, keeps what it wrote and raises ExplorationStopped
    with the summary as ``exc.summary`` (status "stopped" or "worker_lost");
    a worker's error raises PokeplanError (status "error").
    """
    from .objects import load_object

    spec = load_object(spec)
    samples = validate.integer(samples, "samples", 1, MAX_SAMPLES)
    workers = validate.integer(workers, "workers", 1, MAX_WORKERS)
    seed = validate.seed(seed)
    if not isinstance(out, (str, os.PathLike)) or not str(out):
        raise InvalidArgumentType(f"out must be a dataset path, got {type(out).__name__} {out!r:.40}")
    if progress is not None and not callable(progress):
        raise InvalidArgumentType(f"progress must be a callable or None, got {type(progress).__name__}")
    if not isinstance(add, bool):
        raise InvalidArgumentType(f"add must be True or False, got {add!r:.20}")
    if gui and workers > 1:
        raise InvalidArgument("--gui works with one worker only")

    bk = get_backend(backend, address)  # a missing Ray fails here, before the dataset is touched
    if bk.name != "local" and (gui or active is not None):
        raise InvalidArgument(f"--gui and active exploration run on the local backend only, not {bk.name}")
    if world is not None:
        factory = load_factory(world)
        if getattr(factory, "single_instance", False) and workers > 1:
            raise InvalidArgument(f"workers must be 1 for this world ({getattr(factory, '__name__', world)} is "
                                  f"one physical robot, single_instance = True), got {workers}")
    config = ExploreConfig() if config is None else config
    if not isinstance(config, ExploreConfig):
        raise InvalidArgumentType(f"config must be an ExploreConfig, got {config!r:.60}")
    start = None
    if active is not None:
        from .active import ActiveOptions, resolve_model

        if not isinstance(active, ActiveOptions):
            raise InvalidArgumentType(f"active must be ActiveOptions or None, got {type(active).__name__}")
        if workers != 1:
            raise InvalidArgument(f"workers must be 1 with active exploration (one world whose every sample "
                                  f"the chooser sees in order), got {workers}")
        start = resolve_model(active, spec)  # a bad model file fails here, before the dataset is touched
    if gui:
        from .worlds import require_display

        require_display()
    ds = Dataset.create(out, spec)
    try:
        have = len(ds)
        need = samples if add else samples - have
        target = have + need
        if need <= 0:
            ds.close()
            return ExploreSummary(str(out), spec.name, None, 0, have, 0, 0, 0.0, "complete",
                                  f"{out} already holds {have} samples, the {samples} asked for: nothing to add",
                                  requested=0, target=samples, active=None if active is None else active.to_dict())
        old = ds.arrays() if active is not None else None  # the chooser's first data (checked values)
        run_config = config.to_dict() if active is None else {
            **config.to_dict(), "active": {**active.to_dict(), "kind": start.kind, "members": start.members}}
        if bk.name != "local":
            run_config["backend"] = bk.describe()
        run_id = ds.begin_run(seed, workers, need, run_config)
    except BaseException:
        ds.close()
        raise
    seeds = np.random.SeedSequence([seed, run_id]).spawn(workers + (active is not None))
    chooser = None
    quota = _split(need, workers)
    counts = {"written": 0, "homing": 0, "skipped": 0, "requested": need, "existing": have,
              "rules": dict.fromkeys(RULES, 0)}
    per_worker = [0] * workers
    replaced: list[dict] = []
    status, message, interrupted_by = "complete", "", ""

    def on_replaced(i, why):
        replaced.append({"worker": i, "after": per_worker[i], "message": why})
    t0 = time.perf_counter()

    def handle(ev: WorkerEvent) -> bool:
        """Write one event; returns False when the run must stop."""
        nonlocal status, message
        if ev.kind == "sample":
            ds.append(run_id, ev.sample)
            counts["written"] += 1
            counts["homing"] += int(ev.sample.homing)
            counts["rules"][ev.sample.rule] += 1
            per_worker[ev.worker] += 1
        elif ev.kind == "skipped":
            counts["skipped"] += 1
        elif ev.kind in ("stopped", "error", "lost"):
            status = {"stopped": "stopped", "error": "error", "lost": "worker_lost"}[ev.kind]
            message = f"worker {ev.worker}: {ev.message}"
            if ev.kind == "lost":
                message += f", after {per_worker[ev.worker]} of its {quota[ev.worker]} samples"
            return False
        if progress is not None:
            progress(ev.sample, counts)
        return True

    terminated = []

    def on_sigterm(signum, frame):
        if not terminated:  # once: a second SIGTERM does not break the clean-up (SIGKILL still does)
            terminated.append(signum)
            raise _Terminated()

    prev_handler = None
    if threading.current_thread() is threading.main_thread():
        prev_handler = signal.signal(signal.SIGTERM, on_sigterm)
    end_error = None
    written, total = counts["written"], have + counts["written"]
    try:
        if active is not None:
            from .active import ActiveChooser

            chooser = ActiveChooser(spec, config, active, start, int(seeds[-1].generate_state(1, np.uint64)[0] >> 1),
                                    old["features"], old["displacement"])
        if progress is not None:
            progress(None, counts)
        if workers == 1 and bk.name == "local":
            for ev in explore_worker(spec, quota[0], seeds[0], 0, config, gui=gui, world=world, chooser=chooser):
                if not handle(ev):
                    break
        else:
            _run_streams(bk, spec, quota, seeds, config, handle, portable_ref(world), per_worker, on_replaced)
        if status == "complete" and counts["written"] != need:  # cannot happen; never say complete if it did
            status, message = "error", f"the workers sent {counts['written']} samples, not {need}"
        if replaced and not message:
            message = "; ".join(f"worker {r['worker']} was lost after {r['after']} of its {quota[r['worker']]} "
                                f"samples and replaced ({r['message']}): its push in flight was lost"
                                for r in replaced)
    except KeyboardInterrupt as exc:
        status = "interrupted"
        if isinstance(exc, _Terminated):
            message, interrupted_by = "terminated by SIGTERM", "SIGTERM"
        else:
            message, interrupted_by = "interrupted by the user", "SIGINT"
    except BaseException:
        status = "error"
        raise
    finally:
        if chooser is not None:
            chooser.close()
        try:
            ds.end_run(run_id, status, note=message if replaced else None)  # the record of replaced workers
            written, total = ds.count_run(run_id), len(ds)
        except DatasetError as exc:  # the disk failed under us; a later open marks the run "aborted"
            end_error = exc
        finally:
            ds.close()
            if prev_handler is not None:
                signal.signal(signal.SIGTERM, prev_handler)
    summary = ExploreSummary(str(out), spec.name, run_id, written, total, counts["homing"], counts["skipped"],
                             time.perf_counter() - t0, status, message, requested=need, target=target,
                             interrupted_by=interrupted_by, rules=dict(counts["rules"]),
                             active=None if active is None else active.to_dict(),
                             refits=0 if chooser is None else chooser.refits,
                             refit_wait_seconds=0.0 if chooser is None else chooser.wait_seconds,
                             backend=bk.name, replaced=list(replaced))
    if end_error is not None and status == "complete":
        raise end_error
    if status in ("stopped", "worker_lost", "error"):
        again = ("run the same command again to finish" if not add else
                 f"asking for {target} samples in all finishes the job")
        text = (f"exploration {'failed' if status == 'error' else 'stopped'}: {message}; {written} of the {need} "
                f"samples asked for were written, {total} in {out} (run {run_id} marked {status!r}); {again}")
        err = ExplorationStopped(text) if status != "error" else PokeplanError(text)
        err.summary = summary
        raise err
    return summary


MAX_REPLACEMENTS_PER_WORKER = 3  # a worker lost more often than this stops the run ("worker_lost")


def _run_streams(bk, spec, quota, seeds, config, handle, world, per_worker, on_replaced):
    """Run one worker loop per quota on backend ``bk`` and feed their events to ``handle``.

    A worker that ends before it reported "done" (killed, crashed, its node gone)
    is, on a backend that replaces lost workers (Ray), replaced by a new one that
    explores the rest of its quota from a fresh seed stream (``seeds[i].spawn``),
    numbering its samples on from the last one written, and ``on_replaced(i,
    message)`` records it; otherwise (local processes), or after
    MAX_REPLACEMENTS_PER_WORKER losses of one worker, it is reported to ``handle``
    as a "lost" event, after every event it sent, and the other workers stop.
    """

    spec_dict = spec.to_dict()
    losses = [0] * len(quota)
    with bk.streams() as st:
        for i, (n, s) in enumerate(zip(quota, seeds)):
            if n > 0:
                st.start(i, _worker_stream, (spec_dict, n, s, i, config, world, 0), name=f"explore:w{i}:g0")
        while st.running:
            for i, item in st.poll(timeout=1.0):
                if item is END:
                    continue
                if isinstance(item, Lost):
                    left = quota[i] - per_worker[i]
                    if bk.replaces_lost and losses[i] < MAX_REPLACEMENTS_PER_WORKER and left > 0:
                        losses[i] += 1
                        on_replaced(i, item.message)
                        st.start(i, _worker_stream, (spec_dict, left, seeds[i].spawn(1)[0], i, config, world,
                                                     per_worker[i]), name=f"explore:w{i}:g{losses[i]}")
                        continue
                    handle(WorkerEvent("lost", i, message=item.message))
                    return
                for ev in item:
                    if ev.kind != "done" and not handle(ev):
                        return

