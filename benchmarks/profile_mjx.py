"""Where an MJX step of the pouring scene spends its time (one JSON report).

Times jit(vmap(f)) over a batch of identical full-pitcher states for cumulative stages of
``mjx.step``: kinematics (+ com, inertia, mass-matrix factor), + collision detection,
+ constraint assembly, the full ``mjx.forward`` (adds the constraint solve), and ``mjx.step``.
The difference between consecutive rows is the cost of a stage. Settings as
``benchmarks/bench_sim.py`` (the environment's MJX caps by default).

    python benchmarks/profile_mjx.py --batch 1024 --solver CG --iterations 4 --out prof.json
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, default=1024)
    ap.add_argument("--n-particles", type=int, default=100)
    ap.add_argument("--solver", default="Newton")
    ap.add_argument("--iterations", type=int, default=20)
    ap.add_argument("--ls-iterations", type=int, default=10)
    ap.add_argument("--repeats", type=int, default=10)
    ap.add_argument("--out", default=None)
    a = ap.parse_args(argv)

    import jax
    import mujoco
    from mujoco import mjx

    from benchmarks import provenance
    from envs.pouring import PouringEnv

    env = PouringEnv(
        "1d",
        "mjx",
        n_particles=a.n_particles,
        solver=a.solver,
        iterations=a.iterations,
        ls_iterations=a.ls_iterations,
    )
    m = env.mjx.put_model()
    c = np.array([[1.0]])
    _, _, _, q_init, _, qpos0 = env.prepare(c, np.zeros((1, env.n_steps, 1)))
    d0 = mujoco.MjData(env.model)
    d0.qpos[:] = qpos0[0]
    d0.ctrl[:] = q_init[0]
    mujoco.mj_forward(env.model, d0)
    d = mjx.put_data(env.model, d0)
    batch = jax.tree.map(lambda x: jax.numpy.broadcast_to(x, (a.batch, *x.shape)), d)

    def smooth(m, d):
        d = mjx.kinematics(m, d)
        d = mjx.com_pos(m, d)
        d = mjx.crb(m, d)
        return mjx.factor_m(m, d)

    def with_collision(m, d):
        return mjx.collision(m, smooth(m, d))

    def with_constraint(m, d):
        return mjx.make_constraint(m, with_collision(m, d))

    stages = {
        "kinematics+inertia": smooth,
        "+collision": with_collision,
        "+make_constraint": with_constraint,
        "forward (+solve)": mjx.forward,
        "step": mjx.step,
    }
    report = {
        "settings": vars(a),
        "versions": provenance.versions(),
        "device": provenance.device(),
        "stages": {},
    }
    for name, f in stages.items():
        fn = jax.jit(jax.vmap(lambda d, f=f: f(m, d)))
        t0 = time.perf_counter()
        jax.block_until_ready(fn(batch))
        compile_s = time.perf_counter() - t0
        times = []
        for _ in range(a.repeats):
            t0 = time.perf_counter()
            jax.block_until_ready(fn(batch))
            times.append(time.perf_counter() - t0)
        best = min(times)
        report["stages"][name] = {
            "ms_per_batch_step": 1e3 * best,
            "env_steps_per_s": a.batch / best,
            "compile_s": compile_s,
        }
        print(f"{name}: {1e3 * best:.2f} ms ({a.batch / best:.3g} env-steps/s)", file=sys.stderr)
    collided = jax.jit(lambda d: with_collision(m, d))(d)
    ncon = int(np.asarray(getattr(collided, "_impl", collided).ncon))
    report["contacts_in_mjx_data"] = ncon
    provenance.emit(report, a.out)
    return report


if __name__ == "__main__":
    main()
