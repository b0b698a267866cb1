"""``report.html``: one self-contained page per result folder, and ``index.html`` over several.

The page holds what ``hil run`` prints and more: ours beside the paper's figures, the checks,
the verifier's findings, the runs (status, wall time, missed deadlines, their files), the plots
(PNGs embedded, so the page can be mailed or attached alone) and the experiment as run
(``experiment.resolved.yaml``). No script, no external resource.
"""

from __future__ import annotations

import base64
import html
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import yaml

from hil.report import _num

REPORT = "report.html"
INDEX = "index.html"

_CSS = """
body{font:15px/1.45 system-ui,-apple-system,"Segoe UI",sans-serif;margin:2em auto;max-width:72em;
padding:0 1em;color:#1d232a}
h1{font-size:1.6em;margin-bottom:.2em}h2{margin-top:1.6em;border-bottom:1px solid #d0d7de}
table{border-collapse:collapse;margin:.6em 0}td,th{border:1px solid #d0d7de;padding:.25em .6em}
th{background:#f3f5f7;text-align:left}td.n{text-align:right;font-variant-numeric:tabular-nums}
.PASS,.completed{color:#116329;font-weight:600}.FAIL,.failed,.missing{color:#b3261e;
font-weight:600}.interrupted,.running{color:#9a6700;font-weight:600}
figure{display:inline-block;margin:.5em;vertical-align:top}img{max-width:34em;border:1px solid
#d0d7de}pre{background:#f6f8fa;padding:1em;overflow:auto;font-size:13px}.meta{color:#57606a}
"""


def _e(value: Any) -> str:
    return html.escape(str(value), quote=True)


def _page(title: str, body: Iterable[str]) -> str:
    return ("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
            f"<meta name=\"viewport\" content=\"width=device-width\"><title>{_e(title)}</title>"
            f"<style>{_CSS}</style></head><body>\n" + "\n".join(body) + "\n</body></html>\n")


def _table(head: list[str], rows: Iterable[list[str]], numeric: set[int] | None = None,
           table_id: str = "") -> str:
    numeric = numeric or set()
    ident = f" id=\"{table_id}\"" if table_id else ""
    out = [f"<table{ident}><thead><tr>" + "".join(f"<th>{_e(h)}</th>" for h in head) +
           "</tr></thead><tbody>"]
    for row in rows:
        out.append("<tr>" + "".join(f"<td class=\"n\">{c}</td>" if i in numeric else f"<td>{c}</td>"
                                    for i, c in enumerate(row)) + "</tr>")
    out.append("</tbody></table>")
    return "".join(out)


def _status(value: Any) -> str:
    return f"<span class=\"{_e(value)}\">{_e(value)}</span>"


def _metrics(summary: Mapping[str, Any]) -> str:
    rows = []
    for run in summary.get("runs", []):
        metrics, paper = run.get("metrics", {}) or {}, run.get("paper", {}) or {}
        for name in list(metrics) + [n for n in paper if n not in metrics]:
            ours, ref = metrics.get(name), paper.get(name)
            ratio = ours / ref if isinstance(ours, int | float) and \
                isinstance(ref, int | float) and ref != 0 else None
            rows.append([_e(run["case"]), _e(run["controller"]), _e(name), _e(_num(ours)),
                         _e(_num(ref)), _e(_num(ratio))])
    if not rows:
        return "<p>No metrics (no run recorded any state).</p>"
    return _table(["case", "controller", "metric", "ours", "paper", "ours / paper"], rows,
                  {3, 4, 5}, "metrics")


def _runs(folder: Path, summary: Mapping[str, Any]) -> str:
    rows = []
    for run in summary.get("runs", []):
        sub = str(run.get("folder", f"{run['case']}-{run['controller']}"))
        files = [f"<a href=\"{_e(sub)}/{_e(name)}\">{_e(name)}</a>"
                 for name in ("states.csv", "commands.csv", "events.csv", "recording.mcap",
                              "link_stats.json") if (folder / sub / name).exists()]
        rows.append([_e(run["case"]), _e(run["controller"]),
                     _status(run.get("status", "completed")), _e(_num(run.get("wall_time_s"))),
                     _e(run.get("missed_deadlines", "-")), " ".join(files) or "-",
                     _e(run.get("detail", ""))])
    return _table(["case", "controller", "status", "wall time [s]", "missed deadlines", "files",
                   "detail"], rows, {3, 4}, "runs")


def _checks(summary: Mapping[str, Any]) -> str:
    checks = summary.get("checks", [])
    if not checks:
        return "<p>No checks.</p>"
    rows = [[_status("PASS" if c.get("passed") else "FAIL"), _e(c.get("name", "")),
             _e(c.get("detail", ""))] for c in checks]
    return _table(["", "check", "detail"], rows, table_id="checks")


def _png(path: Path, caption: str) -> str:
    data = base64.b64encode(path.read_bytes()).decode("ascii")
    return (f"<figure><img alt=\"{_e(path.stem)}\" src=\"data:image/png;base64,{data}\">"
            f"<figcaption>{_e(caption)}</figcaption></figure>")


