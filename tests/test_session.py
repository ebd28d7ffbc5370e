"""Human-in-the-loop sessions: the folder, the console script, crash safety and bad input.

Every fitted session here has the same shapes (2 contexts, 2 dimensions, T = 30, 5 RBFs,
K = 2, an 8 x 8 grid) so that the BGMM compiles once for the whole module.
"""

import hashlib
import json
import os
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from bpromp_jax import BayesianProMP, TeachingSession, cli, io, plotting, predictive, promp
from bpromp_jax import session as session_module
from bpromp_jax.acquisition import box_grid
from bpromp_jax.trajectory_files import load_trajectory_file

BOUNDS = [[0.1, 1.0], [0.1, 1.0]]
SETTINGS = dict(n_steps=30, n_basis=5, n_components=2, grid_size=8, seed=3)
PNG = b"\x89PNG\r\n\x1a\n"


def oracle(context, n_samples: int, seed: int = 0) -> np.ndarray:
    """A demonstration (n_samples, 2): a smooth function of the context plus noise."""
    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, 1.0, n_samples)[:, None]
    c1, c2 = context
    tr = np.concatenate([(1.5 - c1 + c2) * np.sin(np.pi * t) ** 2, 0.3 * c2 * t], axis=1)
    return tr + 0.01 * rng.normal(size=tr.shape)


def folder_digest(path: Path) -> dict[str, str]:
    """Every file (hidden ones included) and folder under ``path`` with a hash of its bytes."""
    out = {}
    for root, dirs, files in os.walk(path):
        for d in dirs:
            out[os.path.relpath(os.path.join(root, d), path) + "/"] = "dir"
        for f in files:
            p = os.path.join(root, f)
            out[os.path.relpath(p, path)] = hashlib.sha256(Path(p).read_bytes()).hexdigest()
    return out


def make_session(path: Path, n_demos: int, **kw) -> TeachingSession:
    s = TeachingSession.create(
        path, ["pitcher", "mug"], BOUNDS, ["angle", "height"], **{**SETTINGS, **kw}
    )
    rng = np.random.default_rng(1)
    for i, c in enumerate(rng.uniform(0.1, 1.0, size=(n_demos, 2))):
        s.add(c, oracle(c, 20 + 7 * i, seed=i))
    return s


def reference_model(path: Path) -> tuple[BayesianProMP, np.ndarray, np.ndarray]:
    """BayesianProMP fitted to the demonstration files, read without the TeachingSession class."""
    files = sorted((path / "demos").glob("[0-9]*.npz"))
    data = [io.load_npz(f) for f in files]
    contexts = np.array([d["context"] for d in data])
    trajectories = promp.align_trajectories([d["trajectory"] for d in data], 30)
    model = BayesianProMP(
        n_basis=5, n_components=2, n_steps=30, context_bounds=BOUNDS, random_state=3
    ).fit(contexts, trajectories)
    return model, contexts, trajectories


def run_cli(capsys, *args) -> tuple[int, str, str]:
    rc = cli.main([str(a) for a in args])
    captured = capsys.readouterr()
    return rc, captured.out, captured.err


def run_process(env: dict, *args) -> subprocess.CompletedProcess:
    """The console script in a process of its own (``python -m bpromp_jax.cli``)."""
    command = [sys.executable, "-m", "bpromp_jax.cli", *map(str, args)]
    return subprocess.run(command, capture_output=True, text=True, env=env, timeout=120)


def write_csv(path: Path, tr: np.ndarray, header: str | None = "angle,height") -> Path:
    np.savetxt(path, tr, delimiter=",", header=header or "", comments="")
    return path


def assert_png(path: Path) -> None:
    data = path.read_bytes()
    assert data[:8] == PNG and len(data) > 5000, path


def test_scripted_session_through_the_console_script(tmp_path, capsys):
    s = tmp_path / "pouring"
    env = {**os.environ, "JAX_COMPILATION_CACHE_DIR": str(tmp_path / "jax-cache")}
    # a real process for init: the module entry point, exit status and output
    init = ["init", s, "--contexts", "pitcher", "mug", "--bounds", "0.1", "1", "0.1", "1"]
    init += ["--dims", "angle", "height", "--steps", "30", "--basis", "5", "--components", "2"]
    proc = run_process(env, *init, "--grid-size", 8, "--seed", 3)
    assert proc.returncode == 0, proc.stderr
    assert "created session" in proc.stdout
    assert TeachingSession.open(s).settings["estimator"]["n_steps"] == 30

    # two demonstrations of different lengths: CSV with a header (columns swapped), NPY
    demo0 = oracle([0.3, 0.7], 41, seed=0)
    write_csv(tmp_path / "d0.csv", demo0[:, ::-1], header="height,angle")
    np.save(tmp_path / "d1.npy", oracle([0.9, 0.2], 25, seed=1))
    assert run_cli(capsys, "add", s, tmp_path / "d0.csv", "--context", 0.3, 0.7)[0] == 0
    assert run_cli(capsys, "add", s, tmp_path / "d1.npy", "--context", 0.9, 0.2)[0] == 0
    np.testing.assert_array_equal(TeachingSession.open(s).demonstrations(raw=True)[1][0], demo0)

    rc, out, _ = run_cli(capsys, "next", s, "-q")
    assert rc == 0
    first = np.array(out.split(), dtype=float)
    assert first.shape == (2,) and np.all((first >= 0.1) & (first <= 1.0))
    model, _, _ = reference_model(s)
    grid = box_grid(np.array(BOUNDS), 8)
    np.testing.assert_allclose(first, model.next_context(grid=grid), atol=1e-6)
    assert_png(s / "figures" / "next_0002.png")

    # the demonstrator answers at the printed context (plain CSV columns)
    write_csv(tmp_path / "d2.csv", oracle(first, 33, seed=2), header=None)
    args = ["add", s, tmp_path / "d2.csv", "--context", *out.split()]
    assert run_cli(capsys, *args)[0] == 0
    rc, out, _ = run_cli(capsys, "next", s)
    assert rc == 0 and "next context: pitcher = " in out
    assert_png(s / "figures" / "next_0003.png")

    rc, out, _ = run_cli(capsys, "predict", s, "--context", 0.5, 0.5, "--out", tmp_path / "p.csv")
    assert rc == 0
    table = np.loadtxt(tmp_path / "p.csv", delimiter=",", skiprows=1)
    assert table.shape == (30, 7)
    assert_png(tmp_path / "p.png")

    # a bad demonstration in a real process: status 1, one line, no traceback, no change
    write_csv(tmp_path / "bad.csv", np.full((10, 2), np.nan))
    before = folder_digest(s)
    proc = run_process(env, "add", s, tmp_path / "bad.csv", "--context", 0.5, 0.5)
    assert proc.returncode == 1 and proc.stdout == ""
    assert len(proc.stderr.splitlines()) == 1 and "NaN" in proc.stderr, proc.stderr
    assert folder_digest(s) == before

    rc, out, _ = run_cli(capsys, "status", s, "--json")
    assert rc == 0
    status = json.loads(out)
    assert status["n_demonstrations"] == 3 and status["index_current"]
    assert [h["n_demonstrations"] for h in status["history"]] == [2, 3]
    assert status["history"][0]["next_context"] == first.tolist()
    model3, _, _ = reference_model(s)
    h = model3.epistemic_entropy(grid)
    np.testing.assert_allclose(status["mean_entropy"], h.mean(), rtol=1e-6)
    np.testing.assert_allclose(status["most_uncertain"], grid[np.argmax(h)])


@pytest.fixture(scope="module")
def fitted(tmp_path_factory) -> TeachingSession:
    return make_session(tmp_path_factory.mktemp("fitted") / "s", 4)


def test_next_equals_bayesian_promp_next_context(fitted):
    model, _, _ = reference_model(fitted.path)
    grid = fitted.grid()
    c = fitted.next()
    assert np.all((c >= 0.1) & (c <= 1.0))
    assert any(np.array_equal(c, g) for g in grid)  # a grid point, exactly
    np.testing.assert_allclose(c, model.next_context(grid=grid), atol=1e-6)
    c = fitted.next(method="continuous", n_starts=4)
    assert np.all((c >= 0.1) & (c <= 1.0))
    np.testing.assert_allclose(
        c, model.next_context(bounds=BOUNDS, n_starts=4, random_state=3), atol=1e-6
    )
    # one history entry per data state: the later next replaced the earlier one
    assert [h["method"] for h in fitted.history()] == ["continuous"]


