"""``bpromp-jax``: the console script of a human-in-the-loop session (:class:`TeachingSession`).

    bpromp-jax init SESSION --contexts pitcher mug --bounds 0.1 1 0.1 1 --dims x z angle
    bpromp-jax add SESSION demo.csv --context 0.3 0.7
    bpromp-jax next SESSION                  # prints the context to demonstrate next
    bpromp-jax predict SESSION --context 0.5 0.5
    bpromp-jax remove SESSION 3             # delete demonstration 3 (e.g. a damaged file)
    bpromp-jax status SESSION

Bad input ends with exit status 1 and one line on stderr (no traceback), and changes nothing
in the session; a malformed command line ends with status 2, also in one line.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import NoReturn

from bpromp_jax._version import __version__

PROG = "bpromp-jax"
#: where ``next`` writes its pictures and ``predict`` its files by default, in the session
FIGURE_DIR = "figures"
PREDICTION_DIR = "predictions"
#: the prediction rules (``bpromp_jax.predictive.PREDICTIONS``, named here so that parsing the
#: command line imports no JAX)
PREDICTIONS = ("top_component", "mixture_mean")


#: what argparse takes for a negative number rather than an option: also scientific notation
#: (``--context -1e-05``, what ``bpromp-jax next -q`` prints for a small negative context)
_NEGATIVE_NUMBER = re.compile(r"^-(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?$")


class _Parser(argparse.ArgumentParser):
    """argparse with its usage errors in one line (a person or a robot program reads it), and
    negative numbers in scientific notation read as values."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self._negative_number_matcher = _NEGATIVE_NUMBER  # argparse's own: digits only

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see {PROG} --help)\n")


def _format(values) -> str:
    """Numbers at full precision (Python's shortest round-trip form), space separated."""
    return " ".join(repr(float(v)) for v in values)


def _mean_precision_prior(text: str) -> float | str:
    """``--mean-precision-prior``: "auto" or a number > 0 (a usage error otherwise)."""
    from bpromp_jax.validation import AUTO, check_mean_precision_prior

    try:
        return check_mean_precision_prior(AUTO if text == AUTO else float(text))
    except ValueError as err:
        raise argparse.ArgumentTypeError(f"must be a number > 0 or 'auto', got {text!r}") from err


def _ridge(text: str) -> float:
    """``--ridge``: a finite number >= 0 (a usage error otherwise)."""
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not (value >= 0 and value != float("inf")):
        raise argparse.ArgumentTypeError(f"must be a finite number >= 0, got {text!r}")
    return value


#: ``init``'s options that set :class:`BayesianProMP` parameters: (flags, parameter, type,
#: metavar, help); the defaults are the estimator's own
_ESTIMATOR_OPTIONS = (
    (
        ("--steps",),
        "n_steps",
        int,
        "T",
        "T, every demonstration is aligned to T samples (default: the longest one)",
    ),
    (("--basis",), "n_basis", int, "M", "RBFs per dimension (default: the paper's 20)"),
    (("--components",), "n_components", int, "K", "BGMM components (default: min(5, N - 1))"),
    (("--context-std",), "context_std", float, "STD", "prior std of contexts (default: 0.1)"),
    (("--weight-std",), "weight_std", float, "STD", "prior std of ProMP weights (default: 1)"),
    (
        ("--ridge",),
        "ridge",
        _ridge,
        "R",
        "ridge term of the weight least squares, >= 0 (default: none, Eq. 2 exactly); "
        "R > 0 fits demonstrations of fewer time steps than basis functions",
    ),
    (
        ("--mean-precision-prior",),
        "mean_precision_prior",
        _mean_precision_prior,
        "BETA0",
        "the BGMM's mean-precision prior beta_0: a number > 0, or 'auto' to choose it from "
        "1e-4 ... 1 by the full evidence lower bound at each fit (default: 0.01, the setting "
        "of the BGMM that poured best, docs/method.md Sec. 15; the paper's: 1)",
    ),
    (
        ("--strategy",),
        "strategy",
        str,
        "NAME",
        "how `next` chooses: a registered name (entropy, the paper's, the default; random, "
        "gp, conkey19, ours_density, lookahead) or an import path package.module:Class of a "
        "strategy of your own (docs/api.md)",
    ),
)