def _check_tables(folder: Path, summary: Mapping[str, Any]) -> str:
    """The tables some checks carry as their evidence (``check["table"]``), each with its
    caption and, when drawn, its figure beside it."""
    out = []
    for i, check in enumerate(summary.get("checks", [])):
        table = check.get("table")
        if not isinstance(table, Mapping):
            continue
        out.append(f"<h3>{_e(table.get('title', check.get('name', '')))}</h3>"
                   f"<p class=\"meta\">{_status('PASS' if check.get('passed') else 'FAIL')} "
                   f"{_e(check.get('name', ''))}</p>")
        out.append(_table([str(c) for c in table.get("columns", [])],
                          [[_e(c) for c in row] for row in table.get("rows", [])],
                          table_id=f"check-table-{i}"))
        if table.get("caption"):
            out.append(f"<p class=\"meta\">{_e(table['caption'])}</p>")
        figure = folder / str(table.get("figure", ""))
        if table.get("figure") and figure.is_file():
            out.append(_png(figure, figure.name))
    return "".join(out)


def _table_figures(summary: Mapping[str, Any]) -> set[str]:
    return {str(c["table"]["figure"]) for c in summary.get("checks", [])
            if isinstance(c.get("table"), Mapping) and c["table"].get("figure")}


def _flat(prefix: str, value: Any) -> Iterable[tuple[str, Any]]:
    if isinstance(value, Mapping):
        for k, v in value.items():
            yield from _flat(f"{prefix}{k}." if isinstance(v, Mapping) else f"{prefix}{k}", v)
    else:
        yield prefix, value


def _verifier(summary: Mapping[str, Any]) -> str:
    runs = [r for r in summary.get("runs", []) if r.get("verifier")]
    if not runs:
        return "<p>The verifier found nothing to report (or did not run).</p>"
    keys: list[str] = []
    flat = []
    for run in runs:
        items = dict(_flat("", run["verifier"]))
        flat.append(items)
        keys += [k for k in items if k not in keys]
    rows = [[_e(f"{run['case']}-{run['controller']}"),
             *[_e(_num(items.get(k))) if k in items else "-" for k in keys]]
            for run, items in zip(runs, flat, strict=True)]
    return _table(["run", *keys], rows, set(range(1, len(keys) + 1)), "verifier")


def _plots(folder: Path, shown: set[str] | None = None) -> str:
    """Every PNG of the folder but those ``shown`` beside their check's table."""
    figures = [_png(png, png.name) for png in sorted(folder.glob("*.png"))
               if png.name not in (shown or set())]
    return "".join(figures) or "<p>No plots (the run was made with --no-plots, or the study " \
        "draws none): <code>hil report</code> draws them.</p>"


def report_html(folder: Path, summary: Mapping[str, Any]) -> str:
    """The page of one result folder (its PNGs read from ``folder``)."""
    resolved = folder / "experiment.resolved.yaml"
    text = resolved.read_text(encoding="utf-8") if resolved.exists() else "(not found)"
    description = ""
    try:
        doc = yaml.safe_load(text)
        if isinstance(doc, dict) and isinstance(doc.get("description"), str):
            description = doc["description"].strip()
    except yaml.YAMLError:
        pass
    title = f"{summary.get('experiment', folder.name)}"
    head = (f"<h1>{_e(title)}</h1><p class=\"meta\">{_status(summary.get('status', '?'))} · "
            f"backend {_e(summary.get('backend', '?'))} · seed {_e(summary.get('seed', '?'))}"
            f" · file {_e(summary.get('experiment_file', ''))}</p>")
    body = [head]
    if description:
        body.append(f"<p>{_e(description)}</p>")
    body += ["<h2>Ours beside the paper</h2>", _metrics(summary),
             "<h2>Checks</h2>", _checks(summary), _check_tables(folder, summary),
             "<h2>Verifier</h2>", _verifier(summary),
             "<h2>Runs</h2>", _runs(folder, summary),
             "<p class=\"meta\">Each run's <code>recording.mcap</code> opens in Foxglove with "
             "<code>docs/foxglove_layout.json</code> (arena, robots, camera, plots).</p>",
             "<h2>Plots</h2>", _plots(folder, _table_figures(summary)),
             "<h2>The experiment as run</h2>", f"<pre id=\"experiment\">{_e(text)}</pre>"]
    return _page(f"hil: {title}", body)


def write_report(folder: Path, summary: Mapping[str, Any]) -> Path:
    path = folder / REPORT
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(report_html(folder, summary), encoding="utf-8")
    tmp.replace(path)
    return path


def write_index(root: Path, entries: Iterable[tuple[Path, Mapping[str, Any]]]) -> Path:
    """``index.html`` in ``root``: one row per experiment folder, linking its report."""
    rows = []
    for folder, summary in entries:
        checks = summary.get("checks", [])
        passed = sum(1 for c in checks if c.get("passed"))
        rel = folder.resolve().relative_to(root.resolve()).as_posix() \
            if folder.resolve().is_relative_to(root.resolve()) else folder.resolve().as_uri()
        rows.append([f"<a href=\"{_e(rel)}/{REPORT}\">{_e(summary.get('experiment', rel))}</a>",
                     _status(summary.get("status", "?")), _e(summary.get("backend", "?")),
                     _e(len(summary.get("runs", []))), _e(f"{passed} / {len(checks)}")])
    body = ["<h1>hil results</h1>", f"<p class=\"meta\">{_e(root)}</p>",
            _table(["experiment", "status", "backend", "runs", "checks passed"], rows, {3, 4},
                   "experiments")]
    path = root / INDEX
    path.write_text(_page("hil results", body), encoding="utf-8")
    return path