def test_predict_csv_equals_predict_distribution(fitted, tmp_path, capsys):
    model, _, _ = reference_model(fitted.path)
    ref = model.predict_distribution([[0.4, 0.6]])
    pred = fitted.predict([0.4, 0.6])
    rc, out, err = run_cli(
        capsys, "predict", fitted.path, "--context", 0.4, 0.6, "--out", tmp_path / "pred.csv"
    )
    assert rc == 0 and "pred.csv" in out and "pred.png" in out, err
    np.testing.assert_array_equal(pred.mean, ref.mean[0])
    np.testing.assert_array_equal(pred.epistemic_std, ref.epistemic_std[0])
    table = np.loadtxt(tmp_path / "pred.csv", delimiter=",", skiprows=1)
    header = (tmp_path / "pred.csv").read_text().splitlines()[0].split(",")
    assert header[:4] == ["step", "angle", "angle_aleatoric_std", "angle_epistemic_std"]
    np.testing.assert_array_equal(table[:, 0], np.arange(30))
    for j in range(2):  # full precision: the numbers themselves
        np.testing.assert_array_equal(table[:, 1 + 3 * j], ref.mean[0, :, j])
        np.testing.assert_array_equal(table[:, 2 + 3 * j], ref.aleatoric_std[0, :, j])
        np.testing.assert_array_equal(table[:, 3 + 3 * j], ref.epistemic_std[0, :, j])
    assert_png(tmp_path / "pred.png")


def test_predict_follows_the_sessions_rule_and_takes_the_other(fitted, capsys):
    """The session's rule (the default, top_component) and --prediction mixture_mean: each is
    the estimator's rule, the other rule gets a file name of its own, and the cached model
    keeps the session's rule."""
    model, _, _ = reference_model(fitted.path)
    assert fitted.settings["estimator"]["prediction"] == "top_component"
    for rule in ("top_component", "mixture_mean"):
        ref = model.set_params(prediction=rule).predict_distribution([[0.4, 0.6]])
        pred = fitted.predict([0.4, 0.6], prediction=rule)
        np.testing.assert_array_equal(pred.mean, ref.mean[0])
        np.testing.assert_array_equal(pred.aleatoric_std, ref.aleatoric_std[0])
    own = fitted.predict([0.4, 0.6])
    np.testing.assert_array_equal(
        own.mean, fitted.predict([0.4, 0.6], prediction="top_component").mean
    )
    assert fitted.fit().prediction == "top_component"
    args = ["predict", fitted.path, "--context", 0.4, 0.6, "--no-plot"]
    assert run_cli(capsys, *args, "--prediction", "mixture_mean")[0] == 0
    assert run_cli(capsys, *args)[0] == 0
    mix = fitted.path / "predictions" / "predict_0.4_0.6_mixture_mean.csv"
    top = fitted.path / "predictions" / "predict_0.4_0.6.csv"
    np.testing.assert_array_equal(np.loadtxt(top, delimiter=",", skiprows=1)[:, 1], own.mean[:, 0])
    assert not np.array_equal(
        np.loadtxt(mix, delimiter=",", skiprows=1), np.loadtxt(top, delimiter=",", skiprows=1)
    )
    rc, _, err = run_cli(capsys, *args, "--prediction", "median")
    assert rc == 2 and "--prediction: invalid choice: 'median'" in err, err
    assert set(cli.PREDICTIONS) == set(predictive.PREDICTIONS)


def test_predict_never_overwrites_without_force(fitted, tmp_path, capsys):
    """An existing file is replaced only with --force; default names of different contexts
    differ (full precision)."""
    out = tmp_path / "teacher.csv"
    out.write_text("the teacher's recording")
    args = ["predict", fitted.path, "--context", 0.4, 0.6, "--out", out, "--no-plot"]
    rc, _, err = run_cli(capsys, *args)
    assert rc == 1 and "exists" in err and "--force" in err
    assert out.read_text() == "the teacher's recording"
    assert run_cli(capsys, *args, "--force")[0] == 0
    assert out.read_text().startswith("step,")
    for c in (0.5, 0.5000001):
        assert run_cli(capsys, "predict", fitted.path, "--context", c, 0.5, "--no-plot")[0] == 0
    names = sorted(p.name for p in (fitted.path / "predictions").glob("predict_0.5*_0.5.csv"))
    assert names == ["predict_0.5000001_0.5.csv", "predict_0.5_0.5.csv"]


def test_a_damaged_demonstration_is_named_and_can_be_removed(tmp_path, capsys):
    s = make_session(tmp_path / "s", 3)
    damaged = s.path / "demos" / "0001.npz"
    damaged.write_bytes(damaged.read_bytes()[:40])  # truncated
    rc, _, err = run_cli(capsys, "next", s.path, "--no-plot")
    assert rc == 1 and "0001.npz" in err and "remove" in err, err
    assert len(err.strip().splitlines()) == 1
    # status lists the healthy demonstrations beside the damaged one
    for damage in (b"", damaged.read_bytes()):  # zero bytes, truncated
        damaged.write_bytes(damage)
        rc, out, _ = run_cli(capsys, "status", s.path)
        assert rc == 0 and "2 demonstrations" in out
        assert "0001.npz" in out and f"bpromp-jax remove {s.path} 1" in out, out
        assert "readable demonstrations: 0, 2" in out
        st = TeachingSession.open(s.path).status()
        assert st["ids"] == [0, 2] and [d["id"] for d in st["damaged"]] == [1]
        assert st["mean_entropy"] is None
    assert run_cli(capsys, "remove", s.path, 1)[0] == 0
    assert TeachingSession.open(s.path).demonstration_ids() == [0, 2]
    rc, out, _ = run_cli(capsys, "status", s.path)
    assert rc == 0 and "damaged:" not in out and "mean epistemic entropy" in out


def test_a_demonstration_written_around_the_checks_is_listed_and_repairable(tmp_path, capsys):
    s = make_session(tmp_path / "s", 3)
    path = s.path / "demos" / "0002.npz"
    arrays = dict(np.load(path))
    arrays["trajectory"] = arrays["trajectory"] * 1e300  # beyond what `add` accepts
    np.savez(path, **arrays)
    rc, _, err = run_cli(capsys, "next", s.path, "--no-plot")
    assert rc == 1 and "0002.npz" in err and "beyond" in err, err
    rc, out, _ = run_cli(capsys, "status", s.path)
    assert rc == 0 and "0002.npz" in out and "readable demonstrations: 0, 1" in out
    assert run_cli(capsys, "remove", s.path, 2)[0] == 0
    assert run_cli(capsys, "next", s.path, "--no-plot")[0] == 0


def test_a_hand_edited_session_file_is_refused_in_one_line(tmp_path, capsys):
    s = make_session(tmp_path / "s", 0)
    settings = json.loads((s.path / "session.json").read_text())
    for edit, match in (
        (lambda d: d.pop("bounds"), "lacks the setting"),
        (lambda d: d["estimator"].update(bogus=1), "unknown estimator parameter"),
    ):
        d = json.loads(json.dumps(settings))
        edit(d)
        (s.path / "session.json").write_text(json.dumps(d))
        rc, _, err = run_cli(capsys, "status", s.path)
        assert rc == 1 and match in err and len(err.strip().splitlines()) == 1, err


class SimulatedCrash(BaseException):
    """A kill: not an Exception, so nothing on the way catches it."""


