"""A self-contained HTML report of a results folder: study, headline numbers, figures, Theorem 1.

One file with every figure embedded (base64 PNG), no scripts and no external resources, so it
opens in any browser without a server.
"""

from __future__ import annotations

import base64
import html
import json
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd
import xarray as xr

from ..analysis.cells import CellTable, clopper_pearson, grid_dims
from ..analysis.success import success, valid_mask
from ..config.study import DEFAULT_SOLVER
from ..simulation.divergence import DIVERGENCE_CHECKS, DIVERGENCE_REASONS

if TYPE_CHECKING:
    from ..engine.pilot import PilotResult

# The report fits the page's width (a laptop's 1280 px and narrower): images scale to it, a wide
# table scrolls inside its own box, long text wraps.
STYLE = """
*, *::before, *::after { box-sizing: border-box; }
body { font-family: sans-serif; max-width: 1100px; margin: 2em auto; padding: 0 1em; color: #222;
       overflow-wrap: break-word; }
div.table { max-width: 100%; overflow-x: auto; margin: 0.5em 0 1.5em; }
table { border-collapse: collapse; }
th, td { border: 1px solid #bbb; padding: 0.25em 0.6em; text-align: right; }
th { background: #eee; } td.text, th.text { text-align: left; }
td.text { min-width: 8em; max-width: 40em; overflow-wrap: anywhere; }
figure { margin: 1.5em 0; } figure img { display: block; max-width: 100%; height: auto;
                                        border: 1px solid #ddd; }
figcaption { font-style: italic; margin-top: 0.3em; }
pre { background: #f6f6f6; padding: 0.8em; max-width: 100%; overflow-x: auto; font-size: 85%; }
"""


def _fmt(value) -> str:
    if isinstance(value, float | np.floating):
        return "n/a" if not np.isfinite(value) else f"{value:.4g}"
    return html.escape(str(value))


def table_html(frame: pd.DataFrame, text_columns=()) -> str:
    """A table in its own box, which scrolls horizontally when the table is wider than the page;
    ``text_columns`` are left-aligned and wrap."""
    head = "".join(
        f"<th class='text'>{html.escape(str(c))}</th>"
        if c in text_columns
        else f"<th>{html.escape(str(c))}</th>"
        for c in frame.columns
    )
    rows = []
    for _, row in frame.iterrows():
        cells = "".join(
            f"<td class='text'>{_fmt(row[c])}</td>"
            if c in text_columns
            else f"<td>{_fmt(row[c])}</td>"
            for c in frame.columns
        )
        rows.append(f"<tr>{cells}</tr>")
    return f"<div class='table'><table><tr>{head}</tr>{''.join(rows)}</table></div>"


def _value_text(value) -> str:
    """A coordinate value as text: a number, or a label (the variants)."""
    return f"{value:g}" if isinstance(value, int | float | np.number) else str(value)


def _values_text(values) -> str:
    return ", ".join(_value_text(v) for v in values)


def describe(table: CellTable, quantity: str) -> str:
    """One sentence on what a figure shows, generated from its numbers."""
    cells = table.cells
    axes = table.axes
    if quantity == "success":
        level = max(table.levels)
        labels = cells[f"label_{level:g}"].values
        counts = {name: int(np.sum(labels == name)) for name in ("holds", "fails", "undecided")}
        sentence = (
            f"Success ≥ {level:.0%} holds (at {table.confidence:.0%} confidence) in "
            f"{counts['holds']} of {labels.size} cells, fails in {counts['fails']} and is "
            f"undecided in {counts['undecided']}"
        )
        x = cells[axes[0]].values if axes[0] in cells.coords else np.arange(labels.shape[0])
        if len(axes) == 2:
            everywhere = np.all(labels == "holds", axis=1)
            if everywhere.any():
                sentence += (
                    f"; it holds at every {axes[1]} swept for {axes[0]} in "
                    f"{{{_values_text(x[everywhere])}}}"
                )
            else:
                sentence += f"; no {axes[0]} holds it at every {axes[1]} swept"
        else:
            holds = labels == "holds"
            if holds.any():
                sentence += f"; it holds for {axes[0]} in {{{_values_text(x[holds])}}}"
        rate = cells["success_rate"].values
        best = np.unravel_index(np.nanargmax(rate), rate.shape)
        where = ", ".join(
            f"{a} = {_value_text(cells[a].values[i])}"
            for a, i in zip(axes, best)
            if a in cells.coords
        )
        return sentence + f". The highest rate, {rate[best]:.2f}, is at {where}."
    if quantity == "diverged":
        rate = cells["diverged_rate"].values
        worst = np.unravel_index(np.nanargmax(rate), rate.shape)
        where = ", ".join(
            f"{a} = {_value_text(cells[a].values[i])}"
            for a, i in zip(axes, worst)
            if a in cells.coords
        )
        share = float(np.mean(rate > 0.5))
        return (
            f"Trajectories diverge at a rate of {float(np.nanmean(rate)):.2f} over these cells; "
            f"{share:.0%} of the cells lose more than half their seeds, and the worst, "
            f"{rate[worst]:.2f}, is at {where}."
        )
    column = f"{table.metric}_q{50 if quantity == 'median' else 95}"
    values = cells[column].values
    if not np.isfinite(values).any():
        return f"No trajectory reaches the end in any cell, so {table.metric} is undefined."
    low, high = np.nanargmin(values), np.nanargmax(values)
    return (
        f"The {'median' if quantity == 'median' else '95th percentile'} of {table.metric} ranges "
        f"from {np.nanmin(values):.3g} to {np.nanmax(values):.3g} over the cells "
        f"(index {np.unravel_index(low, values.shape)} to {np.unravel_index(high, values.shape)})."
    )


