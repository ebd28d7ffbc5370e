"""Active learning on the pouring task: the paper's Figs. 4-7 with all four strategies.

Protocol (paper Sec. V-A): ``--initial`` (2) demonstrations at random contexts, then
``--iterations`` (20) requested ones, ``--repetitions`` (20) repetitions with different initial
demonstrations, strategies Ours / Random / GP / Conkey19. The 1-D and 2-D tasks draw their
demonstrations from the shipped databases (``envs/data``; one demonstration per context, a
context is requested at most once); the 3-D task generates them on request with the scripted
demonstrator (MuJoCo C) and every strategy searches the context box continuously.

Measured after every new demonstration (``n_demos`` = 2 .. 22):

* the mean epistemic entropy H_lower over the context space: the database contexts (1-D: 100,
  2-D: 20 x 20) or a 10^3 grid (3-D), of the BGMM fitted to each strategy's demonstrations;
* the task cost |in_mug - desired| of each strategy's predicted trajectory, executed in the
  simulator at ``--test-contexts`` evenly spaced contexts per axis of the box (a tensor grid
  including the corners, where extrapolation is hardest), all (strategy, repetition, test
  context) pours of one evaluation in one simulator batch.

Outputs in ``--out``: ``config.json`` (the resolved configuration), ``checkpoint.npz`` (after
every evaluation; ``--resume`` continues it), ``results.npz`` (the raw per-evaluation results)
and figures ``curves.{png,pdf}`` (Figs. 4-6) and ``context_map.{png,pdf}`` (Fig. 7).

Examples::

    python benchmarks/active_learning.py --quick                      # CPU, a few minutes
    python benchmarks/active_learning.py --task 2d --backend mjx      # the full 2-D run (GPU)
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from envs.pouring import PHYSICS_PRESETS

STRATEGIES = ("ours", "random", "gp", "conkey19")
N_BASIS = 20
QUICK = dict(task="1d", repetitions=2, iterations=4, test_contexts=4)


def parse_args(argv=None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--task", choices=("1d", "2d", "3d"), default="1d")
    ap.add_argument("--strategies", default=",".join(STRATEGIES), help="comma-separated")
    ap.add_argument("--repetitions", type=int, default=20)
    ap.add_argument("--initial", type=int, default=2, help="random initial demonstrations")
    ap.add_argument("--iterations", type=int, default=20, help="requested demonstrations")
    ap.add_argument(
        "--test-contexts", type=int, default=10, help="test contexts per axis of the box"
    )
    ap.add_argument(
        "--backend",
        choices=("cpu", "mjx", "hybrid"),
        default="cpu",
        help="simulator of the evaluation pours: MuJoCo C threads, MJX, or both at once "
        "(hybrid: the last --cpu-share of the repetitions pour with MuJoCo C, the others with "
        "MJX, so that every strategy of a repetition gets the same physics)",
    )
    ap.add_argument(
        "--cpu-share",
        type=float,
        default=0.5,
        help="hybrid backend: fraction of the repetitions poured with MuJoCo C",
    )
    ap.add_argument(
        "--physics",
        choices=tuple(PHYSICS_PRESETS),
        default="default",
        help="physics of the evaluation pours: default (Newton, 20 iterations, 2 ms, as the "
        "databases were recorded), fast (CG, 4 iterations: ~2x faster in MuJoCo C, ~4.5x in "
        "MJX) or faster (CG 4, 4 ms steps: ~3x in MuJoCo C); envs/SCENE.md gives the count "
        "differences",
    )
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--precision", choices=("float32", "float64"), default="float64")
    ap.add_argument("--out", default=None, help="output folder (default outputs/al_<task>)")
    ap.add_argument("--data-dir", default=None, help="folder of the pouring_<task>.npz files")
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
        default=900.0,
        help="run in a child process and restart it from the checkpoint when no evaluation "
        "finishes for this many seconds (a known XLA CPU hang, see README); 0: in-process",
    )
    a = ap.parse_args(argv)
    if a.quick:
        for k, v in QUICK.items():
            setattr(a, k, v)
    a.strategies = tuple(s.strip() for s in a.strategies.split(",") if s.strip())
    a.out = a.out or f"outputs/al_{a.task}"
    return a


def check_args(a: argparse.Namespace) -> None:
    """Every configuration error, before any work."""
    unknown = [s for s in a.strategies if s not in STRATEGIES]
    if unknown or not a.strategies:
        raise SystemExit(f"error: unknown strategy {unknown or a.strategies}; choose {STRATEGIES}")
    for name in ("repetitions", "test_contexts"):
        if getattr(a, name) < 1:
            raise SystemExit(f"error: --{name.replace('_', '-')} must be >= 1")
    if not 0.0 <= a.cpu_share <= 1.0:
        raise SystemExit("error: --cpu-share must lie in [0, 1]")
    if a.initial < 2:
        raise SystemExit("error: --initial must be >= 2")
    if a.iterations < 0:
        raise SystemExit("error: --iterations must be >= 0")
    if a.task != "3d":
        from envs import datasets

        path = datasets.path_for(a.task, a.data_dir)
        if not path.is_file():
            raise SystemExit(
                f"error: database {path} not found (regenerate: python -m envs.datasets {a.task})"
            )
    out = Path(a.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=out):
            pass
    except OSError as e:
        raise SystemExit(f"error: output folder {out} cannot be written: {e}") from None
    if (out / "checkpoint.npz").exists() and not a.resume:
        raise SystemExit(f"error: {out} holds a run; pass --resume or choose another --out")


def context_grid(bounds: np.ndarray, n: int) -> np.ndarray:
    """(n^D_c, D_c) tensor grid of ``n`` evenly spaced values per axis of ``bounds``."""
    axes = [np.linspace(lo, hi, n) for lo, hi in bounds]
    return np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, len(axes))


def cpu_repetitions(backend: str, n_repetitions: int, cpu_share: float) -> np.ndarray:
    """The repetitions whose evaluation pours MuJoCo C runs: all (cpu backend), none (mjx) or
    the last round(cpu_share * n_repetitions) (hybrid; MJX pours the others)."""
    n_cpu = {"cpu": n_repetitions, "mjx": 0}.get(backend, round(cpu_share * n_repetitions))
    return np.arange(n_repetitions - n_cpu, n_repetitions)


def build_task(a: argparse.Namespace):
    """The :class:`bpromp_jax.experiment.Task` of ``a.task`` on the pouring environment."""
    import jax

    from bpromp_jax import promp
    from bpromp_jax.bayesian_promp import paper_covariance_prior
    from bpromp_jax.experiment import Task
    from envs import datasets
    from envs.pouring import PouringEnv

    env = PouringEnv(a.task, a.backend, cpu_share=a.cpu_share, **PHYSICS_PRESETS[a.physics])
    test_contexts = context_grid(env.context_bounds, a.test_contexts)
    cpu_reps = cpu_repetitions(a.backend, a.repetitions, a.cpu_share)
    basis = promp.rbf_basis(env.n_steps, N_BASIS, env.control_dim, dtype=np.float64)
    n_weights = N_BASIS * env.control_dim

    def to_weights(trajectories):
        return np.asarray(promp.fit_weights(basis, np.asarray(trajectories, float)), float)

    def evaluate(contexts, weights):
        trajectories = np.asarray(promp.reconstruct(basis, weights), float)
        kw = {}
        if a.backend == "hybrid":  # batch order (strategy, repetition, test context)
            rep = np.arange(len(contexts)) // len(test_contexts) % a.repetitions
            kw["on_cpu"] = np.isin(rep, cpu_reps)
        with jax.enable_x64(False):  # the environment's IK and MJX run in float32
            return env.rollout(contexts, trajectories, **kw).cost

    meta = {
        "task": a.task,
        "backend": a.backend,
        "mujoco_c_repetitions": cpu_reps.tolist(),
        "physics": {"preset": a.physics, **PHYSICS_PRESETS[a.physics]},
        "n_basis": N_BASIS,
        "n_steps": env.n_steps,
        "control_dim": env.control_dim,
        "test_contexts_per_axis": a.test_contexts,
        "scene_sha256": datasets.scene_hash(env),
    }
    kw = dict(
        bounds=env.context_bounds,
        covariance_prior=paper_covariance_prior(env.context_dim, n_weights),
        test_contexts=test_contexts,
        evaluate=evaluate,
        metadata=meta,
    )
    if a.task == "3d":
        from envs.demonstrator import demonstrate

        same = a.backend == "cpu" and a.physics == "default"
        demo_env = env if same else PouringEnv(a.task, "cpu")  # demos: MuJoCo C, default

        def demo(contexts, seed):
            with jax.enable_x64(False):
                trajectories = demonstrate(demo_env, contexts, seed=seed).trajectories
            return to_weights(trajectories)

        return Task(entropy_grid=context_grid(env.context_bounds, 10), demonstrate=demo, **kw)
    data = datasets.load_file(datasets.path_for(a.task, a.data_dir))
    meta["database"] = data["metadata"]
    contexts = data["contexts"]
    return Task(
        entropy_grid=contexts,
        candidates=contexts,
        candidate_weights=to_weights(data["trajectories"]),
        **kw,
    )


def make_figures(results: dict, out: Path, n_panels: int = 3) -> list[Path]:
    """``curves`` (Figs. 4-6) and ``context_map`` (Fig. 7, Ours, repetition 0)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from bpromp_jax import plotting

    strategies = [str(s) for s in results["strategies"]]
    task = results["config"]["task"]["task"]
    fig = plotting.plot_learning_curves(
        results["n_demos"],
        results["mean_entropy"],
        results["cost"],
        strategies,
        title=f"{task} pouring",
    )
    paths = plotting.save_figure(fig, out / "curves")
    plt.close(fig)
    s = strategies.index("ours") if "ours" in strategies else 0
    n_init = int(results["n_demos"][0])
    grid, dc = results["entropy_grid"], results["entropy_grid"].shape[1]
    n_panels = min(n_panels, results["mean_entropy"].shape[-1])
    if dc <= 2:
        fig, axes = plt.subplots(1, n_panels, figsize=(4.2 * n_panels, 3.6), squeeze=False)
        for i, ax in enumerate(axes[0]):
            n = n_init + i
            demos = results["X"][s, 0, :n, :dc]
            query = results["next_context"][s, 0, i]
            if dc == 2:
                im = plotting.draw_entropy_map(
                    ax,
                    grid,
                    results["entropy_map"][s, i],
                    demos,
                    query,
                    results["marginal_weights"][s, i],
                    results["marginal_means"][s, i],
                    results["marginal_scales"][s, i],
                    labels=("pitcher fill", "mug fill"),
                )
                fig.colorbar(im, ax=ax, label="H_lower")
            else:
                plotting.draw_entropy_curve(
                    ax, grid, results["entropy_map"][s, i], demos, query, "pitcher fill"
                )
            ax.set_title(f"iteration {i + 1}: {n} demonstrations")
        fig.tight_layout()
        paths += plotting.save_figure(fig, out / "context_map")
        plt.close(fig)
    return paths