def test_a_crash_between_the_demonstration_and_the_index_loses_nothing(tmp_path, monkeypatch):
    s = make_session(tmp_path / "s", 2)
    index_before = (s.path / "index.json").read_bytes()
    save_json = io.save_json

    def crash_on_index(path, obj):
        if Path(path).name == "index.json":
            raise SimulatedCrash
        save_json(path, obj)

    monkeypatch.setattr(io, "save_json", crash_on_index)
    new = oracle([0.5, 0.5], 28, seed=9)
    with pytest.raises(SimulatedCrash):
        s.add([0.5, 0.5], new)
    monkeypatch.undo()
    assert (s.path / "index.json").read_bytes() == index_before  # the index is behind

    # an interrupted demonstration write leaves only a dot-temporary file (atomic_write)
    (s.path / "demos" / ".0003.npz.abc123.tmp").write_bytes(b"PK\x03\x04 half a zip")
    reopened = TeachingSession.open(s.path)
    contexts, trajectories = reopened.demonstrations(raw=True)
    assert len(reopened) == 3 and reopened.demonstration_ids() == [0, 1, 2]
    np.testing.assert_array_equal(contexts[2], [0.5, 0.5])
    np.testing.assert_array_equal(trajectories[2], new)
    assert not reopened.index_is_current() and not reopened.status()["index_current"]
    # the next add continues the numbering and repairs the index
    assert reopened.add([0.2, 0.2], oracle([0.2, 0.2], 30)) == 3
    index = io.load_json(s.path / "index.json")["demonstrations"]
    assert [e["id"] for e in index] == [0, 1, 2, 3] and reopened.index_is_current()


def test_a_crash_inside_the_demonstration_write_changes_nothing(tmp_path, monkeypatch):
    s = make_session(tmp_path / "s", 1)
    before = folder_digest(s.path)

    def crash(*args, **kwargs):
        raise SimulatedCrash

    monkeypatch.setattr(np, "savez_compressed", crash)
    with pytest.raises(SimulatedCrash):
        s.add([0.5, 0.5], oracle([0.5, 0.5], 28))
    assert folder_digest(s.path) == before


@pytest.fixture(scope="module")
def one_demo(tmp_path_factory) -> tuple[TeachingSession, Path]:
    """A session with one demonstration and the input files of the bad-input cases."""
    root = tmp_path_factory.mktemp("bad")
    s = make_session(root / "s", 1)
    make_session(root / "s3", 3)  # enough demonstrations to fit: the checks under test decide
    write_csv(root / "nan.csv", np.where(np.eye(10, 2) > 0, np.nan, 0.5))
    write_csv(root / "inf.csv", np.full((10, 2), np.inf))
    write_csv(root / "cols.csv", np.ones((10, 3)), header=None)
    write_csv(root / "short.csv", np.ones((1, 2)))
    write_csv(root / "header.csv", np.ones((10, 2)), header="angle,speed")
    write_csv(root / "good.csv", oracle([0.5, 0.5], 20))
    write_csv(root / "huge.csv", np.where(np.eye(10, 2) > 0, 1e15, 0.5))
    (root / "ragged.csv").write_text("1,2\n3\n")
    (root / "garbage.npy").write_bytes(b"not numpy")
    (root / "traj.txt").write_text("1,2\n")
    _, raw = s.demonstrations(raw=True)
    write_csv(root / "dup.csv", raw[0])
    return s, root


def _init(folder: str, *extra: str, bounds=("0", "1")) -> list[str]:
    return ["init", folder, "--contexts", "a", "--bounds", *bounds, "--dims", "x", *extra]


def _add(file: str, *context: str) -> list[str]:
    return ["add", "{s}", "{r}/" + file, "--context", *context]


PREDICT = ["predict", "{s}", "--context", "0.5", "0.5"]
PREDICT3 = ["predict", "{s3}", "--context", "0.5", "0.5"]
NEXT3 = ["next", "{s3}", "--method", "continuous"]

# case: (a phrase the one-line error must contain, the command line)
BAD_CLI = {
    "context outside the box": ("outside the box", _add("good.csv", "1.5", "0.5")),
    "context of the wrong dimension": ("must have 2 value", _add("good.csv", "0.5")),
    "context with NaN": ("NaN", _add("good.csv", "nan", "0.5")),
    "trajectory with NaN": ("NaN", _add("nan.csv", "0.5", "0.5")),
    "trajectory with inf": ("infinity", _add("inf.csv", "0.5", "0.5")),
    "trajectory with a huge value": ("exceeds", _add("huge.csv", "0.5", "0.5")),
    "wrong number of columns": ("must have 2 column", _add("cols.csv", "0.5", "0.5")),
    "too short": ("minimum of 2", _add("short.csv", "0.5", "0.5")),
    "header not the dimensions": ("must name the dimensions", _add("header.csv", "0.5", "0.5")),
    "ragged CSV": ("cannot parse", _add("ragged.csv", "0.5", "0.5")),
    "missing file": ("No such file", _add("missing.csv", "0.5", "0.5")),
    "not an NPY file": ("cannot read", _add("garbage.npy", "0.5", "0.5")),
    "unsupported file type": ("unsupported file type", _add("traj.txt", "0.5", "0.5")),
    "duplicate": ("already stored", _add("dup.csv", "{c0}", "{c1}")),
    "next with one demonstration": ("at least 2 demonstrations", ["next", "{s}"]),
    "predict with one demonstration": ("at least 2 demonstrations", PREDICT),
    "predict outside the box": ("outside the box", ["predict", "{s3}", "--context", "0.5", "-1"]),
    "predict into the session's own file": (
        "inside the session folder", [*PREDICT3, "--out", "{s3}/index.csv", "--force"]
    ),
    "predict into the session folder": (
        "inside the session folder", [*PREDICT3, "--out", "{s3}/notes.csv", "--force"]
    ),
    "predict with an unknown rule": ("invalid choice", [*PREDICT3, "--prediction", "median"]),
    "init with an unknown rule": ("invalid choice", _init("{r}/new5", "--prediction", "median")),
    "next with no starts": ("n_starts", [*NEXT3, "--starts", "0"]),
    "next with negative starts": ("n_starts", [*NEXT3, "--starts", "-3"]),
    "init over a session": ("not an empty folder", _init("{s}")),
    "init with bad bounds": ("lower < upper", _init("{r}/new", bounds=("1", "0"))),
    "init with a seed beyond 2^32": ("at most 2^32", _init("{r}/new2", "--seed", "4294967296")),
    "init with fewer steps than basis": ("below n_basis", _init("{r}/new3", "--steps", "10")),
    "init with a negative prior std": ("context_std", _init("{r}/new4", "--context-std", "-0.1")),
    "remove an unknown id": ("no demonstration 7", ["remove", "{s}", "7"]),
    "not a session": ("not a session folder", ["status", "{r}"]),
    "usage error": ("required: --context", ["add", "{s}", "{r}/good.csv"]),
}  # fmt: skip


@pytest.mark.parametrize("case", BAD_CLI)
def test_bad_input_is_rejected_in_one_line_and_changes_nothing(one_demo, case, capsys):
    s, root = one_demo
    c0, c1 = (repr(float(v)) for v in s.demonstrations()[0][0])
    phrase, template = BAD_CLI[case]
    args = [a.format(s=s.path, s3=root / "s3", r=root, c0=c0, c1=c1) for a in template]
    before = folder_digest(root)
    rc, _, err = run_cli(capsys, *args)
    assert rc != 0
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "error" in lines[0] and "Traceback" not in err, err
    assert phrase in lines[0], err
    assert folder_digest(root) == before


