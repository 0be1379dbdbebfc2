"""The ``pokeplan`` command line: parse, call the library, print.

Every user error becomes one line on stderr and a non-zero exit code:
2 for bad input, 3 for work that stopped early (the emergency radius, a plan
that does not reach the goal region, a run that does not reach the goal, an
exploration that did not write every sample), 4 for a run that lost the
object (tipped or off the table), 130 for Ctrl-C (and for SIGTERM during exploration).
"""

from __future__ import annotations

import json
import re
import sys
from pathlib import Path

import click

from .errors import ExplorationStopped, InvalidArgument, InvalidArgumentType, PokeplanError
from . import validate
from .search.problem import OPTIMIZERS as _OPTIMIZERS, PlannerOptions as _PlannerOptions


def _one_line(text: str) -> str:
    """A message on one line: a file name with a newline in it must not split the error."""
    return text.replace("\r", "\\r").replace("\n", "\\n")


def _usage_error(exc: click.UsageError):
    """Click's parse errors as one line, exit code 2 (a group called without a command shows its help)."""
    if isinstance(exc, getattr(click.exceptions, "NoArgsIsHelpError", ())):
        click.echo(exc.format_message(), err=True)
        raise click.exceptions.Exit(2)
    sub = exc.ctx.command_path if exc.ctx is not None else "pokeplan"
    click.echo(f"pokeplan: error: {exc.format_message()} (see {sub} --help)", err=True)
    raise click.exceptions.Exit(2)


class _Command(click.Command):
    """A command whose library argument errors name the CLI option: the library says
    ``time_limit must be > 0``, the command line ``--time-limit must be > 0``."""

    def invoke(self, ctx):
        try:
            return super().invoke(ctx)
        except (InvalidArgument, InvalidArgumentType) as exc:
            msg = str(exc)
            for p in ctx.command.params:
                if isinstance(p, click.Option) and p.name and re.match(rf"{p.name}\b(?![.(])", msg):
                    flag = max(p.opts, key=len)
                    raise type(exc)(flag + msg[len(p.name):]) from None
            raise


class _Group(click.Group):
    """Turns library errors into one-line messages instead of tracebacks."""

    command_class = _Command
    group_class = type  # nested groups (dataset, pushnet) are _Groups too

    def make_context(self, info_name, args, parent=None, **extra):
        try:
            return super().make_context(info_name, args, parent=parent, **extra)
        except click.UsageError as exc:  # the group's own options (pokeplan --bogus)
            _usage_error(exc)

    def invoke(self, ctx):
        try:
            return super().invoke(ctx)
        except PokeplanError as exc:
            click.echo(f"pokeplan: error: {_one_line(str(exc))}", err=True)
            ctx.exit(exc.exit_code)
        except OSError as exc:  # the operating system refused a path (too long, not a folder, ...)
            where = f"{exc.filename}: " if exc.filename else ""
            click.echo(f"pokeplan: error: {_one_line(where + (exc.strerror or str(exc)))}", err=True)
            ctx.exit(2)
        except click.UsageError as exc:  # click's own parse errors, one line like ours
            _usage_error(exc)
        except KeyboardInterrupt:
            click.echo("pokeplan: interrupted", err=True)
            ctx.exit(130)


def _world_option(f):
    """``--world``: the world factory of explore, run, bench and pushnet collect."""
    return click.option("--world", default=None, metavar="MODULE:FUNCTION",
                        help="World factory (MODULE:FUNCTION or FILE.py:FUNCTION) [default: PyBullet].")(f)


def _realism_options(f):
    """``--noise`` and ``--randomize``: the realism knobs of run and bench."""
    f = click.option("--randomize", default=None, metavar="friction=LO:HI,mass=LO:HI,com=R",
                     help="Physical randomisation per trial (PyBullet), e.g. friction=0.7:1.3,com=0.02.")(f)
    return click.option("--noise", multiple=True, metavar="obs=SXY,STH|exec=LAT,DIR[,SCALE]",
                        help="Observation or execution noise (m, rad), repeatable, e.g. --noise obs=0.002,0.02.")(f)


RUN_OPTIMIZE_DEFAULT = "all"  # pokeplan run: the measured choice (experiments/results/closed_loop_scenes/summary.json)
# pokeplan run's execution rules, the measured choice: replans fall to a third or less and pushes do not rise
# (experiments/results/bench_track.json, bench_track_optimized.json, bench_track_u_trap_margin.json)
RUN_REPLAN_DEFAULT = "prediction"
RUN_TRACK_DEFAULT = True
ADAPT_DEFAULT = True  # the measured choice: fewer pushes and replans with a wrong centre of mass, none lost with the right one (experiments/results/bench_adapt.json)


def _backend_option(f):
    """``--backend local|ray`` and ``--address``: where the workers run (:mod:`pokeplan.backends`)."""
    f = click.option("--address", default=None,
                     help="Ray cluster to join (HOST:PORT or auto; with --backend ray). [default: a private local "
                          "Ray]")(f)
    return click.option("--backend", type=click.Choice(["local", "ray"]), default="local", show_default=True,
                        help="Where the workers run: this machine's processes or a Ray cluster "
                             "(pip install 'pokeplan[ray]').")(f)


def _adapt_option(f):
    """``--adapt/--no-adapt``: online adaptation of the model to the run's pushes (run, bench)."""
    return click.option("--adapt/--no-adapt", default=ADAPT_DEFAULT, show_default=True,
                        help="Update the model from each run's executed pushes (never written to its file).")(f)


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
    if not name:
        click.echo("and Push-Net's 24 protocol prisms pn_polygon_01..12, pn_ellipse_01..12 "
                   "(pokeplan objects pn_polygon_01)")


@main.command("scenes")
@click.argument("name", required=False)
def scenes_cmd(name):
    """List the built-in scenes, or describe one (a name or a .toml path)."""
    from .scene import builtin_scene_names, load_scene

    for n in [name] if name else builtin_scene_names():
        sc = load_scene(n)
        x0, x1, y0, y1 = sc.workspace
        obs = ", ".join(f"{o.name} ({o.kind})" for o in sc.obstacles) or "no obstacles"
        click.echo(f"{n}: workspace x [{x0:g}, {x1:g}] m, y [{y0:g}, {y1:g}] m; {obs}")


# --- explore ---------------------------------------------------------------------
@main.command()
@click.option("--object", "object_name", default="box_uniform", show_default=True,
              help="Built-in object name or a .toml spec file.")
@click.option("--samples", default=None, type=int,
              help="Total samples the file should hold; re-running the same command finishes an interrupted "
                   "run. [default: 3000]")
@click.option("--add", "add", default=None, type=int, help="Add this many samples, however many the file holds.")
@click.option("--out", type=click.Path(dir_okay=False), default=None,
              help="Dataset file (SQLite); an existing file of the same object is resumed. "
                   "[default: data/OBJECT.sqlite]")
@click.option("--seed", default=0, show_default=True, type=int)
@click.option("--workers", default=None, type=int,
              help="Processes, one PyBullet world each (the samples depend on seed and workers); must be 1 with "
                   "--active. [default: 2, 1 with --active]")
@click.option("--gui", is_flag=True, help="Show PyBullet's window (one worker).")
@click.option("--plot", type=click.Path(dir_okay=False), default=None, help="Write a Fig. 3-style PNG.")
@click.option("--beta-max", default=0.5, show_default=True, type=float, help="|beta| bound (rad).")
@click.option("--d-min", default=0.01, show_default=True, type=float, help="Shortest push (m).")
@click.option("--d-max", default=0.08, show_default=True, type=float, help="Longest push (m).")
@click.option("--safe-radius", default=0.12, show_default=True, type=float, help="Safe zone radius (m).")
@click.option("--emergency-radius", default=0.25, show_default=True, type=float, help="Stop radius (m).")
@_world_option
@click.option("--friction-model", type=click.Choice(["cone", "pyramid"]), default="cone", show_default=True,
              help="Bullet's friction model: cone is nearly isotropic, pyramid depends on world yaw.")
