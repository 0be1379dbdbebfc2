"""Push-Net's protocol: one table from several protocol folders (the Kayser planner beside GRP and Push-Net).

Usage (from the repository root):
    python experiments/protocol_tables.py FOLDER[:POLICY,...] [...] [--out experiments/results/protocol_combined.md]

Each FOLDER is the ``--out`` of a ``pokeplan bench --protocol pushnet`` run (``protocol_rows.jsonl``, its
gzipped copy, or an older run's ``protocol_rows.json`` list; and ``settings.json``); ``:POLICY,...``
takes only those policies' rows from it. The table has a column per (folder, policy), per object and
overall, then one row per task and one per task and centre of mass (the footprint's centre, where a
uniform prism's model is right, or one of the four random points), each cell success % ± std over
repeats / steps ± std (n runs), with the paper's own numbers below; every folder's settings and repeat
count are listed above the table.
"""

from __future__ import annotations

import argparse
import gzip
import json
from pathlib import Path


def _rows(folder: Path) -> list[dict]:
    plain, packed, listed = (folder / n for n in ("protocol_rows.jsonl", "protocol_rows.jsonl.gz",
                                                  "protocol_rows.json"))
    if listed.exists() and not plain.exists() and not packed.exists():
        return json.loads(listed.read_text())
    if not plain.exists() and not packed.exists():
        raise SystemExit(f"{folder}: no protocol_rows.jsonl(.gz) or protocol_rows.json")
    opener = (lambda: open(plain)) if plain.exists() else (lambda: gzip.open(packed, "rt"))
    with opener() as fh:
        return [json.loads(line) for line in fh if line.strip()]


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("folders", nargs="+")
    ap.add_argument("--out", default="experiments/results/protocol_combined.md")
    args = ap.parse_args()
    from pokeplan.protocol import PAPER, cell, summarise

    columns, notes = {}, []
    for spec in args.folders:
        name, _, wanted = spec.partition(":")
        f = Path(name)
        rows = _rows(f)
        settings = json.loads((f / "settings.json").read_text()) if (f / "settings.json").exists() else {}
        present = {r["policy"] for r in rows}
        missing = [p for p in wanted.split(",") if p and p not in present]
        if missing:
            raise SystemExit(f"{f}: no rows of {', '.join(missing)} (it has {', '.join(sorted(present))})")
        for policy in sorted(present):
            if wanted and policy not in wanted.split(","):
                continue
            mine = [r for r in rows if r["policy"] == policy]
            label = f"{policy} ({f})"
            if label in columns:
                raise SystemExit(f"{label} is given twice")
            columns[label] = mine
            repeats = len({r["repeat"] for r in mine})
            notes.append(f"- {label}: {len(mine)} runs, {repeats} repeats; settings {json.dumps(settings, sort_keys=True)}")

    labels = list(columns)
    summaries = {k: summarise(v)[v[0]["policy"]] for k, v in columns.items()}
    objects = sorted({o for s in summaries.values() for o in s["objects"]})
    tasks = sorted({r["task"] for v in columns.values() for r in v})

    def overall(rows):  # one column's rows (of one policy) as one cell
        return cell(next(iter(summarise(rows).values()))["all"]) if rows else "—"
    out = ["Push-Net protocol: success within a 5 cm radius and 10°, at most 25 pushes; success % ± std over "
           "repeats / steps of the successful runs ± std (n runs)", "", *notes, "",
           "| object | " + " | ".join(labels) + " |", "| --- |" + " --- |" * len(labels)]
    for o in objects:
        out.append(f"| {o} | " + " | ".join(cell(summaries[k]["objects"].get(o)) for k in labels) + " |")
    out.append("| **all** | " + " | ".join(cell(summaries[k]["all"]) for k in labels) + " |")
    for t in tasks:
        out.append(f"| *task {t}* | " + " | ".join(
            overall([r for r in columns[k] if r["task"] == t]) for k in labels) + " |")
    # the protocol's first centre of mass is the footprint's centre (where a uniform prism's model is
    # right); the other four are random points inside, which the model does not know
    for t in tasks:
        for name, centred in (("centred COM", True), ("off-centre COM", False)):
            out.append(f"| *task {t}, {name}* | " + " | ".join(
                overall([r for r in columns[k] if r["task"] == t and (r["com_index"] == 0) == centred])
                for k in labels) + " |")
    out += ["", "The paper (its own simulator, Table I, all objects): "
            + "; ".join(f"{k} {v[0]:.2f} % / {v[1]:.2f} steps" for k, v in PAPER.items()) + "."]
    Path(args.out).write_text("\n".join(out) + "\n")
    print("\n".join(out))


if __name__ == "__main__":
    main()