def test_bad_input_from_python_raises_value_error_and_changes_nothing(one_demo):
    s, root = one_demo
    before = folder_digest(root)
    c, tr = s.demonstrations(raw=True)
    good = oracle([0.5, 0.5], 20)
    s3 = TeachingSession.open(root / "s3")
    new = root / "n"
    bad = [
        ("outside the box", lambda: s.add([0.5, 1.01], good)),
        ("must have 2 value", lambda: s.add([0.5, 0.5, 0.5], good)),
        ("must have 2 value", lambda: s.add(0.5, good)),
        ("must have 2 column", lambda: s.add([0.5, 0.5], good[:, :1])),
        ("minimum of 2", lambda: s.add([0.5, 0.5], good[:1])),
        ("NaN", lambda: s.add([0.5, 0.5], np.where(good > 1, np.nan, good))),
        ("array of real numbers", lambda: s.add([0.5, 0.5], [[1, 2], [3]])),
        ("already stored", lambda: s.add(c[0], tr[0] + 1e-12)),  # a duplicate within the tolerance
        ("at least 2 demonstrations", lambda: s.next()),
        ("method must be", lambda: s3.next(method="bayesian")),
        ("outside the box", lambda: s3.predict([2.0, 0.5])),
        ("grid_size", lambda: s.status(grid_size=1)),
        ("not an empty folder", lambda: TeachingSession.create(s.path, ["a"], [[0, 1]], ["x"])),
        ("unique", lambda: TeachingSession.create(new, ["a", "a"], BOUNDS, ["x"])),
        ("n_steps", lambda: TeachingSession.create(new, ["a"], [[0, 1]], ["x"], n_steps=1)),
        ("bogus", lambda: TeachingSession.create(new, ["a"], [[0, 1]], ["x"], bogus=1)),
        ("not a session folder", lambda: TeachingSession.open(root)),
    ]
    # estimator parameters out of range are refused when the session is created, not at the
    # first fit
    for name, value in [
        ("prediction", "median"),
        ("alpha", 2.0),
        ("max_iter", -1),
        ("tol", -1.0),
        ("init_params", "nope"),
    ]:
        bad.append(
            (
                name,
                lambda kw={name: value}: TeachingSession.create(new, ["a"], [[0, 1]], ["x"], **kw),
            )
        )
    for i, (phrase, call) in enumerate(bad):
        with pytest.raises(ValueError, match=phrase):
            call()
        assert folder_digest(root) == before, i
    # with allow_duplicate the same demonstration goes in (documented choice); removed again,
    # since the fixture's session keeps one demonstration for the other cases
    assert s.add(c[0], tr[0], allow_duplicate=True) == 1
    s.remove(1)
    assert len(s) == 1


def test_demonstrations_are_aligned_by_linear_interpolation(tmp_path):
    # n_steps None: the longest (at least n_basis samples without a ridge)
    s = TeachingSession.create(tmp_path / "s", ["c"], [[0.0, 1.0]], ["x"], n_basis=5)
    s.add(0.2, np.linspace(0, 1, 5))
    s.add([0.7], np.linspace(0, 2, 9)[:, None])
    contexts, trajectories = s.demonstrations()
    assert contexts.shape == (2, 1) and trajectories.shape == (2, 9, 1)
    np.testing.assert_allclose(trajectories[:, :, 0], [np.linspace(0, 1, 9), np.linspace(0, 2, 9)])
    assert s.demonstration_ids() == [0, 1]


def test_load_trajectory_file_reads_csv_and_npy(tmp_path):
    tr = np.arange(12.0).reshape(6, 2)
    dims = ["angle", "height"]
    read = load_trajectory_file
    np.testing.assert_array_equal(read(write_csv(tmp_path / "a.csv", tr), dims), tr)
    swapped = write_csv(tmp_path / "b.csv", tr[:, ::-1], header='"height","angle"')
    np.testing.assert_array_equal(read(swapped, dims), tr)
    np.testing.assert_array_equal(read(write_csv(tmp_path / "c.csv", tr, None), dims), tr)
    np.save(tmp_path / "d.npy", tr)
    np.testing.assert_array_equal(read(tmp_path / "d.npy", dims), tr)


def test_pictures_for_one_and_three_contexts(tmp_path):
    """The 1-D curve and the >2-D slices (the 2-D map is drawn by the session tests)."""
    for names in (["c"], ["a", "b", "c"]):
        dc = len(names)
        s = TeachingSession.create(
            tmp_path / f"s{dc}", names, [[0.0, 1.0]] * dc, ["x"], grid_size=6
        )
        grid = s.grid()
        demos = np.full((2, dc), 0.3)
        fake = SimpleNamespace(
            contexts_=demos, epistemic_entropy=lambda c: -np.sum((c - 0.8) ** 2, axis=1)
        )
        fig = plotting.plot_next_request(
            fake, grid, fake.epistemic_entropy(grid), grid[-1], s.bounds, s.context_names
        )
        for j, ax in enumerate(fig.axes):  # each panel spans its own axis of the box
            np.testing.assert_allclose(np.sort(ax.lines[0].get_xdata()), np.linspace(0, 1, 6))
            assert ax.get_xlabel() == names[j]
        plotting.save_figure(fig, tmp_path / f"next{dc}", formats=("png",))
        assert_png(tmp_path / f"next{dc}.png")


def test_example_script_runs(tmp_path, capsys):
    from examples import session_script

    entropies = session_script.main(
        tmp_path / "example", n_rounds=2, n_steps=30, n_basis=5, n_components=2, grid_size=8
    )
    assert len(entropies) == 2 and all(np.isfinite(entropies))
    assert "round 2: 3 demonstrations" in capsys.readouterr().out
    assert len(TeachingSession.open(tmp_path / "example")) == 4
    assert_png(tmp_path / "example" / "figures" / "next_0003.png")


def test_files_as_spreadsheets_and_hands_write_them(tmp_path, capsys):
    """A UTF-8 BOM (spreadsheet CSVs) is accepted; a complex .npy is refused; a NaN in a CSV is
    reported with the file's name; a file name `add` never writes (00001.npz) is no
    demonstration."""
    s = make_session(tmp_path / "s", 2)
    tr = oracle([0.5, 0.5], 25, seed=5)
    bom = write_csv(tmp_path / "bom.csv", tr)
    bom.write_bytes(b"\xef\xbb\xbf" + bom.read_bytes())
    assert run_cli(capsys, "add", s.path, bom, "--context", 0.5, 0.5)[0] == 0
    np.testing.assert_allclose(s.demonstrations(raw=True)[1][-1], tr, rtol=1e-12)
    np.save(tmp_path / "complex.npy", tr + 1j)
    rc, _, err = run_cli(capsys, "add", s.path, tmp_path / "complex.npy", "--context", 0.4, 0.4)
    assert rc == 1 and "complex" in err and "complex.npy" in err, err
    bad = tr.copy()
    bad[3, 1] = np.nan
    nan_csv = write_csv(tmp_path / "nan.csv", bad)
    rc, _, err = run_cli(capsys, "add", s.path, nan_csv, "--context", 0.4, 0.4)
    assert rc == 1 and "nan.csv" in err and "NaN" in err, err
    assert len(s) == 3
    (s.path / "demos" / "00001.npz").write_bytes((s.path / "demos" / "0001.npz").read_bytes())
    assert len(s) == 3 and s.demonstration_ids() == [0, 1, 2]


def test_an_atomic_write_flushes_the_folder_after_the_rename(tmp_path, monkeypatch):
    """The renamed file's folder entry is fsynced after os.replace (a power loss after an
    acknowledged write keeps it)."""
    events = []
    replace, fsync = os.replace, os.fsync

    def record_replace(src, dst):
        events.append(("replace", Path(dst).name))
        replace(src, dst)

    def record_fsync(fd):
        events.append(("fsync", "folder" if os.path.isdir(f"/proc/self/fd/{fd}") else "file"))
        fsync(fd)

    monkeypatch.setattr(os, "replace", record_replace)
    monkeypatch.setattr(os, "fsync", record_fsync)
    io.save_json(tmp_path / "x.json", {"a": 1})
    assert events == [("fsync", "file"), ("replace", "x.json"), ("fsync", "folder")], events
    assert json.loads((tmp_path / "x.json").read_text()) == {"a": 1}


def test_next_count_prints_a_round_of_distinct_contexts(tmp_path, capsys):
    s = make_session(tmp_path / "s", 4)
    rc, out, _ = run_cli(capsys, "next", s.path, "--count", 3, "--no-plot", "-q")
    assert rc == 0, out
    rows = [tuple(map(float, line.split())) for line in out.strip().splitlines()]
    assert len(rows) == 3 and len(set(rows)) == 3
    assert all(s.check_context(r) is not None for r in rows)
    entry = s.history()[-1]
    assert [tuple(c) for c in entry["next_contexts"]] == rows
    assert tuple(entry["next_context"]) == rows[0]
    again = TeachingSession.open(s.path).next(count=3)  # the same round again
    np.testing.assert_array_equal(again, np.asarray(rows))
    assert np.all(np.isin(np.asarray(rows), s.grid()))  # grid points, not rounded copies
    rc, _, err = run_cli(capsys, "next", s.path, "--count", 0, "--no-plot")
    assert rc == 1 and "count" in err and len(err.strip().splitlines()) == 1
    # in the box: q contexts inside it, the first the single continuous request
    rc, out, _ = run_cli(
        capsys,
        "next",
        s.path,
        "--count",
        3,
        "--method",
        "continuous",
        "--starts",
        4,
        "--no-plot",
        "-q",
    )
    assert rc == 0, out
    box = np.array([[float(v) for v in line.split()] for line in out.strip().splitlines()])
    lo, hi = np.asarray(BOUNDS, float).reshape(-1, 2).T
    assert box.shape == (3, 2) and np.all((box >= lo) & (box <= hi)), box
    again = TeachingSession.open(s.path).next(method="continuous", n_starts=4, count=3)
    np.testing.assert_allclose(again, box, rtol=1e-6)  # the same round again


