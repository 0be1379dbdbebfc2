"""Safe-zone self-exploration (Kayser et al., section III-A).

The object is pushed at uniform random contact points on its contour, with
|beta| < beta_max and a uniform random distance. While the object's centre is
farther than ``safe_radius`` from the safe centre, a push is accepted only if
its world-frame direction points towards the centre (within
``return_cone`` radians of the direction from the object's centre to the
safe centre); past ``emergency_radius`` exploration stops.

Each worker owns a PyBullet world and an ``np.random.Generator``; with
several workers, processes send samples to the one writer (the caller).
Worker seeds come from ``np.random.SeedSequence([seed, run_index])``, so a
resumed run explores new pushes and the same command gives the same samples.
"""

from __future__ import annotations

import math
import multiprocessing as mp
import os
import queue as queue_mod
import time
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass, field

import numpy as np

from .dataset import Dataset, Sample
from .errors import ExplorationStopped, PokeplanError
from .objects import ObjectSpec, PushBounds
from .world import PushWorld, WorldConfig

__all__ = ["SafeZone", "ExploreConfig", "ExploreSummary", "sample_push", "explore_worker", "explore"]


@dataclass(frozen=True)
class SafeZone:
    """The region exploration keeps the object in (world frame, meters, radians)."""

    centre: tuple[float, float] = (0.0, 0.0)
    safe_radius: float = 0.12
    emergency_radius: float = 0.25
    return_cone: float = math.pi / 4

    def __post_init__(self):
        if not (0 < self.safe_radius < self.emergency_radius):
            raise PokeplanError(
                f"need 0 < safe_radius < emergency_radius, got {self.safe_radius} and {self.emergency_radius}"
            )
        if not (0 < self.return_cone <= math.pi / 2):
            raise PokeplanError(f"return_cone must be in (0, pi/2] rad, got {self.return_cone}")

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


@dataclass(frozen=True)
class ExploreConfig:
    """Everything that defines an exploration run besides object, count and seed."""

    bounds: PushBounds = field(default_factory=PushBounds)
    zone: SafeZone = field(default_factory=SafeZone)
    world: WorldConfig = field(default_factory=WorldConfig)

    def to_dict(self) -> dict:
        return {"bounds": asdict(self.bounds), "zone": asdict(self.zone), "world": asdict(self.world)}


@dataclass(frozen=True)
class WorkerEvent:
    """What a worker reports: a sample, a skipped push, or its end."""

    kind: str  # "sample" | "skipped" | "done" | "stopped" | "error"
    worker: int
    sample: Sample | None = None
    message: str = ""


def explore_worker(spec: ObjectSpec, n: int, seed_seq: np.random.SeedSequence, worker: int,
                   config: ExploreConfig, gui: bool = False) -> Iterator[WorkerEvent]:
    """Explore ``n`` valid samples in a fresh world; yields WorkerEvents.

    Pushes that tip the object, lose the object off the table or never touch
    it are not recorded ("skipped"); the object is put back flat where it was
    (or at the centre if it left the table).
    """
    rng = np.random.default_rng(seed_seq)
    seed_int = int(seed_seq.generate_state(1)[0])
    zone = config.zone
    start = (zone.centre[0], zone.centre[1], rng.uniform(-math.pi, math.pi))
    with PushWorld(spec, config.world, gui=gui, start_pose=start) as world:
        pose = world.observe()
        seq = 0
        while seq < n:
            if zone.distance(pose) > zone.emergency_radius:
                yield WorkerEvent("stopped", worker, message=(
                    f"object at ({pose[0]:+.3f}, {pose[1]:+.3f}) m is {zone.distance(pose):.3f} m from the safe "
                    f"centre, past the emergency radius {zone.emergency_radius} m"))
                return
            control, homing = sample_push(rng, spec, pose, config.bounds, zone)
            res = world.push(control)
            if not res.ok:
                if res.off_table:
                    world.reset_object(start)
                elif res.tipped:
                    world.reset_object(res.pose_after)
                pose = world.observe()
                yield WorkerEvent("skipped", worker, message=",".join(res.problems()))
                continue
            feats = spec.features(control[None])[0]
            yield WorkerEvent("sample", worker, Sample(
                worker=worker, seq=seq, seed=seed_int, s=float(control[0]), features=feats,
                displacement=res.displacement, pose_before=res.pose_before, pose_after=res.pose_after,
                homing=homing, timestamp=time.time()))
            seq += 1
            pose = res.pose_after
    yield WorkerEvent("done", worker)


