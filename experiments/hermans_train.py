"""Fit the Hermans et al. regressors on every object's exploration trials and write the shipped model.

Reads the rows of ``hermans_collect.py``, computes each trial's 96-dim shape feature at its
contact, fits the straight (log s_s) and rotate (log s_r) epsilon-SVRs with the paper's settings
on all objects, and writes ``models/hermans.safetensors`` (the training set, support vectors and
settings inside). It also reports how well the scores are ranked: Spearman's rho between the
predicted and the measured log scores, on the training rows and leaving each object out (fit on
the others, scored on it). Appends a section to ``experiments/results/hermans/README_rows.md``.

    python experiments/hermans_train.py [--rows experiments/results/hermans/trials.jsonl]
        [--out models/hermans.safetensors]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _results import RESULTS, provenance, save  # noqa: E402

from pokeplan.errors import PokeplanError  # noqa: E402
from pokeplan.hermans.features import shape_features  # noqa: E402
from pokeplan.hermans.learner import HermansModel, log_score  # noqa: E402
from pokeplan.objects import load_object  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
KINDS = ("straight", "rotate")


def load_rows(path: Path) -> list[dict]:
    if not path.exists():
        raise PokeplanError(f"{path} does not exist; run experiments/hermans_collect.py first")
    rows = []
    for line in path.read_text().splitlines():
        try:
            r = json.loads(line)
        except ValueError:
            continue
        if r.get("contact_steps", 0) > 0 and not (r.get("tipped") or r.get("off_table")):
            rows.append(r)
    if not rows:
        raise PokeplanError(f"{path} holds no usable trials")
    return rows


def with_features(rows: list[dict]) -> dict:
    """{kind: (features (n, 96), scores (n,), object names (n,))}."""
    specs = {}
    out = {}
    for kind in KINDS:
        sel = [r for r in rows if r["kind"] == kind]
        z = np.zeros((len(sel), 96))
        for name in sorted({r["object"] for r in sel}):
            spec = specs.setdefault(name, load_object(name))
            idx = [i for i, r in enumerate(sel) if r["object"] == name]
            z[idx] = shape_features(spec, [sel[i]["s"] for i in idx])
        out[kind] = (z, np.array([r["score"] for r in sel]), np.array([r["object"] for r in sel]))
    return out


def spearman(a, b) -> float:
    from scipy.stats import spearmanr

    return float(spearmanr(a, b)[0])


def fit_groups(data: dict, objects: list[str], meta: dict | None = None) -> HermansModel:
    """A model fitted on the rows of ``objects`` only."""
    parts = {}
    for kind in KINDS:
        z, sc, names = data[kind]
        keep = np.isin(names, objects)
        groups = np.array([objects.index(n) for n in names[keep]])
        parts[kind] = (z[keep], sc[keep], groups)
    return HermansModel.fit(straight=parts["straight"], rotate=parts["rotate"], meta=meta)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--rows", type=Path, default=RESULTS / "hermans" / "trials.jsonl")
    ap.add_argument("--out", type=Path, default=ROOT / "models" / "hermans.safetensors")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    rows = load_rows(args.rows)
    data = with_features(rows)
    objects = sorted({r["object"] for r in rows})
    model = fit_groups(data, objects, meta={"objects": objects, "rows": len(rows),
                                            "made_by": provenance()["command"]})
    model.save(args.out)
    report = {"objects": objects, "model": str(args.out.relative_to(ROOT) if args.out.is_relative_to(ROOT)
                                               else args.out)}
    for kind in KINDS:
        z, sc, names = data[kind]
        reg = getattr(model, kind)
        y = log_score(sc, kind)
        entry = {"rows": int(len(y)), "support_vectors": int(len(reg.support)),
                 "rho_train": spearman(reg.predict(z), y), "rho_leave_one_out": {}}
        for held in objects:
            others = [o for o in objects if o != held]
            m = fit_groups(data, others)
            sel = names == held
            entry["rho_leave_one_out"][held] = spearman(getattr(m, kind).predict(z[sel]), y[sel])
        entry["rho_leave_one_out_mean"] = float(np.mean(list(entry["rho_leave_one_out"].values())))
        report[kind] = entry
    report["time_s"] = round(time.perf_counter() - t0, 1)
    save(RESULTS / "hermans" / "train.json", report)
    cmd = provenance()["command"]
    collect = "python experiments/hermans_collect.py"
    try:  # the command that made the rows, from the collection's provenance beside them
        collect = json.loads(args.rows.with_name("collect.json").read_text())["provenance"]["command"]
    except (OSError, ValueError, KeyError):
        pass
    n = {kind: int(len(data[kind][1])) for kind in KINDS}
    lines = ["### hermans\n",
             f"`hermans.safetensors`: the Hermans et al. baseline's two epsilon-SVRs (exponential chi-squared kernels "
             f"on the 96-dim shape features, the paper's settings), fitted on {n['straight']} straight-line and "
             f"{n['rotate']} rotate PyBullet trials of 5 s ({', '.join(objects)}); made by `{collect}` then `{cmd}` "
             f"({report['time_s']} s). Spearman's rho between predicted and measured log score:\n",
             "| score | rows | support vectors | rho, training rows | rho, object left out (mean) | "
             + " | ".join(objects) + " |",
             "| --- | --- | --- | --- | --- | " + " | ".join("---" for _ in objects) + " |"]
    for kind, label in (("straight", "push stability log s_s"), ("rotate", "rotate-push log s_r")):
        e = report[kind]
        lines.append(f"| {label} | {e['rows']} | {e['support_vectors']} | {e['rho_train']:.2f} | "
                     f"{e['rho_leave_one_out_mean']:.2f} | "
                     + " | ".join(f"{e['rho_leave_one_out'][o]:.2f}" for o in objects) + " |")
    text = "\n".join(lines) + "\n\n"
    readme = RESULTS / "hermans" / "README_rows.md"
    with readme.open("a") as fh:
        fh.write(text)
    print(text)
    print(f"wrote {args.out} and appended to {readme}")
    return 0


if __name__ == "__main__":
    try:
        sys.exit(main())
    except PokeplanError as exc:
        print(f"hermans_train: error: {exc}", file=sys.stderr)
        sys.exit(2)