def headline(ds: xr.Dataset, confidence: float = 0.95) -> pd.DataFrame:
    ok = success(ds)
    n = int(valid_mask(ds).sum())
    k = int(ok.sum())
    low, high = clopper_pearson(k, n, confidence)
    adaptive = "adaptive" in ds.attrs
    return pd.DataFrame([{
        "trajectories": n,
        "points" if adaptive else "grid points":
            int(np.prod([ds.sizes[d] for d in grid_dims(ds)])) if grid_dims(ds) else 1,
        "seeds per point": int(ds.sizes["seed"]) if "valid" not in ds else
        f"{int(ds['n'].min())}-{int(ds['n'].max())} ({'adaptive' if adaptive else 'refined'})",
        "success rate": k / n,
        f"{confidence:.0%} interval": f"[{float(low):.3f}, {float(high):.3f}]",
        "diverged": float(ds["diverged"].sum()) / n,
    }])  # fmt: skip


def divergence_counts(ds: xr.Dataset) -> pd.DataFrame:
    codes = ds["divergence_reason"].values.ravel()
    meanings = {c.name: c.meaning for c in DIVERGENCE_CHECKS}
    rows = [
        {
            "reason": name,
            "count": int(np.sum(codes == index)),
            "meaning": meanings.get(name, "not diverged"),
        }
        for index, name in enumerate(DIVERGENCE_REASONS)
    ]
    return pd.DataFrame(rows)