@click.option("--active", default=None, metavar="MODEL_OR_KIND",
              help="Active exploration (one worker): push where an ensemble disagrees most. 'ensemble' or "
                   "'residual' fits one after --initial random pushes; a model file or shipped name with >= 2 "
                   "members is used from the first push.")
@click.option("--initial", default=None, type=int,
              help="Random pushes before the first fit (--active KIND; at least 50). [default: 50]")
@click.option("--candidates", default=None, type=int, help="Candidate pushes scored per push. [default: 32]")
@click.option("--refit-every", "refit_every", default=None, type=int,
              help="Samples between refits (trained in the background). [default: 100]")
@click.option("--ensemble", "members", default=None, type=int,
              help="Networks of the ensemble fitted for --active KIND. [default: 5]")
@click.option("--json", "as_json", is_flag=True, help="Print the summary as JSON.")
@_backend_option
def explore(object_name, samples, add, out, seed, workers, gui, plot, beta_max, d_min, d_max, safe_radius,
            emergency_radius, world, friction_model, active, initial, candidates, refit_every, members, as_json,
            backend, address):
    """Self-explore pushes (in PyBullet, or any --world) and record them in a dataset."""
    from tqdm import tqdm

    from .explore import MAX_SAMPLES, ExploreConfig, SafeZone
    from .explore import explore as run_exploration
    from .files import safe_slug
    from .plots import check_plot_path
    from .objects import PushBounds, load_object
    from .worlds import WorldConfig

    if samples is not None and add is not None:
        raise PokeplanError("give --samples (the total to reach) or --add (samples to add), not both")
    for flag, n in (("--samples", samples), ("--add", add)):
        if n is not None and n <= 0:
            raise PokeplanError(f"{flag} must be positive, got {n}")
        if n is not None and n > MAX_SAMPLES:
            raise PokeplanError(f"{flag} must be at most {MAX_SAMPLES}, got {n}")
    active_settings = {"initial": initial, "candidates": candidates, "refit_every": refit_every, "members": members}
    options = None
    if active is None:
        given = [f"--{k.replace('_', '-')}" if k != "members" else "--ensemble"
                 for k, v in active_settings.items() if v is not None]
        if given:
            raise PokeplanError(f"{given[0]} is a setting of active exploration: give --active too")
    else:
        from .active import ACTIVE_KINDS, ActiveOptions

        for flag, v in (("--initial", initial), ("--ensemble", members)):
            if v is not None and active not in ACTIVE_KINDS:
                raise PokeplanError(f"{flag} applies to --active {' or '.join(ACTIVE_KINDS)} (a model to fit); the "
                                    f"model {active} is used from the first push with its own members")
        options = ActiveOptions(active, **{k: v for k, v in active_settings.items() if v is not None})
    if workers is None:
        workers = 1 if active is not None else 2
    samples = add if add is not None else 3000 if samples is None else samples
    spec = load_object(object_name)
    config = ExploreConfig(
        bounds=PushBounds(beta_max=beta_max, d_min=d_min, d_max=d_max),
        zone=SafeZone(safe_radius=safe_radius, emergency_radius=emergency_radius),
        world=WorldConfig(friction_model=friction_model),
    )
    out = out or f"data/{safe_slug(spec.name)}.sqlite"
    if plot:
        check_plot_path(plot, [out], "--plot")
    if gui:
        workers = 1  # one window
    bar = tqdm(total=samples, unit="push", desc=f"exploring {spec.name}", file=sys.stderr, delay=0.5,
               disable=as_json or None, dynamic_ncols=True)

    def progress(sample, counts):
        if bar.total != counts["requested"]:
            bar.reset(total=counts["requested"])
        if sample is not None:
            bar.update(1)
        extra = {"active": counts["rules"]["active"] + counts["rules"]["active_homing"]} if options else {}
        bar.set_postfix(homing=counts["homing"], skipped=counts["skipped"], **extra, refresh=False)

    try:
        summary = run_exploration(spec, samples, out, seed=seed, workers=workers, config=config, gui=gui,
                                  progress=progress, add=add is not None, world=world, active=options,
                                  backend=backend, address=address)
    except ExplorationStopped as exc:
        bar.close()
        _print_explore_summary(exc.summary, as_json)
        raise
    finally:
        bar.close()
    _print_explore_summary(summary, as_json)
    if getattr(summary, "replaced", None) and not as_json:
        click.echo(summary.message, err=True)
    if plot:
        from .dataset import Dataset
        from .plots import plot_exploration

        with Dataset.open(out) as ds:
            s0, n = plot_exploration(ds.spec, ds.arrays(), plot, inputs=[out])
        if not as_json:
            click.echo(f"plot: {plot} ({n} pushes at contact s={s0:.3f})")
    if summary.status == "interrupted":
        sys.exit(summary.exit_code)  # 130 after Ctrl-C or SIGTERM


def _print_explore_summary(summary, as_json):
    if as_json:
        click.echo(json.dumps(summary.to_dict()))
        return
    if summary.run_id is None:  # the file already held the total asked for
        click.echo(f"{summary.status}: {summary.message}")
        return
    click.echo(
        f"{summary.status}: {summary.written} samples of {summary.object_name} written to {summary.path} "
        f"({summary.total_in_file} in the file, run {summary.run_id}) in {summary.seconds:.1f} s, "
        f"{summary.pushes_per_second:.0f} pushes/s; safe zone brought the object back {summary.homing} times; "
        f"{summary.skipped} pushes skipped (tipped, off table or no contact)"
    )
    if summary.active is not None:  # random exploration's rules are the homing count above
        rules = ", ".join(f"{r} {n}" for r, n in summary.rules.items() if n)
        click.echo(f"rules: {rules or 'none'}; {summary.refits} fit{'s' * (summary.refits != 1)} put to use "
                   f"(--active {summary.active['model']}), the world waited {summary.refit_wait_seconds:.1f} s for "
                   "training")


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
        statuses = [r["status"] for r in ds.runs()]  # a killed run reads "aborted"
        info = {"path": str(path), "object": ds.spec.name, "samples": len(ds), "runs": len(statuses),
                "run_status": {st: statuses.count(st) for st in sorted(set(statuses))},
                "homing": int(a["homing"].sum()), "rules": ds.rule_counts(), "schema_version": ds.version,
                "meta": {k: v for k, v in ds.meta().items() if k != "object_spec"}}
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
@click.option("--contact", "contact_s", type=float, default=None,
              help="Contact parameter s in [0, 1) [default: busiest].")
def dataset_plot(path, out, contact_s):
    """Draw pushes that share a contact point and their outcomes (Fig. 3)."""
    from .dataset import Dataset
    from .plots import check_plot_path, plot_exploration

    check_plot_path(out, [path], "--out")
    with Dataset.open(path) as ds:
        if len(ds) == 0:
            raise PokeplanError(f"{path} holds no samples")
        s0, n = plot_exploration(ds.spec, ds.arrays(), out, contact_s=contact_s, inputs=[path])
    click.echo(f"wrote {out}: {n} pushes at contact s={s0:.3f}")


# --- forward model ---------------------------------------------------------------------
def _parse_hidden(text: str) -> tuple[int, ...]:
    try:
        widths = tuple(int(x) for x in text.split(",") if x.strip())
    except ValueError:
        raise PokeplanError(f"--hidden takes widths like 100 or 128,128, got {text!r}") from None
    if not widths:
        raise PokeplanError("--hidden needs at least one width")
    return widths


def _load_training_data(path):
    from .dataset import Dataset

    with Dataset.open(path) as ds:
        a = ds.arrays()
        return ds.spec, a, ds.object_ids()


def _model_name(model) -> str:
    """``network 100 relu``, ``residual: physics + 100 relu``, ``ensemble: 5 x 100 relu``."""
    if model.kind == "mlp":
        return f"network {'x'.join(map(str, model.config.hidden))} {model.config.activation}"
    return model.describe()


def _metrics_table(rows: dict) -> str:
    lines = [f"{'predictor':24s} {'n':>5s} {'translation (mm)':>17s} {'angle (rad)':>12s} {'SE(2)':>8s}"]
    for name, m in rows.items():
        lines.append(f"{name:24s} {m.n:5d} {m.translation_error_m * 1000:17.2f} {m.angle_error_rad:12.4f} "
                     f"{m.se2_error:8.4f}")
    return "\n".join(lines)


