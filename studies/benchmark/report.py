"""``benchmark.md``: the run's stamp, then each section that ran, from ``benchmark.json``."""

from __future__ import annotations


def stamp_lines(report) -> list[str]:
    s = report["stamp"]
    m = s["machine"]
    clean = {True: "clean tree", False: "uncommitted changes", None: "tree state unknown"}
    statuses = report["sections"]
    ran = [name for name, status in statuses.items() if status == "run"]
    not_run = [f"{name} ({status})" for name, status in statuses.items() if status != "run"]
    return [
        "| run | |",
        "|---|---|",
        f"| commit | `{s['commit']}` ({clean[s['clean']]}) |",
        f"| date | {s['date_utc']} (UTC) |",
        f"| machine | {m['cpu_model']}, {m['logical_cores']} logical cores, {m['platform']} |",
        f"| Python, JAX, jaxlib | {s['python']}, {s['jax']}, {s['jaxlib']} |",
        f"| JAX backend | {s['backend']}, {s['local_devices']} local device(s) "
        f"({s['device_kind']}), {'64' if s['x64'] else '32'}-bit |",
        f"| command | `{s['command']}` |",
        f"| sections run | {', '.join(ran) or 'none'} |",
        f"| not run | {', '.join(not_run) or 'none'} |",
    ]