def write_report(
    ds: xr.Dataset,
    out: str | Path,
    figures: list[tuple[Path, str]],
    theorem1: pd.DataFrame | None = None,
    theorem1_summary: str | None = None,
    pilot: PilotResult | None = None,
    unread_axes: dict[str, list[str]] | None = None,
    adaptive: dict | None = None,
    local: pd.DataFrame | None = None,
    local_summary: str | None = None,
) -> Path:
    """Write the report of a results dataset to ``out`` (``RESULTS/report.html``).

    ``figures`` are (PNG path, sentence) pairs; ``theorem1`` the per-grid-point table of
    :func:`quadjax.analysis.theorem1.certified_table`, with its summary sentence; ``pilot`` the
    pilot that chose the step and precision (``RESULTS/pilot.json``), if one ran;
    ``unread_axes`` the axes each variant's designs do not read (:meth:`Study.unread_axes`);
    ``adaptive`` the summary of an adaptive map (its dataset's ``adaptive`` attribute);
    ``local`` the local certificate's table
    (:func:`quadjax.engine.certificates.local_certificate_table`), with its summary sentence.
    """
    out = Path(out)
    study_yaml = ds.attrs.get("study", "")
    name = next((line.split(":", 1)[1].strip() for line in study_yaml.splitlines()
                 if line.startswith("name:")), "results")  # fmt: skip
    versions = json.loads(ds.attrs.get("versions", "{}"))
    facts = pd.DataFrame([
        {"item": "study hash", "value": ds.attrs.get("study_hash", "")},
        {"item": "versions", "value": ", ".join(f"{k} {v}" for k, v in versions.items())},
        {"item": "precision", "value": ds.attrs.get("precision", "")},
        {"item": "step and precision by variant", "value": ds.attrs.get("numerics", "")},
        {"item": "wall time (s)", "value": f"{float(ds.attrs.get('wall_time_s', float('nan'))):.1f}"},
        {"item": "git commit", "value": ds.attrs.get("git_commit", "")},
        {"item": "success criterion", "value": ds.attrs.get("success_criterion", "")},
    ])  # fmt: skip
    ignored = {label: keys for label, keys in (unread_axes or {}).items() if keys}
    if ignored:
        said = "; ".join(f"{label}: {', '.join(keys)}" for label, keys in ignored.items())
        facts.loc[len(facts)] = {"item": "axes a variant's design does not read", "value": said}
    parts = [
        "<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'>"
        "<meta name='viewport' content='width=device-width, initial-scale=1'>",
        f"<title>quadjax report: {html.escape(name)}</title><style>{STYLE}</style></head><body>",
        f"<h1>quadjax report: {html.escape(name)}</h1>",
        "<h2>Headline</h2>",
        table_html(headline(ds)),
        "<h2>Figures</h2>",
    ]
    for path, sentence in figures:
        data = base64.b64encode(Path(path).read_bytes()).decode()
        parts.append(
            f"<figure><img alt='{html.escape(Path(path).stem)}' src='data:image/png;base64,{data}'>"
            f"<figcaption>{html.escape(sentence)}</figcaption></figure>"
        )
    if adaptive is not None:
        parts.append("<h2>Adaptive map: the budget and where it went</h2>")
        spent = pd.DataFrame([{
            "budget": adaptive["budget"], "trajectories spent": adaptive["spent"],
            "points": adaptive["points"], "initial points": adaptive["initial_points"],
            "rounds": adaptive["rounds"], "why it stopped": adaptive["stop"],
            "model length scales (box units)": ", ".join(f"{v:.3g}" for v in
                                                         adaptive["length_scales"]),
        }])  # fmt: skip
        parts.append(table_html(spent, ("why it stopped", "model length scales (box units)")))
        parts.append("<p>Each point's decisions, seeds and interval: <code>RESULTS/points.csv"
                     "</code>; the histogram above shows the seeds by distance to the boundary."
                     "</p>")  # fmt: skip
    parts += [
        "<h2>Divergence reasons</h2>",
        table_html(divergence_counts(ds), ("reason", "meaning")),
    ]
    parts.append("<h2>Theorem 1 of the paper, evaluated</h2>")
    if theorem1 is None:
        parts.append(
            "<p>Not evaluated for this folder (run <code>quadjax plot RESULTS --theorem1</code>).</p>"
        )
    else:
        parts.append(f"<p>{html.escape(theorem1_summary or '')}</p>")
        parts.append(table_html(theorem1))
    parts.append("<h2>Local certificate: the one-period map at the reference</h2>")
    if local is None:
        parts.append("<p>Not evaluated for this folder (run <code>quadjax plot RESULTS "
                     "--certificate</code>).</p>")  # fmt: skip
    else:
        parts.append(f"<p>{html.escape(local_summary or '')}</p>")
        parts.append(table_html(local, ("not_applicable",)))
    parts.append("<h2>Step and precision</h2>")
    numerics = html.escape(ds.attrs.get("numerics", ""))
    if pilot is None:
        parts.append(
            f"<p>No pilot: each variant ran at the step and precision its scenario gives "
            f"({numerics}).</p>"
        )
    else:
        decisions = "; ".join(
            f"{label}: {n.get('sim.solver', DEFAULT_SOLVER)} {n['sim.dt'] * 1e3:g} ms, "
            f"{n['sim.precision']}-bit ({pilot.reasons[label]})"
            for label, n in pilot.numerics.items()
        )
        parts.append(
            f"<p>{html.escape(decisions)}. The pilot ran {pilot.trajectories} trajectories in "
            f"{pilot.seconds:.1f} s (<code>RESULTS/pilot.csv</code>): the candidates tried, "
            "cheapest first, against the reference on the same seeds; the first accepted runs "
            "the variant.</p>"
        )
        if pilot.rows:
            table = pilot.table()
            shown = ["variant", "dt", "precision", "cost", "pairs", "ref_only", "candidate_only",
                     "p_value", "rate_shift", "worst_point_shift", "extra_divergences",
                     "chosen", "reasons"]  # fmt: skip
            parts.append(table_html(table[shown], ("variant", "reasons")))
    parts += [
        "<h2>Study</h2>",
        table_html(facts, ("item", "value")),
        f"<details><summary>resolved study file</summary><pre>{html.escape(study_yaml)}</pre></details>",
        "</body></html>",
    ]
    out.write_text("\n".join(parts), encoding="utf-8")
    return out