def summary(results: dict) -> dict:
    """Mean (std) over repetitions of the entropy and the cost at every n_demos."""
    out = {}
    for s, name in enumerate(results["strategies"]):
        cost = np.nanmean(results["cost"][s], axis=-1)  # (R, I)
        out[str(name)] = {
            "n_demos": results["n_demos"].tolist(),
            "mean_entropy": np.nanmean(results["mean_entropy"][s], 0).round(4).tolist(),
            "cost_mean": np.nanmean(cost, 0).round(3).tolist(),
            "cost_std": np.nanstd(cost, 0).round(3).tolist(),
        }
    return out


def _mtime(path: Path) -> float | None:
    try:
        return path.stat().st_mtime_ns
    except FileNotFoundError:
        return None


def supervise(
    cmd: list[str],
    checkpoint: Path,
    stall_s: float,
    max_restarts: int = 5,
    poll_s: float = 2.0,
) -> int:
    """Run ``cmd``; when ``checkpoint`` has not changed for ``stall_s`` seconds, kill it and
    run it again (the command resumes from the checkpoint, so the results are those of an
    uninterrupted run). Returns the command's exit status (1 after ``max_restarts``)."""
    import subprocess

    for attempt in range(max_restarts + 1):
        proc = subprocess.Popen(cmd)
        stamp, last = _mtime(checkpoint), time.monotonic()
        while proc.poll() is None:
            time.sleep(poll_s)
            now = _mtime(checkpoint)
            if now != stamp:
                stamp, last = now, time.monotonic()
            elif time.monotonic() - last > stall_s:
                proc.kill()
                proc.wait()
                break
        else:
            return proc.returncode
        print(
            f"no evaluation finished in {stall_s:.0f} s (the XLA CPU hang of the README): "
            f"restarting from the checkpoint ({attempt + 1}/{max_restarts})",
            file=sys.stderr,
        )
    return 1


