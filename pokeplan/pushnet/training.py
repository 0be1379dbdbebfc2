"""Training Push-Net on pokeplan's own simulator (Li, Hsu and Lee, sections IV-B and V).

Collect: random objects from the paper's two families (convex polygon prisms
and ellipse prisms), each with a random centre of mass inside it and a random
initial orientation, pushed for sequences of 10 Push-Net-style random actions
in PyBullet. A file (``.npz``) stores per sequence the contour (object frame),
the COM, the 11 poses and the 10 pixel actions; masks are rendered from them
at training time, in a view centred on the object's position before each push.

Train: the loss of the paper, ``L = C1 * L_COM + C2 * L_SIM / (1 + C3 * L_COM)``
(mean squared errors), with target pairing: every executed push is paired with
``pairs`` target states around its actual outcome, and the SIM label of a pair
is the per-dimension gap between target and outcome, ``(|dtheta| / (pi / 2),
|dx| / 0.1 m, |dy| / 0.1 m)`` clipped to [0, 1], ordered (w, x, y) like the
network's output. The first pair is the actual outcome itself (label 0).
The COM label is the COM's position in the image, divided by (128, 106).
Checkpoints (weights and optimizer, plain tensors, read with
``torch.load(weights_only=True)``) are written every epoch and resume a run;
``resume`` takes only such a file (torch's zip format, the same variant, the
model's tensor shapes) and raises CheckpointError, one line, for any other.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from .. import se2
from ..errors import InvalidArgument, InvalidArgumentType, PokeplanError
from ..files import atomic_write, check_output
from ..validate import integer, number
from ..validate import seed as validate_seed
from ..objects import Contour, ObjectSpec
from .masks import MaskView, pixel_actions_to_controls, render_mask, sample_actions

__all__ = ["random_object", "collect", "TrainConfig", "train", "evaluate_sim", "SIM_SCALE"]

SIM_SCALE = np.array([math.pi / 2, 0.1, 0.1])  # (w, x, y) label scale: rad, m, m


def random_object(rng: np.random.Generator, index: int = 0) -> ObjectSpec:
    """A random convex polygon prism (3 to 8 sides) or ellipse prism, 3-6 cm across each way,
    with a centre of mass uniform inside its inner 80 %."""
    if rng.random() < 0.5:
        n = int(rng.integers(3, 9))
        ang = np.sort(rng.uniform(0, 2 * np.pi, n))
        rad = rng.uniform(0.03, 0.055, n)
        pts = np.column_stack([rad * np.cos(ang), rad * np.sin(ang)])
        from scipy.spatial import ConvexHull

        pts = pts[ConvexHull(pts).vertices]
        kind = "polygon"
    else:
        a, b = rng.uniform(0.02, 0.05, 2)
        t = np.linspace(0, 2 * np.pi, 24, endpoint=False)
        pts = np.column_stack([a * np.cos(t), b * np.sin(t)])
        kind = "ellipse"
    try:
        contour = Contour(pts - pts.mean(axis=0))
    except PokeplanError:
        return random_object(rng, index)
    from ..objects import _centred

    contour = _centred(contour, "random")
    while True:
        com = rng.uniform(contour.vertices.min(axis=0), contour.vertices.max(axis=0)) * 0.8
        if contour.contains(com[None])[0]:
            break
    return ObjectSpec(name=f"random_{kind}_{index}", shape="polygon", contour=contour, height=0.04, mass=0.3,
                      friction=0.4, com_offset=(float(com[0]), float(com[1])))


def collect(sequences: int, out, seed: int = 0, steps: int = 10, scale: float = 0.003,
            progress: Callable[[int], None] | None = None, world=None, backend=None,
            address: str | None = None, workers: int = 1) -> dict:
    """Push random objects for ``sequences`` sequences of ``steps`` pushes; write ``out`` (.npz).

    ``world``: a world factory (see :mod:`pokeplan.worlds`), called once per sequence with
    that sequence's random object; None is PyBullet. A world that cannot reset starts each
    object where it is and cannot recover a lost one (the collection stops with its error).

    Sequence ``i`` draws its object, start and pushes from ``SeedSequence([seed, i])``, so
    the file depends only on ``seed``, ``sequences``, ``steps`` and ``scale``: ``workers``
    sequences run at a time on ``backend`` ("local" processes or "ray" tasks on the
    cluster at ``address``; :mod:`pokeplan.backends`) and give the same file. This
    process writes ``out``; ``progress(i)`` is called as each sequence arrives.
    """
    from ..backends import backend as get_backend, portable_ref

    sequences = integer(sequences, "sequences", 1, 1_000_000)
    steps = integer(steps, "steps", 1, 1000)
    seed = validate_seed(seed)
    number(scale, "scale", 0.0005, 0.05, unit="m per pixel")
    workers = integer(workers, "workers", 1, 1024)
    check_output(out, (), "out")
    if world is not None:
        from ..worlds import load_factory

        load_factory(world)  # a reference that does not resolve fails here, in one line
    bk = get_backend(backend, address)
    max_v = 24
    contours = np.full((sequences, max_v, 2), np.nan)
    coms = np.zeros((sequences, 2))
    poses = np.zeros((sequences, steps + 1, 3))
    actions = np.zeros((sequences, steps, 4))
    jobs = [(i, seed, steps, scale, portable_ref(world) if bk.name != "local" else world) for i in range(sequences)]
    for i, contour, com, seq_poses, seq_actions in bk.map_unordered(_collect_sequence, jobs, workers):
        contours[i, :len(contour)] = contour
        coms[i], poses[i], actions[i] = com, seq_poses, seq_actions
        if progress is not None:
            progress(i)
    data = {"contours": contours, "coms": coms, "poses": poses, "actions": actions,
            "meta": np.array(json.dumps({"seed": seed, "steps": steps, "scale": scale, "format": 1,
                                         "seeding": "SeedSequence([seed, sequence])"}))}
    atomic_write(out, lambda fh: np.savez_compressed(fh, **data))
    return data


def _collect_sequence(job):
    """One sequence (a backend job): ``(i, contour, com, poses (steps + 1, 3), actions (steps, 4))``."""
    import contextlib

    from ..worlds import ObjectLost, PushWorld, ResetUnavailable, check_world, load_factory

    i, seed, steps, scale, world = job
    rng = np.random.default_rng(np.random.SeedSequence([seed, i]))
    factory = None if world is None else load_factory(world)
    spec = random_object(rng, i)
    poses = np.zeros((steps + 1, 3))
    actions = np.zeros((steps, 4))
    start = (0.0, 0.0, rng.uniform(-np.pi, np.pi))
    if factory is None:
        w = PushWorld(spec, start_pose=start)
    else:
        w = check_world(factory(spec, None, int(rng.integers(2**31)), False))
        with contextlib.suppress(ResetUnavailable):
            w.reset(start)
    radius = float(getattr(w, "pusher_radius", None) or w.config.pusher_radius)
    clearance = float(getattr(w, "clearance", None) or w.config.clearance)
    with contextlib.closing(w) as world_:
        pose = np.asarray(world_.observe(), float)
        poses[0] = pose
        for t in range(steps):
            view = MaskView((float(pose[0]), float(pose[1])), scale)
            mask = render_mask(spec, pose, view)
            while True:
                a = sample_actions(mask, 1, rng)[0]
                c = pixel_actions_to_controls(spec, pose, a[None], view)[0]
                if np.isfinite(c[0]) and c[2] > 1e-3:
                    break
            try:
                world_.execute(spec.push_at(pose, c, radius, clearance))
            except ObjectLost:  # tipped or lost: put it back where it was and record no motion
                world_.reset(pose)
            pose = np.asarray(world_.observe(), float)
            actions[t] = a
            poses[t + 1] = pose
    return i, spec.contour.vertices, np.asarray(spec.com_offset, float), poses, actions


MAX_SEQUENCE_FILE_BYTES = 4 << 30


def _load_data(path) -> dict:
    """A sequence file from :func:`collect`, checked: the four arrays with consistent shapes
    (S sequences, V <= 64 contour vertices, T pushes), finite poses and actions, and a JSON
    object of metadata with a positive ``scale``. Anything else is a PokeplanError."""
    if not isinstance(path, (str, Path)):
        raise InvalidArgumentType(f"data must be a path to a sequence file, got {type(path).__name__}")
    if not Path(path).is_file():
        raise PokeplanError(f"sequence file {path} does not exist or is not a regular file")
    try:
        if Path(path).stat().st_size > MAX_SEQUENCE_FILE_BYTES:
            raise PokeplanError(f"{path} is larger than {MAX_SEQUENCE_FILE_BYTES >> 30} GB; not a sequence file")
        with np.load(path, allow_pickle=False) as z:
            d = {k: np.asarray(z[k], dtype=float) for k in ("contours", "coms", "poses", "actions")}
            d["meta"] = json.loads(str(z["meta"]))
    except PokeplanError:
        raise
    except (OSError, KeyError, ValueError, TypeError, EOFError, RecursionError, MemoryError) as exc:
        raise PokeplanError(f"{path} is not a Push-Net sequence file ({type(exc).__name__}: {str(exc)[:80]})") from None
    c, m, p, a = d["contours"], d["coms"], d["poses"], d["actions"]
    ok = (c.ndim == 3 and c.shape[1] <= 64 and c.shape[2] == 2 and m.shape == (len(c), 2)
          and p.ndim == 3 and p.shape[0] == len(c) and p.shape[1] >= 2 and p.shape[2] == 3
          and a.shape == (len(c), p.shape[1] - 1, 4) and len(c) >= 1)
    if not ok:
        raise PokeplanError(f"{path} is not a Push-Net sequence file: arrays of shapes contours {c.shape}, "
                            f"coms {m.shape}, poses {p.shape}, actions {a.shape} do not fit together")
    if not (np.all(np.isfinite(p)) and np.all(np.isfinite(a)) and np.all(np.isfinite(m))):
        raise PokeplanError(f"{path}: poses, actions or centres of mass hold NaN or infinite values")
    meta = d["meta"]
    scale = meta.get("scale", 0.003) if isinstance(meta, dict) else None
    if not isinstance(meta, dict) or isinstance(scale, bool) or not isinstance(scale, (int, float)) \
            or not 0 < scale < 1:
        raise PokeplanError(f"{path}: its metadata must be a JSON object with a positive 'scale' (m per pixel)")
    return d


def _spec_of(contour_row, com) -> ObjectSpec:
    v = contour_row[np.isfinite(contour_row[:, 0])]
    return ObjectSpec(name="seq", shape="polygon", contour=Contour(v), height=0.04, mass=0.3, friction=0.4,
                      com_offset=(float(com[0]), float(com[1])))


def _fixed_part(data: dict, i: int, scale: float):
    """What a sequence contributes every epoch: its spec, current masks, COM labels and the
    masks of the actual outcomes (the first pair)."""
    spec = _spec_of(data["contours"][i], data["coms"][i])
    t_steps = data["actions"].shape[1]
    masks = np.zeros((t_steps, 106, 128), np.uint8)
    outcome = np.zeros((t_steps, 106, 128), np.uint8)
    com = np.zeros((t_steps, 2), np.float32)
    for t in range(t_steps):
        pose, nxt = data["poses"][i, t], data["poses"][i, t + 1]
        view = MaskView((float(pose[0]), float(pose[1])), scale)
        masks[t] = render_mask(spec, pose, view)
        outcome[t] = render_mask(spec, nxt, view)
        cpx = view.to_pixels(se2.transform_points(pose, np.array([spec.com_offset])))[0]
        com[t] = (cpx + 0.5) / np.array([128.0, 106.0])
    return spec, masks, outcome, com


def build_tensors(data: dict, idx, pairs: int, rng: np.random.Generator, scale: float, cache: dict | None = None):
    """Masks (B, T, 106, 128) uint8, actions (B, T, 4), targets (B, T, K, 106, 128) uint8,
    SIM labels (B, T, K, 3) and COM labels (B, T, 2) for the sequences ``idx``.

    ``cache`` (a dict kept across calls) holds each sequence's fixed part, so that an epoch
    renders only the new, randomly paired targets.
    """
    t_steps = data["actions"].shape[1]
    b = len(idx)
    masks = np.zeros((b, t_steps, 106, 128), np.uint8)
    targets = np.zeros((b, t_steps, pairs, 106, 128), np.uint8)
    sim = np.zeros((b, t_steps, pairs, 3), np.float32)
    com = np.zeros((b, t_steps, 2), np.float32)
    for j, i in enumerate(idx):
        fixed = cache.get(int(i)) if cache is not None else None
        if fixed is None:
            fixed = _fixed_part(data, int(i), scale)
            if cache is not None:
                cache[int(i)] = fixed
        spec, masks[j], targets[j, :, 0], com[j] = fixed
        for t in range(t_steps):
            pose, nxt = data["poses"][i, t], data["poses"][i, t + 1]
            view = MaskView((float(pose[0]), float(pose[1])), scale)
            for k in range(1, pairs):  # targets near the outcome: the pairing augmentation
                target = nxt + np.array([rng.normal(0, 0.02), rng.normal(0, 0.02), rng.normal(0, 0.2)])
                targets[j, t, k] = render_mask(spec, target, view)
                gap = np.array([abs(se2.angle_difference(target[2], nxt[2])), abs(target[0] - nxt[0]),
                                abs(target[1] - nxt[1])])
                sim[j, t, k] = np.clip(gap / SIM_SCALE, 0, 1)
    return masks, data["actions"][idx].astype(np.float32), targets, sim, com


@dataclass(frozen=True)
class TrainConfig:
    """Training settings; ``c1, c2, c3`` weigh the paper's loss."""

    variant: str = "push_net"
    epochs: int = 20
    batch: int = 8
    pairs: int = 3
    learning_rate: float = 1e-3
    c1: float = 1.0
    c2: float = 1.0
    c3: float = 1.0
    validation: float = 0.2
    seed: int = 0
    device: str = "cpu"  # "cpu" or "cuda" (a GPU: on a cluster, a worker that has one)

    def __post_init__(self):
        from .network import VARIANTS

        if self.device not in ("cpu", "cuda"):
            raise InvalidArgument(f"device must be 'cpu' or 'cuda', got {self.device!r:.20}")
        if self.variant not in VARIANTS:
            raise InvalidArgument(f"variant must be one of {', '.join(VARIANTS)}, got {self.variant!r:.30}")
        integer(self.epochs, "epochs", 1, 100_000)
        integer(self.batch, "batch", 1, 4096)
        integer(self.pairs, "pairs", 1, 100)
        number(self.learning_rate, "learning_rate", 0.0, 1.0, low_open=True)
        for key in ("c1", "c2", "c3"):
            number(getattr(self, key), key, 0.0, 1e6)
        number(self.validation, "validation", 0.0, 1.0, low_open=True, high_open=True)
        validate_seed(self.seed)


