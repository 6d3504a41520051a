"""This tree against an earlier commit, side by side on the same machine in the same run.

The commit is checked out with ``git worktree add --detach`` into a temporary folder (removed at
the end, even on error). For each precision, each round runs, for each tree in turn (this tree,
then the commit's: A, B, A, B, ...), a ``quadjax sweep`` of a small and of a big one-point study
of the paper's scenario (:func:`.startup.study_text`, ``base:`` that tree's
``configs/paper.yaml``), each a fresh process (:mod:`.run_cli`) of this interpreter with that
tree first on PYTHONPATH (and as its working directory), so that it imports that tree's
``quadjax``; each process reports the package it imported, and the comparison stops if it is not
that tree's. Each tree has its own compilation cache folder, empty at the start: the first round
includes compilation, later rounds load it (as a second ``quadjax sweep`` of a study does).

Whole processes are timed. Per tree and round: the wall times, the start-up (the small run's
wall time) and the sustained rate ``(N_big - N_small) / (t_big - t_small)``, in which start-up
cancels; over the rounds, their median with min and max, and the ratio of the sustained rates
(this tree over the commit's, paired by round).

With ``current_study`` (``--compare-current-study``, YAML lines such as
``"pilot: {solvers: [heun]}"``) a third arm runs this tree again on its study with those lines
added (an option the commit does not know), in turn between the two, with its own cache; its
ratio to the commit is reported beside the first.
"""

from __future__ import annotations

import shutil
import statistics
import subprocess
import tempfile
from pathlib import Path

from .common import ROOT, Setup, child_env, run_child
from .startup import study_text

SMALL = 64  # seeds of the small study


def git(*args, cwd=ROOT) -> str:
    return subprocess.run(
        ["git", *args], cwd=cwd, check=True, capture_output=True, text=True
    ).stdout.strip()


def spread(values) -> dict:
    """Median, min and max of ``values`` (and the values), over those that are not None."""
    values = list(values)
    known = [value for value in values if value is not None]
    if not known:
        return {"median": None, "min": None, "max": None, "values": values}
    return {"median": statistics.median(known), "min": min(known), "max": max(known),
            "values": values}  # fmt: skip


def sustained_rate(n_small, t_small, n_big, t_big) -> float | None:
    """``(n_big - n_small) / (t_big - t_small)``; None where the big run was not the slower
    (the difference is within the noise of start-up: more seeds resolve it)."""
    return (n_big - n_small) / (t_big - t_small) if t_big > t_small else None


def _pilot(out: Path) -> dict | None:
    """What the run's pilot chose and cost (``OUT/pilot.json``; None: no pilot, as before it
    existed)."""
    import json

    path = out / "pilot.json"
    if not path.exists():
        return None
    doc = json.loads(path.read_text())
    return {"numerics": doc["numerics"], "reasons": doc["reasons"], "seconds": doc["seconds"],
            "trajectories": doc["trajectories"]}  # fmt: skip


def check_cli(tree: Path) -> None:
    """``quadjax/cli.py`` of ``tree`` has the ``main()`` that :mod:`.run_cli` calls."""
    source = (tree / "quadjax" / "cli.py").read_text()
    if "def main(" not in source:
        raise RuntimeError(f"{tree}/quadjax/cli.py has no main(): cannot run its quadjax sweep")


def compare(
    setup: Setup,
    rev: str,
    big: int = 16384,
    repeats: int = 3,
    precisions=(64, 32),
    sets=(),
    current_study=(),
) -> dict:
    """This tree (``current``) against commit ``rev``: see the module docstring."""
    if big <= SMALL:
        raise ValueError(f"--compare-seeds must exceed the small study's {SMALL} seeds")
    commit = git("rev-parse", "--verify", f"{rev}^{{commit}}")
    tmp = Path(tempfile.mkdtemp(prefix="quadjax-compare-"))
    tree = tmp / "tree"
    try:
        git("worktree", "add", "--detach", str(tree), commit)
        return _compare(
            setup, rev, commit, tmp, tree, big, repeats, precisions, list(sets), list(current_study)
        )
    finally:
        try:
            git("worktree", "remove", "--force", str(tree))
        except subprocess.CalledProcessError:
            shutil.rmtree(tree, ignore_errors=True)
            subprocess.run(["git", "worktree", "prune"], cwd=ROOT, capture_output=True)
        shutil.rmtree(tmp, ignore_errors=True)