def test_add_refuses_what_is_not_real_numbers(tmp_path):
    """Complex, boolean and string contexts or trajectories are refused, naming the problem,
    before anything is written (NumPy would cast them: complex to its real part)."""
    s = TeachingSession.create(tmp_path / "s", ["pitcher", "mug"], BOUNDS, ["angle", "height"])
    good = np.zeros((10, 2))
    before = folder_digest(s.path)
    for context, trajectory, match in (
        ([0.5, 0.5j], good, "the context must hold real numbers, got complex numbers"),
        ([True, False], good, "the context must hold real numbers, got booleans"),
        (["0.5", "0.5"], good, "the context must hold real numbers, got strings"),
        ([0.5, 0.5], good + 1j, "the trajectory must hold real numbers, got complex numbers"),
        ([0.5, 0.5], good > 0, "the trajectory must hold real numbers, got booleans"),
        ([0.5, 0.5], good.astype(str), "the trajectory must hold real numbers, got strings"),
    ):
        with pytest.raises(ValueError, match=match):
            s.add(context, trajectory)
    assert folder_digest(s.path) == before


def test_negative_contexts_in_scientific_notation_are_values(tmp_path, capsys):
    """`add ... --context $(bpromp-jax next SESSION -q)` works when a context prints as a small
    negative number in scientific notation (argparse alone takes "-1e-05" for an option)."""
    path = tmp_path / "s"
    code, _, err = run_cli(
        capsys, "init", str(path), "--contexts", "a", "b", "--bounds", "-1", "1", "-1", "1",
        "--dims", "x", "--basis", "10",
    )  # fmt: skip
    assert code == 0, err
    demo = tmp_path / "d.csv"
    np.savetxt(demo, np.linspace(0.0, 1.0, 12)[:, None], delimiter=",")
    code, _, err = run_cli(capsys, "add", str(path), str(demo), "--context", "-1e-05", "-2.5E-1")
    assert code == 0, err
    np.testing.assert_array_equal(
        TeachingSession.open(path).demonstrations()[0][0], [-1e-05, -0.25]
    )


def test_add_writes_nothing_while_the_session_holds_a_damaged_file(tmp_path, capsys):
    """The session's health is checked before the first write: a damaged file stops `add`
    (with or without --allow-duplicate) and the new demonstration is not stored."""
    s = make_session(tmp_path / "s", 2)
    damaged = s.path / "demos" / "0001.npz"
    damaged.write_bytes(damaged.read_bytes()[:40])
    demo = write_csv(tmp_path / "d.csv", oracle([0.5, 0.5], 20))
    before = folder_digest(s.path)
    for extra in ([], ["--allow-duplicate"]):
        rc, _, err = run_cli(capsys, "add", s.path, demo, "--context", 0.5, 0.5, *extra)
        assert rc == 1 and "0001.npz" in err and len(err.strip().splitlines()) == 1, err
        assert folder_digest(s.path) == before
    with pytest.raises(ValueError, match="demonstration 1 "):
        s.add([0.5, 0.5], oracle([0.5, 0.5], 20), allow_duplicate=True)
    assert folder_digest(s.path) == before


def test_bounds_beyond_the_value_limit_are_refused_by_init_and_open(tmp_path, capsys):
    """A box `add` would accept contexts from but the loader would flag (|value| > 1e8) is
    refused when the session is created, and in a hand-edited session.json."""
    rc, _, err = run_cli(capsys, *_init(str(tmp_path / "w"), bounds=("0", "1e9")))
    assert rc == 1 and "1e+08" in err and len(err.strip().splitlines()) == 1, err
    assert not (tmp_path / "w").exists()
    with pytest.raises(ValueError, match="bounds"):
        TeachingSession.create(tmp_path / "w", ["a"], [[-2e8, 0]], ["x"])
    s = TeachingSession.create(tmp_path / "w", ["a"], [[0, 1]], ["x"])
    settings = json.loads((s.path / "session.json").read_text())
    settings["bounds"] = [[0, 1e9]]
    (s.path / "session.json").write_text(json.dumps(settings))
    demo = tmp_path / "d.csv"
    np.savetxt(demo, np.linspace(0.0, 1.0, 7)[:, None], delimiter=",")
    rc, _, err = run_cli(capsys, "add", s.path, demo, "--context", "2e8")
    assert rc == 1 and "session.json" in err and "bounds" in err, err
    assert not any((s.path / "demos").iterdir())


def test_add_leaves_the_session_as_it_was_when_the_index_cannot_be_written(
    tmp_path, capsys, monkeypatch
):
    """A failed index write removes the demonstration file `add` wrote: retrying stores it
    once."""
    s = make_session(tmp_path / "s", 2)
    (s.path / "index.json").unlink()
    (s.path / "index.json").mkdir()  # os.replace cannot put a file there
    demo = write_csv(tmp_path / "d.csv", oracle([0.5, 0.5], 20))
    before = folder_digest(s.path)
    rc, _, err = run_cli(capsys, "add", s.path, demo, "--context", 0.5, 0.5)
    assert rc == 1 and "index.json" in err and len(err.strip().splitlines()) == 1, err
    assert folder_digest(s.path) == before
    (s.path / "index.json").rmdir()
    save_json = io.save_json

    def refuse_index(path, obj):
        if Path(path).name == "index.json":
            raise OSError(28, "No space left on device")
        save_json(path, obj)

    monkeypatch.setattr(io, "save_json", refuse_index)
    before = folder_digest(s.path)
    with pytest.raises(OSError, match="No space"):
        s.add([0.5, 0.5], oracle([0.5, 0.5], 20))
    assert folder_digest(s.path) == before
    monkeypatch.undo()
    assert run_cli(capsys, "add", s.path, demo, "--context", 0.5, 0.5)[0] == 0
    assert s.demonstration_ids() == [0, 1, 2] and s.index_is_current()


def test_damaged_demonstrations_are_named_by_id_and_file(tmp_path, capsys):
    """A demonstration of one sample or with a context outside the box, written around `add`,
    is listed as damaged under its id (not its row), and so is every message's demonstration."""
    s = make_session(tmp_path / "s", 4)
    s.remove(1)  # ids 0, 2, 3: id 3 is row 2
    path = s.path / "demos" / "0003.npz"
    arrays = dict(np.load(path))
    np.savez(path, **{**arrays, "trajectory": arrays["trajectory"][:1]})
    st = TeachingSession.open(s.path).status()
    assert st["ids"] == [0, 2] and [d["id"] for d in st["damaged"]] == [3], st
    assert "demonstration 3 " in st["damaged"][0]["reason"]
    assert "0003.npz" in st["damaged"][0]["reason"]
    rc, _, err = run_cli(capsys, "next", s.path, "--no-plot")
    assert rc == 1 and "demonstration 3 " in err and "remove" in err, err
    np.savez(path, **{**arrays, "context": np.array([5.0, 0.5])})
    st = TeachingSession.open(s.path).status()
    assert [d["id"] for d in st["damaged"]] == [3] and "outside the box" in str(st["damaged"])
    s.remove(3)
    c, tr = s.demonstrations(raw=True)
    with pytest.raises(ValueError, match=r"demonstration 2 \(.*0002\.npz\)"):
        s.add(c[1], tr[1])  # a duplicate: named by id and file