def markdown(report) -> str:
    from quadjax.config.study import DEFAULT_SOLVER

    settings = report["settings"]
    lines = ["# quadjax benchmark", "", *stamp_lines(report), ""]
    for name, message in report.get("errors", {}).items():
        lines += [f"Section `{name}` failed: `{message}`", ""]
    lines += [
        f"Paper scenario, {settings['horizon_s']:g} s horizon, noise on, output feedback, "
        f"{settings['solver']} with dt = {settings['dt'] * 1e3:.2f} ms (the default), "
        f"{'64' if settings['x64'] else '32'}-bit. Batches are split over {settings['devices']} "
        f"{settings['platform'].upper()} device(s).",
        "",
    ]
    if report.get("throughput"):
        lines += ["Throughput of the solve (one metric kept, as the baselines keep only the final "
                  "state):", "", "| batch | trajectories/s |", "|---|---|"]  # fmt: skip
        lines += [f"| {r['batch']} | {r['trajectories_per_s']:.1f} |" for r in report["throughput"]]
        lines.append("")
    if report.get("designs"):
        base = report["designs"][0]["trajectories_per_s"]
        lines += [f"Each design (docs/designs.md) at batch {report['designs'][0]['batch']}, "
                  "against the paper's in the same run; compilation with the persistent cache off:",
                  "", "| design | trajectories/s | relative to the paper's | compilation |",
                  "|---|---|---|---|"]  # fmt: skip
        lines += [f"| {r['design']} | {r['trajectories_per_s']:.1f} | "
                  f"{r['trajectories_per_s'] / base:.2f} | {r['compile_s']:.1f} s |"
                  for r in report["designs"]]  # fmt: skip
        lines.append("")
    if report.get("kernel_profile"):
        lines += ["The sweep kernel on one device (section `kernel_profile`): the whole kernel, and "
                  "the share of its time that the per-period work takes (the integration of each "
                  "period replaced by a scaling of the state); the field evaluations per second "
                  "follow from the rest:", "",
                  "| method | step | precision | trajectories/s | per-period work | "
                  "field evaluations/s |", "|---|---|---|---|---|---|"]  # fmt: skip
        lines += [f"| {r.get('solver', DEFAULT_SOLVER)} | {r['dt_ms']:g} ms | {r['precision']}-bit | {r['trajectories_per_s']:.0f} | "
                  f"{r['per_period_share']:.0%} | {r['field_evaluations_per_s'] / 1e6:.2f} M |"
                  for r in report["kernel_profile"]]  # fmt: skip
        lines.append("")
    if report.get("sustained"):
        r = report["sustained"]
        chosen = r["numerics"]
        at = "" if chosen is None else (f" at the pilot's {chosen.get('sim.solver', DEFAULT_SOLVER)} "
                                        f"{chosen['sim.dt'] * 1e3:g} ms, "
                                        f"{chosen['sim.precision']}-bit")  # fmt: skip
        lines += [f"A default `quadjax sweep` of {r['n_trajectories']} trajectories{at} "
                  f"(section `sustained`): {r['sustained_trajectories_per_s']:.0f} "
                  f"trajectories/s from its first stored chunk to its last, "
                  f"{r['sustained_over_raw']:.0%} of the same program's raw "
                  f"{r['raw_trajectories_per_s']:.0f}/s on the same devices; "
                  f"{r['wall_s']:.1f} s in all, the pilot's {r['pilot_s'] or 0:.1f} s "
                  f"({r['pilot_trajectories'] or 0} trajectories) included.", ""]  # fmt: skip
    if report.get("compile"):
        c = report["compile"]
        lines += [f"A sweep of {c.get('n_trajectories', 64)} trajectories in a fresh process, from process start to the first "
                  f"computed results (to the written dataset): cold, empty cache "
                  f"{c['cold']['first_result_s']:.1f} s ({c['cold']['total_s']:.1f} s); warm, persistent "
                  f"cache filled {c['warm']['first_result_s']:.1f} s ({c['warm']['total_s']:.1f} s). "
                  f"A process that imports quadjax.cli alone takes {c['import_s']:.1f} s.", ""]  # fmt: skip
        if c.get("piloted"):
            p = c["piloted"]
            share = (p["pilot_s"] or 0) / p["total_s"]
            lines += [f"A default sweep of {p['n_trajectories']} trajectories in a fresh process with an "
                      f"empty cache: {p['total_s']:.1f} s, its pilot's {p['pilot_s'] or 0:.1f} s "
                      f"({p['pilot_trajectories']} trajectories) included: {share:.0%} of the whole.", ""]  # fmt: skip
    if report.get("demo"):
        d = report["demo"]
        seeds = (
            "its shipped seeds per cell" if d["seeds"] is None else f"{d['seeds']} seeds per cell"
        )
        lines += [f"`quadjax demo` ({seeds}, one device per core), each a fresh process: "
                  f"{d['cold']['wall_s']:.0f} s with an empty compilation cache, "
                  f"{d['warm']['wall_s']:.0f} s with the cache it filled; peak memory "
                  f"{max(d['cold']['peak_gb'], d['warm']['peak_gb']):.2f} GB.", ""]  # fmt: skip
    if report.get("memory"):
        lines += ["| `quadjax sweep`, all metrics | horizon | peak memory | wall, empty cache | "
                  "wall, cache filled (sustained) |", "|---|---|---|---|---|"]  # fmt: skip
        lines += [f"| {m['n_trajectories']} | {m['horizon_s']:g} s | {m['peak_gb']:.2f} GB | "
                  f"{m['wall_s']:.0f} s ({m['trajectories_per_s']:.0f} trajectories/s) | "
                  f"{m['warm_wall_s']:.0f} s ({m['warm_trajectories_per_s']:.0f} trajectories/s) |"
                  for m in report["memory"]]  # fmt: skip
        lines.append("")
    if report.get("work_precision"):
        n = report["work_precision"][0].get("seeds", "")
        lines += [f"Final-position error over {n} seeds against Dopri8 at dt = 0.01/128 on the same noise:", "",
                  "| solver | dt | max error | median error | trajectories/s |", "|---|---|---|---|---|"]  # fmt: skip
        lines += [f"| {r['solver']} | {r['dt'] * 1e3:.2f} ms | {r['max_final_position_error_m']:.1e} m | "
                  f"{r['median_final_position_error_m']:.1e} m | {r['trajectories_per_s']:.1f} |"
                  for r in report["work_precision"]]  # fmt: skip
        lines.append("")
    if report.get("float32"):
        f = report["float32"]
        lines += [f"32-bit floats (`QUADJAX_X64=0`), same solver and step: {f['trajectories_per_s']:.0f} "
                  f"trajectories/s at batch {f.get('batch', 1024)}; final-position error against the 64-bit reference: "
                  f"max {f['max_final_position_error_m']:.1e} m, median {f['median_final_position_error_m']:.1e} m.", ""]  # fmt: skip
    if report.get("tuning_gradient"):
        lines += gradient_lines(report["tuning_gradient"], settings["adjoint_precision"])
    if report.get("baselines"):
        lines += baseline_lines(report)
    if report.get("compare"):
        lines += compare_lines(report["compare"])
    return "\n".join(lines).rstrip("\n") + "\n"