def _worker_main(spec_dict, n, seed_seq, worker, config, out_q):
    """Process entry point: stream a worker's events into ``out_q``.

    Ends by itself when the writer process dies (a killed parent does not
    take daemon children with it).
    """
    parent = os.getppid()

    def put(ev) -> bool:
        while True:
            try:
                out_q.put(ev, timeout=1.0)
                return True
            except queue_mod.Full:
                if os.getppid() != parent:
                    return False

    try:
        spec = ObjectSpec.from_dict(spec_dict)
        for ev in explore_worker(spec, n, seed_seq, worker, config):
            if os.getppid() != parent or not put(ev):
                out_q.cancel_join_thread()  # nobody will read what is buffered: do not wait at exit
                return
    except KeyboardInterrupt:
        pass
    except Exception as exc:  # reported to the writer, which stops the run
        put(WorkerEvent("error", worker, message=f"{type(exc).__name__}: {exc}"))


@dataclass(frozen=True)
class ExploreSummary:
    """What an exploration run did."""

    path: str
    object_name: str
    run_id: int
    written: int
    total_in_file: int
    homing: int
    skipped: int
    seconds: float
    status: str  # "complete" | "stopped" | "interrupted"
    message: str = ""

    @property
    def pushes_per_second(self) -> float:
        return (self.written + self.skipped) / self.seconds if self.seconds > 0 else 0.0

    def to_dict(self) -> dict:
        d = asdict(self)
        d["pushes_per_second"] = self.pushes_per_second
        return d


def explore(spec: ObjectSpec, samples: int, out, seed: int = 0, workers: int = 1,
            config: ExploreConfig | None = None, gui: bool = False,
            progress: Callable[[Sample | None, dict], None] | None = None) -> ExploreSummary:
    """Explore ``samples`` pushes of ``spec`` and append them to the dataset at ``out``.

    Args:
        spec: the object. samples: valid samples to add. out: dataset path;
            an existing file of the same object is resumed (appended to).
        seed: run seed. workers: processes, each with its own PyBullet world.
        progress: called after every event with the new sample (or None) and
            running counts ``{"written", "homing", "skipped"}``.
    Returns the summary; an emergency stop writes what was explored and raises
    ExplorationStopped with the summary attached as ``exc.summary``.
    """
    if samples <= 0:
        raise PokeplanError(f"--samples must be positive, got {samples}")
    if workers <= 0:
        raise PokeplanError(f"--workers must be positive, got {workers}")
    if gui and workers > 1:
        raise PokeplanError("--gui works with one worker only")
    config = config or ExploreConfig()
    if gui:
        from .world import require_display

        require_display()
    ds = Dataset.create(out, spec)
    run_id = ds.begin_run(seed, workers, samples, config.to_dict())
    seeds = np.random.SeedSequence([seed, run_id]).spawn(workers)
    quota = [samples // workers + (1 if i < samples % workers else 0) for i in range(workers)]
    counts = {"written": 0, "homing": 0, "skipped": 0}
    status, message = "complete", ""
    t0 = time.perf_counter()

    def handle(ev: WorkerEvent) -> bool:
        """Write one event; returns False when the run must stop."""
        nonlocal status, message
        if ev.kind == "sample":
            ds.append(run_id, ev.sample)
            counts["written"] += 1
            counts["homing"] += int(ev.sample.homing)
        elif ev.kind == "skipped":
            counts["skipped"] += 1
        elif ev.kind in ("stopped", "error"):
            status, message = ("stopped" if ev.kind == "stopped" else "error"), f"worker {ev.worker}: {ev.message}"
            return False
        if progress is not None:
            progress(ev.sample, counts)
        return True

    try:
        if workers == 1:
            for ev in explore_worker(spec, quota[0], seeds[0], 0, config, gui=gui):
                if not handle(ev):
                    break
        else:
            _run_processes(spec, quota, seeds, config, handle)
    except KeyboardInterrupt:
        status, message = "interrupted", "interrupted by the user"
    except BaseException:
        status = "error"
        raise
    finally:
        ds.end_run(run_id, status)
        total = len(ds)
        ds.close()
    summary = ExploreSummary(str(out), spec.name, run_id, counts["written"], total, counts["homing"],
                             counts["skipped"], time.perf_counter() - t0, status, message)
    if status == "stopped":
        err = ExplorationStopped(f"exploration stopped: {message}; {counts['written']} samples kept in {out}")
        err.summary = summary
        raise err
    if status == "error":
        raise PokeplanError(f"exploration failed: {message}; {counts['written']} samples kept in {out}")
    return summary


def _run_processes(spec, quota, seeds, config, handle):
    ctx = mp.get_context("spawn")
    out_q = ctx.Queue(maxsize=1000)
    procs = [ctx.Process(target=_worker_main, args=(spec.to_dict(), n, s, i, config, out_q), daemon=True)
             for i, (n, s) in enumerate(zip(quota, seeds))]
    for pr in procs:
        pr.start()
    live = len(procs)
    try:
        while live:
            try:
                ev = out_q.get(timeout=1.0)
            except queue_mod.Empty:
                if not any(pr.is_alive() for pr in procs):
                    break
                continue
            if ev.kind == "done":
                live -= 1
                continue
            if not handle(ev):
                break
    finally:
        for pr in procs:
            if pr.is_alive():
                pr.terminate()
        for pr in procs:
            pr.join(timeout=5)
