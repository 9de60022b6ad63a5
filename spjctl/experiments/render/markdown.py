"""results.md of an experiment: the paper-style table (one column group per law) and the
paper's numbers beside ours; also the cell formats the terminal summary uses."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

from spjctl.experiments.expand import _rows, episodes, row_label, slug
from spjctl.experiments.spec import Experiment


def _num(v: Any) -> float | None:
    if v is None or v == "":
        return None
    try:
        return float(v)
    except (TypeError, ValueError):
        return None


def fmt(v: Any, digits: int = 4) -> str:
    x = _num(v)
    if x is None:
        return "–"
    if not math.isfinite(x):
        return str(x)
    if x != 0 and (abs(x) >= 1e5 or abs(x) < 1e-3):
        return f"{x:.3g}"
    return f"{x:.{digits}g}"


def converged(row: dict[str, Any]) -> bool:
    """A success: converged, or settled at a noisy camera's floor (marked 'S' in tables)."""
    return row.get("reason") in ("converged", "settled")


def iter_cell(row: dict[str, Any]) -> str:
    """'119 (56)' like the paper, 'S 119 (56)' when settled, or 'NC (reason: detail)'."""
    if not converged(row):
        detail = str(row.get("detail") or "")
        return f"NC ({row.get('reason')}: {detail})" if detail else f"NC ({row.get('reason')})"
    it, rfm = row.get("iterations"), _num(row.get("rfm_iterations"))
    mark = "S " if row.get("reason") == "settled" else ""
    return f"{mark}{fmt(it)} ({fmt(rfm)})" if rfm else f"{mark}{fmt(it)}"


def qdot_cell(row: dict[str, Any]) -> str:
    cmd, app = _num(row.get("max_qdot_cmd")), _num(row.get("max_qdot_applied"))
    if cmd is None:
        return "–"
    signed = _num(row.get("max_qdot_cmd_signed"))
    text = fmt(signed if signed is not None and abs(abs(signed) - cmd) <= 1e-12 * max(cmd, 1) else cmd)
    j = row.get("max_qdot_cmd_joint")
    if j not in (None, ""):
        text += f" (q{int(float(j))})"
    if app is not None and abs(app - cmd) > 1e-9 * max(cmd, 1.0):
        text += f", sent {fmt(app)}"
    return text


def energy_cell(row: dict[str, Any]) -> str:
    e_app, e_cmd = _num(row.get("peak_energy")), _num(row.get("peak_energy_cmd"))
    if e_cmd is None or e_app is None or abs(e_cmd - e_app) <= 1e-9 * max(e_cmd, 1.0):
        return fmt(e_app)
    return f"{fmt(e_cmd)}, sent {fmt(e_app)}"


def cond_rfm_cell(row: dict[str, Any]) -> str:
    c = _num(row.get("max_cond_rfm"))
    return "–" if c is None else fmt(c)


def retreat_cell(row: dict[str, Any]) -> str:
    r = _num(row.get("retreat_mm"))
    return "–" if r is None else f"{r:.2f}"


COLUMNS: list[tuple[str, Callable[[dict[str, Any]], str]]] = [
    ("max q̇ rad/s", qdot_cell),
    ("max cond", lambda r: fmt(r.get("max_cond"))),
    ("cond in RFM", cond_rfm_cell),
    ("peak energy Σq̇²", energy_cell),
    ("iterations (RFM)", iter_cell),
    ("retreat mm", retreat_cell),
]


def _md_table(header: list[str], body: list[list[str]]) -> str:
    header = [h.replace("|", "\\|") for h in header]
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(c.replace("|", "\\|") for c in row) + " |" for row in body]
    return "\n".join(lines)