def gradient_lines(g, default_precision) -> list[str]:
    fw = g["forward"]
    reverse_rows = [(f"reverse (`grad`), {pass_}{note}", g[f"{key}_cold"], g[f"{key}_warm"])
                    for key, bits, pass_ in (("reverse", 64, "64-bit checkpointed loop"),
                                             ("reverse32", 32, "32-bit pass from kept stage inputs"))
                    for note in [" (default)" if bits == default_precision else ""]
                    if f"{key}_warm" in g]  # fmt: skip
    rw = reverse_rows[0][2]
    compile_forward = fw["first_call_s"] - fw["gradient_s"]
    lines = [f"Gradient of the tuning objective (configs/tune_paper.yaml: "
             f"{len(g['minibatch']['labels'])} free values, mean ISE cost) over {g['batch']} "
             f"trajectories of {g.get('horizon_s', 10):g} s. Each first call with an empty compilation cache ran "
             "in a process of its own (the peak memory is that process's); with the cache "
             "filled, one process timed the solve and both reverse gradients in turn, each "
             "keeping its fastest call, since this machine's speed varies within minutes. "
             f"The forward solve of the same trajectories ran at "
             f"{g['batch'] / rw['solve_s']:.0f} trajectories/s there. Compilation is the "
             "first call less one gradient's time (the forward mode's with the cache filled "
             "by the reverse mode's runs, which it does not share):", "",
             "| mode | gradient | forward solve | ratio | compilation, empty cache | "
             "compilation, cache filled | peak memory |", "|---|---|---|---|---|---|---|"]  # fmt: skip
    lines += [f"| {name} | {w['gradient_s']:.2f} s | {w['solve_s']:.2f} s | {w['ratio']:.1f}x | "
              f"{c['first_call_s'] - c['gradient_s']:.1f} s | {w['first_call_s'] - w['gradient_s']:.1f} s | "
              f"{c['peak_gb']:.2f} GB |" for name, c, w in reverse_rows]  # fmt: skip
    lines += [f"| forward (`jacfwd`) | {fw['gradient_s']:.2f} s | {fw['solve_s']:.2f} s | "
              f"{fw['ratio']:.1f}x | {compile_forward:.1f} s | | {fw['peak_gb']:.2f} GB |", "",
              f"Forward mode and the 64-bit reverse pass agree to {g['forward_reverse_max_rel_diff']:.1e} "
              "(largest difference over the largest component)."]  # fmt: skip
    if "adjoint32_max_rel_diff" in g:
        lines[-1] += (f" The 32-bit reverse pass differs from the 64-bit one by "
                      f"{g['adjoint32_max_rel_diff']:.1e} of the largest component, and by at most "
                      f"{max(g['adjoint32_component_rel_diff']):.1e} of a component.")  # fmt: skip
    lines.append("")
    if g.get("passes"):
        ps = g["passes"]
        text = ("Each reverse gradient split into two programs, `jax.vjp`'s forward pass and "
                f"its pullback: the forward pass (stages looped, one carry kept a period) takes "
                f"{ps['forward_pass_s']:.2f} s and the pullback (each period recomputed, then "
                f"its stages transposed) {ps['pullback_s']:.2f} s, "
                f"{ps['pullback_ratio']:.1f}x the solve by itself")  # fmt: skip
        if g.get("passes32"):
            p32 = g["passes32"]
            text += (f"; with the 32-bit pass, {p32['forward_pass_s']:.2f} s (stages "
                     f"looped, every stage's input kept) and {p32['pullback_s']:.2f} s "
                     f"(the stages transposed from them), {p32['pullback_ratio']:.1f}x")  # fmt: skip
        lines += [text + " (docs/performance.md).", ""]
    mb = g["minibatch"]
    lines += ["Spread of the gradient over 64-seed minibatches (std / |mean| per component): "
              + ", ".join(f"{label} {r:.2f}" for label, r in zip(mb["labels"], mb["relative_std"]))
              + ".", "", "| horizon | cost | gradient norm |", "|---|---|---|"]  # fmt: skip
    lines += [f"| {r['horizon_s']} s | {r['cost']:.4g} | {r['gradient_norm']:.4g} |"
              for r in g["horizon"]]  # fmt: skip
    lines.append("")
    return lines


