"""Pours/s of one evaluation-sized batch on Ray against MuJoCo C threads on the same host.

    python benchmarks/bench_ray.py --pours 48 --workers 1,2 \
        --out benchmarks/results/ray_pours_cpu.json

For each worker count k: the batch poured by ``PouringEnv(backend="cpu", nthread=k)`` and by
``PouringEnv(backend="ray")`` on a local Ray of k CPUs (each after a warm-up batch, so that
the IK's compilation and the workers' environments are built), the counts checked equal. The
scheduling overhead per pour is (Ray with 1 worker - 1 thread) / pours; the projection of a
run's simulator time on N cores scales the run's recorded simulator seconds by the cores and
by Ray's measured cost per pour against the threads' (``--run-summary``: a run's summary.json).
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np


def _timed(env, contexts, trajectories) -> tuple[float, np.ndarray]:
    env.rollout(contexts, trajectories)  # warm-up: compilation, the workers' environments
    t0 = time.perf_counter()
    counts = env.rollout(contexts, trajectories).in_mug
    return time.perf_counter() - t0, counts


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--task", choices=("1d", "2d"), default="1d")
    ap.add_argument("--pours", type=int, default=48)
    ap.add_argument("--physics", default="faster")
    ap.add_argument("--workers", default="1,2", help="comma-separated worker / thread counts")
    ap.add_argument("--chunk", type=int, default=4, help="pours per Ray task")
    ap.add_argument(
        "--run-summary",
        default="benchmarks/results/al_3d_heldout/summary.json",
        help="a run whose simulator time is projected onto N cores",
    )
    ap.add_argument("--project-cores", default="2,8,32,128")
    ap.add_argument("--out", default=None)
    a = ap.parse_args(argv)

    import ray

    import envs.datasets as datasets
    from benchmarks import provenance
    from bpromp_jax import io
    from envs.pouring import PouringEnv

    db = np.load(datasets.path_for(a.task, None))
    pick = np.random.default_rng(0).choice(len(db["contexts"]), a.pours, replace=False)
    contexts, trajectories = db["contexts"][pick], db["trajectories"][pick]
    rows = []
    for k in (int(x) for x in a.workers.split(",")):
        cpu_s, cpu_counts = _timed(
            PouringEnv(a.task, "cpu", physics=a.physics, nthread=k), contexts, trajectories
        )
        ray.init(num_cpus=k, include_dashboard=False, log_to_driver=False)
        try:
            env = PouringEnv(a.task, "ray", physics=a.physics, ray_chunk=a.chunk)
            ray_s, ray_counts = _timed(env, contexts, trajectories)
        finally:
            ray.shutdown()
        if not np.array_equal(cpu_counts, ray_counts):
            raise AssertionError(f"{k} workers: Ray's counts differ from the threads'")
        rows.append(
            {
                "workers": k,
                "cpu_pours_per_s": a.pours / cpu_s,
                "ray_pours_per_s": a.pours / ray_s,
                "ray_over_cpu_time": ray_s / cpu_s,
            }
        )
        print(
            f"{k} worker(s): threads {a.pours / cpu_s:.2f} pours/s, Ray {a.pours / ray_s:.2f} "
            f"pours/s ({ray_s / cpu_s:.3f}x the threads' time)"
        )
    one = rows[0]
    overhead = (
        (1 / one["ray_pours_per_s"] - 1 / one["cpu_pours_per_s"]) if one["workers"] == 1 else None
    )
    out = {
        "task": a.task,
        "physics": a.physics,
        "pours": a.pours,
        "chunk": a.chunk,
        "rows": rows,
        "overhead_per_pour_s": overhead,
        "host_cpu": provenance.cpu(),
        "cpu_count": os.cpu_count(),
        "versions": provenance.versions(),
    }
    summary = Path(a.run_summary)
    if summary.is_file() and one["workers"] == 1:
        run = json.loads(summary.read_text())["_run"]
        core_s = run["wall_s_simulator"] * run["cpu_count"]  # the run's simulator core-seconds
        out["projection"] = {
            "run": str(summary.parent),
            "recorded_simulator_s": run["wall_s_simulator"],
            "recorded_cores": run["cpu_count"],
            "simulator_s_on_cores": {
                n: core_s * one["ray_over_cpu_time"] / int(n) for n in a.project_cores.split(",")
            },
        }
        for n, s in out["projection"]["simulator_s_on_cores"].items():
            print(f"projected simulator time of {summary.parent.name} on {n} Ray CPUs: {s:,.0f} s")
    if a.out:
        io.save_json(a.out, out)
    return out


if __name__ == "__main__":
    main()