@main.command()
@click.argument("data", type=click.Path())
@click.option("--out", type=click.Path(), required=True, help="Model file to write (.safetensors).")
@click.option("--epochs", "max_epochs", default=800, show_default=True, type=int,
              help="Most epochs (early stopping ends sooner).")
@click.option("--patience", default=60, show_default=True, type=int, help="Epochs without validation gain.")
@click.option("--hidden", default="100", show_default=True, help="Hidden widths, e.g. 100 or 128,128.")
@click.option("--activation", type=click.Choice(["relu", "tanh", "elu"]), default="relu", show_default=True)
@click.option("--eta", default=0.5, show_default=True, type=float, help="Orientation weight of the SE(2) loss.")
@click.option("--lr", "learning_rate", default=1e-3, show_default=True, type=float, help="Adam learning rate.")
@click.option("--weight-decay", default=0.0, show_default=True, type=float)
@click.option("--batch-size", default=64, show_default=True, type=int)
@click.option("--ema-decay", default=0.0, show_default=True, type=float,
              help="Keep a moving average of the weights (e.g. 0.999 per step) and use it; 0: none.")
@click.option("--search", "n_trials", default=0, type=int, help="Run N hyperopt TPE trials first.")
@click.option("--seed", default=0, show_default=True, type=int, help="Split, initialisation and search seed.")
@click.option("--plot", type=click.Path(dir_okay=False), default=None, help="Learning curves and predictions PNG.")
@click.option("--kind", type=click.Choice(["mlp", "physics", "residual", "ensemble"]), default="mlp",
              show_default=True, help="A network, the analytic quasi-static model, physics + network residual, "
                                      "or an ensemble of networks.")
@click.option("--ensemble", "members", default=None, type=int,
              help="Networks (bootstrap resamples): of --kind ensemble [default: 5, at least 2], of --kind "
                   "residual [default: 1], or with --kind mlp an ensemble of that many.")
@click.option("--symmetric", is_flag=True,
              help="Train also on each training push mirrored and rotated by the object's symmetries (footprint "
                   "and centre of mass; assumes the mass distribution shares them).")
@click.option("--json", "as_json", is_flag=True, help="Print the metrics as JSON.")
@click.option("--workers", default=None, type=int,
              help="With --search: trials at a time [default: 1 local, every cluster CPU on ray].")
@_backend_option
def fit(data, out, max_epochs, patience, hidden, activation, eta, learning_rate, weight_decay, batch_size, ema_decay,
        n_trials,
        seed, plot, kind, members, symmetric, as_json, workers, backend, address):
    """Train a forward model on an exploration dataset."""
    from tqdm import tqdm

    from . import model as fm
    from .plots import check_plot_path

    out_path = fm.check_model_output(out, inputs=(data,))
    if plot:
        check_plot_path(plot, (data, out), "--plot")
    config = fm.ModelConfig(hidden=_parse_hidden(hidden), activation=activation, eta=eta, learning_rate=learning_rate,
                            weight_decay=weight_decay, batch_size=batch_size, max_epochs=max_epochs,
                            patience=patience, ema_decay=ema_decay).check_trainable()
    spec, a, ids = _load_training_data(data)
    fm.check_training_data(a["features"], a["displacement"], ids)
    quiet = as_json or None
    if members is None:
        members = 5 if kind == "ensemble" else 1
    members = validate.integer(members, "--ensemble", 1, 64)
    if kind == "physics" and members != 1:
        raise click.UsageError("--ensemble is for networks; --kind physics has none")
    if kind == "ensemble" and members < 2:
        raise click.UsageError(f"--kind ensemble needs at least 2 networks, got --ensemble {members}")
    if (backend != "local" or address is not None or workers is not None) and n_trials == 0:
        raise click.UsageError("--backend, --address and --workers run the hyperparameter search: give --search N")
    if n_trials != 0 and (kind != "mlp" or members > 1):
        raise click.UsageError("--search tunes one network (--kind mlp); train the other kinds with the "
                               "configuration it found")
    if n_trials != 0 and symmetric:
        raise click.UsageError("--search tunes on the explored pushes; train with --symmetric and the configuration "
                               "it found")
    if n_trials != 0:
        bar = tqdm(total=max(n_trials, 0), desc="hyperopt", unit="trial", file=sys.stderr, delay=0.5, disable=quiet)
        best_so_far = [float("inf")]

        def on_trial(t):
            best_so_far[0] = min(best_so_far[0], t.val_loss)
            bar.update(1)
            bar.set_postfix(best=f"{best_so_far[0]:.4f}", refresh=False)

        result, trials = fm.search(a["features"], a["displacement"], n_trials, seed=seed, base=config,
                                   object_spec=spec.to_dict(), object_ids=ids, on_trial=on_trial,
                                   backend=backend, address=address, workers=workers)
        bar.close()
        if not as_json:
            click.echo(f"{'trial':>5s} {'hidden':>12s} {'lr':>9s} {'weight decay':>12s} {'batch':>5s} "
                       f"{'val loss':>9s} {'epoch':>5s} {'s':>6s}")
            best = min(trials, key=lambda t: t.val_loss)
            for t in trials:
                mark = " *" if t is best else ""
                click.echo(f"{t.number:5d} {'x'.join(map(str, t.config.hidden)):>12s} {t.config.learning_rate:9.2e} "
                           f"{t.config.weight_decay:12.2e} {t.config.batch_size:5d} {t.val_loss:9.5f} "
                           f"{t.best_epoch:5d} {t.seconds:6.1f}{mark}")
    else:
        bar = tqdm(total=max_epochs, desc="fit", unit="epoch", file=sys.stderr, delay=0.5, disable=quiet)

        def progress(epoch, train, val):
            bar.update(1)
            bar.set_postfix(train=f"{train:.4f}", val=f"{val:.4f}", refresh=False)

        if kind == "mlp" and members == 1 and not symmetric:
            result = fm.fit(a["features"], a["displacement"], config, seed=seed, object_spec=spec.to_dict(),
                            object_ids=ids, progress=progress)
        else:
            if ids is not None and len(set(ids)) > 1:
                raise click.UsageError(f"--kind {kind} models one object; this dataset holds several")
            from .composite import fit_model

            bar.total = max_epochs * (members if kind != "physics" else 0) or None
            result = fit_model(a["features"], a["displacement"], kind, spec, config, seed=seed, members=members,
                               progress=progress, symmetric=symmetric)
        bar.close()
    result.model.meta["dataset"] = str(data)
    result.model.save(out_path, inputs=(data,))
    name = _model_name(result.model)
    if plot:
        from .plots import plot_fit

        plot_fit(result, plot, title=f"{spec.name}: {name}, test split", inputs=(data, out_path))
    if as_json:
        cfg = result.model.config
        click.echo(json.dumps({"model": str(out_path), "kind": result.model.kind, **result.test.to_dict(),
                               "seconds": result.seconds, "best_epoch": result.best_epoch,
                               "config": None if cfg is None else cfg.to_dict(),
                               "physics": result.model.meta.get("physics_fit", {}).get("params"),
                               "baselines": {k: v.to_dict() for k, v in result.baselines.items()}}))
        return
    click.echo(_metrics_table({name: result.test, **{f"reference: {k}": v for k, v in result.baselines.items()}}))
    phys = result.model.meta.get("physics_fit", {}).get("params")
    if phys:
        click.echo(f"physics: limit-surface scale {phys['ls_scale']:.3f}, pusher friction {phys['pusher_friction']:.3f}, "
                   f"centre of mass ({phys['com_x'] * 1000:+.1f}, {phys['com_y'] * 1000:+.1f}) mm (training split)")
    if symmetric:
        syms = result.model.meta.get("symmetries") or []
        click.echo(f"symmetries: {', '.join(syms)} ({len(syms)} images of each training push)" if syms else
                   "symmetries: none of the footprint fixes the centre of mass; trained on the explored pushes only")
    how = f"best epoch {result.best_epoch}" if result.train_loss else "least squares"
    click.echo(f"test split of {len(a['features'])} samples (seed {seed}); {how}; {result.seconds:.1f} s; "
               f"wrote {out_path}")