def _compare(setup, rev, commit, tmp, rev_tree, big, repeats, precisions, sets,
             current_study=()) -> dict:  # fmt: skip
    trees = {"current": ROOT, **({"current_set": ROOT} if current_study else {}), "rev": rev_tree}
    for root in trees.values():
        check_cli(root)
    sizes = (SMALL, big)
    studies = {}
    for label, root in trees.items():
        for n in sizes:
            studies[label, n] = tmp / "studies" / f"{label}-{n}.yaml"
            studies[label, n].parent.mkdir(parents=True, exist_ok=True)
            base = root / "configs" / "paper.yaml"
            text = study_text("bench", n, setup.horizon_s, base=base)
            if label == "current_set":
                text += "".join(f"{line}\n" for line in current_study)
            studies[label, n].write_text(text)
    set_args = [arg for item in sets for arg in ("--set", item)]
    result = {
        "rev": rev,
        "rev_commit": commit,
        "current_commit": git("rev-parse", "HEAD"),
        "current_clean": git("status", "--porcelain") == "",
        "horizon_s": setup.horizon_s,
        "seeds": list(sizes),
        "repeats": repeats,
        "set": sets,
        "current_set": list(current_study),
        "order": "per round: " + ", ".join(f"{label} small, {label} big" for label in trees),
        "precisions": {},
    }
    for bits in precisions:
        caches = {label: tmp / f"cache-{label}-{bits}" for label in trees}  # empty at the start
        rounds = []
        for r in range(repeats):
            row = {}
            for label, root in trees.items():
                walls, pilots = {}, {}
                for n in sizes:
                    out = tmp / "out" / f"{bits}-{r}-{label}-{n}"
                    env = child_env(
                        pythonpath=[root], QUADJAX_CACHE_DIR=caches[label],
                        QUADJAX_X64="1" if bits == 64 else "0",
                    )  # fmt: skip
                    run, wall = run_child(
                        "run_cli", "sweep", studies[label, n], "--out", out, *set_args,
                        env=env, cwd=root,
                    )  # fmt: skip
                    imported = Path(run["quadjax_file"]).resolve()
                    if not imported.is_relative_to(root.resolve()):
                        raise RuntimeError(f"the {label} tree's sweep imported {imported}")
                    walls[n] = wall
                    pilots[n] = _pilot(out)
                    shutil.rmtree(out, ignore_errors=True)
                t_small, t_big = walls[SMALL], walls[big]
                row[label] = {
                    "small_wall_s": t_small,
                    "big_wall_s": t_big,
                    "startup_s": t_small,
                    "sustained_trajectories_per_s": sustained_rate(SMALL, t_small, big, t_big),
                    "pilot": {str(n): pilots[n] for n in sizes},
                }
            rates = {label: row[label]["sustained_trajectories_per_s"] for label in trees}
            for label, key in (("current", "ratio"), ("current_set", "ratio_set")):
                if label in trees:
                    known = None not in (rates[label], rates["rev"])
                    row[key] = rates[label] / rates["rev"] if known else None
            rounds.append(row)
            ratio = (
                "n/a (a big run was not slower)" if row["ratio"] is None else f"{row['ratio']:.2f}"
            )
            extra = ""
            if current_study:
                with_set = row["current_set"]
                extra = (f"; with {'; '.join(current_study)} {with_set['small_wall_s']:.1f} s / "
                         f"{with_set['big_wall_s']:.1f} s, ratio "
                         + ("n/a" if row["ratio_set"] is None else f"{row['ratio_set']:.2f}"))  # fmt: skip
            print(
                f"  {bits}-bit round {r + 1}: current {row['current']['small_wall_s']:.1f} s / "
                f"{row['current']['big_wall_s']:.1f} s, {rev} {row['rev']['small_wall_s']:.1f} s"
                f" / {row['rev']['big_wall_s']:.1f} s (small / big); sustained ratio {ratio}"
                + extra,
                flush=True,
            )
        summary = {"rounds": rounds, "ratio": spread(row["ratio"] for row in rounds)}
        if current_study:
            summary["ratio_set"] = spread(row["ratio_set"] for row in rounds)
        for label in trees:
            summary[label] = {
                key: spread(row[label][key] for row in rounds)
                for key in ("small_wall_s", "big_wall_s", "startup_s",
                            "sustained_trajectories_per_s")
            }  # fmt: skip
        result["precisions"][str(bits)] = summary
        ratio = summary["ratio"]
        resolved = sum(value is not None for value in ratio["values"])
        text = "n/a" if ratio["median"] is None else (
            f"{ratio['median']:.2f} ({ratio['min']:.2f}-{ratio['max']:.2f})"
        )  # fmt: skip
        print(f"  {bits}-bit: sustained rate current/{rev} {text} over {resolved} of "
              f"{repeats} rounds", flush=True)  # fmt: skip
    return result