def build_parser() -> argparse.ArgumentParser:
    """The ``bpromp-jax`` parser: subcommands init, add, next, predict, remove and status."""
    parser = _Parser(
        prog=PROG,
        description="Active learning of Bayesian ProMPs with a human demonstrator "
        "(Kulak et al., RA-L 2021). A session is a folder; see docs/session.md.",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    p = sub.add_parser("init", help="create a session folder")
    p.add_argument("session", type=Path)
    p.add_argument("--contexts", nargs="+", required=True, metavar="NAME", help="context names")
    p.add_argument(
        "--bounds",
        nargs="+",
        type=float,
        required=True,
        metavar="X",
        help="the box of valid contexts: low high for each context, in order",
    )
    p.add_argument("--dims", nargs="+", required=True, metavar="NAME", help="trajectory columns")
    # the estimator's parameters: only those given are stored beside BayesianProMP's defaults
    for flags, name, kind, metavar, text in _ESTIMATOR_OPTIONS:
        p.add_argument(*flags, dest=name, type=kind, default=None, metavar=metavar, help=text)
    p.add_argument(
        "--prediction",
        choices=PREDICTIONS,
        default=None,
        help="the trajectory `predict` gives: top_component (the default: the mean of the "
        "conditional mixture's most likely component) or mixture_mean (the whole mixture's "
        "mean, the paper's reading); docs/method.md, Secs. 8 and 15",
    )
    p.add_argument(
        "--paper",
        action="store_true",
        help="the paper's model: --prediction mixture_mean --mean-precision-prior 1 (unless "
        "given otherwise); docs/method.md, Sec. 15",
    )
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--grid-size", type=int, default=None, help="entropy grid points per axis")
    p.add_argument(
        "--min-samples", type=int, default=2, help="fewest samples a demonstration may have"
    )

    p = sub.add_parser("add", help="add a demonstration from a CSV or NPY file")
    p.add_argument("session", type=Path)
    p.add_argument("file", type=Path, help="CSV (header of dimension names optional) or NPY")
    p.add_argument("--context", nargs="+", type=float, required=True, metavar="X")
    p.add_argument(
        "--allow-duplicate", action="store_true", help="add it even if it is already stored"
    )

    p = sub.add_parser("next", help="fit and print the context to demonstrate next")
    p.add_argument("session", type=Path)
    p.add_argument("--method", choices=("grid", "continuous"), default="grid")
    p.add_argument("--grid-size", type=int, default=None, help="grid points per axis")
    p.add_argument("--seed", type=int, default=None, help="default: the session's")
    p.add_argument(
        "--starts", type=int, default=None, help="random starts (continuous; default 32)"
    )
    p.add_argument("--no-plot", action="store_true", help="do not write figures/next_<N>.png")
    p.add_argument(
        "--count",
        type=int,
        default=1,
        help="contexts for one round of demonstrations (kriging believer; default 1)",
    )
    p.add_argument(
        "--density-weight",
        type=float,
        default=0.0,
        help="lambda > 0: ask by H_lower + lambda log p(c), nearer the demonstrations given "
        "(information density, beyond the paper; default 0, the paper's acquisition)",
    )
    p.add_argument(
        "-q", "--quiet", action="store_true", help="print only the context values (for scripts)"
    )

    p = sub.add_parser("predict", help="write the predicted trajectory at a context (CSV, plot)")
    p.add_argument("session", type=Path)
    p.add_argument("--context", nargs="+", type=float, required=True, metavar="X")
    p.add_argument(
        "--out",
        type=Path,
        default=None,
        help="the CSV to write (default SESSION/predictions/predict_<context>.csv, "
        "predict_<context>_<rule>.csv for a rule other than the session's)",
    )
    p.add_argument("--no-plot", action="store_true", help="do not write the .png beside it")
    p.add_argument("--force", action="store_true", help="replace existing prediction files")
    p.add_argument(
        "--prediction",
        choices=PREDICTIONS,
        default=None,
        help="top_component (the mean of the conditional mixture's most likely component) or "
        "mixture_mean (the whole mixture's mean); default: the session's (init --prediction); "
        "a default file name of another rule than the session's ends in _<rule>; "
        "docs/method.md, Sec. 8",
    )

    p = sub.add_parser("remove", help="delete a demonstration (e.g. a damaged file) by its id")
    p.add_argument("session", type=Path)
    p.add_argument(
        "id", type=int, help="the demonstration's id (its file number, as status lists it)"
    )

    p = sub.add_parser("status", help="demonstrations, uncertainty and its history")
    p.add_argument("session", type=Path)
    p.add_argument("--json", action="store_true", help="print the status as JSON")
    p.add_argument("--grid-size", type=int, default=None, help="grid points per axis")
    return parser


def _init(a: argparse.Namespace) -> None:
    from bpromp_jax.bayesian_promp import PAPER_SETTINGS
    from bpromp_jax.session import TeachingSession

    names = [option[1] for option in _ESTIMATOR_OPTIONS] + ["prediction"]
    given = {name: getattr(a, name) for name in names}
    if a.paper:  # the paper's settings where the user gave none
        given = {**PAPER_SETTINGS, **{k: v for k, v in given.items() if v is not None}}
    s = TeachingSession.create(
        a.session,
        a.contexts,
        a.bounds,
        a.dims,
        seed=a.seed,
        grid_size=a.grid_size,
        min_samples=a.min_samples,
        **{k: v for k, v in given.items() if v is not None},
    )
    print(f"created session {s.path}: contexts {s.context_names}, dimensions {s.dim_names}")


def _add(a: argparse.Namespace) -> None:
    from bpromp_jax.session import DEMO_DIR, TeachingSession
    from bpromp_jax.trajectory_files import load_trajectory_file

    s = TeachingSession.open(a.session)
    trajectory = load_trajectory_file(a.file, s.dim_names)
    i = s.add(a.context, trajectory, allow_duplicate=a.allow_duplicate, source=str(a.file))
    file = f"{DEMO_DIR}/{i:04d}.npz"
    print(f"added demonstration {i} ({file}, {len(trajectory)} samples); {len(s)} demonstrations")


def _next(a: argparse.Namespace) -> None:
    from bpromp_jax import plotting
    from bpromp_jax.plotting import describe_context
    from bpromp_jax.session import TeachingSession

    s = TeachingSession.open(a.session)
    folder = s.path / FIGURE_DIR
    if not a.no_plot and folder.exists() and not folder.is_dir():  # before history.json
        raise ValueError(f"{folder} is not a folder: the picture cannot go there (or --no-plot)")
    r = s.request(
        method=a.method,
        grid_size=a.grid_size,
        seed=a.seed,
        n_starts=a.starts,
        count=a.count,
        density_weight=a.density_weight,
    )
    context, h = r.contexts[0], r.entry
    figure = s.path / FIGURE_DIR / f"next_{h['n_demonstrations']:04d}.png"
    if not a.no_plot:  # the Fig. 7 map of the first context
        fig = plotting.plot_next_request(
            r.model, r.grid, r.entropy, context, s.bounds, s.context_names
        )
        plotting.save_figure(fig, figure.with_suffix(""), formats=("png",))
    if a.count > 1:  # one line per context, in the order they were chosen
        for c in r.contexts:
            print(_format(c) if a.quiet else describe_context(s.context_names, c))
        return
    if a.quiet:
        print(_format(context))
        return
    print(f"next context: {describe_context(s.context_names, context)}")
    print(f"  values: {_format(context)}")
    print(
        f"  {h['n_demonstrations']} demonstrations; H_lower there {h['next_entropy']:.4g}, "
        f"mean over the box {h['mean_entropy']:.4g}"
    )
    if not a.no_plot:
        print(f"  picture: {figure}")


def _check_output(session: Path, out: Path, plot: bool, overwrite: bool) -> None:
    """ValueError unless ``out`` (and its plot) may be written: a ``.csv``, outside the
    session's own files (inside the session folder only under ``predictions/``), and new
    unless ``overwrite``."""
    if out.suffix.lower() != ".csv":
        raise ValueError(f"the prediction file must end in .csv, got {out}")
    targets = [out, out.with_suffix(".png")] if plot else [out]
    own = session.resolve()
    for t in targets:
        where = t.resolve()
        if where.is_relative_to(own) and not where.is_relative_to(own / PREDICTION_DIR):
            raise ValueError(
                f"{t} is inside the session folder: predictions go to {own / PREDICTION_DIR} "
                "or outside the session"
            )
        if t.exists() and not overwrite:
            raise ValueError(f"{t} exists: pass --force to replace it")


def _predict(a: argparse.Namespace) -> None:
    from bpromp_jax import plotting
    from bpromp_jax.plotting import describe_context
    from bpromp_jax.session import TeachingSession
    from bpromp_jax.trajectory_files import write_prediction_csv

    s = TeachingSession.open(a.session)
    context = s.check_context(a.context)  # before the name below is built from it
    own = s.settings["estimator"]["prediction"]
    prediction = own if a.prediction is None else a.prediction  # both checked: choices, settings
    out = a.out
    if out is None:
        tag = "_".join(repr(float(v)) for v in context)  # full precision: distinct contexts
        rule = "" if prediction == own else f"_{prediction}"
        out = s.path / PREDICTION_DIR / f"predict_{tag}{rule}.csv"
    _check_output(s.path, out, not a.no_plot, a.force)  # before the fit
    pred = s.predict(context, prediction=prediction)
    write_prediction_csv(out, pred, s.dim_names)
    print(f"wrote {out} ({len(pred.mean)} steps)")
    if not a.no_plot:
        _, demos = s.demonstrations()
        title = describe_context(s.context_names, context)
        fig = plotting.plot_prediction(pred, demos, s.dim_names, title)
        plotting.save_figure(fig, out.with_suffix(""), formats=("png",))
        print(f"wrote {out.with_suffix('.png')}")


def _remove(a: argparse.Namespace) -> None:
    from bpromp_jax.session import DEMO_DIR, TeachingSession

    s = TeachingSession.open(a.session)
    s.remove(a.id)
    file = f"{DEMO_DIR}/{a.id:04d}.npz"
    print(f"removed demonstration {a.id} ({file}); {len(s)} demonstrations")


def _status(a: argparse.Namespace) -> None:
    from bpromp_jax.plotting import describe_context
    from bpromp_jax.session import TeachingSession

    s = TeachingSession.open(a.session)
    st = s.status(grid_size=a.grid_size)
    if a.json:
        print(json.dumps(st, indent=2))
        return
    print(f"session {st['path']}: {st['n_demonstrations']} demonstrations, T = {st['n_steps']}")
    if not st["index_current"]:
        print("  index.json is behind the demonstration files (rewritten by the next add)")
    for d in st["damaged"]:
        print(f"  damaged: {d['reason']}")
    if st["damaged"]:
        print(f"  readable demonstrations: {', '.join(map(str, st['ids'])) or 'none'}")
        print("  no model is fitted while a demonstration file is damaged")
    elif st["mean_entropy"] is None:
        print("  the model needs at least 2 demonstrations")
    else:
        print(f"  mean epistemic entropy over the box: {st['mean_entropy']:.4g}")
        print(
            f"  most uncertain at {describe_context(s.context_names, st['most_uncertain'])} "
            f"(H_lower {st['max_entropy']:.4g})"
        )
    if st["history"]:
        print("  history (demonstrations: mean H_lower -> next context):")
        for h in st["history"]:
            mean = "nan" if h["mean_entropy"] is None else f"{h['mean_entropy']:.4g}"
            print(f"    {h['n_demonstrations']:4d}: {mean} -> {_format(h['next_context'])}")


_COMMANDS = {
    "init": _init,
    "add": _add,
    "next": _next,
    "predict": _predict,
    "remove": _remove,
    "status": _status,
}


def _use_compilation_cache() -> None:
    """JAX's persistent compilation cache, so that each call of the console script does not
    compile the BGMM again (docs/session.md has the measured times). ``JAX_COMPILATION_CACHE_DIR``
    wins if set; otherwise ``$XDG_CACHE_HOME/bpromp-jax/jax`` (default ``~/.cache``)."""
    if os.environ.get("JAX_COMPILATION_CACHE_DIR"):
        return  # JAX read it at import
    import jax

    root = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    jax.config.update("jax_compilation_cache_dir", str(root / "bpromp-jax" / "jax"))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)


def main(argv: Sequence[str] | None = None) -> int:
    """Run the console script; returns the exit status (0, 1 for bad input, 2 for usage).

    ``argv`` None (a real command line) also turns on JAX's persistent compilation cache;
    a program or a test passing ``argv`` leaves JAX's settings alone.
    """
    try:
        a = build_parser().parse_args(argv)
    except SystemExit as exit_:  # usage errors and --help
        return int(exit_.code or 0)
    if argv is None:
        _use_compilation_cache()
        from bpromp_jax.runtime import configure_cpu_runtime

        configure_cpu_runtime()  # see bpromp_jax/runtime.py
    try:
        _COMMANDS[a.command](a)
    except (ValueError, OSError) as err:  # bad input: one line, the session is unchanged
        message = " ".join(str(err).split())
        print(f"{PROG} {a.command}: error: {message}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