@main.command()
@click.argument("model_path", metavar="MODEL")
@click.argument("data", type=click.Path())
@click.option("--json", "as_json", is_flag=True)
@click.option("--plot", type=click.Path(dir_okay=False), default=None, help="Predicted vs true PNG.")
@click.option("--force", is_flag=True, help="Evaluate on a dataset of another object anyway.")
def evaluate(model_path, data, as_json, plot, force):
    """Score a forward model (name or file) on a dataset of its object."""
    from . import model as fm

    from .plots import check_plot_path

    inputs = [p for p in (model_path, data) if Path(p).is_file()]
    if plot:
        check_plot_path(plot, inputs, "--plot")
    model = fm.load_model(model_path)
    spec, a, ids = _load_training_data(data)
    fm.check_training_data(a["features"], a["displacement"], ids, min_samples=10)
    fm.check_same_object(model, spec, force=force, what=f"model {model_path}")
    metrics, base = fm.evaluate(model, a["features"], a["displacement"])
    if plot:
        from .plots import plot_predictions

        plot_predictions(model.predict(a["features"]), a["displacement"], plot,
                         title=f"{model.object_name} model on {data} ({metrics.n} samples)", inputs=inputs)
    if as_json:
        click.echo(json.dumps({"model": str(model_path), "dataset": str(data), **metrics.to_dict(),
                               "baselines": {k: v.to_dict() for k, v in base.items()}}))
        return
    click.echo(_metrics_table({"model": metrics, **{f"reference: {k} (half/half)": v for k, v in base.items()}}))


# --- planning --------------------------------------------------------------------------
def parse_pose(text: str, option: str):
    """``x,y,theta`` in meters and radians; theta may end in ``deg``. Raises PokeplanError."""
    import math

    parts = [p.strip() for p in str(text).split(",")]
    if len(parts) != 3:
        raise PokeplanError(f"{option} needs x,y,theta (meters, radians or NNdeg), got {text!r}")
    try:
        x, y = float(parts[0]), float(parts[1])
        t = parts[2]
        theta = math.radians(float(t[:-3])) if t.lower().endswith("deg") else float(t)
    except ValueError:
        raise PokeplanError(f"{option} needs numbers x,y,theta (theta may end in deg), got {text!r}") from None
    if not all(math.isfinite(v) for v in (x, y, theta)):
        raise PokeplanError(f"{option} must be finite, got {text!r}")
    return (x, y, theta)


def parse_overhang(text: str) -> tuple[str, float]:
    """``EDGE,o`` (EDGE one of +x, -x, +y, -y; o in meters). Raises PokeplanError."""
    from .search.goal import EDGES

    parts = [p.strip() for p in str(text).split(",")]
    if len(parts) != 2 or parts[0] not in EDGES:
        raise PokeplanError(f"--overhang needs EDGE,o with EDGE one of {', '.join(EDGES)} and o in meters, "
                            f"got {text!r}")
    try:
        o = float(parts[1])
    except ValueError:
        raise PokeplanError(f"--overhang needs a number of meters after the edge, got {parts[1]!r}") from None
    return parts[0], o


def _goal_of(goal, overhang, com_margin, spec, scene):
    """The goal of plan / run: a pose from --goal, or an OverhangGoal from --overhang (exactly one)."""
    if (goal is None) == (overhang is None):
        raise PokeplanError("give exactly one of --goal x,y,theta and --overhang EDGE,o")
    if goal is not None:
        return parse_pose(goal, "--goal")
    from .search.goal import OverhangGoal

    edge, o = parse_overhang(overhang)
    return OverhangGoal.for_object(spec, edge, o, scene.workspace, com_margin)


def _plan_table(plan) -> str:
    import math

    lines = [f"{plan.status}: {plan.num_pushes} pushes, tree of {plan.tree_size} nodes, "
             f"{plan.planning_time_s:.3f} s (planner {plan.planner}, seed {plan.seed})"
             + (f", {plan.goal_distance:.3f} from the goal region" if plan.status != "exact" else "")]
    if plan.cost is not None:
        c = plan.cost
        first = (f"; first solution {plan.first_solution_pushes} pushes in {plan.first_solution_time_s:.3f} s"
                 if plan.first_solution_pushes >= 0 else "")
        lines.append(f"cost {c.total:.3f} = {c.pushes} pushes + {c.travel_weight:g}/m x {c.travel_m:.3f} m pusher "
                     f"travel" + (f" + {c.clearance_weight:g} x {c.clearance:.3f} clearance"
                                  if c.clearance_weight > 0 else "") + first)
    lines += [
             f"{'#':>3s} {'x (m)':>8s} {'y (m)':>8s} {'θ (deg)':>8s}   {'contact (object, m)':>19s} "
             f"{'β (rad)':>8s} {'d (m)':>6s}   {'pre-push (world, m)':>19s}"]
    for i, pose in enumerate(plan.poses):
        row = f"{i:3d} {pose[0]:+8.3f} {pose[1]:+8.3f} {math.degrees(pose[2]):+8.1f}"
        if i < plan.num_pushes:
            c, pp = plan.contact_object[i], plan.prepush_world[i]
            row += (f"   ({c[0]:+.3f}, {c[1]:+.3f})    {plan.controls[i, 1]:+8.3f} {plan.controls[i, 2]:6.3f}"
                    f"   ({pp[0]:+.3f}, {pp[1]:+.3f})")
        lines.append(row)
    return "\n".join(lines)


def _goal_options(f):
    """``--goal`` or ``--overhang EDGE,o`` (with ``--com-margin``): the goal of plan and run."""
    f = click.option("--com-margin", default=0.02, show_default=True, type=float,
                     help="With --overhang: how far (m) the centre of mass stays inside the edge.")(f)
    f = click.option("--overhang", default=None,
                     help="Instead of --goal: EDGE,o — the footprint overhangs workspace edge EDGE (+x, -x, +y, -y) "
                          "by at least o m, its centre of mass at least --com-margin inside (for grasping at the "
                          "edge).")(f)
    return click.option("--goal", default=None, help="Goal pose x,y,theta (m, m, rad; or e.g. 90deg).")(f)


def _contact_prior_option(f):
    """``--contact-prior uniform|hermans``: where the Kayser planner draws its candidate contacts."""
    return click.option("--contact-prior", type=click.Choice(["uniform", "hermans"]), default="uniform",
                        show_default=True,
                        help="hermans: draw candidate contacts by Hermans et al.'s predicted push stability.")(f)


def _contact_prior(name, model_name):
    from .hermans import search_prior
    from .model import load_model
    from .objects import ObjectSpec

    return search_prior(ObjectSpec.from_dict(load_model(model_name).object_spec))


def _pushnet_scorer(path, model_name):
    from . import pushnet as pn
    from .model import load_model
    from .objects import ObjectSpec
    from .pushnet.policy import PushNetScorer

    if not path:
        raise PokeplanError("--scorer pushnet needs --pushnet FILE (a published .pth.tar or a converted model)")
    return PushNetScorer(pn.load(path), ObjectSpec.from_dict(load_model(model_name).object_spec))


@main.command()
@_goal_options
@click.option("--start", default="0,0,0", show_default=True, help="Start pose x,y,theta.")
@click.option("--model", "model_name", default="box_uniform", show_default=True,
              help="Shipped model name or a .safetensors file.")
@click.option("--scene", type=click.Path(), default=None, help="Scene TOML [default: empty 1.0 x 0.8 m table].")
@click.option("--planner", "planner_name", default="kayser", show_default=True,
              help="kayser, or OMPL's rrt, kpiece, est (sst, pdst: not constructible in ompl 2.0.1).")
@click.option("--time-limit", default=None, type=float,
              help="Seconds; with --optimize the optimiser's budget [default: 10, or 2 with --optimize].")
@click.option("--max-iterations", default=None, type=int, help="Iteration budget (reproducible plans).")
@click.option("--seed", default=0, show_default=True, type=int)
@click.option("--k", "k", default=32, show_default=True, type=int, help="Candidate pushes per extension.")
@click.option("--optimize", is_flag=True,
              help="Keep improving the plan after the first solution until the time limit (Kayser planner).")
