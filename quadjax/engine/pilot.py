r"""Choosing a study's step and precision from paired statistics: the pilot.

A study needs the statistics of its trajectories right (success rates, metric quantiles), not
each path to the solver's last digit. Before a sweep, the pilot runs a spread of the study's
grid points with the same seeds (common random numbers: the same noise, gusts and initial
errors, drawn in one fixed dtype) at the reference setting (the base scenario's step, 64-bit
floats) and at cheaper candidates (coarser steps that divide the sensor period, 32-bit floats),
cheapest first, and keeps the first candidate whose paired outcomes carry no bias the pilot can
detect. A candidate is accepted when, on the pilot's pairs:

- **McNemar's exact test** finds no bias in the success indicator: with $b$ pairs that succeed
  at the reference only and $c$ at the candidate only, the two-sided binomial p-value of
  $\min(b, c)$ in $b + c$ draws of probability 1/2 is at least ``pilot.significance``;
- the **overall success rate** moves by at most ``pilot.rate_tolerance`` ($|c - b| / n$), and the
  rate of every point near the boundary (reference rate in [0.1, 0.9]) by at most
  ``pilot.point_tolerance`` or one seed, whichever is larger;
- **no trajectory diverges** at the candidate that does not at the reference;
- **the metrics the success criterion reads** (:data:`~quadjax.analysis.success.CRITERION_INPUTS`)
  shift little: the median and the 95th percentile over pairs of the paired relative shift
  $|m_c - m_r| / \max(|m_r|, s)$ ($s$ a floor per metric, :data:`METRIC_FLOORS`) stay within
  ``pilot.metric_tolerance``. Flips under today's thresholds alone would be the wrong yardstick:
  a trajectory that ends right at a threshold flips even between two fine steps; the shifts
  keep a threshold changed after the run covered.

Each variant of a study is piloted on its own (its designs may need different steps). A study
or variant that fixes ``sim.dt`` or ``sim.precision`` itself (its file, ``--set``) is not piloted
in that respect. The choice is recorded in the study (``numerics:``, so the study's hash covers
it and a resumed study keeps it), printed as a table, written to ``RESULTS/pilot.csv`` and
``pilot.json``, and kept in the compilation cache's folder under the study's hash, so that the
same study run again does not pay for its pilot twice.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import time
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

import jax
import numpy as np

from ..analysis.success import CRITERION_INPUTS
from ..config.choices import choice_class
from ..config.study import DEFAULT_SOLVER, Numerics, Study
from . import store

BOUNDARY = (0.1, 0.9)  # reference success rates of the points whose rate must hold closely
METRIC_FLOORS = {
    # the scale below which a metric's shift counts as absolute (m, rad)
    "position_rms_window": 1e-3,
    "yaw_rms_window": 1e-3,
    "estimation_rms_position": 1e-3,
    "peak_tilt": 1e-2,
}
PRECISION_COST = {64: 1.0, 32: 0.6}  # relative cost of an evaluation in each precision
PER_PERIOD_EVALUATIONS = 4  # the per-period work, in evaluations of the vector field
# XLA's options for the pilot's programs, by platform. A pilot runs a few hundred trajectories a
# program, so compiling is most of its time: on a CPU, XLA's loop emitters with LLVM at level 1
# and its expensive passes off compile in about half the time (docs/performance.md), and its
# paired outcomes move by rounding only. A candidate run in chunks of the sweep's own size
# compiles as the sweep does instead: chosen, its program is the sweep's (compiled once).
COMPILER_OPTIONS = {
    "cpu": {
        "xla_cpu_use_fusion_emitters": False,
        "xla_backend_optimization_level": 1,
        "xla_llvm_disable_expensive_passes": True,
    }
}


def method(name: str):
    """The Runge-Kutta method of a ``sim.solver`` name (an instance)."""
    return choice_class("sim.solver", name)()


def relative_cost(numerics: Numerics, reference: Numerics, period: float) -> float:
    """The cost model that orders the candidates (a model, not a measurement): the vector
    field's evaluations per sensor period (:meth:`~quadjax.simulation.solvers.Tableau.evaluations`)
    plus :data:`PER_PERIOD_EVALUATIONS` for the per-period work, times the precision's factor,
    relative to the reference's. For RK4 it is (steps per period + 1) x the factor."""

    def cost(n: Numerics) -> float:
        steps = round(period / n.dt)
        evaluations = method(n.solver).tableau.evaluations(steps)
        return (evaluations + PER_PERIOD_EVALUATIONS) * PRECISION_COST[n.precision]

    return cost(numerics) / cost(reference)