def _split(n: int, frac: float, seed: int):
    perm = np.random.default_rng(seed).permutation(n)
    n_val = max(1, int(round(frac * n)))
    return perm[n_val:], perm[:n_val]


def train(data_path, out, config: TrainConfig | None = None, resume=None,
          progress: Callable[[int, float, float], None] | None = None):
    """Train a Push-Net variant; writes ``out`` (converted format) and ``out``.ckpt each epoch.

    Returns (PushNet, history) where history lists (epoch, train loss, validation loss).
    """
    import torch

    from . import PushNet
    from .network import PushNetModule, sequence_forward

    config = config or TrainConfig()
    if not isinstance(config, TrainConfig):
        raise InvalidArgumentType(f"config must be a TrainConfig, got {type(config).__name__}")
    inputs = [data_path, resume]
    check_output(out, inputs, "out")
    check_output(str(out) + ".ckpt", [data_path], "out (its .ckpt)")
    data = _load_data(data_path)
    n = len(data["poses"])
    if n < 2:
        raise PokeplanError(f"{data_path} holds {n} sequences; training needs at least 2")
    scale = float(data["meta"].get("scale", 0.003))
    tr, va = _split(n, config.validation, config.seed)
    if config.device == "cuda" and not torch.cuda.is_available():
        raise PokeplanError("device cuda: this machine's torch sees no GPU (torch.cuda.is_available() is False); "
                            "train with device cpu, or on a GPU worker")
    device = torch.device(config.device)
    torch.manual_seed(config.seed)
    net = PushNetModule(config.variant).to(device)
    opt = torch.optim.Adam(net.parameters(), lr=config.learning_rate)
    start_epoch, history = 0, []
    ckpt_path = Path(str(out) + ".ckpt")
    if resume:
        start_epoch, history = _resume(resume, net, opt, config.variant)
    rng = np.random.default_rng(config.seed)
    cache: dict = {}
    val_tensors = build_tensors(data, va, config.pairs, np.random.default_rng(config.seed + 1), scale, cache)

    def loss_of(batch):
        masks, actions, targets, sim, com = (torch.from_numpy(np.asarray(x)).to(device) for x in batch)
        pred_sim, pred_com = sequence_forward(net, masks.float() / 255.0, actions, targets.float() / 255.0)
        l_sim = ((pred_sim - sim) ** 2).mean()
        if pred_com is None:
            return config.c2 * l_sim
        l_com = ((pred_com - com) ** 2).mean()
        return config.c1 * l_com + config.c2 * l_sim / (1.0 + config.c3 * l_com)

    for epoch in range(start_epoch, config.epochs):
        net.train()
        order = rng.permutation(tr)
        total, count = 0.0, 0
        for i in range(0, len(order), config.batch):
            idx = order[i:i + config.batch]
            loss = loss_of(build_tensors(data, idx, config.pairs, rng, scale, cache))
            opt.zero_grad()
            loss.backward()
            opt.step()
            total += loss.item() * len(idx)
            count += len(idx)
        net.eval()
        with torch.no_grad():
            val = float(loss_of(val_tensors))
        history.append((epoch, total / max(count, 1), val))
        state = {"model": {k: v.cpu() for k, v in net.state_dict().items()}, "optimizer": opt.state_dict(),
                 "epoch": torch.tensor(epoch),
                 "history": torch.tensor(history), "variant": config.variant}
        atomic_write(ckpt_path, lambda fh: torch.save(state, fh))
        if progress is not None:
            progress(epoch, total / max(count, 1), val)
    sd = {k: v.detach().cpu().numpy() for k, v in net.state_dict().items()}
    trained = PushNet(sd, config.variant, {"source": "pokeplan pushnet train", "config": asdict(config),
                                            "data": str(data_path), "history": [list(h) for h in history]})
    trained.save(out)
    return trained, history