@click.option("--optimizer", type=click.Choice(list(_OPTIMIZERS)), default=_PlannerOptions.optimizer, show_default=True,
              help="With --optimize: how the plan is improved (see PlannerOptions).")
@click.option("--optimize-iterations", default=None, type=int,
              help="With --optimize: a budget of extension attempts (reproducible on any machine).")
@click.option("--travel-weight", default=_PlannerOptions.travel_weight, show_default=True, type=float,
              help="Cost per meter of pusher travel between pushes (a push costs 1).")
@_contact_prior_option
@click.option("--position-tolerance", default=0.02, show_default=True, type=float, help="Goal region (m).")
@click.option("--orientation-tolerance", default=0.1, show_default=True, type=float, help="Goal region (rad).")
@click.option("--scorer", type=click.Choice(["model", "pushnet"]), default="model", show_default=True,
              help="What ranks the k candidates: the forward model's predicted distance, or Push-Net's SIM.")
@click.option("--pushnet", "pushnet_path", type=click.Path(), default=None,
              help="Push-Net weights (.pth.tar or converted) for --scorer pushnet.")
@click.option("--risk", default=0.0, show_default=True, type=float,
              help="Penalty per unit of an ensemble model's spread in the candidate score.")
@click.option("--json", "as_json", is_flag=True, help="Print the plan as JSON.")
@click.option("--plot", type=click.Path(dir_okay=False), default=None, help="Draw the plan and tree (PNG).")
def plan(goal, overhang, com_margin, start, model_name, scene, planner_name, time_limit, max_iterations, seed, k, optimize, optimizer,
         optimize_iterations, travel_weight, contact_prior, position_tolerance, orientation_tolerance, scorer, pushnet_path, risk,
         as_json, plot):
    """Plan a collision-free sequence of pushes from --start to --goal."""
    from .planner import Planner
    from .scene import load_scene

    from .plots import check_plot_path

    start_pose = parse_pose(start, "--start")
    if plot:
        check_plot_path(plot, [p for p in (model_name, scene, pushnet_path) if p and Path(p).is_file()], "--plot")
    if pushnet_path and scorer != "pushnet":
        raise PokeplanError("--pushnet is used only with --scorer pushnet")
    sc = load_scene(scene)
    extra = {}
    if scorer == "pushnet":
        extra["scorer"] = _pushnet_scorer(pushnet_path, model_name)
    if contact_prior != "uniform":
        extra["contact_prior"] = _contact_prior(contact_prior, model_name)
    if (optimize_iterations is not None or optimizer != _PlannerOptions.optimizer) and not optimize:
        raise PokeplanError("--optimizer and --optimize-iterations need --optimize")
    if time_limit is None:
        time_limit = 2.0 if optimize else 10.0
    planner = Planner(model_name, sc, planner=planner_name, k=k, max_iterations=max_iterations,
                      position_tolerance=position_tolerance, orientation_tolerance=orientation_tolerance, risk=risk,
                      optimize=optimize, optimizer=optimizer, optimize_iterations=optimize_iterations,
                      travel_weight=travel_weight, **extra)
    goal_pose = _goal_of(goal, overhang, com_margin, planner.spec, sc)
    result = planner.plan(start_pose, goal_pose, time_limit=time_limit, seed=seed)
    if plot:
        from .plots import plot_plan

        plot_plan(result, sc, planner.spec, plot,
                  inputs=[p for p in (model_name, scene, pushnet_path) if p and Path(p).is_file()])
    if as_json:
        click.echo(json.dumps(result.to_dict()))
    else:
        click.echo(_plan_table(result))
    if result.status != "exact":
        sys.exit(3)


# --- closed loop and benchmark ---------------------------------------------------------
@main.command("run")
@_goal_options
@click.option("--start", default="0,0,0", show_default=True, help="Start pose x,y,theta.")
@click.option("--object", "object_name", default=None, help="Simulated object [default: the model's].")
@click.option("--model", "model_name", default="box_uniform", show_default=True, help="Model name or file.")
@click.option("--scene", type=click.Path(), default=None, help="Scene name or TOML file.")
@click.option("--policy", type=click.Choice(["kayser", "grp", "pushnet", "hermans", "omrcen"]), default="kayser",
              show_default=True, help="hermans: Hermans et al.'s learned contacts and feedback pushes; omrcen: "
                                      "Omrčen et al.'s retina network (goal location, or over the edge).")
@click.option("--scorer", type=click.Choice(["model", "pushnet"]), default="model", show_default=True,
              help="For --policy kayser: what ranks the planner's candidates.")
@click.option("--pushnet", "pushnet_path", type=click.Path(), default=None,
              help="Push-Net weights for --policy pushnet or --scorer pushnet.")
@click.option("--seed", default=0, show_default=True, type=int)
@click.option("--max-pushes", default=25, show_default=True, type=int, help="Push budget.")
@click.option("--position-threshold", default=0.01, show_default=True, type=float, help="Replan beyond (m).")
@click.option("--orientation-threshold", default=0.1, show_default=True, type=float, help="Replan beyond (rad).")
@click.option("--position-tolerance", default=0.02, show_default=True, type=float, help="Goal region (m).")
@click.option("--orientation-tolerance", default=0.1, show_default=True, type=float, help="Goal region (rad).")
@click.option("--plan-time-limit", default=5.0, show_default=True, type=float, help="Seconds per plan.")
@click.option("--json", "as_json", is_flag=True, help="Print the run record as JSON.")
@click.option("--plot", type=click.Path(dir_okay=False), default=None, help="Executed over planned (PNG).")
@click.option("--gui", is_flag=True, help="Show PyBullet's window.")
@click.option("--record", type=click.Path(dir_okay=False), default=None, help="Save a GIF from PyBullet's camera.")
@_realism_options
@_world_option
@_adapt_option
@click.option("--risk", default=0.0, show_default=True, type=float,
              help="For --policy kayser: penalty per unit of an ensemble model's spread.")
@click.option("--optimize", "optimize", type=click.Choice(["none", "first", "all"]), default=RUN_OPTIMIZE_DEFAULT,
              show_default=True, help="For --policy kayser with --scorer model: which plans the anytime optimiser "
                                      "improves (replans stay fast first solutions with 'first').")
@click.option("--optimize-time-limit", default=2.0, show_default=True, type=float,
              help="Seconds an optimised plan may take.")
@click.option("--optimize-iterations", default=None, type=int,
              help="With --optimize first|all: the optimiser's budget of extension attempts per plan "
                   "(reproducible on any machine) [default: the time limit only].")
@click.option("--replan", type=click.Choice(["deviation", "prediction"]), default=None,
              help="For --policy kayser. deviation: replan when the object leaves the plan by more than the "
                   "thresholds; prediction: then only if the rest of the plan, predicted by the (adapted) model, "
                   f"misses the goal.  [default: {RUN_REPLAN_DEFAULT}]")
@click.option("--track/--no-track", default=None,
              help="For --policy kayser: each push is the one near the plan's that the (adapted) model predicts "
                   f"lands closest to the plan's next pose (pokeplan.tracking).  [default: "
                   f"{'track' if RUN_TRACK_DEFAULT else 'no-track'}]")
@_contact_prior_option
@click.option("--memory", "memory_path", type=click.Path(dir_okay=False), default=None,
              help="This object's memory (JSON, made if missing): adaptation first learns from the pushes of "
                   "its earlier runs, and this run's pushes are added to it. One file per physical object.")