def test_next_checks_history_before_writing(tmp_path):
    """A corrupt history.json, or one holding something other than a list, stops `next`
    before the figure is written, naming the file."""
    s = make_session(tmp_path / "s", 3)
    for text, match in (("{not json", "cannot read"), ('{"a": 1}', "list"), ("[1]", "list")):
        (s.path / "history.json").write_text(text)
        before = folder_digest(s.path)
        with pytest.raises(ValueError, match=match) as err:
            s.next()
        assert "history.json" in str(err.value)
        assert folder_digest(s.path) == before
        with pytest.raises(ValueError, match=r"history\.json"):
            s.status()
    # the console script: a figures/ that cannot be made stops `next` before history.json
    (s.path / "history.json").write_text("[]")
    (s.path / "figures").write_text("not a folder")
    assert cli.main(["next", str(s.path)]) == 1
    assert json.loads((s.path / "history.json").read_text()) == []


def test_a_csv_header_is_recognised_by_the_dimension_names(tmp_path):
    """Numeric dimension names: a first row naming them is a header (not one more sample);
    other numbers are data."""
    f = tmp_path / "d.csv"
    f.write_text("2,1\n0.1,0.2\n0.3,0.4\n")
    np.testing.assert_array_equal(load_trajectory_file(f, ["1", "2"]), [[0.2, 0.1], [0.4, 0.3]])
    f.write_text("3,4\n0.1,0.2\n")
    np.testing.assert_array_equal(load_trajectory_file(f, ["1", "2"]), [[3, 4], [0.1, 0.2]])
    f.write_text("angle,speed\n0.1,0.2\n")
    with pytest.raises(ValueError, match="must name the dimensions"):
        load_trajectory_file(f, ["angle", "height"])
    f.write_text('"height", angle\n0.1,0.2\n')
    np.testing.assert_array_equal(load_trajectory_file(f, ["angle", "height"]), [[0.2, 0.1]])


def test_hand_edited_settings_are_refused_naming_the_file_and_the_key(tmp_path, capsys):
    s = make_session(tmp_path / "s", 0)
    settings = json.loads((s.path / "session.json").read_text())
    estimator = settings["estimator"]
    for key, value, match in (
        ("version", "2", "version must be an integer, got '2'"),
        ("version", 3, "format version 3"),
        ("n_steps", "abc", "n_steps must be an integer"),
        ("n_steps", 3, "below n_basis"),
        ("min_samples", 0, "min_samples must be an integer >= 2"),
        ("n_basis", 0.5, "n_basis"),
        ("seed", -1, "seed"),
        ("grid_size", 1, "grid_size"),
        ("context_std", 0, "context_std"),
        ("max_iter", True, "max_iter must not be a boolean"),
        ("prediction", "median", "prediction"),
        ("strategy", "no_such_rule", "no_such_rule"),
        ("dim_names", ["angle\nx", "height"], "dimension names"),
        ("dim_names", ["angle", 7], "dimension names"),
        ("context_names", ["pitcher", "mug,cup"], "context names"),
        ("context_names", [" pitcher", "mug"], "context names"),
    ):
        edited = (
            {**settings, "estimator": {**estimator, key: value}}
            if key in estimator
            else {**settings, key: value}
        )
        (s.path / "session.json").write_text(json.dumps(edited))
        with pytest.raises(ValueError, match=match) as err:
            TeachingSession.open(s.path)
        assert "session.json" in str(err.value), err.value
        rc, _, err = run_cli(capsys, "status", s.path)
        assert rc == 1 and "session.json" in err and len(err.strip().splitlines()) == 1, err
    (s.path / "session.json").write_text(json.dumps({**settings, "n_basis": 5}))  # version 1's
    with pytest.raises(ValueError, match=r"session\.json: holds unknown setting.*n_basis"):
        TeachingSession.open(s.path)
    (s.path / "session.json").write_text(json.dumps({**settings, "estimator": [1]}))
    with pytest.raises(ValueError, match="estimator must be an object"):
        TeachingSession.open(s.path)
    for names in (["a\nb"], ["a\rb"], ['a"b'], ["a\tb"]):
        with pytest.raises(ValueError, match="names"):
            TeachingSession.create(tmp_path / "n", ["c"], [[0, 1]], names)
        with pytest.raises(ValueError, match="names"):
            TeachingSession.create(tmp_path / "n", names, [[0, 1]], ["x"])
    assert not (tmp_path / "n").exists()


def test_an_atomic_write_honours_the_umask(tmp_path):
    old = os.umask(0o077)
    try:
        io.save_json(tmp_path / "private.json", [])
        os.umask(0o002)
        io.save_json(tmp_path / "group.json", [])
    finally:
        os.umask(old)
    assert (tmp_path / "private.json").stat().st_mode & 0o777 == 0o600
    assert (tmp_path / "group.json").stat().st_mode & 0o777 == 0o664


def test_an_atomic_write_removes_stale_temporary_files_of_its_target(tmp_path):
    """Temporary files a killed write left beside the target (older than a minute) go with the
    next write of that target; a fresh one (another writer's) and other targets' stay."""
    stale, fresh = tmp_path / ".x.json.abcd1234.tmp", tmp_path / ".x.json.efgh5678.tmp"
    other = tmp_path / ".y.json.abcd1234.tmp"
    longer = tmp_path / ".x.json.z.abcd1234.tmp"  # the target x.json.z's
    for p in (stale, fresh, other, longer):
        p.write_text("half")
    old = os.stat(stale).st_mtime - 3600
    for p in (stale, other, longer):
        os.utime(p, (old, old))
    io.save_json(tmp_path / "x.json", {"a": 1})
    left = sorted(p.name for p in tmp_path.iterdir())
    assert left == sorted([fresh.name, other.name, longer.name, "x.json"]), left


def test_a_failed_init_takes_back_what_it_wrote(tmp_path, monkeypatch):
    save_json = io.save_json

    def refuse_settings(path, obj):
        if Path(path).name == "session.json":
            raise OSError(28, "No space left on device")
        save_json(path, obj)

    monkeypatch.setattr(io, "save_json", refuse_settings)
    with pytest.raises(OSError, match="No space"):
        TeachingSession.create(tmp_path / "a" / "s", ["c"], [[0, 1]], ["x"])
    (tmp_path / "e").mkdir()
    with pytest.raises(OSError, match="No space"):
        TeachingSession.create(tmp_path / "e", ["c"], [[0, 1]], ["x"])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["e"] and not any(
        (tmp_path / "e").iterdir()
    )


def assert_one_line_error(rc: int, err: str, *phrases: str) -> None:
    """A refusal of the console script: status 1, one line on stderr holding ``phrases``."""
    lines = err.strip().splitlines()
    assert rc == 1 and len(lines) == 1 and "Traceback" not in err, err
    for phrase in phrases:
        assert phrase in lines[0], err


def test_add_refuses_what_is_not_a_regular_file_before_opening_it(tmp_path, capsys):
    """A named pipe (which would block the open), a link to an endless device (which would be
    read until memory runs out) and a folder are refused, naming the file; nothing is written."""
    import threading

    s = make_session(tmp_path / "s", 0)
    fifo = tmp_path / "pipe.csv"
    os.mkfifo(fifo)
    zero = tmp_path / "zero.csv"
    zero.symlink_to("/dev/zero")
    folder = tmp_path / "folder.csv"
    folder.mkdir()
    before = folder_digest(s.path)
    for path, kind in ((fifo, "named pipe"), (zero, "character device"), (folder, "a folder")):
        result = {}

        def add(path=path, result=result):
            result["out"] = run_cli(capsys, "add", s.path, path, "--context", 0.5, 0.5)

        worker = threading.Thread(target=add, daemon=True)
        worker.start()
        worker.join(30)
        if worker.is_alive():  # blocked in the open of the pipe: give it a writer and fail
            os.close(os.open(fifo, os.O_WRONLY | os.O_NONBLOCK))
            worker.join(30)
            pytest.fail(f"add of {path} did not return")
        rc, _, err = result["out"]
        assert_one_line_error(rc, err, str(path), kind, "not a regular file")
        assert folder_digest(s.path) == before
        with pytest.raises(ValueError, match="not a regular file"):
            load_trajectory_file(path, s.dim_names)
    # a link to a regular file is read as that file
    link = tmp_path / "link.csv"
    link.symlink_to(write_csv(tmp_path / "good.csv", oracle([0.5, 0.5], 20)))
    assert load_trajectory_file(link, s.dim_names).shape == (20, 2)