def mcnemar_p_value(b: int, c: int) -> float:
    """Two-sided exact McNemar p-value: ``min(b, c)`` in ``b + c`` fair coin flips (integer
    arithmetic, exact before the final rounding)."""
    from math import comb

    n = b + c
    if n == 0:
        return 1.0
    tail = sum(comb(n, k) for k in range(min(b, c) + 1))
    return min(1.0, 2 * tail / 2**n)


@dataclass
class CandidateRow:
    """One line of a pilot's table: a candidate against the reference on the same pairs."""

    variant: str
    solver: str  # the method's sim.solver name
    dt: float
    precision: int
    cost: float  # relative to the reference (:func:`relative_cost`)
    pairs: int
    ref_only: int  # pairs that succeed at the reference only (b)
    candidate_only: int  # ... at the candidate only (c)
    p_value: float  # McNemar's
    rate_shift: float  # (c - b) / pairs
    worst_point_shift: float  # largest |rate shift| at a point near the boundary (nan: none)
    boundary_points: int
    extra_divergences: int
    metric_shifts: dict = field(default_factory=dict)  # metric -> [median, q95] relative shift
    accepted: bool = False
    reasons: list = field(default_factory=list)  # why not accepted
    chosen: bool = False

    @property
    def flip_rate(self) -> float:
        return (self.ref_only + self.candidate_only) / max(self.pairs, 1)


@dataclass
class PilotResult:
    """The choice for every variant, the pilot's table and its cost."""

    numerics: dict[str, dict]  # variant label -> {"sim.dt": ..., "sim.precision": ...}
    reasons: dict[str, str]  # variant label -> how its numerics were decided
    rows: list[CandidateRow]
    trajectories: int  # run by the pilot
    seconds: float  # wall time of the pilot, compilation included
    key: str  # the cache key
    run_now: bool = False  # run by this call (not read back from a file)

    def to_json(self) -> dict:
        doc = {**asdict(self), "rows": [asdict(row) for row in self.rows]}
        doc.pop("run_now")
        return doc

    @classmethod
    def from_json(cls, doc: dict) -> PilotResult:
        rows = [CandidateRow(**{"solver": DEFAULT_SOLVER, **row}) for row in doc["rows"]]
        return cls(**{**doc, "rows": rows})

    def records(self) -> list[dict]:
        """One flat record per candidate tried (the columns of ``pilot.csv``)."""
        columns = [f.name for f in fields(CandidateRow) if f.name not in ("metric_shifts",)]
        names = list(dict.fromkeys(n for row in self.rows for n in row.metric_shifts))
        records = []
        for row in self.rows:
            record = {name: getattr(row, name) for name in columns}
            record["reasons"] = "; ".join(row.reasons)
            record["flip_rate"] = row.flip_rate
            for name in names:
                median, q95 = row.metric_shifts.get(name, (float("nan"), float("nan")))
                record[f"{name}_shift_median"] = median
                record[f"{name}_shift_q95"] = q95
            records.append(record)
        return records

    def columns(self) -> list[str]:
        names = list(dict.fromkeys(n for row in self.rows for n in row.metric_shifts))
        base = [f.name for f in fields(CandidateRow) if f.name != "metric_shifts"]
        return [*base, "flip_rate", *(f"{n}_shift_{q}" for n in names for q in ("median", "q95"))]

    def table(self):
        """The table as a ``pandas.DataFrame`` (one row per candidate tried)."""
        import pandas as pd

        return pd.DataFrame(self.records(), columns=self.columns())

    def csv(self) -> str:
        """The table as CSV text (``pilot.csv``), without pandas."""
        import csv
        import io

        text = io.StringIO()
        writer = csv.DictWriter(text, fieldnames=self.columns(), lineterminator="\n")
        writer.writeheader()
        writer.writerows(self.records())
        return text.getvalue()

    def lines(self) -> list[str]:
        """The table for the console: one line per candidate."""
        out = []
        for row in self.rows:
            shifts = max((q95 for _, q95 in row.metric_shifts.values()), default=float("nan"))
            setting = f"{row.solver} {row.dt * 1e3:g} ms {row.precision}-bit"
            if not row.pairs:
                out.append(f"  {row.variant}: {setting}, cost {row.cost:.2f}: not tried "
                           f"({'; '.join(row.reasons)})")  # fmt: skip
                continue
            verdict = "chosen" if row.chosen else ("accepted" if row.accepted else "rejected")
            out.append(
                f"  {row.variant}: {setting}, cost "
                f"{row.cost:.2f}: flips {row.ref_only}+{row.candidate_only}/{row.pairs} "
                f"(p {row.p_value:.2f}), rate {row.rate_shift:+.3f}, boundary "
                f"{row.worst_point_shift:.3f} at {row.boundary_points} points, extra divergences "
                f"{row.extra_divergences}, metric shift q95 {shifts:.2%}: {verdict}"
                + (f" ({'; '.join(row.reasons)})" if row.reasons else "")
            )
        for label, reason in self.reasons.items():
            n = self.numerics[label]
            solver = n.get("sim.solver", DEFAULT_SOLVER)
            out.append(f"  {label}: {solver} {n['sim.dt'] * 1e3:g} ms, {n['sim.precision']}-bit "
                       f"({reason})")  # fmt: skip
        return out