def run_cmd(goal, overhang, com_margin, start, object_name, model_name, scene, policy, scorer, pushnet_path, seed, max_pushes,
            position_threshold, orientation_threshold, position_tolerance, orientation_tolerance, plan_time_limit,
            as_json, plot, gui, record, world, noise, randomize, adapt, risk, optimize, optimize_time_limit,
            optimize_iterations, replan, track, contact_prior, memory_path):
    """Push the object to --goal in closed loop (plan, follow, replan on deviation), in PyBullet or any --world."""
    from .bench import policy_name, simulate_run, simulated_object
    from .worlds.realism import parse_realism
    from .execute import ExecutionOptions
    from .files import check_output
    from .plots import check_plot_path
    from .scene import load_scene

    start_pose = parse_pose(start, "--start")
    sc = load_scene(scene)
    goal_pose = _goal_of(goal, overhang, com_margin, simulated_object(object_name, model_name), sc)
    if overhang is not None and world is None:
        from .bench import EDGE_WORLD

        world = EDGE_WORLD  # PyBullet on a table with edges: an object pushed too far falls off
    if policy != "kayser" and (replan is not None or optimize_iterations is not None or track is not None):
        raise PokeplanError("--replan, --track and --optimize-iterations are for --policy kayser (it plans); "
                            f"{policy} does not")
    if policy == "kayser":  # the planning policy's execution rules (the other policies have none)
        replan = RUN_REPLAN_DEFAULT if replan is None else replan
        track = RUN_TRACK_DEFAULT if track is None else track
    if optimize_iterations is not None and (optimize == "none" or scorer != "model"):
        raise PokeplanError("--optimize-iterations needs --optimize first or all, with --scorer model")
    options = ExecutionOptions(position_threshold=position_threshold, orientation_threshold=orientation_threshold,
                               max_pushes=max_pushes, plan_time_limit=plan_time_limit,
                               adapt=adapt and policy == "kayser",
                               optimize=optimize if policy == "kayser" and scorer == "model" else None,
                               optimize_time_limit=optimize_time_limit, optimize_iterations=optimize_iterations,
                               replan=replan or "deviation", track=bool(track))
    frames = [] if record else None
    policy = policy_name(policy, scorer)
    if pushnet_path and "pushnet" not in policy:
        raise PokeplanError("--pushnet is used only by --policy pushnet or --scorer pushnet")
    inputs = [p for p in (model_name, scene, object_name, pushnet_path) if p and Path(str(p)).is_file()]
    if plot:
        check_plot_path(plot, inputs, "--plot")
    if record:
        check_output(record, inputs, "--record")
    memory = (_open_memory(memory_path, object_name, model_name, adapt, policy, inputs + [p for p in (plot, record) if p])
              if memory_path else None)
    remembered_before = len(memory) if memory is not None else 0

    def save_memory():
        """Write the memory when the run added pushes; a PokeplanError (one line) when it cannot."""
        if memory is not None and len(memory) != remembered_before:
            memory.save(memory_path, inputs=inputs)

    try:
        rec = simulate_run(goal_pose, start_pose, object_name, model_name, sc, policy, "both", seed,
                           plan_tolerance=(position_tolerance, orientation_tolerance), options=options, gui=gui,
                           on_frame=frames.append if frames is not None else None, pushnet=pushnet_path, world=world,
                           realism=parse_realism(noise, randomize),
                           planner_options=({"risk": risk} if risk else {})
                           | ({"contact_prior": _contact_prior(contact_prior, model_name)}
                              if contact_prior != "uniform" else {}) or None, memory=memory)
    except BaseException:  # a run that fails part-way (a lost track, Ctrl-C) keeps the pushes it observed
        try:
            save_memory()
        except PokeplanError:
            pass  # the run's own error is the one to report
        raise
    memory_error = None
    try:
        save_memory()  # before the plot and the recording, so that their failure cannot lose it
    except PokeplanError as exc:
        memory_error = exc  # reported after the run's own result
    if record:
        from .plots import save_gif

        save_gif(frames, record, inputs=inputs)
    if plot:
        from .plots import plot_run

        plot_run(rec, sc, simulated_object(object_name, model_name), plot, inputs=inputs)
    remembered = None if memory is None else {"path": str(memory_path), "pushes": len(memory), "runs": memory.runs}
    if as_json:
        click.echo(json.dumps(rec.to_dict() | ({"memory": remembered} if remembered else {})))
    else:
        if remembered:
            click.echo(f"memory {memory_path}: {len(memory)} pushes of {memory.runs} runs "
                       f"(this run learned first from {rec.adaptation['replayed']})")
        click.echo(f"{rec.reason}: {rec.num_pushes} pushes, {rec.num_replans} replans, {rec.time_s:.1f} s; final pose "
                   f"({rec.final_pose[0]:+.3f}, {rec.final_pose[1]:+.3f}, {rec.final_pose[2]:+.3f})"
                   + (f" ({rec.message})" if rec.message else ""))
        for i, st in enumerate(rec.steps):
            o, pl = st.observed_pose, st.planned_pose
            click.echo(f"{i + 1:3d} observed ({o[0]:+.3f}, {o[1]:+.3f}, {o[2]:+.3f})  planned ({pl[0]:+.3f}, "
                       f"{pl[1]:+.3f}, {pl[2]:+.3f})" + (f"  replanned: {st.why}" if st.replanned else
                                                         f"  {st.why}" if st.why else ""))
    if memory_error is not None:
        raise memory_error
    if rec.reason == "object_lost":
        sys.exit(4)
    if not rec.success:
        sys.exit(3)


@main.command("memory")
@click.argument("path", type=click.Path(dir_okay=False))
@click.option("--model", "model_name", default="box_uniform", show_default=True,
              help="The model whose adaptation reads the memory (its object's footprint is checked).")
@click.option("--json", "as_json", is_flag=True, help="Print as JSON.")
def memory_cmd(path, model_name, as_json):
    """What an object's memory (made by run --memory) holds, and what --model's adaptation learns from it."""
    from .adapt import OnlineAdapter
    from .bench import simulated_object
    from .memory import ObjectMemory
    from .model import load_model

    if not Path(path).is_file():
        raise PokeplanError(f"memory {path} does not exist (pokeplan run --memory makes it)")
    model = load_model(model_name)
    memory = ObjectMemory.load(path, simulated_object(None, model))
    adapter = OnlineAdapter(model)
    adapter.replay(memory.features, memory.displacements)
    info = {"path": str(path), "label": memory.label, "pushes": len(memory), "runs": memory.runs,
            "model": model_name, "adaptation": adapter.summary()}
    if as_json:
        click.echo(json.dumps(info))
        return
    a = info["adaptation"]
    head = f"memory {path}: {memory.label or '(no label)'}, {len(memory)} pushes of {memory.runs} runs"
    if not len(memory):
        click.echo(f"{head}; {model_name} plans as it is")
        return
    click.echo(f"{head}; {model_name} adapts ({a['method']}) from the last {a['replayed']} pushes")
    if "com" in a:
        c, sd = a["com"], a["com_std"]
        click.echo(f"  centre of mass ({c[0] * 100:+.2f}, {c[1] * 100:+.2f}) cm, std ({sd[0] * 100:.2f}, "
                   f"{sd[1] * 100:.2f}) cm")
    if "parameters" in a:
        p = a["parameters"]
        click.echo(f"  physics estimate: limit-surface scale {p['ls_scale']:.3f}, pusher friction "
                   f"{p['pusher_friction']:.3f}, centre of mass ({p['com_x'] * 100:+.2f}, {p['com_y'] * 100:+.2f}) cm")
    if "weight" in a:
        click.echo(f"  a run would plan with the start model plus {a['weight']:.2f} of the physics correction: "
                   "the probability that the correction is right, from how well each predicted these pushes "
                   "before learning from them")


def _open_memory(path, object_name, model_name, adapt, policy, inputs):
    """The run's :class:`pokeplan.memory.ObjectMemory`: the file's, or a new one when it does not exist."""
    from .bench import PLANNING_POLICIES, simulated_object
    from .files import check_output
    from .memory import ObjectMemory

    if not adapt or policy not in PLANNING_POLICIES:
        raise PokeplanError("--memory is learned from by adaptation: use it with --adapt and --policy kayser")
    spec = simulated_object(object_name, model_name)
    check_output(path, inputs, "--memory")
    if not Path(path).exists():
        return ObjectMemory(spec, spec.name)
    memory = ObjectMemory.load(path, spec, label=spec.name)
    memory.label = memory.label or spec.name  # an unlabelled memory (made in Python) becomes this object's
    return memory