def test_add_refuses_a_file_beyond_the_size_limit(tmp_path, capsys):
    """A file larger than MAX_FILE_BYTES (here a sparse one) is refused before it is read,
    naming the file, its size and the limit."""
    from bpromp_jax import trajectory_files

    s = make_session(tmp_path / "s", 0)
    limit = 256 * 2**20
    big = tmp_path / "big.npy"
    with open(big, "wb") as f:
        f.write(b"\x93NUMPY")
        f.truncate(limit + 1)  # sparse: no disk space
    before = folder_digest(s.path)
    rc, _, err = run_cli(capsys, "add", s.path, big, "--context", 0.5, 0.5)
    assert_one_line_error(rc, err, str(big), str(limit + 1), "256 MiB")
    assert folder_digest(s.path) == before
    assert trajectory_files.MAX_FILE_BYTES == limit  # the limit docs/session.md states


def test_a_damaged_or_mislabelled_npy_file_is_named_in_one_line(tmp_path, capsys):
    """An empty .npy, an .npz archive renamed .npy and a truncated .npy each give one line
    naming the file (no traceback), and nothing is written."""
    s = make_session(tmp_path / "s", 0)
    empty = tmp_path / "empty.npy"
    empty.write_bytes(b"")
    npz = tmp_path / "archive.npy"
    np.savez(tmp_path / "archive.npz", trajectory=oracle([0.5, 0.5], 20))
    (tmp_path / "archive.npz").rename(npz)
    truncated = tmp_path / "truncated.npy"
    np.save(truncated, oracle([0.5, 0.5], 20))
    truncated.write_bytes(truncated.read_bytes()[:-17])
    before = folder_digest(s.path)
    for path, phrase in ((empty, "empty"), (npz, "NPZ archive"), (truncated, "damaged NPY")):
        rc, _, err = run_cli(capsys, "add", s.path, path, "--context", 0.5, 0.5)
        assert_one_line_error(rc, err, f"cannot read {path}", phrase)
        assert folder_digest(s.path) == before
        with pytest.raises(ValueError, match=phrase):
            load_trajectory_file(path, s.dim_names)


def test_grid_and_steps_beyond_their_limits_are_refused_naming_the_option(tmp_path, capsys):
    """`next` / `status --grid-size 100000` (1e10 points in 2-D), `init --steps 1000000` and
    such values in a hand-edited session.json are refused in one line naming the option and
    the limit, before anything is allocated or written."""
    s = make_session(tmp_path / "s", 3)
    before = folder_digest(s.path)
    for command in (["status", s.path], ["next", s.path, "--no-plot"]):
        rc, _, err = run_cli(capsys, *command, "--grid-size", 100000)
        assert_one_line_error(rc, err, "--grid-size", "1e+06", "--grid-size 1000 or fewer")
        assert folder_digest(s.path) == before
    with pytest.raises(ValueError, match="MAX_GRID_POINTS"):
        s.grid(1001)
    assert len(s.grid(1000)) == 10**6  # the limit itself is allowed
    for option, value in (("--steps", "1000000"), ("--grid-size", "1000001")):
        rc, _, err = run_cli(capsys, *_init(str(tmp_path / "new"), option, value))
        assert_one_line_error(rc, err, option, "limit")
        assert not (tmp_path / "new").exists()
    settings = json.loads((s.path / "session.json").read_text())
    for key, value, phrase in (("n_steps", 10**7, "MAX_STEPS"), ("grid_size", 10**5, "MAX_GRID")):
        edited = json.loads(json.dumps(settings))
        (edited["estimator"] if key in edited["estimator"] else edited)[key] = value
        (s.path / "session.json").write_text(json.dumps(edited))
        with pytest.raises(ValueError, match=phrase) as raised:
            TeachingSession.open(s.path)
        assert "session.json" in str(raised.value) and key in str(raised.value)
    (s.path / "session.json").write_text(json.dumps(settings))
    # without --steps a demonstration longer than MAX_STEPS would set T beyond it
    s0 = TeachingSession.create(tmp_path / "s0", ["c"], [[0.0, 1.0]], ["x"])
    with pytest.raises(ValueError, match="MAX_STEPS"):
        s0.add(0.5, np.zeros(session_module.MAX_STEPS + 1))
    assert len(s0) == 0


def test_init_ridge_is_stored_and_fits_fewer_steps_than_basis_functions(tmp_path, capsys):
    """`init --ridge R` stores R among the estimator's parameters, so the advice "pass ridge >
    0" can be followed: demonstrations of fewer samples than basis functions are then fitted."""
    path = tmp_path / "s"
    rc, _, err = run_cli(
        capsys, "init", path, "--contexts", "pitcher", "mug", "--bounds", 0.1, 1, 0.1, 1,
        "--dims", "angle", "height", "--basis", 5, "--components", 2, "--grid-size", 8,
        "--seed", 3, "--ridge", 0.001,
    )  # fmt: skip
    assert rc == 0, err
    s = TeachingSession.open(path)
    assert s.settings["estimator"]["ridge"] == 0.001 and s.ridge == 0.001
    assert s.estimator().ridge == 0.001
    for i, c in enumerate([[0.2, 0.3], [0.8, 0.5], [0.5, 0.9]]):
        s.add(c, oracle(c, 4, seed=i))  # 4 samples < 5 basis functions
    assert s.status()["mean_entropy"] is not None
    for bad in ("-1", "nan", "inf", "x"):
        rc, _, err = run_cli(capsys, *_init(str(tmp_path / "n"), "--ridge", bad))
        assert rc == 2 and "--ridge" in err and not (tmp_path / "n").exists(), err
    # with a ridge, --steps below --basis is allowed
    rc, _, err = run_cli(capsys, *_init(str(tmp_path / "t"), "--steps", 4, "--ridge", 0.1))
    assert rc == 0, err
    with pytest.raises(ValueError, match="ridge"):
        TeachingSession.create(tmp_path / "b", ["c"], [[0, 1]], ["x"], ridge=True)


def test_add_refuses_demonstrations_too_short_for_the_basis_without_ridge(tmp_path, capsys):
    """Without --steps and --ridge, a demonstration that would leave the session's longest
    one shorter than the basis is refused at `add`, naming the counts and the way out; a
    shorter one beside a long one is aligned up and accepted. If the long one is removed the
    fit says the same."""
    s = TeachingSession.create(tmp_path / "s", ["c"], [[0.0, 1.0]], ["x"], n_basis=20)
    short = write_csv(tmp_path / "short.csv", np.linspace(0, 1, 10)[:, None], header=None)
    before = folder_digest(s.path)
    rc, _, err = run_cli(capsys, "add", s.path, short, "--context", 0.5)
    assert_one_line_error(rc, err, str(short), "10 samples", "20 basis functions", "--steps")
    assert "--ridge" in err
    assert folder_digest(s.path) == before
    with pytest.raises(ValueError, match="20 basis functions"):
        s.add(0.5, np.linspace(0, 1, 19))
    s.add(0.1, np.linspace(0, 1, 20))
    s.add(0.5, np.linspace(0, 1, 10))  # aligned to the longest, 20 samples
    s.add(0.9, np.linspace(0, 2, 12))
    s.remove(0)
    with pytest.raises(ValueError, match=r"longest demonstration has 12 samples.*--ridge"):
        s.fit()
    with pytest.raises(ValueError, match="12 samples"):
        s.status()
    # with --steps the demonstrations are aligned to T >= n_basis: any length is accepted
    fixed = TeachingSession.create(tmp_path / "f", ["c"], [[0.0, 1.0]], ["x"], n_steps=20)
    fixed.add(0.5, np.linspace(0, 1, 3))