def baseline_lines(report) -> list[str]:
    rows = report["baselines"]
    if not report.get("throughput"):
        lines = ["| program | trajectories/s |", "|---|---|"]
        lines += [f"| {name} (batch {row.get('batch', row.get('trajectories'))}) | "
                  f"{row['trajectories_per_s']:.2f} |" for name, row in rows.items()]  # fmt: skip
        return [*lines, ""]
    best = max(r["trajectories_per_s"] for r in report["throughput"])
    lines = ["| program | trajectories/s | quadjax (best batch) is faster by |", "|---|---|---|",
             f"| quadjax (best batch) | {best:.1f} | 1 |"]  # fmt: skip
    lines += [f"| {name} (batch {row.get('batch', row.get('trajectories'))}) | "
              f"{row['trajectories_per_s']:.2f} | {best / row['trajectories_per_s']:.1f}× |"
              for name, row in rows.items()]  # fmt: skip
    return [*lines, ""]


def _spread(s, fmt) -> str:
    if s["median"] is None:
        return "n/a"
    text = f"{s['median']:{fmt}} ({s['min']:{fmt}}–{s['max']:{fmt}})"
    unresolved = sum(value is None for value in s["values"])
    return text + (
        f", {len(s['values']) - unresolved} of {len(s['values'])} rounds" if unresolved else ""
    )


def compare_lines(c) -> list[str]:
    from quadjax.config.study import DEFAULT_SOLVER

    small, big = c["seeds"]
    rev = c["rev"]
    sets = f", with `--set {' '.join(c['set'])}`" if c["set"] else ""
    lines = [f"This tree (`{c['current_commit'][:10]}`"
             f"{'' if c['current_clean'] else ' with uncommitted changes'}) against `{rev}` "
             f"(`{c['rev_commit'][:10]}`): `quadjax sweep` of {small} and {big} seeds of the paper's "
             f"scenario over {c['horizon_s']:g} s{sets}, each a fresh process, the two trees in turn "
             f"for {c['repeats']} rounds, each tree with its own compilation cache (empty before "
             "the first round). Wall times of whole processes, median over the rounds (min–max); "
             f"the sustained rate is ({big} − {small}) / (t_big − t_small), without start-up:", "",
             f"| precision | tree | wall, {small} seeds (start-up) | wall, {big} seeds | "
             "sustained trajectories/s | sustained rate, this tree / rev |",
             "|---|---|---|---|---|---|"]  # fmt: skip
    arms = [("current", "this tree", "ratio")]
    if c.get("current_set"):
        arms.append(("current_set", f"this tree, `{'; '.join(c['current_set'])}`",
                     "ratio_set"))  # fmt: skip
    arms.append(("rev", f"`{rev}`", None))
    for bits, p in c["precisions"].items():
        for label, name, key in arms:
            t = p[label]
            ratio = _spread(p[key], ".2f") if key else ""
            lines.append(f"| {bits}-bit | {name} | {_spread(t['small_wall_s'], '.1f')} s | "
                         f"{_spread(t['big_wall_s'], '.1f')} s | "
                         f"{_spread(t['sustained_trajectories_per_s'], '.0f')} | {ratio} |")  # fmt: skip
    for bits, p in c["precisions"].items():
        for label, name, _ in arms[:-1]:
            for r, row in enumerate(p["rounds"]):
                chosen = (row[label].get("pilot") or {}).get(str(big))
                if chosen is None:
                    continue
                n = chosen["numerics"]["base"]
                lines += ["", f"{bits}-bit round {r + 1}, {name}, its {big}-seed sweep: "
                      f"{n.get('sim.solver', DEFAULT_SOLVER)} {n['sim.dt'] * 1e3:g} ms, "
                      f"{n['sim.precision']}-bit ({chosen['reasons']['base']}; its pilot: {chosen['trajectories']} "
                      f"trajectories, {chosen['seconds']:.1f} s when it ran: round 1 runs it, "
                      "later rounds read it from the cache)."]  # fmt: skip
                break
    if any(value is None for p in c["precisions"].values() for value in p["ratio"]["values"]):
        lines += ["", "n/a: in some rounds the big sweep took no longer than the small one (the "
                  "difference was within the start-up's noise); more `--compare-seeds` resolve it."]  # fmt: skip
    return [*lines, ""]