@main.command()
@click.option("--tasks", default="reposition,reorient,both", show_default=True)
@click.option("--objects", default=None, help="NAME or NAME:MODEL, comma separated [default: the benchmark set].")
@click.option("--policies", default="kayser,grp", show_default=True,
              help="kayser, grp, pushnet, kayser_pushnet (these two need --pushnet), kayser_opt (first plan "
                   "optimised), kayser_opt_all (every plan optimised), hermans, omrcen.")
@click.option("--pushnet", "pushnet_path", type=click.Path(), default=None, help="Push-Net weights.")
@click.option("--trials", "n_trials", default=20, show_default=True, type=int, help="Trials per task and object.")
@click.option("--scenes", default="", help="Obstacle scenes too: wall_gap,u_trap,clutter.")
@click.option("--scene-objects", default="box_uniform", show_default=True, help="Objects for the scene trials.")
@click.option("--tight", is_flag=True, help="Also score at the tight tolerance (±1 cm, ±5°).")
@click.option("--overhang", "overhang_trials", is_flag=True,
              help="Also push each --scene-objects object over workspace edge +x by 3 cm, centre of mass 2 cm "
                   "inside (to grasp it there).")
@click.option("--seed", default=0, show_default=True, type=int)
@click.option("--workers", default=2, show_default=True, type=int)
@click.option("--out", type=click.Path(file_okay=False), default="results", show_default=True,
              help="Directory for rows.jsonl (resumable) and tables.md.")
@click.option("--quick", is_flag=True, help="A smoke-test size: 2 trials, two objects.")
@click.option("--protocol", type=click.Choice(["standard", "pushnet"]), default="standard", show_default=True,
              help="pushnet: Push-Net's full protocol (24 prisms, 5 centres of mass x 4 orientations x --repeats).")
@click.option("--repeats", default=10, show_default=True, type=int, help="Repeats for --protocol pushnet.")
@click.option("--models-dir", type=click.Path(file_okay=False), default=None,
              help="For --protocol pushnet with Kayser: one model per prism, NAME.safetensors.")
@_realism_options
@_world_option
@_adapt_option
@click.option("--optimize-iterations", default=None, type=int,
              help="For kayser_opt and kayser_opt_all: the optimiser's budget of extension attempts per plan "
                   "(reproducible on any machine) [default: 2 s per plan].")
@click.option("--replan", type=click.Choice(["deviation", "prediction"]), default="deviation", show_default=True,
              help="The Kayser policies' replan rule (as pokeplan run's; deviation is Kayser's, the protocol's).")
@click.option("--track/--no-track", default=False, show_default=True,
              help="The Kayser policies follow the plan's poses (as pokeplan run's --track).")
@click.option("--json", "as_json", is_flag=True, help="Print all rows as JSON.")
@_backend_option
def bench(tasks, objects, policies, pushnet_path, n_trials, scenes, scene_objects, tight, overhang_trials, seed, workers,
          out, quick, world, noise, randomize, protocol, repeats, models_dir, adapt, optimize_iterations, replan, track,
          as_json, backend, address):
    """Push-Net's protocol (Tables I-III) for the Kayser planner and GRP, in PyBullet or any --world."""
    from tqdm import tqdm

    from . import bench as bm
    from .files import atomic_write

    task_list = [t for t in tasks.split(",") if t]
    policy_list = [p for p in policies.split(",") if p]
    obj_list = objects.split(",") if objects else list(bm.DEFAULT_OBJECTS)
    scene_list = [s for s in scenes.split(",") if s]
    if quick:
        n_trials, obj_list = 2, obj_list[:2]
    from .worlds.realism import parse_realism

    realism = parse_realism(noise, randomize)
    if realism.active:
        realism.factory(world)  # fail fast: randomisation needs PyBullet
    if optimize_iterations is not None and not any(p in bm.OPTIMIZING for p in policy_list):
        raise PokeplanError("--optimize-iterations needs an optimising policy (kayser_opt or kayser_opt_all)")
    optimize_iterations = bm.check_optimize_iterations(optimize_iterations)
    rule = _execution_rule(replan, track)
    if rule and not any(p.startswith("kayser") for p in policy_list):
        raise PokeplanError("--replan and --track are the Kayser policies' execution rule: give one (kayser, "
                            "kayser_opt, kayser_opt_all, kayser_pushnet)")
    if protocol == "pushnet":
        return _bench_pushnet_protocol(task_list, objects, policy_list, repeats, seed, models_dir, world, realism,
                                       pushnet_path, Path(out), as_json, workers, adapt, backend, address,
                                       optimize_iterations, replan, track)
    tols = ("pushnet", "tight") if tight else ("pushnet",)
    trial_list = bm.make_trials(task_list, obj_list, n_trials, seed, tols, scene_list,
                                [o for o in scene_objects.split(",") if o], overhang=overhang_trials)
    bm.check_run_args(policy_list, workers, pushnet=pushnet_path)
    if pushnet_path:
        from . import pushnet as pn

        pn.load(pushnet_path)  # fail fast on a bad or unsafe file
    out_dir = Path(out)
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise PokeplanError(f"cannot create {out_dir}: {exc.strerror}") from None
    from .worlds import factory_name

    bm.check_rows_path(out_dir / "rows.jsonl")
    _check_resume_settings(out_dir, {"protocol": "standard", "seed": seed, "adapt": adapt,
                                     "world": factory_name(world), "realism": realism.describe(),
                                     "optimize_iterations": optimize_iterations, **rule})
    bar = tqdm(total=len(trial_list) * len(policy_list), desc="bench", unit="run", file=sys.stderr, delay=0.5,
               disable=as_json or None)
    rows = bm.run_bench(trial_list, policy_list, out_dir / "rows.jsonl", workers=workers,
                        progress=lambda r: bar.update(1), pushnet=pushnet_path, world=world, realism=realism,
                        adapt=adapt, backend=backend, address=address, optimize_iterations=optimize_iterations,
                        replan=replan, track=track)
    bar.close()
    edge = f" (the overhang trials: {bm.EDGE_WORLD}, a table with edges)" if overhang_trials and world is None else ""
    text = (f"Settings: world {factory_name(world)}{edge}; {realism.describe()}; seed {seed}; "
            f"adaptation {'on' if adapt else 'off'}{_optimiser_budget(optimize_iterations)}{_rule_words(rule)}.\n\n"
            + bm.tables(rows))
    atomic_write(out_dir / "tables.md", lambda fh: fh.write(text), text=True, what="tables")
    if as_json:
        click.echo(json.dumps(rows))
    else:
        click.echo(text)
        click.echo(f"rows: {out_dir / 'rows.jsonl'}; tables: {out_dir / 'tables.md'}")


def _execution_rule(replan: str, track: bool) -> dict:
    """The Kayser policies' execution rule as resume settings: only what differs from Kayser's rule
    (replan on a deviation, no tracking), so that folders from before these options resume."""
    rule = {}
    if replan != "deviation":
        rule["replan"] = replan
    if track:
        rule["track"] = True
    return rule


def _rule_words(rule: dict) -> str:
    """The settings line's words for a rule other than Kayser's."""
    if not rule:
        return ""
    return f"; Kayser policies replan by {rule.get('replan', 'deviation')}{', tracking the plan' if rule.get('track') else ''}"


def _optimiser_budget(optimize_iterations) -> str:
    """The settings line's words for the optimising policies' budget."""
    if optimize_iterations is None:
        return ""
    return f"; optimiser {optimize_iterations} extension attempts per plan"


def _check_resume_settings(out_dir: Path, settings: dict) -> None:
    """Rows in ``out_dir`` are resumed only when they were made with these ``settings`` (written to
    OUT/settings.json): a rerun with another seed, noise, world or adaptation gives a one-line error
    instead of mixing two experiments in one table (as does a setting there that this run does not
    have, such as another execution rule). A folder from before this check is resumed."""
    from .files import atomic_write

    path = out_dir / "settings.json"
    if path.is_file():
        try:
            old = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, ValueError, RecursionError):
            raise PokeplanError(f"{path} is not readable JSON; give a fresh --out folder") from None
        if not isinstance(old, dict):
            raise PokeplanError(f"{path} is not a settings object; give a fresh --out folder")
        diff = [f"{k} {old.get(k)!r} there, {v!r} now" for k, v in settings.items() if old.get(k) != v]
        diff += [f"{k} {old[k]!r} there, none now" for k in sorted(set(old) - set(settings))]
        if diff:
            raise PokeplanError(f"{out_dir} holds rows made with other settings ({'; '.join(diff)[:240]}); "
                                "give a fresh --out folder")
    atomic_write(path, lambda fh: fh.write(json.dumps(settings, sort_keys=True) + "\n"), text=True, what="settings")


