"""Produce the shipped centre-of-mass-conditioned model of a footprint (``models/box_com.safetensors``).

Usage (from the repository root; about 15 minutes on 2 cores with the defaults):
    python experiments/train_com_model.py [--base box_uniform] [--name box_com] [--centres 8x6]
        [--samples-per-centre 1250] [--range 0.6] [--hidden 64x64,128x128,100x100x100] [--ema-decay 0.999]
        [--weight-decay 0]
        [--seed 0] [--data-dir data/box_com] [--models-dir models]

The object ``--base`` is explored in PyBullet with its centre of mass moved to each of the
``--centres`` points (a stratified random grid over ``±range`` of the footprint's half extents in x
and y: one uniform point per cell, seeded), ``--samples-per-centre`` pushes each (2 workers), one
dataset per centre in ``--data-dir`` (reused if it holds enough). One network is then trained on
all of them with the centre of mass as two more inputs
(:func:`pokeplan.conditioned.fit_conditioned`, the base model's training settings with a moving
average of the weights, ``--ema-decay``, and without its weight decay, ``--weight-decay``) for each
architecture in ``--hidden``, two at a time; the smallest one whose validation loss is within 1 % of
the lowest ships (the planner evaluates it thousands of times per plan). Its
held-out error is scored on the test split of every centre's pushes, and the same pushes with the
base object's own model for comparison. No benchmark object's centre is one of the training centres.
The second step, ``python experiments/com_noise.py``, fits the noise model of planned pushes into the
shipped file (the network stays as it is).
"""

from __future__ import annotations

import argparse
import dataclasses
import multiprocessing as mp
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _results import save  # noqa: E402


def training_centres(spec, nx: int, ny: int, frac: float, seed: int) -> np.ndarray:
    """(nx * ny, 2) centres of mass (object frame, m): one uniform point in each cell of an nx x ny
    grid over ``±frac`` of the footprint's half extents (seeded)."""
    v = spec.contour.vertices
    half = frac * (v.max(axis=0) - v.min(axis=0)) / 2.0
    rng = np.random.default_rng([seed, 7001])
    cells = np.array([(i, j) for i in range(nx) for j in range(ny)], float)
    u = (cells + rng.random(cells.shape)) / (nx, ny)  # in [0, 1)^2, one per cell
    return (2.0 * u - 1.0) * half


def readme_rows(name: str, model, base_metrics, base: str, own_wd: float) -> str:
    """The models/README.md section of the conditioned model, from its metadata."""
    m, cfg, r = model.meta, model.config, model.com_range

    def row(label, d):
        return (f"| {label} | {d['translation_error_m'] * 1000:.2f} | {d['angle_error_rad']:.4f} | "
                f"{d['se2_error']:.4f} |")

    averaged = (f", a moving average of the weights (decay {cfg.ema_decay:g} per step)" if cfg.ema_decay else "") + \
        (f", weight decay {cfg.weight_decay:g}" if cfg.weight_decay != own_wd else "")
    return "\n".join([
        f"### {name}", "",
        f"`{name}.safetensors`: a network of the push and the centre of mass ({'x'.join(map(str, cfg.hidden))} "
        f"{cfg.activation}, the smallest within 1 % of the lowest validation loss of "
        f"{', '.join('x'.join(map(str, c['hidden'])) for c in m.get('candidates', [])) or 'one'}; {base}'s "
        f"training settings{averaged}), trained on {m['num_samples']} pushes of {base} with its "
        f"centre of mass at {m['num_centres']} points over x {r[0, 0] * 100:+.2f}..{r[0, 1] * 100:+.2f} cm, "
        f"y {r[1, 0] * 100:+.2f}..{r[1, 1] * 100:+.2f} cm (split {m['split']['train']}/{m['split']['validation']}/"
        f"{m['split']['test']} over all of them, seed {m['split']['seed']}); made by `{m['made_by']}`. "
        "`pokeplan run --model box_com` estimates the centre of mass while it executes (`pokeplan.conditioned`); "
        "`python experiments/com_noise.py` then fits the noise model of its estimate.", "",
        "| predictor, test split of all centres | translation error (mm) | angle error (rad) | SE(2) error (η = 0.5) |",
        "| --- | --- | --- | --- |",
        row("shipped model, told each push's centre", m["test_metrics"]),
        row(f"{base}'s own network (a centred box)", base_metrics.to_dict()), ""])


def put_section(readme: Path, name: str, rows: str) -> None:
    """Replace (or append) the section ``### name`` of ``readme``."""
    text = readme.read_text() if readme.is_file() else "# Shipped forward models\n"
    lines, out, skipping = text.splitlines(keepends=True), [], False
    for line in lines:
        if line.startswith("### "):
            skipping = line.strip() == f"### {name}"
        if not skipping:
            out.append(line)
    body = "".join(out).rstrip("\n") + "\n\n" + rows
    readme.write_text(body)


PARSIMONY = 1.01  # a network within this factor of the lowest validation loss counts as as good