def results_markdown(exp: Experiment, rows: dict[str, dict[str, Any]], command: str = "") -> str:
    """results.md: the table laid out like the paper's (one column group per law),
    then the paper's numbers next to ours where the experiment lists them."""
    by_cell = {(r["variant"], r["row"]): r for r in rows.values()}
    labels = [row_label(exp, c, g, z) for c, g, z in _rows(exp)]
    out = [f"# {exp.title}", ""]
    if exp.description:
        out += [exp.description, ""]
    if command:
        out += [f"Regenerate: `{command}`", ""]
    first = next(episodes(exp), None)
    thr = f"‖e‖₂ < {first.config['loop']['threshold']:g}" if first is not None else ""
    out += [
        f"Iterations to {thr} (roll-first-mode iterations in brackets); NC = not converged, with the named "
        "reason. max |q̇| is the largest commanded joint speed (signed, with the joint), 'sent' the applied "
        "one when saturation cut it; energy is max over time of Σq̇² (commanded, and sent when different); "
        "retreat is how far the camera moved away from the target beyond max(start, goal) depth.",
        "",
    ]
    # One wide table like the paper's: a group of columns per law, headed by the law's short id.
    short = {var.name: var.id or slug(var.name) for var in exp.variants}
    if len(exp.variants) > 1:
        out += [*(f"- **{short[v.name]}**: {v.name}" for v in exp.variants), ""]
    header = ["row"] + [
        f"{short[var.name]}: {c}" if len(exp.variants) > 1 else c for var in exp.variants for c, _ in COLUMNS
    ]
    body = []
    for label in labels:
        cells = [label]
        for var in exp.variants:
            r = by_cell.get((var.name, label))
            cells += [f(r) if r else "not run" for _, f in COLUMNS]
        body.append(cells)
    out += [_md_table(header, body), ""]
    extra = [f"iters@{t:g}" for t in exp.thresholds]
    header = ["row", *[v.name for v in exp.variants]]
    body = []
    for label in labels:
        cells = [label]
        for var in exp.variants:
            r = by_cell.get((var.name, label))
            if r is None:
                cells.append("not run")
                continue
            parts = [f"1e-2: {fmt(r.get('coarse_iterations'))}"]
            parts += [f"{c[6:]}: {fmt(r.get(c))}" for c in extra]
            cells.append(", ".join(parts))
        body.append(cells)
    out += [
        "## Iterations to other thresholds",
        "",
        "The paper's counts were taken at an unstated, looser threshold; these are read from each log.",
        "",
        _md_table(header, body),
        "",
    ]
    cmp_rows = []
    for var in exp.variants:
        for label, ref in var.paper.items():
            r = by_cell.get((var.name, label))
            if r is None:
                continue
            cmp_rows.append(
                [
                    label,
                    var.name,
                    _paper(ref, "qdot"),
                    qdot_cell(r),
                    _paper(ref, "cond"),
                    fmt(r.get("max_cond")),
                    _paper(ref, "energy"),
                    energy_cell(r),
                    _paper(ref, "iterations"),
                    iter_cell(r) + f" [1e-2: {fmt(r.get('coarse_iterations'))}]",
                    _paper(ref, "retreat_cm"),
                    "–" if _num(r.get("retreat_mm")) is None else f"{_num(r.get('retreat_mm')) / 10:.3f}",
                ]
            )
    if cmp_rows:
        header = [
            "row",
            "law",
            "q̇ paper",
            "q̇ ours",
            "cond paper",
            "cond ours",
            "energy paper",
            "energy ours",
            "iterations paper",
            "iterations ours",
            "retreat cm paper",
            "retreat cm ours",
        ]
        out += ["## Paper vs ours", "", _md_table(header, cmp_rows), ""]
    return "\n".join(out)


def _paper(ref: dict[str, Any], key: str) -> str:
    v = ref.get(key)
    if v is None:
        return "–"
    return fmt(v) if isinstance(v, int | float) and not isinstance(v, bool) else str(v)




def summary_table(exp: Experiment, rows: dict[str, dict[str, Any]]) -> Any:
    """The terminal summary of a batch (rich Table), one line per episode that ran."""
    from rich.table import Table

    short = {v.name: v.id or v.name for v in exp.variants}
    t = Table(title=exp.title, header_style="bold")
    for c in ("row", "law", "max |q̇|", "max cond", "energy", "iterations (RFM)", "retreat mm"):
        t.add_column(c, justify="left" if c in ("row", "law", "iterations (RFM)") else "right")
    for ep in episodes(exp):
        r = rows.get(ep.id)
        if r is None:
            continue
        it = iter_cell(r)
        r_mm = r.get("retreat_mm")
        t.add_row(ep.row_label, short.get(ep.variant, ep.variant), qdot_cell(r), fmt(r.get("max_cond")),
                  energy_cell(r), it if converged(r) else f"[red]{it}[/]",
                  "–" if r_mm in (None, "") else f"{float(r_mm):.2f}")
    return t