def main(argv=None) -> dict:
    """Run (or resume) the experiment and write results and figures; returns the summary."""
    a = parse_args(argv)
    check_args(a)
    if a.stall_timeout > 0:  # the work runs in a child process, restarted if it hangs
        args = list(sys.argv[1:] if argv is None else argv)
        cmd = [sys.executable, str(Path(__file__).resolve()), *args, "--stall-timeout", "0"]
        status = supervise([*cmd, "--resume"], Path(a.out) / "checkpoint.npz", a.stall_timeout)
        summary_path = Path(a.out) / "summary.json"
        if status != 0:
            raise SystemExit(status)
        return json.loads(summary_path.read_text()) if summary_path.exists() else {}
    import jax

    if argv is None:  # the script itself (tests call main in-process, already configured)
        from bpromp_jax.runtime import configure_cpu_runtime

        configure_cpu_runtime()  # the batched-LAPACK deadlock (bpromp_jax/runtime.py)

    from benchmarks import provenance
    from bpromp_jax import experiment, io

    config = experiment.ExperimentConfig(
        strategies=a.strategies,
        n_repetitions=a.repetitions,
        n_initial=a.initial,
        n_iterations=a.iterations,
        seed=a.seed,
        dtype=a.precision,
    )
    out = Path(a.out)
    t0 = time.perf_counter()
    with jax.enable_x64(a.precision == "float64"):
        task = build_task(a)
        state = experiment.run(
            config,
            task,
            out,
            resume=a.resume,
            stop_after=a.stop_after,
            progress=not a.no_progress,
        )
    if state.completed < config.n_iterations + 1:
        print(f"stopped after {state.completed} evaluations; continue with --resume --out {out}")
        return {}
    results = experiment.load_results(out / experiment.RESULTS)
    paths = make_figures(results, out)
    info = summary(results)
    info["_run"] = {
        "wall_s_this_call": round(time.perf_counter() - t0, 1),
        "wall_s_evaluations": round(float(state.elapsed), 1),
        "wall_s_model": round(float(np.nansum(state.seconds[:, 0])), 1),
        "wall_s_simulator": round(float(np.nansum(state.seconds[:, 1])), 1),
        "devices": [str(d) for d in jax.devices()],
        "command": " ".join(sys.argv),
        "host_cpu": provenance.cpu(),
        "cpu_count": os.cpu_count(),
        "versions": provenance.versions(),
    }
    io.save_json(out / "summary.json", info)
    print(json.dumps({k: v for k, v in info.items() if k != "_run"}, indent=1)[:4000])
    print(f"results and figures in {out.resolve()}: {', '.join(p.name for p in paths)}")
    return info


if __name__ == "__main__":
    main()
