"""The report fits a laptop screen's width: its CSS scales images to the page and scrolls wide
tables inside their own box (on a synthetic sweep, no simulation)."""

import re

import numpy as np
import pandas as pd

from quadjax.analysis.cells import cell_table
from quadjax.plotting.heatmaps import plot_cells
from quadjax.plotting.report import STYLE, describe, table_html, write_report

from .test_heatmaps import synthetic


def rules(css: str) -> dict[str, str]:
    """Selector -> declarations of a stylesheet (one rule per selector)."""
    out = {}
    for selectors, body in re.findall(r"([^{}]+)\{([^{}]*)\}", css):
        for selector in selectors.split(","):
            out[" ".join(selector.split())] = " ".join(body.split())
    return out


def pixels(value: str) -> float:
    return float(re.fullmatch(r"([\d.]+)px", value).group(1))


def declaration(css_rules, selector, name) -> str:
    match = re.search(rf"(?:^|;)\s*{re.escape(name)}\s*:\s*([^;]+)", css_rules[selector])
    assert match, f"{selector} has no {name}"
    return match.group(1).strip()


def test_the_style_keeps_the_page_within_a_laptop_screen():
    css = rules(STYLE)
    assert pixels(declaration(css, "body", "max-width")) <= 1280
    assert declaration(css, "*", "box-sizing") == "border-box"
    assert declaration(css, "figure img", "max-width") == "100%"
    assert declaration(css, "figure img", "height") == "auto"
    assert declaration(css, "div.table", "overflow-x") == "auto"
    assert declaration(css, "div.table", "max-width") == "100%"
    assert declaration(css, "pre", "overflow-x") == "auto"
    assert declaration(css, "td.text", "overflow-wrap") == "anywhere"


def test_every_table_scrolls_inside_its_own_box():
    frame = pd.DataFrame({f"column {k}": [1.0, 2.0] for k in range(30)})
    assert re.fullmatch(r"<div class='table'><table>.*</table></div>", table_html(frame))


def test_the_report_embeds_the_style_and_boxes_its_tables(tmp_path):
    ds = synthetic()
    made = plot_cells(ds, tmp_path / "figures", with_tables=True, quantities=["success"])
    captions = [(path, describe(table, quantity)) for path, table, quantity in made]
    wide = cell_table(ds, ["observer.theta", "sensor.noise_std"]).to_dataframe()
    for k in range(12):  # as wide as a Theorem 1 table and wider
        wide[f"quantity_{k}_noise_free"] = np.arange(len(wide)) / 7
    html = write_report(ds, tmp_path / "report.html", captions, wide, "summary").read_text()
    assert f"<style>{STYLE}</style>" in html
    assert "<meta name='viewport' content='width=device-width, initial-scale=1'>" in html
    assert html.count("<table>") == html.count("<div class='table'><table>") >= 4
    assert html.count("<img ") == len(made) and not re.search(r"<img[^>]* width=", html)


def test_the_report_names_the_axes_each_variant_does_not_read(tmp_path):
    """From a results folder's study.yaml: the shipped actuator comparison, whose ideal and
    limited actuators ignore some of its axes on purpose."""
    import shutil

    from quadjax.api import _unread_axes
    from quadjax.config.files import shipped_config

    shutil.copy(shipped_config("actuators.yaml"), tmp_path / "study.yaml")
    shutil.copy(shipped_config("paper.yaml"), tmp_path / "paper.yaml")
    unread = _unread_axes(tmp_path)
    assert unread == {
        "ideal": ["plant.motor_tau", "plant.omega_max"],
        "limited": ["plant.motor_tau"],
        "lagged": [],
    }
    html = write_report(synthetic(), tmp_path / "report.html", [], unread_axes=unread).read_text()
    assert "design does not read" in html
    assert "ideal: plant.motor_tau, plant.omega_max; limited: plant.motor_tau" in html
    assert _unread_axes(tmp_path / "nowhere") == {}
