"""Active learning on the pouring task: the paper's Figs. 4-7 with all four strategies.

Protocol (paper Sec. V-A): ``--initial`` (2) demonstrations at random contexts, then
``--iterations`` (20) requested ones, ``--repetitions`` (20) repetitions with different initial
demonstrations, strategies Ours / Random / GP / Conkey19 (and the arms of ``--strategies``).
After every new demonstration: the mean epistemic entropy over the context space, the offline
metrics and, at ``--eval-at`` stages, the task cost |in_mug - desired| of every arm's predicted
trajectory poured at the test contexts. The experiment is :func:`bpromp_jax.experiment.run`
(its stall watchdog included), the task :class:`envs.task.PouringTaskOptions`, the analysis
:mod:`bpromp_jax.results`; docs/experiments.md describes the protocol and the outputs in
``--out`` (``results.npz``, ``summary.json``, the figures of Figs. 4-7, ...).

Examples::

    python benchmarks/active_learning.py --quick                      # CPU, a few minutes
    python benchmarks/active_learning.py --task 2d --backend mjx      # the full 2-D run (GPU)
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import shlex
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bpromp_jax import watchdog
from bpromp_jax.watchdog import STALL_MIN_S, STALL_S_PER_POUR
from envs.pouring import CONTEXT_NAMES
from envs.task import REFERENCE, PouringTaskOptions
from envs.task import add_arguments as add_task_arguments

#: the paper's strategies, run by default (``--strategies`` also takes "ours_density")
STRATEGIES = ("ours", "random", "gp", "conkey19")
PREDICTIONS = ("mixture_mean", "top_component")
QUICK = dict(task="1d", repetitions=2, iterations=4, test_contexts=4, physics="faster")


def parse_args(argv=None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--task", choices=("1d", "2d", "3d"), default="1d")
    ap.add_argument(
        "--strategies",
        default=",".join(STRATEGIES),
        help="comma-separated arms name[@beta_0][/rule], e.g. ours,ours@0.01/top_component,"
        "random@auto/top_component (a BGMM strategy's own prior, a number or auto, and the one "
        "rule it is poured with; default: the run's prior and every --prediction rule)",
    )
    ap.add_argument("--repetitions", type=int, default=20)
    ap.add_argument("--initial", type=int, default=2, help="random initial demonstrations")
    ap.add_argument("--iterations", type=int, default=20, help="requested demonstrations")
    add_task_arguments(ap)
    ap.add_argument(
        "--blocks",
        type=int,
        default=1,
        help="run the repetitions this many times with distinct seeds (--seed + b), block b in "
        "--out/block<b>; benchmarks/claims.py reports each block's verdict and the pooled one",
    )
    ap.add_argument(
        "--prediction",
        default=",".join(PREDICTIONS),
        help="comma-separated prediction rules of the BGMM strategies, each evaluated on the "
        "same demonstrations: mixture_mean (sum_k pi_k(c) mu_k(c)) and/or top_component (mu_k(c) "
        "of the most likely component)",
    )
    ap.add_argument(
        "--eval-at",
        default=None,
        help="comma-separated numbers of demonstrations at which the test contexts are poured "
        "(default: every one; the entropy and the trajectory error are measured at every one)",
    )
    ap.add_argument(
        "--mean-precision-prior",
        type=_prior,
        default=None,
        help="beta_0 of the run's BGMMs, a number > 0 or auto (chosen per fit from a fixed grid "
        "by the variational lower bound, docs/method.md Sec. 13); arms may set their own "
        "(--strategies); default: scikit-learn's 1, the paper's setting",
    )
    ap.add_argument(
        "--batch",
        type=int,
        default=1,
        help="requests per round, planned by the kriging-believer rule (beyond the paper; "
        "on the grid or in the 3-D box; default 1: one at a time)",
    )
    ap.add_argument(
        "--density-weight",
        type=float,
        default=None,
        help="lambda of the information-density strategy ours_density (beyond the paper; "
        "default 1)",
    )
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--precision", choices=("float32", "float64"), default="float64")
    ap.add_argument("--out", default=None, help="output folder (default outputs/al_<task>)")
    ap.add_argument("--resume", action="store_true", help="continue the run in --out")
    ap.add_argument("--stop-after", type=int, default=None, help="evaluations in this call")
    ap.add_argument(
        "--quick",
        action="store_true",
        help="the short CPU run: 1-D, 2 repetitions, 4 requests, 4 test contexts",
    )
    ap.add_argument("--no-progress", action="store_true")
    ap.add_argument(
        "--stall-timeout",
        type=float,
        default=None,
        help="run in a child process and restart it from the checkpoint when no evaluation "
        "finishes for this many seconds (a known XLA CPU hang, see README); default: "
        f"{STALL_S_PER_POUR:g} s per pour of an evaluation, at least {STALL_MIN_S:g} s; "
        "0: in-process",
    )
    ap.add_argument("--recorded-command", default=None, help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.quick:
        typed = [t.split("=")[0] for t in (sys.argv[1:] if argv is None else argv)]
        given = sorted(f for f in (f"--{k.replace('_', '-')}" for k in QUICK) if f in typed)
        if given:
            ap.error(f"--quick sets {', '.join(given)} itself; leave them out or drop --quick")
        vars(a).update(QUICK)
    a.strategies = _names(a.strategies)
    a.prediction = _names(a.prediction)
    a.out = a.out or f"outputs/al_{a.task}"
    return a


def _prior(text: str) -> float | str:
    """--mean-precision-prior: "auto" or a number (checked by ExperimentConfig)."""
    try:
        return text if text == "auto" else float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number > 0 or auto, got {text!r}") from None


def _names(text: str) -> tuple[str, ...]:
    return tuple(s.strip() for s in text.split(",") if s.strip())


class UsageError(SystemExit):
    """A bad configuration: one line on stderr, exit status 2 (as argparse's errors)."""

    def __init__(self, message: str):
        super().__init__(2)
        self.message = f"error: {message}"
        print(self.message, file=sys.stderr)

    def __str__(self) -> str:
        return self.message


@contextlib.contextmanager
def _one_line(*errors: type[BaseException]):
    """``errors`` raised inside end the command in one line (no traceback)."""
    try:
        yield
    except errors as e:
        raise UsageError(str(e)) from None


@contextlib.contextmanager
def _stopped_by(*errors: type[BaseException]):
    """``errors`` raised inside (a lost Ray cluster) stop the run in one line, exit status 1;
    the checkpoint holds every evaluation finished before."""
    try:
        yield
    except errors as e:
        print(f"error: {' '.join(str(e).split())}", file=sys.stderr)
        raise SystemExit(1) from None


def experiment_config(a: argparse.Namespace):
    """The :class:`bpromp_jax.experiment.ExperimentConfig` of the command line (ValueError
    naming what is wrong)."""
    from bpromp_jax.experiment import ExperimentConfig

    stages = None if a.eval_at is None else _names(a.eval_at)
    for n in stages or ():
        if not n.lstrip("+-").isdigit():
            raise ValueError(f"--eval-at entry {n!r} is not an integer")
    return ExperimentConfig(
        strategies=a.strategies,
        n_repetitions=a.repetitions,
        n_initial=a.initial,
        n_iterations=a.iterations,
        seed=a.seed,
        dtype=a.precision,
        predictions=a.prediction,
        eval_at=None if stages is None else tuple(map(int, stages)),
        mean_precision_prior=a.mean_precision_prior,
        density_weight=a.density_weight,
        batch=a.batch,
    )


def check_args(a: argparse.Namespace):
    """(ExperimentConfig, PouringTaskOptions) of the command line; every configuration error
    before any work, in one line: the experiment's, the task's, the output folder's
    (``experiment.check_run_folder``) and those of the command line's own options."""
    from bpromp_jax import experiment
    from bpromp_jax.validation import check_int

    with _one_line(ValueError, OSError):
        if a.blocks < 1:
            raise ValueError("--blocks must be >= 1")
        config = experiment_config(a)
        options = PouringTaskOptions.from_args(a, reference_path=str(Path(a.out) / REFERENCE))
        options.check(config.n_max)
        check_int("--stop-after", a.stop_after, 1, allow_none=True)
        watchdog.check_stall_timeout(a.stall_timeout)
        experiment.check_run_folder(a.out, a.resume)
    return config, options


def command_line(argv: list[str] | None = None) -> str:
    """The command as typed (``argv``, default this process's), quoted for a shell."""
    args = sys.argv[1:] if argv is None else list(argv)
    return shlex.join(["python", "benchmarks/active_learning.py", *args])


BLOCKS = "blocks.json"


def run_blocks(a: argparse.Namespace, args: list[str]) -> dict:
    """``--blocks`` B > 1: every block's configuration checked first, then the blocks one
    after the other (a complete block is kept on ``--resume``); ``--out``/blocks.json lists
    them. Returns {block folder: summary} of the complete blocks."""
    from bpromp_jax import io

    typed = a.recorded_command or command_line(args)
    plans = []
    for b in range(a.blocks):  # the typed command, seed --seed + b, in --out/block<b>
        argv_b = [*args, "--blocks", "1", "--seed", str(a.seed + b), "--out", f"{a.out}/block{b}"]
        a_b = parse_args(argv_b)
        done = (Path(a_b.out) / "summary.json").exists()
        if not (done and a.resume):
            check_args(a_b)
        plans.append((argv_b, a_b, done))
    blocks = [{"out": a_b.out, "seed": a_b.seed} for _, a_b, _ in plans]
    io.save_json(Path(a.out) / BLOCKS, {"command": typed, "blocks": blocks})
    summaries = {}
    for argv_b, a_b, done in plans:
        summary_path = Path(a_b.out) / "summary.json"
        if not (done and a.resume):
            print(f"block {a_b.out} (seed {a_b.seed})", file=sys.stderr)
            main([*argv_b, "--recorded-command", typed])
        if not summary_path.exists():  # stopped early (--stop-after)
            print(f"stopped in {a_b.out}; continue with the same command and --resume")
            break
        summaries[a_b.out] = json.loads(summary_path.read_text())
    return summaries


def main(argv=None) -> dict:
    """Run (or resume) the experiment and write results and figures; returns the summary
    (``--blocks`` > 1: {block folder: summary})."""
    a = parse_args(argv)
    config, options = check_args(a)
    if argv is None:  # the script itself (tests call main in-process, already configured)
        from bpromp_jax.runtime import configure_cpu_runtime

        configure_cpu_runtime()  # the batched-LAPACK deadlock (bpromp_jax/runtime.py)
    if a.blocks > 1:
        return run_blocks(a, list(sys.argv[1:] if argv is None else argv))
    import jax

    from benchmarks import provenance
    from bpromp_jax import experiment, io, plotting, results
    from envs.ray_pours import ClusterLost
    from envs.task import ReferenceMismatch

    out = Path(a.out)
    t0 = time.perf_counter()
    # > 0: the evaluations run in a child process, restarted from the checkpoint if it hangs
    stall_s = a.stall_timeout
    if stall_s is None:  # the allowance for one evaluation's pours
        stall_s = watchdog.allowance(options.pours_per_evaluation(config))
    one_line = _one_line(experiment.ConfigurationMismatch, io.FolderInUse, ReferenceMismatch)
    with (
        jax.enable_x64(a.precision == "float64"),
        one_line,
        _stopped_by(ClusterLost, experiment.RunProcessEnded),
    ):
        state = experiment.run(
            config,
            options,
            out,
            resume=a.resume,
            stop_after=a.stop_after,
            progress=not a.no_progress,
            stall_timeout=stall_s,
        )
    if state.completed < config.n_iterations + 1:
        print(f"stopped after {state.completed} evaluations; continue with --resume --out {out}")
        return {}
    res = results.load_results(out / experiment.RESULTS)
    task = res["config"]["task"]["task"]
    names = [n.replace("_", " ") for n in CONTEXT_NAMES[task]]
    paths = plotting.save_run_figures(res, out, names, title=f"{task} pouring")
    info = results.summary(res)
    info["_run"] = {
        "wall_s_this_call": round(time.perf_counter() - t0, 1),
        "wall_s_evaluations": round(float(state.elapsed), 1),
        "wall_s_model": round(float(np.nansum(state.seconds[:, 0])), 1),
        "wall_s_simulator": round(float(np.nansum(state.seconds[:, 1])), 1),
        "devices": [str(d) for d in jax.devices()],
        "command": a.recorded_command or command_line(argv),
        "host_cpu": provenance.cpu(),
        "cpu_count": os.cpu_count(),
        "versions": provenance.versions(),
    }
    io.save_json(out / "summary.json", info)
    print(results.format_table(info))
    print(f"results and figures in {out.resolve()}: {', '.join(p.name for p in paths)}")
    return info


def console() -> None:
    """The ``bpromp-active-learning`` console script: :func:`main`, exit status 0 once it
    has run (its return value is for programs)."""
    main()


if __name__ == "__main__":
    main()