def pilot_points(study: Study, variant: int, count: int) -> np.ndarray:
    """Up to ``count`` grid points of ``variant`` spread over its grid: its corners first, then
    the point farthest from those chosen (maximin in the grid's index space, each dimension
    scaled to [0, 1]). Deterministic."""
    dims = [d for d in study.dimensions if d.name != "variant"]
    shape = [d.size for d in dims]
    per_variant = study.n_points // study.n_variants
    if not shape:
        return np.asarray([variant * per_variant])
    index = np.asarray(list(itertools.product(*(range(n) for n in shape))), float)
    unit = index / np.maximum(np.asarray(shape, float) - 1, 1)
    corners = [
        int(np.argmin(np.abs(unit - np.asarray(c, float)).sum(1)))
        for c in itertools.product((0, 1), repeat=len(shape))
    ]
    chosen = list(dict.fromkeys(corners))[:count]
    while len(chosen) < min(count, len(unit)):
        distance = np.min(np.linalg.norm(unit[:, None, :] - unit[None, chosen, :], axis=-1), axis=1)
        distance[chosen] = -1
        chosen.append(int(np.argmax(distance)))
    return np.sort(np.asarray(chosen)) + variant * per_variant


def pilot_key(study: Study, devices) -> str:
    """What a pilot's outcome depends on: the study as run before any choice (not its success
    thresholds), the pilot's settings, the code and the device count."""
    from .compile import source_digest

    text = json.dumps(
        [study.digest(with_numerics=False), study.config.pilot.model_dump(mode="json"),
         store.package_versions(), source_digest(), len(devices)],
        sort_keys=True,
    )  # fmt: skip
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def _successes(study: Study, outcomes: dict, noise_std) -> np.ndarray:
    values = {name: np.asarray(outcomes[name]) for name in CRITERION_INPUTS}
    return np.asarray(study.success_criterion().evaluate(values, noise_std), bool)


