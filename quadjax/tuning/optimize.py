"""Tuning runs: an optax optimiser through the solve, or CMA-ES, with held-out evaluation.

Both methods move the same unconstrained vector (:mod:`.gains`), see the same training
minibatches (step or generation ``i`` uses seeds ``i n .. (i + 1) n - 1`` of the training
stream) and are charged in simulated training trajectories. Every ``validation.every`` steps'
worth of trajectories the current point (CMA-ES: its mean) is evaluated on the validation
seeds, never used for training; the point with the lowest validation cost is the result, and
``validation.patience`` evaluations without improvement stop a method early. The test seeds are
evaluated once, at the end, for the paper's gains, the starting gains and each method's result.

A checkpoint (``OUT/checkpoints/METHOD.pkl``) is written every ``checkpoint_every`` steps or
generations; a run started again with the same tuning file resumes from it and ends where an
uninterrupted run does (the minibatches depend only on the step index).
"""

from __future__ import annotations

import math
import os
import pickle
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd

from ..analysis.cells import clopper_pearson
from ..analysis.success import CRITERION_INPUTS
from ..config.randomize import DRAWN_PREFIX
from .config import Tuning, resolved_yaml
from .objective import (
    ADJOINTS,
    Cost,
    Stream,
    aggregate,
    evaluate,
    kept,
    seed_block,
    value_and_gradient,
)

CHECKPOINT_VERSION = 2  # 2: the optimiser's state is optax.apply_if_finite's


def _global_rng_state():
    """NumPy's global random state, which ``cma`` samples from: checkpointed with CMA-ES."""
    return np.random.get_state()  # noqa: NPY002


class TuneError(Exception):
    """A tuning that cannot go on, or an output folder it cannot use (one-line message)."""


@dataclass
class MethodRun:
    """One method's progress: what a checkpoint holds."""

    method: str
    z: np.ndarray  # current point (CMA-ES: the distribution's mean)
    step: int = 0  # steps (adam) or generations (cmaes) done
    trajectories: int = 0  # training trajectories simulated
    history: list[dict] = field(default_factory=list)
    best_z: np.ndarray | None = None
    best_validation: float = math.inf
    best_step: int = 0
    evaluations_since_best: int = 0
    skipped: int = 0  # steps whose gradient was not finite (not applied)
    wall_s: float = 0.0  # time spent in this method, over all sessions
    done: bool = False
    stopped_early: bool = False
    state: object = None  # optax state (adam) or the CMA-ES object with its RNG state


@dataclass
class TuneResult:
    tuning: Tuning
    out: Path
    runs: dict[str, MethodRun]
    table: list[dict]  # the held-out (test) table: one row per gain set
    files: list[Path]


def cost_of(tuning: Tuning) -> Cost:
    return Cost.of(tuning.config.objective, tuning.config.smoothing)


# optax.apply_if_finite gives up on skipping after this many non-finite steps in a row: never
NEVER_GIVE_UP = 10**9


def make_optimizer(tuning: Tuning):
    """The optax chain: global-norm clipping, then the named optimiser with its schedule, inside
    ``optax.apply_if_finite``, which skips (and counts) a step whose gradient is not finite."""
    import optax

    settings = tuning.config.optimizer
    rate = settings.learning_rate
    horizon = max(tuning.config.steps, 1)
    if settings.schedule == "cosine":
        rate = optax.cosine_decay_schedule(rate, horizon, alpha=settings.end_factor)
    elif settings.schedule == "exponential":
        rate = optax.exponential_decay(rate, horizon, settings.end_factor)
    optimizer = getattr(optax, settings.name)(learning_rate=rate, **settings.options)
    if settings.clip is not None:
        optimizer = optax.chain(optax.clip_by_global_norm(settings.clip), optimizer)
    return optax.apply_if_finite(optimizer, NEVER_GIVE_UP)


