"""The ``pokeplan`` command line: parse, call the library, print.

Every user error becomes one line on stderr and a non-zero exit code
(2 for bad input, 3 for work that stopped early, 130 for Ctrl-C).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import click

from .errors import ExplorationStopped, PokeplanError


class _Group(click.Group):
    """Turns library errors into one-line messages instead of tracebacks."""

    def invoke(self, ctx):
        try:
            return super().invoke(ctx)
        except PokeplanError as exc:
            click.echo(f"pokeplan: error: {exc}", err=True)
            ctx.exit(exc.exit_code)
        except KeyboardInterrupt:
            click.echo("pokeplan: interrupted", err=True)
            ctx.exit(130)


@click.group(cls=_Group, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="pokeplan")
def main():
    """Plan and execute pushes that move an object on a table to a goal pose."""


# --- objects ---------------------------------------------------------------------
@main.command("objects")
@click.argument("name", required=False)
def objects_cmd(name):
    """List the built-in objects, or describe one (a name or a .toml path)."""
    from .objects import builtin_object_names, load_object, spec_summary

    names = [name] if name else builtin_object_names()
    for n in names:
        click.echo(spec_summary(load_object(n)))


# --- explore ---------------------------------------------------------------------
@main.command()
@click.option("--object", "object_name", default="box_uniform", show_default=True,
              help="Built-in object name or a .toml spec file.")
@click.option("--samples", default=3000, show_default=True, type=int, help="Samples to add.")
@click.option("--out", type=click.Path(dir_okay=False), default=None,
              help="Dataset file (SQLite); an existing file of the same object is resumed. "
                   "[default: data/OBJECT.sqlite]")
@click.option("--seed", default=0, show_default=True, type=int)
@click.option("--workers", default=2, show_default=True, type=int,
              help="Processes, one PyBullet world each (the samples depend on seed and workers).")
@click.option("--gui", is_flag=True, help="Show PyBullet's window (one worker).")
@click.option("--plot", type=click.Path(dir_okay=False), default=None, help="Write a Fig. 3-style PNG.")
@click.option("--beta-max", default=0.5, show_default=True, type=float, help="|beta| bound (rad).")
@click.option("--d-min", default=0.01, show_default=True, type=float, help="Shortest push (m).")
@click.option("--d-max", default=0.08, show_default=True, type=float, help="Longest push (m).")
@click.option("--safe-radius", default=0.12, show_default=True, type=float, help="Safe zone radius (m).")
@click.option("--emergency-radius", default=0.25, show_default=True, type=float, help="Stop radius (m).")
@click.option("--friction-model", type=click.Choice(["cone", "pyramid"]), default="cone", show_default=True,
              help="Bullet's friction model: cone is nearly isotropic, pyramid depends on world yaw.")
@click.option("--json", "as_json", is_flag=True, help="Print the summary as JSON.")
def explore(object_name, samples, out, seed, workers, gui, plot, beta_max, d_min, d_max, safe_radius,
            emergency_radius, friction_model, as_json):
    """Self-explore pushes in PyBullet and record them in a dataset."""
    from tqdm import tqdm

    from .explore import ExploreConfig, SafeZone
    from .explore import explore as run_exploration
    from .objects import PushBounds, load_object
    from .world import WorldConfig

    spec = load_object(object_name)
    config = ExploreConfig(
        bounds=PushBounds(beta_max=beta_max, d_min=d_min, d_max=d_max),
        zone=SafeZone(safe_radius=safe_radius, emergency_radius=emergency_radius),
        world=WorldConfig(friction_model=friction_model),
    )
    out = out or f"data/{spec.name}.sqlite"
    if gui:
        workers = 1  # one window
    bar = tqdm(total=samples, unit="push", desc=f"exploring {spec.name}", file=sys.stderr,
               disable=as_json or None, dynamic_ncols=True)

    def progress(sample, counts):
        if sample is not None:
            bar.update(1)
        bar.set_postfix(homing=counts["homing"], skipped=counts["skipped"], refresh=False)

    try:
        summary = run_exploration(spec, samples, out, seed=seed, workers=workers, config=config, gui=gui,
                             progress=progress)
    except ExplorationStopped as exc:
        bar.close()
        _print_explore_summary(exc.summary, as_json)
        raise
    finally:
        bar.close()
    _print_explore_summary(summary, as_json)
    if plot:
        from .dataset import Dataset
        from .plots import plot_exploration

        with Dataset.open(out) as ds:
            s0, n = plot_exploration(ds.spec, ds.arrays(), plot)
        if not as_json:
            click.echo(f"plot: {plot} ({n} pushes at contact s={s0:.3f})")
    if summary.status == "interrupted":
        sys.exit(130)


def _print_explore_summary(summary, as_json):
    if as_json:
        click.echo(json.dumps(summary.to_dict()))
        return
    click.echo(
        f"{summary.status}: {summary.written} samples of {summary.object_name} written to {summary.path} "
        f"({summary.total_in_file} in the file, run {summary.run_id}) in {summary.seconds:.1f} s, "
        f"{summary.pushes_per_second:.0f} pushes/s; safe zone brought the object back {summary.homing} times; "
        f"{summary.skipped} pushes skipped (tipped, off table or no contact)"
    )


# --- dataset ---------------------------------------------------------------------
@main.group()
def dataset():
    """Inspect, export and plot exploration datasets."""


@dataset.command("info")
@click.argument("path", type=click.Path())
@click.option("--json", "as_json", is_flag=True)
def dataset_info(path, as_json):
    """Summarise a dataset: object, runs, samples, displacement ranges."""
    import numpy as np

    from .dataset import Dataset

    with Dataset.open(path) as ds:
        a = ds.arrays()
        info = {"path": str(path), "object": ds.spec.name, "samples": len(ds), "runs": ds.num_runs(),
                "homing": int(a["homing"].sum()), "meta": {k: v for k, v in ds.meta().items() if k != "object_spec"}}
        if len(ds):
            d = a["displacement"]
            info["mean_translation_m"] = float(np.hypot(d[:, 0], d[:, 1]).mean())
            info["mean_abs_rotation_rad"] = float(np.abs(d[:, 2]).mean())
    if as_json:
        click.echo(json.dumps(info))
    else:
        for k, v in info.items():
            click.echo(f"{k:22s} {v}")


@dataset.command("export")
@click.argument("path", type=click.Path())
@click.option("--csv", "csv_path", type=click.Path(dir_okay=False), help="Write CSV here.")
@click.option("--npz", "npz_path", type=click.Path(dir_okay=False), help="Write NumPy .npz here.")
def dataset_export(path, csv_path, npz_path):
    """Export a dataset to CSV and/or NumPy."""
    from .dataset import Dataset

    if not csv_path and not npz_path:
        raise PokeplanError("give --csv FILE and/or --npz FILE")
    with Dataset.open(path) as ds:
        if csv_path:
            ds.to_csv(csv_path)
            click.echo(f"wrote {len(ds)} samples to {csv_path}")
        if npz_path:
            ds.to_npz(npz_path)
            click.echo(f"wrote {len(ds)} samples to {npz_path}")


@dataset.command("plot")
@click.argument("path", type=click.Path())
@click.option("--out", type=click.Path(dir_okay=False), required=True, help="PNG to write.")
@click.option("--contact", type=float, default=None, help="Contact parameter s in [0, 1) [default: busiest].")
def dataset_plot(path, out, contact):
    """Draw pushes that share a contact point and their outcomes (Fig. 3)."""
    from .dataset import Dataset
    from .plots import plot_exploration

    with Dataset.open(path) as ds:
        if len(ds) == 0:
            raise PokeplanError(f"{path} holds no samples")
        s0, n = plot_exploration(ds.spec, ds.arrays(), out, contact_s=contact)
    click.echo(f"wrote {out}: {n} pushes at contact s={s0:.3f}")


if __name__ == "__main__":  # pragma: no cover
    main()