def train_job(data_path, out, config: TrainConfig | None = None, resume=None, backend=None,
              address: str | None = None, progress=None):
    """:func:`train` as one job on ``backend`` ("local": here, with ``progress``; "ray": one Ray task
    on a worker with a GPU when ``config.device`` is "cuda"). On Ray the sequence file (and the
    checkpoint to resume) travel to the worker by value and the trained model and its checkpoint
    come back: ``out`` and ``out.ckpt`` are written here, on the driver. Returns (PushNet, history)."""
    from ..backends import backend as get_backend

    config = config or TrainConfig()
    if not isinstance(config, TrainConfig):
        raise InvalidArgumentType(f"config must be a TrainConfig, got {type(config).__name__}")
    bk = get_backend(backend, address)
    if bk.name == "local":
        return train(data_path, out, config, resume=resume, progress=progress)
    check_output(out, [data_path, resume], "out")
    check_output(str(out) + ".ckpt", [data_path], "out (its .ckpt)")
    data = Path(data_path).read_bytes()
    resumed = Path(resume).read_bytes() if resume else None
    model, ckpt, history = bk.run_job(_train_remote, (data, Path(data_path).suffix, config, resumed),
                                      gpus=1 if config.device == "cuda" else 0)
    atomic_write(Path(str(out) + ".ckpt"), lambda fh: fh.write(ckpt))
    atomic_write(Path(out), lambda fh: fh.write(model))
    from . import load

    if progress is not None:
        for epoch, tr, va in history:
            progress(epoch, tr, va)
    return load(out), history