def _bench_pushnet_protocol(tasks, objects, policies, repeats, seed, models_dir, world, realism, pushnet_path,
                            out_dir, as_json, workers, adapt, backend="local", address=None,
                            optimize_iterations=None, replan="deviation", track=False):
    """The protocol's runs, appended to OUT/protocol_rows.jsonl as they finish (a re-run resumes)."""
    from tqdm import tqdm

    from . import bench as bm
    from . import protocol as pp
    from .files import atomic_write
    from .worlds import factory_name

    trials = pp.protocol_trials(objects.split(",") if objects else None, tasks, repeats, seed)
    bm.check_run_args(policies, workers, pushnet=pushnet_path)
    rule = _execution_rule(replan, track)
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise PokeplanError(f"cannot create {out_dir}: {exc.strerror}") from None
    pp.check_models_dir(policies, models_dir)
    bm.check_rows_path(out_dir / "protocol_rows.jsonl")
    _check_resume_settings(out_dir, {"protocol": "pushnet", "seed": seed, "adapt": adapt, "world": factory_name(world),
                                     "realism": realism.describe(), "models_dir": None if models_dir is None else
                                     str(Path(models_dir).resolve()), "optimize_iterations": optimize_iterations,
                                     **rule})
    rows_path = out_dir / "protocol_rows.jsonl"
    done = {}
    if rows_path.exists():
        done = {(r["key"], r["policy"]): r for r in bm.read_rows(rows_path, pp.ROW_KEYS)}
    rows = [done[(t.key, p)] for p in policies for t in trials if (t.key, p) in done]
    bar = tqdm(total=len(trials) * len(policies), initial=len(rows), desc="protocol", unit="run", file=sys.stderr,
               delay=0.5, disable=as_json or None)
    try:
        fh = open(rows_path, "a")
    except OSError as exc:
        raise PokeplanError(f"cannot append to {rows_path}: {exc.strerror}") from None

    def record(r):
        fh.write(json.dumps(r) + "\n")
        fh.flush()
        bar.update(1)

    try:
        for p in policies:
            todo = [t for t in trials if (t.key, p) not in done]
            if todo:
                rows += pp.run_protocol(todo, p, models_dir, world=world, realism=realism, pushnet=pushnet_path,
                                        progress=record, workers=workers, adapt=adapt, backend=backend,
                                        address=address, optimize_iterations=optimize_iterations,
                                        replan=replan, track=track)
    finally:
        fh.close()
        bar.close()
    settings = (f"world {factory_name(world)}; {realism.describe()}; seed {seed}; {repeats} repeats; "
                f"adaptation {'on' if adapt else 'off'}{_optimiser_budget(optimize_iterations)}{_rule_words(rule)}")
    text = pp.table(pp.summarise(rows), settings)
    atomic_write(out_dir / "protocol_tables.md", lambda fh: fh.write(text), text=True, what="tables")
    click.echo(json.dumps(rows) if as_json else text)


# --- Push-Net ------------------------------------------------------------------------------
@main.group()
def pushnet():
    """Push-Net (Li, Hsu and Lee): import published checkpoints safely, score actions."""


@pushnet.command("import")
@click.argument("checkpoint", type=click.Path())
@click.option("--out", type=click.Path(dir_okay=False), required=True, help="Converted model (.safetensors).")
def pushnet_import(checkpoint, out):
    """Convert a published .pth.tar into the safe format, without running its pickle code."""
    from . import pushnet as pn

    net = pn.convert(checkpoint, out)
    click.echo(f"wrote {out}: {net.variant} ({len(net._state_dict)} tensors, from {Path(checkpoint).name})")


@pushnet.command("collect")
@click.option("--sequences", default=200, show_default=True, type=int, help="Random objects, one sequence each.")
@click.option("--steps", default=10, show_default=True, type=int, help="Pushes per sequence.")
@click.option("--out", type=click.Path(dir_okay=False), required=True, help="Sequence file (.npz).")
@click.option("--seed", default=0, show_default=True, type=int)
@click.option("--workers", default=1, show_default=True, type=int, help="Sequences collected at a time.")
@_world_option
@_backend_option
def pushnet_collect(sequences, steps, out, seed, workers, world, backend, address):
    """Push random polygon and ellipse prisms (random COM) in PyBullet to train Push-Net."""
    from tqdm import tqdm

    from .pushnet.training import collect

    bar = tqdm(total=max(sequences, 0), desc="collect", unit="seq", file=sys.stderr, delay=0.5)
    try:
        collect(sequences, out, seed=seed, steps=steps, progress=lambda i: bar.update(1), world=world,
                workers=workers, backend=backend, address=address)
    finally:
        bar.close()
    click.echo(f"wrote {out}: {sequences} sequences of {steps} pushes")


@pushnet.command("train")
@click.argument("data", type=click.Path())
@click.option("--out", type=click.Path(dir_okay=False), required=True, help="Trained model (.safetensors).")
@click.option("--variant", type=click.Choice(["push_net", "push_net_sim", "push_net_nomem"]), default="push_net",
              show_default=True)
@click.option("--epochs", default=20, show_default=True, type=int)
@click.option("--batch", default=8, show_default=True, type=int, help="Sequences per batch.")
@click.option("--pairs", default=3, show_default=True, type=int, help="Targets paired with each push.")
@click.option("--lr", default=1e-3, show_default=True, type=float)
@click.option("--seed", default=0, show_default=True, type=int)
@click.option("--resume", type=click.Path(), default=None, help="Continue from OUT.ckpt of an earlier run.")
@click.option("--device", type=click.Choice(["cpu", "cuda"]), default="cpu", show_default=True,
              help="Train on the CPU or a GPU (cuda needs a torch that sees one; with --backend ray, a GPU worker).")
@_backend_option
def pushnet_train(data, out, variant, epochs, batch, pairs, lr, seed, resume, device, backend, address):
    """Train Push-Net with the paper's loss on sequences from `pokeplan pushnet collect`."""
    from tqdm import tqdm

    from .pushnet.training import TrainConfig, train_job

    cfg = TrainConfig(variant=variant, epochs=epochs, batch=batch, pairs=pairs, learning_rate=lr, seed=seed,
                      device=device)
    bar = tqdm(total=epochs, desc="train", unit="epoch", file=sys.stderr, delay=0.5)

    def progress(epoch, tr, va):
        bar.update(1)
        bar.set_postfix(train=f"{tr:.4f}", val=f"{va:.4f}", refresh=False)

    try:
        _, history = train_job(data, out, cfg, resume=resume, backend=backend, address=address, progress=progress)
    finally:
        bar.close()  # ends the bar's line, so that an error message gets a line of its own
    click.echo(f"wrote {out} ({variant}); last epoch train loss {history[-1][1]:.4f}, validation {history[-1][2]:.4f}")


@pushnet.command("evaluate")
@click.argument("model_path", metavar="MODEL")
@click.argument("data", type=click.Path())
@click.option("--json", "as_json", is_flag=True)
def pushnet_evaluate(model_path, data, as_json):
    """SIM prediction error of a Push-Net (published or trained) on held-out sequences."""
    from . import pushnet as pn
    from .pushnet.training import evaluate_sim

    res = evaluate_sim(pn.load(model_path), data)
    click.echo(json.dumps(res) if as_json else
               f"{res['transitions']} paired transitions: SIM mean absolute error {res['sim_mae']:.4f} "
               f"(pokeplan's labels), Spearman(SIM sum, pose gap) {res['spearman_sim_vs_gap']:.3f}")


if __name__ == "__main__":  # pragma: no cover
    main()