def compare(variant: str, reference: Numerics, candidate: Numerics, cost: float, ref: dict,
            cand: dict, ok_ref, ok_cand, settings) -> CandidateRow:  # fmt: skip
    """The paired statistics of ``cand`` against ``ref`` (outcomes shaped (points, seeds))."""
    n = ok_ref.size
    b = int((ok_ref & ~ok_cand).sum())
    c = int((~ok_ref & ok_cand).sum())
    rates = ok_ref.mean(axis=1)
    near = (rates >= BOUNDARY[0]) & (rates <= BOUNDARY[1])
    point_shift = np.abs(ok_cand.mean(axis=1) - rates)
    worst = float(point_shift[near].max()) if near.any() else float("nan")
    extra = int((np.asarray(cand["diverged"]) & ~np.asarray(ref["diverged"])).sum())
    shifts = {}
    for name in CRITERION_INPUTS:
        if name == "diverged":
            continue
        r, k = np.asarray(ref[name], float).ravel(), np.asarray(cand[name], float).ravel()
        both = np.isfinite(r) & np.isfinite(k)
        if not both.any():
            continue
        relative = np.abs(k[both] - r[both]) / np.maximum(np.abs(r[both]), METRIC_FLOORS[name])
        shifts[name] = [float(np.median(relative)), float(np.quantile(relative, 0.95))]
    row = CandidateRow(
        variant=variant, solver=candidate.solver, dt=candidate.dt, precision=candidate.precision,
        cost=cost, pairs=n,
        ref_only=b, candidate_only=c, p_value=mcnemar_p_value(b, c),
        rate_shift=(c - b) / n, worst_point_shift=worst, boundary_points=int(near.sum()),
        extra_divergences=extra, metric_shifts=shifts,
    )  # fmt: skip
    seeds = ok_ref.shape[1]
    if row.p_value < settings.significance:
        row.reasons.append(f"McNemar p = {row.p_value:.3f} < {settings.significance}")
    if abs(row.rate_shift) > settings.rate_tolerance:
        row.reasons.append(f"success rate moved by {row.rate_shift:+.3f}")
    if near.any() and worst > max(settings.point_tolerance, 1.0 / seeds) + 1e-12:
        row.reasons.append(f"a boundary point's rate moved by {worst:.3f}")
    if extra:
        row.reasons.append(f"{extra} extra divergences")
    for name, (median, q95) in shifts.items():
        if median > settings.metric_tolerance.median or q95 > settings.metric_tolerance.q95:
            row.reasons.append(f"{name} shifted by {median:.2%} (median), {q95:.2%} (95th pct)")
    row.accepted = not row.reasons
    return row


def fast_modes(study: Study, variant: int) -> dict[str, complex]:
    """The loop's fast linear modes known in closed form (the reaching law's,
    :meth:`~quadjax.model.controller.AbstractController.reaching_modes`, and the observer's,
    :meth:`~quadjax.model.observer.AbstractObserver.error_modes`), each at its largest rate
    over the variant's points (and the corners of an adaptive study's box)."""
    spec = study.variant_scenario(variant).spec()
    scenarios = [study.scenarios[p] for p in study.variant_points(variant)]
    if study.adaptive is not None:
        from .adaptive import point_scenarios

        corners = itertools.product((0.0, 1.0), repeat=len(study.adaptive.keys))
        scenarios += point_scenarios(study, np.asarray(list(corners)))[0]
    modes: dict[str, complex] = {}
    for scenario in scenarios:
        for name, rate in design_modes(spec, scenario.params(array=np.asarray)).items():
            if abs(rate) > abs(modes.get(name, 0.0)):
                modes[name] = rate
    return modes


def design_modes(spec, params) -> dict[str, complex]:
    """The fast linear modes of one design (``spec``) at concrete ``params``: its reaching
    law's and its observer's."""
    return {
        **spec.controller.reaching_modes(params.controller),
        **spec.observer.error_modes(params.observer),
    }


def modes_beyond(solver, modes: dict[str, complex], dt: float, margin: float) -> list[str]:
    r"""One phrase per mode $\lambda$ with $h|\lambda|$ beyond ``margin`` times the stability
    limit of the method ``solver`` along $\lambda$ at step ``dt``."""
    reasons = []
    for name, rate in modes.items():
        limit = solver.tableau.stability_limit(rate)
        if dt * abs(rate) > margin * limit:
            reasons.append(
                f"{name}: h|lambda| = {dt * abs(rate):.3g} > {margin:g} x "
                f"{type(solver).__name__}'s stability limit {limit:.3g}"
            )
    return reasons


def unresolved_modes(study: Study, variant: int, dt: float, modes=None, solver=None) -> list[str]:
    r"""Why the step ``dt`` of ``solver`` (a method's name; default the variant's scenario's)
    cannot integrate the variant's fast modes: each mode $\lambda$ of :func:`fast_modes` with
    $h|\lambda|$ beyond ``pilot.stability_margin`` times the method's stability limit along
    $\lambda$'s direction (an empty list: every mode resolved). Beyond the limit a mode that
    decays in the loop grows in its discretisation, yet the trajectories' statistics may not
    show it: the loop can settle on a spurious fixed point inside the success band
    (docs/separation.md, the certificate of ``gains_k_poles``)."""
    solver = study.scenario_numerics(variant).solver if solver is None else solver
    modes = fast_modes(study, variant) if modes is None else modes
    return modes_beyond(method(solver), modes, dt, study.config.pilot.stability_margin)