def _train_remote(data: bytes, suffix: str, config: TrainConfig, resume: bytes | None):
    """The worker's side of :func:`train_job`: train in a scratch folder, return the files' bytes."""
    import tempfile

    with tempfile.TemporaryDirectory(prefix="pokeplan-train-") as d:
        data_path = Path(d) / f"sequences{suffix}"
        data_path.write_bytes(data)
        resume_path = None
        if resume is not None:
            resume_path = Path(d) / "resume.ckpt"
            resume_path.write_bytes(resume)
        out = Path(d) / "model.safetensors"
        _, history = train(data_path, out, config, resume=resume_path)
        return out.read_bytes(), Path(str(out) + ".ckpt").read_bytes(), history


def _resume(path, net, opt, variant: str):
    """Load a training checkpoint (``OUT.ckpt`` of an earlier :func:`train`) into ``net`` and ``opt``;
    returns (first epoch to run, history). CheckpointError, one line, for any other file."""
    import zipfile

    import torch

    from .checkpoint import CheckpointError

    path = Path(path)
    what = "a pokeplan training checkpoint (the OUT.ckpt that `pokeplan pushnet train` writes)"
    if not path.is_file():
        raise CheckpointError(f"--resume: {path} does not exist or is not a file")
    # torch.save's zip format only: torch.load would also take a legacy pickle file, whose storage sizes
    # it allocates before reading them, and the records must be stored, not compressed, so that torch
    # allocates no more than the file holds.
    try:
        with zipfile.ZipFile(path) as zf:
            infos = zf.infolist()
    except (zipfile.BadZipFile, OSError, ValueError, EOFError):
        raise CheckpointError(f"{path} is not {what}") from None
    if any(i.compress_type != zipfile.ZIP_STORED for i in infos) or \
            sum(i.file_size for i in infos) > path.stat().st_size:
        raise CheckpointError(f"{path} is not {what} (its records are compressed or larger than the file)")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many types for a foreign file; all mean the same here
        reason = (str(exc).strip().splitlines() or [type(exc).__name__])[0][:160]
        raise CheckpointError(f"{path} is not {what} ({reason})") from None

    def bad(why):
        return CheckpointError(f"{path} is not {what}: {why}")

    if not isinstance(state, dict) or not {"model", "optimizer", "epoch", "history"} <= set(state):
        raise bad("it lacks model, optimizer, epoch or history")
    saved_variant = state.get("variant", variant)  # checkpoints of older pokeplans name none
    if not isinstance(saved_variant, str):
        raise bad("its variant is not a string")
    if saved_variant != variant:
        raise bad(f"it trains {saved_variant[:40]}, not {variant}")
    model = state["model"]
    expected = {k: tuple(v.shape) for k, v in net.state_dict().items()}
    if not isinstance(model, dict) or set(model) != set(expected):
        raise bad(f"its model is not a {variant} (other tensor names)")
    for k, shape in expected.items():
        v = model[k]
        if not isinstance(v, torch.Tensor) or v.dtype != torch.float32 or tuple(v.shape) != shape:
            raise bad(f"its {k} is not a float32 tensor of shape {shape}")
    epoch, hist = state["epoch"], state["history"]
    if isinstance(epoch, torch.Tensor) and epoch.numel() == 1 and not epoch.is_floating_point() \
            and epoch.dtype != torch.bool:
        epoch = int(epoch.item())
    if type(epoch) is not int or epoch < 0:
        raise bad("its epoch is not a non-negative integer")
    if not isinstance(hist, torch.Tensor) or hist.ndim != 2 or hist.shape[1] != 3 or not hist.is_floating_point() \
            or not bool(torch.isfinite(hist).all()):
        raise bad("its history is not an (epochs, 3) table")
    net.load_state_dict(model)
    try:
        opt.load_state_dict(state["optimizer"])
    except (ValueError, KeyError, TypeError, IndexError, RuntimeError, AttributeError) as exc:
        raise bad(f"its optimizer state does not fit ({str(exc)[:120]})") from None
    for group in opt.param_groups:
        for p in group["params"]:
            st = opt.state.get(p, {})
            if st and not {"step", "exp_avg", "exp_avg_sq"} <= set(st):
                raise bad("its optimizer state is not Adam's")
            for k in ("exp_avg", "exp_avg_sq"):
                if k in st and (not isinstance(st[k], torch.Tensor) or st[k].shape != p.shape):
                    raise bad("its optimizer state does not fit the model")
    return epoch + 1, [tuple(h) for h in hist.tolist()]