def test_a_session_keeps_its_fitted_model_until_the_demonstrations_change(tmp_path, monkeypatch):
    """The fitted model is kept in the folder (model.npz, keyed by the release, the settings,
    the seed and the demonstrations): a later session object (another process) loads it and
    fits nothing; after `add` it refits once; a damaged file is refitted and replaced."""
    s = make_session(tmp_path / "s", 4)
    first = s.fit()
    assert (s.path / session_module.MODEL_FILE).is_file()
    fits = []
    original = BayesianProMP.fit

    def counting(self, *args, **kwargs):
        fits.append(1)
        return original(self, *args, **kwargs)

    monkeypatch.setattr(BayesianProMP, "fit", counting)
    again = TeachingSession.open(s.path).fit()
    grid = s.grid()
    np.testing.assert_array_equal(again.epistemic_entropy(grid), first.epistemic_entropy(grid))
    assert fits == []
    reopened = TeachingSession.open(s.path)
    reopened.add([0.5, 0.5], oracle([0.5, 0.5], 25, seed=9))
    reopened.fit()
    TeachingSession.open(s.path).fit()
    TeachingSession.open(s.path).fit(seed=7)  # another seed: another model
    assert fits == [1, 1]
    (s.path / session_module.MODEL_FILE).write_bytes(b"damaged")
    TeachingSession.open(s.path).fit(seed=7)
    assert fits == [1, 1, 1]
    TeachingSession.open(s.path).fit(seed=7)
    assert fits == [1, 1, 1]


def test_the_estimator_settings_are_the_estimators_own(tmp_path, capsys):
    """session.json stores every BayesianProMP parameter but the box and the seed (the
    estimator's defaults where none was given), and each option of `init` that sets one names
    a parameter of the estimator."""
    path = tmp_path / "s"
    rc, _, err = run_cli(capsys, *_init(str(path), "--basis", "7", "--ridge", "0.01"))
    assert rc == 0, err
    stored = json.loads((path / "session.json").read_text())["estimator"]
    params = BayesianProMP().get_params()
    assert set(stored) == set(params) - {"context_bounds", "random_state"}
    assert stored == {**{k: params[k] for k in stored}, "n_basis": 7, "ridge": 0.01}
    assert {option[1] for option in cli._ESTIMATOR_OPTIONS} <= set(stored)
    got = TeachingSession.open(path).estimator(seed=5).get_params()
    assert got["n_basis"] == 7 and got["random_state"] == 5
    np.testing.assert_array_equal(got["context_bounds"], [[0.0, 1.0]])


def test_a_version_1_session_file_opens_with_its_estimator(tmp_path):
    """A session.json of format version 1 (five estimator parameters beside the session's
    settings, the others in estimator_params) opens with the same estimator; the file is not
    rewritten."""
    s = TeachingSession.create(tmp_path / "s", ["pitcher", "mug"], BOUNDS, ["angle", "height"])
    v1 = {
        "format": "bpromp-jax-session",
        "version": 1,
        "created": "2026-01-01T00:00:00+00:00",
        "context_names": ["pitcher", "mug"],
        "bounds": [[0.1, 1.0], [0.1, 1.0]],
        "dim_names": ["angle", "height"],
        "n_steps": 30,
        "min_samples": 3,
        "n_basis": 5,
        "n_components": 2,
        "context_std": 0.2,
        "weight_std": 2.0,
        "seed": 4,
        "grid_size": 8,
        "estimator_params": {"ridge": 0.001, "mean_precision_prior": "auto"},
    }
    text = json.dumps(v1)
    (s.path / "session.json").write_text(text)
    opened = TeachingSession.open(s.path)
    got = opened.estimator().get_params()
    expected = {"n_steps": 30, "n_basis": 5, "n_components": 2, "context_std": 0.2}
    expected |= {"weight_std": 2.0, "ridge": 0.001, "mean_precision_prior": "auto"}
    assert {k: got[k] for k in expected} == expected and got["random_state"] == 4
    assert got["max_iter"] == BayesianProMP().max_iter  # a default for what v1 left out
    assert got["prediction"] == "mixture_mean"  # v1 files were written with the paper's
    assert opened.settings["min_samples"] == 3 and opened.grid().shape == (64, 2)
    assert (s.path / "session.json").read_text() == text
    for edited, match in (
        ({k: v for k, v in v1.items() if k not in ("n_basis", "estimator_params")},
         r"lacks the setting.*estimator_params.*n_basis"),
        ({**v1, "estimator_params": {"n_basis": 9}}, r"estimator_params holds \['n_basis'\]"),
        ({**v1, "estimator": {}}, r"holds unknown setting.*estimator"),
    ):  # fmt: skip
        (s.path / "session.json").write_text(json.dumps(edited))
        with pytest.raises(ValueError, match=r"session\.json: " + match):
            TeachingSession.open(s.path)


def test_a_session_file_without_the_decided_settings_keeps_the_papers(tmp_path, capsys):
    """A session.json whose estimator lacks ``prediction`` and ``mean_precision_prior`` (written
    before the defaults changed) opens with the paper's (PAPER_SETTINGS), the others with the
    defaults; a new session stores the defaults, ``init --paper`` the paper's, and an option
    given beside --paper wins."""
    from bpromp_jax import PAPER_SETTINGS

    assert dict(PAPER_SETTINGS) == {"prediction": "mixture_mean", "mean_precision_prior": 1.0}
    s = TeachingSession.create(tmp_path / "s", ["pitcher", "mug"], BOUNDS, ["angle", "height"])
    stored = json.loads((s.path / "session.json").read_text())
    assert stored["estimator"]["prediction"] == "top_component"
    assert stored["estimator"]["mean_precision_prior"] == 0.01
    for key in PAPER_SETTINGS:
        del stored["estimator"][key]
    del stored["estimator"]["max_iter"]
    (s.path / "session.json").write_text(json.dumps(stored))
    got = TeachingSession.open(s.path).estimator().get_params()
    assert {k: got[k] for k in PAPER_SETTINGS} == dict(PAPER_SETTINGS)
    assert got["max_iter"] == BayesianProMP().max_iter
    init = ["init", "--contexts", "a", "--bounds", 0, 1, "--dims", "x"]
    assert run_cli(capsys, init[0], tmp_path / "p", *init[1:], "--paper")[0] == 0
    assert run_cli(capsys, init[0], tmp_path / "q", *init[1:], "--paper",
                   "--mean-precision-prior", "auto")[0] == 0  # fmt: skip
    assert (
        run_cli(capsys, init[0], tmp_path / "r", *init[1:], "--prediction", "mixture_mean")[0] == 0
    )
    params = {
        name: TeachingSession.open(tmp_path / name).estimator().get_params() for name in "pqr"
    }
    assert {k: params["p"][k] for k in PAPER_SETTINGS} == dict(PAPER_SETTINGS)
    assert (params["q"]["prediction"], params["q"]["mean_precision_prior"]) == (
        "mixture_mean",
        "auto",
    )
    assert (params["r"]["prediction"], params["r"]["mean_precision_prior"]) == (
        "mixture_mean",
        0.01,
    )


def test_the_demonstration_folder_stands_alone(tmp_path):
    """DemonstrationFolder (files, index, lock, damage scan) works without a session: ids
    follow the files, a damaged file is reported with the way out and stops `load`, and
    `delete` rewrites the index."""
    from bpromp_jax.session import DemonstrationFolder

    lock = tmp_path / "lock"
    lock.write_bytes(b"")
    folder = DemonstrationFolder(tmp_path, ["c"], [[0.0, 1.0]], ["x", "y"], lock_file=lock)
    assert len(folder) == 0 and folder.scan() == ([], [])
    with folder.locked():
        first = folder.store([], np.array([0.25]), np.zeros((5, 2)), "a.csv")
        second = folder.store(folder.load(), np.array([0.75]), np.ones((3, 2)), "")
        with pytest.raises(ValueError, match="outside the box"):
            folder.store(folder.load(), np.array([1.5]), np.ones((3, 2)))
    assert (first, second) == (0, 1) and folder.ids() == [0, 1] and folder.index_is_current()
    d = folder.load()[0]
    assert d.id == 0 and d.source == "a.csv" and d.trajectory.shape == (5, 2)
    np.savez(folder.file_of(1), context=[2.0], trajectory=np.ones((3, 2)))  # outside the box
    demos, damaged = folder.scan()
    assert [x.id for x in demos] == [0] and [x.id for x in damaged] == [1]
    assert "outside the box" in damaged[0].reason and "remove" in damaged[0].reason
    with pytest.raises(ValueError, match=r"0001\.npz"):
        folder.load()
    with folder.locked():
        folder.delete(1)
    assert folder.ids() == [0] and folder.index_is_current()
    with pytest.raises(ValueError, match="no demonstration 7"):
        folder.delete(7)
