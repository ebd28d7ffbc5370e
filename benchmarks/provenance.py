"""What a benchmark's numbers depend on: the package releases and the device, one dict each.

Benchmark scripts record both in their JSON reports (pours are chaotic in the MuJoCo
release; timings belong to a device) and write them with
:func:`bpromp_jax.io.save_json` (atomically).
"""

from __future__ import annotations

import os
import platform
from importlib import metadata

# distributions whose release can change a benchmark's numbers (absent ones are left out)
DISTRIBUTIONS = (
    "jax",
    "jaxlib",
    "numpy",
    "scipy",
    "scikit-learn",
    "mujoco",
    "mujoco-mjx",
    "warp-lang",
)


def versions() -> dict[str, str]:
    """Releases of Python, bpromp-jax and the installed :data:`DISTRIBUTIONS`.

    Keys use underscores (``mujoco_mjx``). bpromp-jax is read from the imported package, so a
    copy on ``PYTHONPATH`` (the GPU scripts) reports its own version too.
    """
    import bpromp_jax  # imported here: callers may still have XLA flags to set

    out = {"python": platform.python_version(), "bpromp_jax": bpromp_jax.__version__}
    for name in DISTRIBUTIONS:
        try:
            out[name.replace("-", "_")] = metadata.version(name)
        except metadata.PackageNotFoundError:
            continue
    return out


# vector extensions that change XLA:CPU's float32 round-off, hence chaotic pours (envs/SCENE.md)
ISA_FLAGS = ("avx", "avx2", "fma", "avx512f")


def cpu(cpuinfo: str | os.PathLike = "/proc/cpuinfo") -> dict:
    """The host CPU's model name and which of :data:`ISA_FLAGS` it has.

    Read from ``cpuinfo`` (Linux); elsewhere the model is ``platform.processor()`` and
    ``isa`` is None (unknown)."""
    try:
        with open(cpuinfo) as f:
            fields = {k.strip(): v.strip() for k, _, v in (ln.partition(":") for ln in f) if v}
    except OSError:
        return {"model": platform.processor() or platform.machine(), "isa": None}
    flags = set(fields.get("flags", "").split())
    model = fields.get("model name") or platform.processor() or platform.machine()
    return {"model": model, "isa": [f for f in ISA_FLAGS if f in flags]}


def device() -> dict:
    """JAX's default device (platform, kind, count) and the host's CPU (:func:`cpu`)."""
    import jax

    first = jax.devices()[0]
    return {
        "platform": first.platform,
        "device_kind": first.device_kind,
        "jax_devices": [str(d) for d in jax.devices()],
        "cpu": platform.processor() or platform.machine(),
        "host_cpu": cpu(),
        "cpu_count": os.cpu_count(),
    }


def emit(report: dict, out: str | os.PathLike | None) -> None:
    """Print ``report`` as JSON and, given ``out``, write it there atomically."""
    import json

    from bpromp_jax.io import save_json

    print(json.dumps(report, indent=2))
    if out:
        save_json(out, report)