def evaluate_sim(net, data_path, pairs: int = 3, seed: int = 0, sequences=None) -> dict:
    """SIM prediction quality of ``net`` on a sequence file.

    Returns the mean absolute error against pokeplan's labels (meaningful for networks trained
    with them) and the Spearman rank correlation between the predicted SIM sum and the true
    pose gap (scale-free, fair to the published weights too).
    """
    import torch
    from scipy.stats import spearmanr

    from .network import sequence_forward

    data = _load_data(data_path)
    idx = np.arange(len(data["poses"])) if sequences is None else np.asarray(sequences)
    masks, actions, targets, sim, _ = build_tensors(data, idx, pairs, np.random.default_rng(seed),
                                                    float(data["meta"].get("scale", 0.003)))
    with torch.no_grad():
        pred, _ = sequence_forward(net.module, torch.from_numpy(masks).float() / 255.0, torch.from_numpy(actions),
                                   torch.from_numpy(targets).float() / 255.0)
    pred = pred.numpy()
    rho = spearmanr(pred.sum(axis=-1).ravel(), (sim * SIM_SCALE).sum(axis=-1).ravel()).statistic
    return {"transitions": int(sim.shape[0] * sim.shape[1] * sim.shape[2]), "sim_mae": float(np.abs(pred - sim).mean()),
            "spearman_sim_vs_gap": float(rho)}