def _fit(job):
    from pokeplan.conditioned import fit_conditioned

    f, com, d, config, seed, spec = job
    return fit_conditioned(f, com, d, config=config, seed=seed, object_spec=spec)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--base", default="box_uniform")
    ap.add_argument("--name", default="box_com")
    ap.add_argument("--centres", default="8x6")
    ap.add_argument("--samples-per-centre", type=int, default=1250)
    ap.add_argument("--range", type=float, default=0.6)
    ap.add_argument("--hidden", default="64x64,128x128,100x100x100",
                    help="architectures to train (comma-separated); the smallest within 1 %% of the lowest "
                         "validation loss ships")
    ap.add_argument("--ema-decay", type=float, default=0.999,
                    help="train with a moving average of the weights, this decay per step (ModelConfig.ema_decay; "
                         "0: the base model's weights as trained)")
    ap.add_argument("--weight-decay", type=float, default=0.0,
                    help="Adam's weight decay (the base model's was found by its search for a network without an "
                         "average of the weights; with the average, none validates better)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--data-dir", default="data/box_com")
    ap.add_argument("--models-dir", default="models")
    args = ap.parse_args()
    from pokeplan.dataset import Dataset
    from pokeplan.explore import explore
    from pokeplan.model import load_model
    from pokeplan.objects import load_object

    try:
        nx, ny = (int(s) for s in args.centres.split("x"))
    except ValueError:
        raise SystemExit(f"--centres must be NXxNY, got {args.centres!r}") from None
    if not (nx >= 1 and ny >= 1 and 0.0 < args.range < 1.0 and args.samples_per_centre >= 20
            and 0.0 <= args.ema_decay < 1.0 and 0.0 <= args.weight_decay <= 1.0):
        raise SystemExit("--centres needs positive counts, --range lies in (0, 1), --samples-per-centre >= 20, "
                         "--ema-decay lies in [0, 1), --weight-decay in [0, 1]")
    try:
        hidden = [tuple(int(w) for w in h.split("x")) for h in args.hidden.split(",")]
    except ValueError:
        raise SystemExit(f"--hidden must be widths like 64x64,128x128, got {args.hidden!r}") from None
    base = load_object(args.base)
    centres = training_centres(base, nx, ny, args.range, args.seed)
    data_dir = Path(args.data_dir)
    data_dir.mkdir(parents=True, exist_ok=True)
    feats, coms, disp = [], [], []
    for k, c in enumerate(centres):
        spec = dataclasses.replace(base, name=f"{args.base}_com{k:02d}", com_offset=(float(c[0]), float(c[1])))
        path = data_dir / f"{spec.name}.sqlite"
        print(f"[{k + 1}/{len(centres)}] centre ({c[0]:+.4f}, {c[1]:+.4f}) m: {path}", flush=True)
        explore(spec, args.samples_per_centre, path, seed=args.seed + k, workers=2)  # the total: a full file stays
        with Dataset.open(path) as ds:
            a = ds.arrays()
        n = args.samples_per_centre
        feats.append(a["features"][:n])
        disp.append(a["displacement"][:n])
        coms.append(np.tile(c, (len(feats[-1]), 1)))
    f, com, d = np.concatenate(feats), np.concatenate(coms), np.concatenate(disp)
    own = load_model(args.base)
    configs = [dataclasses.replace(own.config, hidden=h, ema_decay=args.ema_decay, weight_decay=args.weight_decay)
               for h in hidden]
    jobs = [(f, com, d, c, args.seed, base.to_dict()) for c in configs]
    with mp.get_context("spawn").Pool(min(2, len(jobs))) as pool:  # one torch thread each
        fits = pool.map(_fit, jobs)
    for c, r in zip(configs, fits):
        print(f"{'x'.join(map(str, c.hidden))}: validation loss {r.best_validation_loss:.5f} (epoch {r.best_epoch}), "
              f"test {r.test}", flush=True)
    # chosen on the validation split only: the smallest network within 1 % of the lowest validation loss
    # (the planner evaluates it thousands of times a plan; a larger one must earn its cost)
    best = min(r.best_validation_loss for r in fits)
    result = min((r for r in fits if r.best_validation_loss <= PARSIMONY * best),
                 key=lambda r: sum(w.size for w, _ in r.model.full_weights))
    model = result.model
    model.meta["made_by"] = (f"python experiments/train_com_model.py --base {args.base} --name {args.name} "
                             f"--centres {args.centres} --samples-per-centre {args.samples_per_centre} "
                             f"--range {args.range} --hidden {args.hidden} --ema-decay {args.ema_decay} "
                             f"--weight-decay {args.weight_decay} "
                             f"--seed {args.seed}")
    model.meta["candidates"] = [{"hidden": list(c.hidden), "best_validation_loss": r.best_validation_loss,
                                 "test_metrics": r.test.to_dict()} for c, r in zip(configs, fits)]
    model.meta["dataset"] = str(data_dir)
    # the same test pushes predicted by the base object's own model, which assumes its own centre
    te = result.test_indices
    from pokeplan.model import Metrics

    base_metrics = Metrics.of(own.predict(f[te]), d[te], own.eta)
    model.meta["base_model_test_metrics"] = base_metrics.to_dict()
    Path(args.models_dir).mkdir(parents=True, exist_ok=True)
    out = model.save(Path(args.models_dir) / f"{args.name}.safetensors")
    print(f"test: conditioned {result.test}; {args.base}'s own model on the same pushes {base_metrics}", flush=True)
    rows = readme_rows(args.name, model, base_metrics, args.base, own.config.weight_decay)
    rows_path = Path(__file__).resolve().parent / "results" / args.name / "README_rows.md"
    rows_path.parent.mkdir(parents=True, exist_ok=True)
    rows_path.write_text(rows)
    put_section(Path(args.models_dir) / "README.md", args.name, rows)
    save(Path(__file__).resolve().parent / "results" / f"train_{args.name}.json", {"model": str(out), "centres_m": centres.round(5).tolist(),
                                     "candidates": model.meta["candidates"],
                                     "samples": int(len(f)), "test_metrics": result.test.to_dict(),
                                     "base_model_test_metrics": base_metrics.to_dict(),
                                     "com_range_m": model.com_range.tolist(), "seconds": result.seconds})


if __name__ == "__main__":
    main()