class HeldOut:
    """Evaluations of gain vectors on a held-out stream (validation or test)."""

    def __init__(self, tuning: Tuning, part: str):
        self.tuning = tuning
        self.stream = Stream.of(tuning.stream(part))
        self.static = dict(gains=tuning.gains, spec=tuning.scenario.spec(), cost=cost_of(tuning))
        self.evaluate = kept(evaluate, **self.static)
        self.seeds = seed_block(0, getattr(tuning.config, part).n_seeds)
        self.criterion = tuning.scenario.success_criterion()
        self.noise_std = float(tuning.scenario.sensor.noise_std)

    def cost(self, z) -> float:
        """The risk measure of the cost over the stream's seeds (configured controller)."""
        return self.summary(z)["cost"]

    def summary(self, z) -> dict:
        return self.evaluated(z)[0]

    def evaluated(self, z) -> tuple[dict, dict]:
        """``(summary, per_trajectory)``: the stream's risk measure, rates and intervals, and
        each trajectory's seed, cost, success, divergence, the metrics the success criterion
        reads and the drawn parameters."""
        rows = np.broadcast_to(np.asarray(z), (self.seeds.size, len(z)))
        costs, outcomes = jax.device_get(
            self.evaluate(jnp.asarray(rows), jnp.asarray(self.seeds), self.stream)
        )
        ok = np.asarray(self.criterion.evaluate(outcomes, self.noise_std))
        low, high = clopper_pearson(ok.sum(), ok.size)
        per_trajectory = {
            "seed": self.seeds,
            "cost": np.asarray(costs),
            "success": ok,
            "diverged": np.asarray(outcomes["diverged"]),
            **{name: np.asarray(outcomes[name]) for name in CRITERION_INPUTS if name != "diverged"},
            **{
                name: np.asarray(v) for name, v in outcomes.items() if name.startswith(DRAWN_PREFIX)
            },
        }
        return {
            "cost": float(aggregate(jnp.asarray(costs), self.static["cost"].risk)),
            "mean_cost": float(np.mean(costs)),
            "p95_cost": float(np.quantile(costs, 0.95)),
            "success_rate": float(ok.mean()),
            "success_ci_low": float(low),
            "success_ci_high": float(high),
            "divergence_rate": float(np.mean(outcomes["diverged"])),
            # the share meeting each term of the criterion on its own (NaN metrics: not met)
            **{
                f"{term}_rate": float(np.mean(np.asarray(met)))
                for term, met in self.criterion.terms(outcomes, self.noise_std).items()
                if term != "survived"
            },  # fmt: skip
            "n": int(ok.size),
        }, per_trajectory


def _gain_columns(tuning: Tuning, values) -> dict[str, float]:
    """History or table columns of gains: key -> values, or an unconstrained vector."""
    if not isinstance(values, dict):
        values = tuning.gains.values(jnp.asarray(values))
    out = {}
    for gain in tuning.gains.free:
        v = np.broadcast_to(np.asarray(values[gain.key], float), (gain.size,))
        if gain.size == 1:
            out[gain.key] = float(v[0])
        else:
            out.update({f"{gain.key}[{i}]": float(x) for i, x in enumerate(v)})
    return out