def candidate_integrations(study: Study, variant: int):
    """``(integrations, refused)``: the (method, step) pairs a variant may run at: the
    reference's method at each step of :func:`candidate_steps`, and each method of
    ``pilot.solvers`` at each of those steps too, where the study leaves the method to the
    pilot (:meth:`~quadjax.config.study.Study.piloted_keys`), each kept only if it resolves the
    loop's fast modes (:func:`unresolved_modes`); ``refused`` maps each pair left out to the
    reasons. The reference's own pair comes first."""
    reference = study.scenario_numerics(variant)
    steps = candidate_steps(study, variant)
    solvers = [reference.solver]
    if "sim.solver" in study.piloted_keys(variant):
        solvers += [s for s in study.config.pilot.solvers if s != reference.solver]
    pairs = [(solver, dt) for solver in solvers for dt in steps]
    refused = {}
    if len(pairs) > 1:
        modes = fast_modes(study, variant)
        for solver, dt in pairs[1:]:
            reasons = unresolved_modes(study, variant, dt, modes, solver)
            if reasons:
                refused[solver, dt] = reasons
    return [pair for pair in pairs if pair not in refused], refused


def candidate_steps(study: Study, variant: int) -> list[float]:
    """The variant's reference step and each ``pilot.step_factors`` multiple of it that
    divides the sensor period and stays at or below every point's motor time constant (lagged
    actuators), where the study leaves the step to the pilot."""
    settings = study.config.pilot
    reference = study.scenario_numerics(variant)
    spec = study.variant_scenario(variant).spec()
    steps = [reference.dt]
    if "sim.dt" in study.piloted_keys(variant):
        for factor in settings.step_factors:
            dt = reference.dt * factor
            ratio = spec.period / dt
            if dt <= spec.period * (1 + 1e-9) and abs(ratio - round(ratio)) < 1e-6 * ratio:
                steps.append(dt)
    if spec.actuators.has_rotor_states:
        taus = [study.scenarios[p].plant.motor_tau for p in study.variant_points(variant)]
        for draw in study.draws:  # a drawn time constant's smallest value
            if draw.key == "plant.motor_tau":
                taus = [draw.absolute_support(tau)[0] for tau in taus]
        steps = [dt for dt in steps if dt <= min(taus)]
    return steps


def _precisions(study: Study, variant: int) -> list[int]:
    reference = study.scenario_numerics(variant)
    if "sim.precision" not in study.piloted_keys(variant):
        return [reference.precision]
    return sorted({*study.config.pilot.precisions, reference.precision})


def refused_row(variant: str, numerics: Numerics, cost: float, reasons: list[str]) -> CandidateRow:
    """The table's line for a candidate left out before any trajectory ran."""
    nan = float("nan")
    return CandidateRow(
        variant=variant, solver=numerics.solver, dt=numerics.dt, precision=numerics.precision,
        cost=cost, pairs=0,
        ref_only=0, candidate_only=0, p_value=nan, rate_shift=nan, worst_point_shift=nan,
        boundary_points=0, extra_divergences=0, reasons=list(reasons),
    )  # fmt: skip


def candidates(study: Study, variant: int) -> list[Numerics]:
    """The variant's cheaper settings, cheapest first (:func:`relative_cost`; among equal
    costs the coarser step, then the higher order): each (method, step) of
    :func:`candidate_integrations` at each precision of ``pilot.precisions``; a numeric key the
    study fixes stays the reference's."""
    reference = study.scenario_numerics(variant)
    spec = study.variant_scenario(variant).spec()
    integrations, _ = candidate_integrations(study, variant)
    precisions = _precisions(study, variant)
    options = {
        Numerics(dt, precision, solver) for solver, dt in integrations for precision in precisions
    } - {reference}
    costs = {n: relative_cost(n, reference, spec.period) for n in options}

    def order(n: Numerics):
        return costs[n], -n.dt, -method(n.solver).order, -n.precision

    return sorted((n for n in options if costs[n] < 1.0), key=order)


