"""The paper's claims tested on active-learning results: one verdict table per task and rule.

Reads the ``results.npz`` of :mod:`benchmarks.active_learning` runs and tests each claim of the
paper (Sec. V-B, Figs. 4-6) on the paired repetitions (they share their initial
demonstrations) with the two-sided Wilcoxon signed-rank test (``scipy.stats.wilcoxon``), per
prediction rule of the BGMM strategies. The statistic of a repetition is its task cost averaged
over the test contexts (or, with ``--metric trajectory_error``, the RMS trajectory error to the
demonstrator, averaged likewise).

Verdicts, at level ``--alpha`` (0.05):

* a claim at one stage ("Ours at 5 beats Random at 10"): **holds** if Ours' mean is lower with
  p < alpha, **reversed** if it is higher with p < alpha, else **not shown**;
* a claim over the run ("Ours beats GP"), tested at every poured stage from 3 demonstrations
  on: **holds** if Ours is significantly lower at half of those stages or more and
  significantly higher at none, **reversed** if significantly higher at half or more and lower
  at none, **mixed** if both occur, else **not shown**;
* the entropy claim compares the mean epistemic entropy in the same way (it does not depend on
  the rule).

Usage::

    python benchmarks/claims.py benchmarks/results/al_1d_heldout benchmarks/results/al_2d_heldout
    python benchmarks/claims.py RUN ... --json claims.json --metric trajectory_error
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import NamedTuple

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


class Claim(NamedTuple):
    """A claim of the paper: strategy ``a`` beats ``b`` (lower task metric, or lower entropy for
    ``kind="entropy"``), at ``a_at`` / ``b_at`` demonstrations, or at every poured stage from 3
    demonstrations on when they are None."""

    text: str
    a: str
    b: str
    a_at: int | None = None
    b_at: int | None = None
    kind: str = "cost"


ENTROPY = Claim("Ours lowers the mean epistemic entropy faster than Random", "ours", "random")
ENTROPY = ENTROPY._replace(kind="entropy")
CLAIMS = {
    "1d": [
        ENTROPY,
        Claim("Ours has a lower task cost than Random at 5 demonstrations", "ours", "random", 5, 5),
        Claim("BGMM strategies beat GP at every stage: Ours", "ours", "gp"),
        Claim("BGMM strategies beat GP at every stage: Random", "random", "gp"),
        Claim("Ours beats Conkey19", "ours", "conkey19"),
    ],
    "2d": [
        ENTROPY,
        Claim("Ours with 5 demonstrations beats Random with 10", "ours", "random", 5, 10),
        Claim("Ours with 10 demonstrations beats Random with 20", "ours", "random", 10, 20),
        Claim("Ours beats GP", "ours", "gp"),
    ],
    "3d": [
        ENTROPY,
        Claim("Ours beats Random by a wide margin", "ours", "random"),
        Claim("Ours beats GP by a wide margin", "ours", "gp"),
        Claim("Ours beats Conkey19 by a wide margin", "ours", "conkey19"),
    ],
}


#: questions beyond the paper, asked of every run that has both strategies (the information-
#: density acquisition, docs/method.md Sec. 11): is it a remedy for Ours' border-seeking?
BEYOND_THE_PAPER = [
    Claim(
        "(beyond the paper) Ours-density has a lower task cost than Ours", "ours_density", "ours"
    ),
    Claim(
        "(beyond the paper) Ours-density has a lower task cost than Random",
        "ours_density",
        "random",
    ),
    Claim(
        "(beyond the paper) Ours-density lowers the mean epistemic entropy faster than Random",
        "ours_density",
        "random",
        kind="entropy",
    ),
    Claim(
        "(beyond the paper) Ours-density lowers the mean epistemic entropy faster than Ours",
        "ours_density",
        "ours",
        kind="entropy",
    ),
]


def claims_of(results: dict) -> list[Claim]:
    """The paper's claims of the run's task, then the questions beyond the paper whose two
    strategies the run has."""
    names = {str(s) for s in results["strategies"]}
    extra = [c for c in BEYOND_THE_PAPER if {c.a, c.b} <= names]
    return CLAIMS[results["config"]["task"]["task"]] + extra


def wilcoxon_p(a: np.ndarray, b: np.ndarray) -> float:
    """Two-sided Wilcoxon signed-rank p-value of paired samples (1.0 when they are equal)."""
    from scipy.stats import wilcoxon

    d = np.asarray(a, float) - np.asarray(b, float)
    if np.allclose(d, 0.0):
        return 1.0
    return float(wilcoxon(a, b, zero_method="wilcox").pvalue)


def per_repetition(results: dict, strategy: str, rule: int, metric: str) -> np.ndarray:
    """(R, I) the metric of ``strategy`` under rule index ``rule``, averaged over the test
    contexts (NaN at stages that were not poured)."""
    names = [str(s) for s in results["strategies"]]
    s = names.index(strategy)
    return np.mean(results[metric][s, :, :, rule], axis=-1)


def compare(a: np.ndarray, b: np.ndarray, alpha: float) -> tuple[str, float]:
    """'lower', 'higher' or 'equal' for paired samples a vs b, and the p-value."""
    p = wilcoxon_p(a, b)
    if p >= alpha:
        return "equal", p
    return ("lower" if np.mean(a) < np.mean(b) else "higher"), p


def judge_claim(results: dict, claim: Claim, rule: int, metric: str, alpha: float) -> dict:
    """One claim under one rule: the comparisons made, and the verdict."""
    text, a, b, stage_a, stage_b, kind = claim
    n_demos = list(np.asarray(results["n_demos"]).tolist())
    names = [str(s) for s in results["strategies"]]
    if a not in names or b not in names:
        return {"claim": text, "verdict": "not run", "tests": []}
    if kind == "entropy":
        ia, ib = names.index(a), names.index(b)
        va, vb = results["mean_entropy"][ia], results["mean_entropy"][ib]
    else:
        va = per_repetition(results, a, rule, metric)
        vb = per_repetition(results, b, rule, metric)
    if stage_a is not None:
        if stage_a not in n_demos or stage_b not in n_demos:
            return {"claim": text, "verdict": "not measured", "tests": []}
        ea, eb = n_demos.index(stage_a), n_demos.index(stage_b)
        if not (np.all(np.isfinite(va[:, ea])) and np.all(np.isfinite(vb[:, eb]))):
            return {"claim": text, "verdict": "not measured", "tests": []}
        pairs = [(stage_a, stage_b, va[:, ea], vb[:, eb])]
    else:
        done = np.all(np.isfinite(va), axis=0) & np.all(np.isfinite(vb), axis=0)
        pairs = [(n, n, va[:, e], vb[:, e]) for e, n in enumerate(n_demos) if n >= 3 and done[e]]
    tests = []
    for na, nb, x, y in pairs:
        outcome, p = compare(x, y, alpha)
        tests.append(
            {
                "at": [na, nb],
                "a": float(np.mean(x)),
                "b": float(np.mean(y)),
                "p": p,
                "outcome": outcome,
            }
        )
    lower = sum(t["outcome"] == "lower" for t in tests)
    higher = sum(t["outcome"] == "higher" for t in tests)
    if stage_a is not None:
        verdict = {"lower": "holds", "higher": "reversed"}.get(tests[0]["outcome"], "not shown")
    elif lower and higher:
        verdict = "mixed"
    elif not tests:
        verdict = "not measured"
    elif lower * 2 >= len(tests) and lower:
        verdict = "holds"
    elif higher * 2 >= len(tests) and higher:
        verdict = "reversed"
    else:
        verdict = "not shown"
    return {"claim": text, "verdict": verdict, "lower": lower, "higher": higher, "tests": tests}


def evaluate_run(results: dict, metric: str = "cost", alpha: float = 0.05) -> dict:
    """Every claim of the run's task (and question beyond the paper, ``claims_of``) under
    every prediction rule of the run."""
    rules = [str(p) for p in results["predictions"]]
    return {
        "task": results["config"]["task"]["task"],
        "metric": metric,
        "alpha": alpha,
        "rules": {
            rule: [judge_claim(results, c, p, metric, alpha) for c in claims_of(results)]
            for p, rule in enumerate(rules)
        },
    }


def _cell(result: dict) -> str:
    tests = result["tests"]
    if not tests:
        return result["verdict"]
    if len(tests) == 1:
        t = tests[0]
        return f"**{result['verdict']}**: {t['a']:.2f} vs {t['b']:.2f}, p = {t['p']:.2g}"
    last = tests[-1]
    n = len(tests)
    return (
        f"**{result['verdict']}**: lower at {result['lower']}/{n} stages, higher at "
        f"{result['higher']}/{n}; at {last['at'][0]}: {last['a']:.2f} vs {last['b']:.2f}, "
        f"p = {last['p']:.2g}"
    )


def markdown(evaluations: list[dict]) -> str:
    """One table: a row per (task, claim), a column per prediction rule."""
    rules = sorted({r for ev in evaluations for r in ev["rules"]})
    lines = ["| task | claim (paper) | " + " | ".join(rules) + " |"]
    lines.append("| --- | --- | " + " | ".join("---" for _ in rules) + " |")
    for ev in evaluations:
        claims = next(iter(ev["rules"].values()))
        for i, c in enumerate(claims):
            cells = [_cell(ev["rules"][r][i]) if r in ev["rules"] else "-" for r in rules]
            lines.append(f"| {ev['task']} | {c['claim']} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _arms(results: dict) -> list[tuple[str, int, int]]:
    from benchmarks.active_learning import arms

    return arms(results)


def metric_table(results: dict, metric: str = "cost", subset: str = "all") -> str:
    """Mean (std over repetitions) of ``metric`` per (strategy, rule) at every poured stage;
    ``subset`` "all", "feasible", "infeasible" (test contexts by their unavoidable cost) or
    "minus_demonstrator" (the cost minus the demonstrator's at the same context)."""
    values = np.asarray(results[metric], float)
    m = values.shape[-1]
    unavoidable = np.asarray(results.get("unavoidable_cost", np.zeros(m)))
    if subset == "minus_demonstrator":
        values = values - np.asarray(results["reference_cost"])
    elif subset in ("feasible", "infeasible"):
        keep = (unavoidable == 0) == (subset == "feasible")
        if not keep.any():
            return ""
        values = values[..., keep]
    n_demos = np.asarray(results["n_demos"]).tolist()
    per = np.mean(values, axis=-1)  # (S, R, I, P)
    done = [e for e in range(len(n_demos)) if np.isfinite(per[..., e, :]).all()]
    lines = ["| strategy | " + " | ".join(str(n_demos[e]) for e in done) + " |"]
    lines.append("| --- | " + " | ".join("---" for _ in done) + " |")
    digits = 2 if metric == "cost" else 3
    for label, s, p in _arms(results):
        cells = [
            f"{per[s, :, e, p].mean():.{digits}f} ({per[s, :, e, p].std():.{digits}f})"
            for e in done
        ]
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def border_share(results: dict, low: float = 0.1, high: float = 0.95) -> dict:
    """Per strategy, the share of its requests with a coordinate below ``low`` or above
    ``high`` of the box (in box units, 0 at its lower bound and 1 at its upper one)."""
    b = np.asarray(results["bounds"], float)
    c = np.asarray(results["next_context"][:, :, :-1], float)  # the last one is never used
    u = (c - b[:, 0]) / (b[:, 1] - b[:, 0])
    out = {}
    for s, name in enumerate(str(n) for n in results["strategies"]):
        near = np.any((u[s] < low) | (u[s] > high), axis=-1)
        out[name] = float(np.mean(near))
    return out


def compare_runs(
    a: dict, b: dict, metric: str = "cost", alpha: float = 0.05, versus: str | None = None
) -> list[dict]:
    """Two runs of the same task, seed, test contexts and strategy positions (e.g. requests in
    batches against single requests): per (strategy, rule) of both, at every number of
    demonstrations poured in both, run ``a``'s mean metric against ``b``'s, paired by
    repetition (a repetition starts from the same initial demonstrations and draws the same
    keys in both runs). ``metric``: "cost",
    "trajectory_error" or "mean_entropy" (the same for every rule).

    ``versus``: a strategy of ``b``; every arm of ``a`` is then compared with that strategy's
    arm of the same rule (e.g. a run with another ``--density-weight`` against the Random of a
    run that has it), paired through the initial demonstrations that every strategy of a
    repetition shares; positions do not matter then."""
    if a["config"]["experiment"]["seed"] != b["config"]["experiment"]["seed"]:
        raise ValueError("the runs have different seeds: their repetitions are not paired")
    if not np.array_equal(a["test_contexts"], b["test_contexts"]):
        raise ValueError("the runs have different test contexts")
    arms_a, labels_b = _arms(a), {label: (s, p) for label, s, p in _arms(b)}
    if versus is not None:
        names = [str(s) for s in b["strategies"]]
        if versus not in names:
            raise ValueError(f"the other run has no strategy {versus!r}; it has {names}")
    else:
        moved = sorted(
            {
                label.split("/")[0]
                for label, s, _ in arms_a
                if label in labels_b and s != labels_b[label][0]
            }
        )
        if moved:  # a strategy's keys fold in its position (docs/experiments.md)
            raise ValueError(
                f"strategies {moved} stand at other positions in the two runs' strategy lists: "
                "their random draws differ, so their repetitions are not paired"
            )
    n_a, n_b = list(np.asarray(a["n_demos"])), list(np.asarray(b["n_demos"]))
    rows = []
    for label, sa, pa in arms_a:
        other = label
        if versus is not None:  # the same rule's arm, or the strategy's only arm
            rule = label.partition("/")[2]
            other = f"{versus}/{rule}" if f"{versus}/{rule}" in labels_b else versus
        if other not in labels_b:
            continue
        sb, pb = labels_b[other]
        if metric == "mean_entropy":  # (S, R, I): the same for every rule
            va, vb = np.asarray(a[metric])[sa], np.asarray(b[metric])[sb]
        else:
            va = np.mean(np.asarray(a[metric])[sa, :, :, pa], axis=-1)  # (R, I)
            vb = np.mean(np.asarray(b[metric])[sb, :, :, pb], axis=-1)
        for n in sorted(set(n_a) & set(n_b)):
            x, y = va[:, n_a.index(n)], vb[:, n_b.index(n)]
            if not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
                continue
            outcome, p_value = compare(x, y, alpha)
            rows.append(
                {
                    "arm": label if versus is None else f"{label} vs {other}",
                    "n_demos": int(n),
                    "a": float(np.mean(x)),
                    "b": float(np.mean(y)),
                    "p": p_value,
                    "outcome": outcome,
                }
            )
    return rows


def compare_runs_markdown(rows: list[dict]) -> str:
    """A row per arm, a column per number of demonstrations: "a vs b (p)"."""
    stages = sorted({r["n_demos"] for r in rows})
    lines = ["| strategy | " + " | ".join(str(n) for n in stages) + " |"]
    lines.append("| --- | " + " | ".join("---" for _ in stages) + " |")
    for arm in dict.fromkeys(r["arm"] for r in rows):
        cells = {r["n_demos"]: r for r in rows if r["arm"] == arm}
        text = [
            f"{cells[n]['a']:.2f} vs {cells[n]['b']:.2f} (p = {cells[n]['p']:.2g})"
            if n in cells
            else "-"
            for n in stages
        ]
        lines.append(f"| {arm} | " + " | ".join(text) + " |")
    return "\n".join(lines)


def _load(run: Path) -> tuple[Path, dict]:
    """(path, results) of a run folder or results.npz; SystemExit if it is not there."""
    from bpromp_jax import experiment

    path = run / experiment.RESULTS if run.is_dir() else run
    if not path.is_file():
        raise SystemExit(f"error: {path} not found (is the run complete?)")
    return path, experiment.load_results(path)


def main(argv=None) -> list[dict]:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", type=Path, help="run folders (or results.npz files)")
    ap.add_argument("--metric", choices=("cost", "trajectory_error"), default="cost")
    ap.add_argument("--alpha", type=float, default=0.05)
    ap.add_argument("--json", type=Path, default=None, help="also write the tests as JSON")
    ap.add_argument(
        "--tables",
        action="store_true",
        help="also print per-stage tables of the task cost (all, feasible, infeasible, minus "
        "the demonstrator's), of the trajectory error, and the share of border requests",
    )
    ap.add_argument(
        "--against",
        type=Path,
        default=None,
        help="another run of the same task and seed (e.g. single requests against a --batch "
        "run): print each run's metric and mean entropy against it, paired by repetition",
    )
    ap.add_argument(
        "--versus",
        default=None,
        metavar="STRATEGY",
        help="with --against: compare every arm of each run with this strategy of the other "
        "run (the same rule), e.g. random",
    )
    a = ap.parse_args(argv)
    from bpromp_jax import io

    if a.versus is not None and a.against is None:
        ap.error("--versus needs --against")
    if a.against is not None:
        other = _load(a.against)[1]
        for run in a.runs:
            for metric in (a.metric, "mean_entropy"):
                try:
                    rows = compare_runs(_load(run)[1], other, metric, a.alpha, a.versus)
                except ValueError as e:  # runs that are not paired
                    raise SystemExit(f"error: {run} against {a.against}: {e}") from None
                print(f"\n## {run} against {a.against} ({metric})\n")
                print(compare_runs_markdown(rows))

    evaluations = []
    for run in a.runs:
        path, results = _load(run)
        evaluations.append(evaluate_run(results, a.metric, a.alpha))
        if a.tables:
            print(f"\n## {path}\n")
            for metric, subset in (
                ("cost", "all"),
                ("cost", "minus_demonstrator"),
                ("cost", "feasible"),
                ("cost", "infeasible"),
                ("trajectory_error", "all"),
            ):
                table = metric_table(results, metric, subset)
                if table:
                    print(f"{metric} ({subset}):\n\n{table}\n")
            shares = border_share(results)
            print("border requests: " + ", ".join(f"{k} {v:.0%}" for k, v in shares.items()))
            if "reference_cost" in results:
                print(f"demonstrator: {np.mean(results['reference_cost']):.2f} balls\n")
    print(markdown(evaluations))
    if a.json is not None:
        io.save_json(a.json, evaluations)
    return evaluations


if __name__ == "__main__":
    main()