class Session:
    """One tuning run in its output folder: checkpoints, history and the held-out sets."""

    def __init__(self, tuning: Tuning, out: Path, progress: bool | None):
        self.tuning = tuning
        self.out = out
        self.progress = progress
        self.validation = HeldOut(tuning, "validation")
        self.train = Stream.of(tuning.stream("train"))
        self.static = self.validation.static
        self.n = tuning.config.train.n_seeds
        self.every = tuning.config.validation.every * self.n  # trajectories between evaluations

    # -- checkpoints -------------------------------------------------------------------------
    def checkpoint_path(self, method: str) -> Path:
        return self.out / "checkpoints" / f"{method}.pkl"

    def save(self, run: MethodRun) -> None:
        path = self.checkpoint_path(run.method)
        path.parent.mkdir(parents=True, exist_ok=True)
        doc = {"version": CHECKPOINT_VERSION, "digest": self.tuning.digest(), "run": run}
        tmp = path.with_suffix(".tmp")
        with open(tmp, "wb") as f:
            pickle.dump(doc, f)
        os.replace(tmp, path)

    def load(self, method: str) -> MethodRun | None:
        path = self.checkpoint_path(method)
        if not path.exists():
            return None
        try:
            with open(path, "rb") as f:
                doc = pickle.load(f)
        except Exception as exc:  # a truncated or foreign file
            raise TuneError(f"{path}: unreadable checkpoint ({exc}); rerun with --force") from None
        if doc.get("version") != CHECKPOINT_VERSION or doc.get("digest") != self.tuning.digest():
            raise TuneError(f"{path}: checkpoint of another tuning run; rerun with --force")
        return doc["run"]

    # -- shared steps ------------------------------------------------------------------------
    def validate(self, run: MethodRun, row: dict) -> bool:
        """Evaluate ``run.z`` on the validation seeds into ``row``; False: stop early."""
        cost = self.validation.cost(run.z)
        row["validation_cost"] = cost
        row["seconds"] = self._elapsed(run)  # when the validation cost is known
        if cost < run.best_validation:
            run.best_validation, run.best_z, run.best_step = cost, np.array(run.z), run.step
            run.evaluations_since_best = 0
        else:
            run.evaluations_since_best += 1
        patience = self.tuning.config.validation.patience
        return patience is None or run.evaluations_since_best < patience

    def due(self, before: int, after: int) -> bool:
        """Whether a validation falls in (before, after] training trajectories."""
        return after // self.every > before // self.every

    def _bar(self, method: str, total: int, done: int):
        from tqdm.auto import tqdm

        disable = (not self.progress) if self.progress is not None else None
        return tqdm(total=total, initial=done, desc=method, unit="traj", disable=disable)

    # -- the gradient method -----------------------------------------------------------------
    def run_gradient(self) -> MethodRun:
        import optax

        config = self.tuning.config
        optimizer = make_optimizer(self.tuning)
        run = self.load("adam")
        if run is None:
            z0 = self.tuning.gains.coordinates(self.tuning.start_values())
            run = MethodRun("adam", z=z0, state=jax.device_get(optimizer.init(jnp.asarray(z0))))
        if run.done:
            return run

        @jax.jit
        def update(value, grads, state, z):
            # a non-finite value skips the step too: apply_if_finite checks the gradient only
            grads = jnp.where(jnp.isfinite(value), grads, jnp.nan)
            updates, state = optimizer.update(grads, state, z)
            return optax.apply_updates(z, updates), state

        gradient = kept(
            value_and_gradient,
            **self.static,
            mode=config.gradient,
            adjoint=ADJOINTS[config.adjoint_precision],
        )
        steps = config.steps
        bar = self._bar("adam", steps * self.n, run.trajectories)
        started = self._segment = time.perf_counter()
        keep_going = self._first_row(run)
        while keep_going and run.step < steps:
            # history[-1] is the row of the current point: its training cost and gradient.
            seeds = seed_block(run.step * self.n, self.n)
            value, grads, _ = jax.device_get(
                gradient(jnp.asarray(run.z), jnp.asarray(seeds), self.train)
            )  # fmt: skip
            z, state = update(value, jnp.asarray(grads), run.state, jnp.asarray(run.z))
            run.z, run.state = np.asarray(z), jax.device_get(state)
            run.skipped = int(run.state.total_notfinite)
            run.history[-1].update(
                train_cost=float(value), gradient_norm=float(np.linalg.norm(grads)),
                skipped=not bool(run.state.last_finite),
            )  # fmt: skip
            in_a_row = int(run.state.notfinite_count)
            keep_going = self._next_row(run, self.n, last=run.step + 1 == steps)
            bar.update(self.n)
            if in_a_row >= config.nonfinite_limit:
                bar.close()
                self._save_progress(run, started)
                raise TuneError(
                    f"{self.out}: adam: the training cost or its gradient was not finite for "
                    f"{in_a_row} steps in a row (steps {run.step - in_a_row + 1}-{run.step}; "
                    f"nonfinite_limit: {config.nonfinite_limit}); the tuning stopped with nothing "
                    "tuned: narrow the free ranges or lower optimizer.learning_rate"
                )
            if run.step % config.checkpoint_every == 0:
                started = self._save_progress(run, started)
        bar.close()
        return self._finish(run, keep_going, started)

    def _first_row(self, run: MethodRun) -> bool:
        """The starting point's row, validated (once: not again on resume)."""
        if run.history:
            return not run.stopped_early
        run.history.append(self._row(run))
        return self.validate(run, run.history[-1])

    def _next_row(self, run: MethodRun, simulated: int, last: bool) -> bool:
        """Count a step and add the new point's row, validated when due; False: stop early."""
        before = run.trajectories
        run.trajectories += simulated
        run.step += 1
        row = self._row(run)
        keep_going = True
        if self.due(before, run.trajectories) or last:
            keep_going = self.validate(run, row)
        run.history.append(row)
        return keep_going

    def _save_progress(self, run: MethodRun, started: float) -> float:
        run.wall_s += time.perf_counter() - started
        self.save(run)
        self._segment = time.perf_counter()
        return self._segment

    def _finish(self, run: MethodRun, keep_going: bool, started: float) -> MethodRun:
        run.stopped_early = not keep_going
        run.done = True
        run.wall_s += time.perf_counter() - started
        self.save(run)
        return run

    def _row(self, run: MethodRun) -> dict:
        """History row of the current point (costs filled in as they are computed)."""
        return {
            "method": run.method,
            "step": run.step,
            "trajectories": run.trajectories,
            "train_cost": None,
            "validation_cost": None,
            "gradient_norm": None,
            "skipped": False,
            "seconds": self._elapsed(run),
            **_gain_columns(self.tuning, run.z),
        }

    def _elapsed(self, run: MethodRun) -> float:
        """The method's wall time so far, over resumed runs, validations included."""
        return run.wall_s + time.perf_counter() - getattr(self, "_segment", time.perf_counter())

    # -- CMA-ES ------------------------------------------------------------------------------
    def run_cmaes(self) -> MethodRun:
        import cma

        config = self.tuning.config
        run = self.load("cmaes")
        if run is None:
            z0 = self.tuning.gains.coordinates(self.tuning.start_values())
            options = {"seed": config.cmaes.seed, "verbose": -9, "verb_log": 0, "verb_disp": 0}
            if config.cmaes.population:
                options["popsize"] = config.cmaes.population
            es = cma.CMAEvolutionStrategy(list(z0), config.cmaes.sigma0, options)
            run = MethodRun("cmaes", z=np.asarray(es.mean), state=(es, _global_rng_state()))
        if run.done:
            return run
        es, rng_state = run.state
        np.random.set_state(rng_state)  # noqa: NPY002 (cma draws from numpy's global RNG)
        budget = config.trajectory_budget
        population = es.popsize
        generation_cost = population * self.n
        bar = self._bar("cmaes", budget, run.trajectories)
        started = self._segment = time.perf_counter()
        keep_going = self._first_row(run)
        while keep_going and run.trajectories + generation_cost <= budget:
            # Every candidate of a generation sees the same minibatch (common random numbers).
            candidates = np.asarray(es.ask())
            seeds = seed_block(run.step * self.n, self.n)
            costs, _ = jax.device_get(
                self.validation.evaluate(  # the configured controller: no gradient needed
                    jnp.asarray(np.repeat(candidates, self.n, axis=0)),
                    jnp.asarray(np.tile(seeds, population)),
                    self.train,
                )
            )
            per_candidate = [
                float(aggregate(jnp.asarray(c), self.static["cost"].risk))
                for c in np.asarray(costs).reshape(population, self.n)
            ]
            es.tell(list(candidates), per_candidate)
            run.history[-1]["train_cost"] = float(np.min(per_candidate))
            run.z = np.asarray(es.mean)
            last = run.trajectories + 2 * generation_cost > budget
            keep_going = self._next_row(run, generation_cost, last=last)
            bar.update(generation_cost)
            if run.step % config.checkpoint_every == 0:
                run.state = (es, _global_rng_state())
                started = self._save_progress(run, started)
        bar.close()
        run.state = (es, _global_rng_state())
        return self._finish(run, keep_going, started)