def pilot_size(study: Study, variant: int) -> tuple[int, int]:
    """``(points, seeds)`` of the variant's pilot: ``pilot.share`` of the variant's trajectories
    as pairs, at least ``pilot.min_pairs`` and at most ``pilot.max_pairs``, on ``pilot.points``
    grid points at most. ``seeds`` is 0 when those pairs would be more than a quarter of the
    variant's trajectories (too small a study to pilot: it runs at its reference)."""
    settings = study.config.pilot
    trajectories = len(study.variant_points(variant)) * study.config.n_seeds
    points = min(settings.points, len(study.variant_points(variant)))
    pairs = min(settings.max_pairs, max(settings.min_pairs, round(settings.share * trajectories)))
    seeds = min(study.config.n_seeds, max(1, pairs // points))
    return points, (seeds if 4 * points * seeds <= trajectories else 0)


def _pilot_study(study: Study, points: np.ndarray, seeds: int, numerics: Numerics) -> Study:
    """The ``points`` as a one-dimensional study of ``seeds`` seeds at ``numerics``: the kernel
    and draws of the study itself (same seed, same initial errors)."""
    from ..config.study import Dimension

    config = study.config.model_copy(update={"n_seeds": seeds, "variants": [], "numerics": {}})
    pilot = Study(
        config=config,
        source=study.source,
        base=study.base,
        dimensions=[Dimension("pilot_point", {"pilot_point": points.astype(float)})],
        scenarios=[study.scenarios[p] for p in points],
        error_bounds=study.error_bounds[points],
    )
    return pilot.with_numerics({"base": numerics})


def _evaluate(study: Study, points, seeds: int, numerics: Numerics, devices, chunk_size,
              candidate: bool):  # fmt: skip
    """The pilot's outcomes at ``numerics``, in chunks of at most ``chunk_size`` (no larger than
    the pilot: a chunk padded far beyond its pairs would be computed in vain), compiled with
    :data:`COMPILER_OPTIONS` unless a ``candidate`` runs in chunks of ``chunk_size`` (the
    sweep's)."""
    from .evaluator import TrajectoryEvaluator

    pilot = _pilot_study(study, points, seeds, numerics)
    size = min(chunk_size, pilot.n_trajectories)
    sweeps_program = candidate and size == chunk_size
    options = None if sweeps_program else COMPILER_OPTIONS.get(devices[0].platform)
    return TrajectoryEvaluator(pilot, devices, size, compiler_options=options).evaluate_all()


def run_pilot(study: Study, devices, chunk_size: int, log=print) -> PilotResult:
    """Choose each variant's numerics (module docstring); ``log`` gets a line per step."""
    settings = study.config.pilot
    start = time.perf_counter()
    numerics, reasons, rows, trajectories = {}, {}, [], 0
    for variant, label in enumerate(study.labels):
        reference = study.scenario_numerics(variant)
        if label in study.config.numerics:
            numerics[label], reasons[label] = study.numerics(variant), "recorded in the study"
            continue
        if not settings.enabled:
            numerics[label], reasons[label] = reference, "pilot off"
            continue
        period = study.variant_scenario(variant).spec().period
        _, refused = candidate_integrations(study, variant)
        for (solver, dt), why in refused.items():
            for precision in _precisions(study, variant):
                numeric = Numerics(dt, precision, solver)
                rows.append(refused_row(label, numeric, relative_cost(numeric, reference, period),
                                        why))  # fmt: skip
                log(f"pilot: {label}: {numeric.label()} not tried ({'; '.join(why)})")
        unresolved = unresolved_modes(study, variant, reference.dt)
        if unresolved:
            log(f"pilot: {label}: warning: the reference step leaves a fast mode unresolved "
                f"({'; '.join(unresolved)})")  # fmt: skip
        options = candidates(study, variant)
        if not options:
            fixed = study.fixed[variant]
            why = "fixed by the study" if fixed else "no cheaper setting to try"
            if refused and not fixed:
                why = "no cheaper step resolves the loop's fast modes"
            numerics[label], reasons[label] = reference, why
            continue
        n_points, seeds = pilot_size(study, variant)
        if not seeds:
            numerics[label] = reference
            reasons[label] = (
                "the reference: a study too small for its pilot (its pairs would be more than a "
                "quarter of the variant's trajectories)"
            )
            continue
        pairs = n_points * seeds
        points = pilot_points(study, variant, n_points)
        noise_std = np.asarray([study.scenarios[p].params(array=np.asarray).noise_std
                                for p in points])[:, None]  # fmt: skip
        noise_std = np.broadcast_to(noise_std, (len(points), seeds))
        log(f"pilot: {label}: the reference ({reference.label()}) on {len(points)} points x "
            f"{seeds} seeds")  # fmt: skip
        ref = _evaluate(study, points, seeds, reference, devices, chunk_size, candidate=False)
        trajectories += pairs
        ok_ref = _successes(study, ref, noise_std)
        numerics[label], reasons[label] = reference, "the reference: no candidate was accepted"
        for candidate in options:
            cand = _evaluate(study, points, seeds, candidate, devices, chunk_size, candidate=True)
            trajectories += pairs
            ok_cand = _successes(study, cand, noise_std)
            row = compare(label, reference, candidate, relative_cost(candidate, reference, period),
                          ref, cand, ok_ref, ok_cand, settings)  # fmt: skip
            rows.append(row)
            if row.accepted:
                row.chosen = True
                numerics[label], reasons[label] = candidate, "chosen by the pilot"
                break
    chosen = {
        label: {"sim.dt": n.dt, "sim.precision": n.precision, "sim.solver": n.solver}
        for label, n in numerics.items()
    }
    return PilotResult(chosen, reasons, rows, trajectories, time.perf_counter() - start, "")


def _cache_path(key: str) -> Path | None:
    cache_dir = jax.config.jax_compilation_cache_dir
    return Path(cache_dir) / "quadjax-pilots" / f"{key}.json" if cache_dir else None


def _read(path: Path | None, key: str) -> PilotResult | None:
    if path is None or not path.exists():
        return None
    try:
        result = PilotResult.from_json(json.loads(path.read_text()))
    except (OSError, ValueError, TypeError, KeyError):
        return None
    return result if result.key == key else None


def choose_numerics(study: Study, out: Path | None, devices, chunk_size: int, log=print):
    """``(study with each variant's numerics recorded, PilotResult or None)``: the pilot's
    choice, read from ``OUT/pilot.json`` or the cache when this study was piloted before, else
    run (and kept in the cache; :func:`write_pilot` writes it to ``OUT``). A study with nothing
    to choose is returned as it is."""
    if not study.needs_pilot:
        return study, None
    key = pilot_key(study, devices)
    local = None if out is None else Path(out) / "pilot.json"
    result = _read(local, key) or _read(_cache_path(key), key)
    if result is None:
        result = run_pilot(study, devices, chunk_size, log)
        result.key, result.run_now = key, True
        cached = _cache_path(key)
        if cached is not None:
            try:
                cached.parent.mkdir(parents=True, exist_ok=True)
                store.atomic_write_bytes(cached, json.dumps(result.to_json(), indent=1).encode())
            except OSError:
                pass  # an unwritable cache costs a pilot next time
    else:
        log(f"pilot: reused ({result.trajectories} trajectories, {result.seconds:.1f} s when run)")
    for line in result.lines():
        log(line)
    chosen = {
        label: study.recorded_numerics(study.labels.index(label), {
            "dt": n["sim.dt"], "precision": n["sim.precision"], "solver": n.get("sim.solver")})
        for label, n in result.numerics.items()
    }  # fmt: skip
    return study.with_numerics(chosen), result


def read_pilot(out: Path) -> PilotResult | None:
    """The pilot a results folder records (``OUT/pilot.json``), or None."""
    path = Path(out) / "pilot.json"
    if not path.exists():
        return None
    return PilotResult.from_json(json.loads(path.read_text()))


def write_pilot(out: Path, result: PilotResult) -> None:
    """``OUT/pilot.json`` (what a resumed study reads back) and ``OUT/pilot.csv`` (the table)."""
    store.atomic_write_bytes(out / "pilot.json", json.dumps(result.to_json(), indent=1).encode())
    store.atomic_write_bytes(out / "pilot.csv", result.csv().encode())