def _prepare(tuning: Tuning, out: Path, force: bool) -> None:
    marker = out / "tune.yaml"
    if force and out.exists():
        for name in ("checkpoints", "tuned.yaml", "history.csv", "report.html", "heldout.csv"):
            path = out / name
            shutil.rmtree(path) if path.is_dir() else path.unlink(missing_ok=True)
        for path in out.glob("tuned-*.yaml"):
            path.unlink()
    elif marker.exists() and (out / "checkpoints").exists():
        from ..config.files import ConfigError
        from .config import load_tuning

        try:
            previous = load_tuning(marker).digest()
        except ConfigError:
            previous = None
        if previous != tuning.digest():
            raise TuneError(
                f"{out}: holds another tuning run (its tune.yaml differs); "
                "use --force to start over or choose another --out"
            )
    out.mkdir(parents=True, exist_ok=True)
    marker.write_text(resolved_yaml(tuning))


def tune(
    tuning: Tuning, out: Path, force: bool = False, progress: bool | None = None
) -> TuneResult:
    """Run a tuning file's methods into ``out`` (resuming from checkpoints) and write
    ``tuned.yaml``, ``history.csv``, ``heldout.csv``, ``test_trajectories.csv`` and
    ``report.html``."""
    from .report import write_outputs

    out = Path(out)
    _prepare(tuning, out, force)
    session = Session(tuning, out, progress)
    runs = {}
    for method in tuning.config.methods:
        runs[method] = session.run_gradient() if method == "adam" else session.run_cmaes()
    test = HeldOut(tuning, "test")
    gain_sets = {
        "paper": tuning.paper_values(),
        "start": tuning.start_values(),
        **{f"tuned ({m})": tuning.gains.values(jnp.asarray(runs[m].best_z)) for m in runs},
    }
    table, trajectories = [], []
    for label, values in gain_sets.items():
        summary, per_trajectory = test.evaluated(tuning.gains.coordinates(values))
        table.append({"gains": label, **summary, **_gain_columns(tuning, values)})
        trajectories.append(pd.DataFrame({"gains": label, **per_trajectory}))
    files = write_outputs(tuning, out, runs, table, pd.concat(trajectories, ignore_index=True))
    return TuneResult(tuning=tuning, out=out, runs=runs, table=table, files=files)
