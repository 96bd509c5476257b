"""The evaluation's outputs: ``OUT/eval.json``, ``OUT/eval.md`` (Tables II and III, episode lengths, gait, the
collapse matrix) and ``OUT/collapse.png`` (heatmap), all written atomically."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from motionkit.errors import MotionkitError
from motionkit.fileio import atomic_output
from trainer.evaluation.gait import GAIT_METRICS
from trainer.evaluation.summary import SKILL_METRICS, TABLE2_METRICS, method_result


OUTPUT_FILES = ("eval.json", "eval.md", "collapse.png")


def _json_safe(x: Any) -> Any:
    if isinstance(x, dict):
        return {str(k): _json_safe(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_json_safe(v) for v in x]
    if isinstance(x, (np.floating, float)):
        return float(x) if math.isfinite(float(x)) else None
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, np.bool_):
        return bool(x)
    if isinstance(x, np.ndarray):
        return _json_safe(x.tolist())
    return x


ABBREV = {"cat-walk": "CW", "catwalk": "CW", "walk": "W", "jog": "J", "run": "R"}


def _abbrev(name: str) -> str:
    return ABBREV.get(name.lower(), name)


def _num(v: float, digits: int | None) -> str:
    """``digits`` decimals, or (None) three significant figures without exponent for 1e-3 <= |v| < 1e6."""
    if digits is not None:
        return f"{v:.{digits}f}"
    a = abs(v)
    if a >= 100 or a == 0:
        return f"{v:.0f}"
    return f"{v:.{max(0, 2 - int(math.floor(math.log10(a))))}f}" if a >= 1e-3 else f"{v:.2e}"


def _fmt(stat: dict[str, Any] | float | None, digits: int | None) -> str:
    if isinstance(stat, dict):
        m, s, n = stat["mean"], stat["std"], stat["n"]
        if m is None or not math.isfinite(m):
            return "–"
        return f"{_num(m, digits)} ± {_num(s, digits)}" if n > 1 else _num(m, digits)
    if stat is None or not math.isfinite(stat):
        return "–"
    return _num(stat, digits)


# decimals per metric (None: three significant figures; energies span 0.01 J standing to 600 J)
DIGITS = {"pose_error": 3, "energy": None, "velocity_rmse": 3, "success_rate": 2, "mean_episode_length": 1}


def render_markdown(res: dict[str, Any]) -> str:
    """Tables II and III of the paper, episode statistics, gait and the collapse matrix, as markdown.

    With several methods: Table II and III with a row per method first, then each method's own sections."""
    methods = res.get("methods") or [{"method": res["runs"][0].get("method", "Ours"), "runs": list(range(len(res["runs"]))),
                                      "evaluated_skills": res["evaluated_skills"], "summary": res["summary"]}]
    if len(methods) == 1:
        return _render_method(res)
    return _render_comparison(res, methods)


def _render_comparison(res: dict[str, Any], methods: list[dict[str, Any]]) -> str:
    skills = [s for s in res["skill_names"] if any(s in m["evaluated_skills"] for m in methods)]
    lines = [f"# Evaluation: {res['robot']}, {len(methods)} methods compared", ""]
    lines.append("Methods: " + "; ".join(
        f"{m['method']} ({len(m['runs'])} run{'s' if len(m['runs']) > 1 else ''}: "
        + ", ".join(f"`{res['runs'][i]['checkpoint']}`" for i in m["runs"]) + ")" for m in methods))
    lines.append("Mean ± std over each method's runs; Table II on successful episodes (– : none, or a skill "
                 "the method was not trained on); pose error in rad, energy in J, velocity RMSE in m/s.")
    lines.append("")
    lines.append("## Table II: pose error, energy, target-velocity RMSE (Sim)")
    lines.append("")
    head = ["method"] + [f"{lab} {_abbrev(s)}" for lab in ("pose error", "energy", "velocity RMSE") for s in skills]
    lines.append("| " + " | ".join(head) + " |")
    lines.append("|" + "---|" * len(head))
    for m in methods:
        src = m["summary"]["sim"]["skills"]
        row = [f"{m['method']} ({res['robot']})"]
        for metric in TABLE2_METRICS:
            row += [_fmt(src[s][metric], DIGITS[metric]) if s in src else "–" for s in skills]
        lines.append("| " + " | ".join(row) + " |")
    lines.append("")
    dr = all(m["summary"]["sim_dr"] is not None for m in methods)
    lines.append("## Table III: success rate (episode survives the time limit)")
    lines.append("")
    lines.append("| method | Sim |" + (" Sim-DR |" if dr else "") + " collapse check |")
    lines.append("|---|---|" + ("---|" if dr else "") + "---|")
    for m in methods:
        summ = m["summary"]
        cells = [m["method"], _fmt(summ["sim"]["all"]["success_rate"], 2)]
        if dr:
            cells.append(_fmt(summ["sim_dr"]["all"]["success_rate"], 2))
        cells.append("passes" if summ["collapse"]["ok"] else "fails")
        lines.append("| " + " | ".join(cells) + " |")
    lines.append("")
    for k, m in enumerate(methods):
        sub = _render_method(method_result(res, k))
        lines.append(f"# {m['method']}")
        lines.append("")
        body = sub.splitlines()[1:]
        while body and not body[0].strip():
            body.pop(0)
        lines += ["#" + ln if ln.startswith("#") else ln for ln in body]
        lines.append("")
    return "\n".join(lines)


def _render_method(res: dict[str, Any]) -> str:
    """One method's report: its checkpoints, Tables II and III, per-skill episodes, gait, mode collapse."""
    summ, runs = res["summary"], res["runs"]
    n = summ["runs"]
    label = f"mean ± std over {n} runs" if n > 1 else "1 run"
    lines = [f"# Evaluation: {res['robot']} ({label})", ""]
    lines += [f"Checkpoints: " + ", ".join(f"`{r['checkpoint']}` (iteration {r['iteration']}, mode {r['mode']}, "
                                          f"seed {r['seed']})" for r in runs),
              f"{runs[0]['episodes_per_skill']} episodes per skill, max {runs[0]['sim']['max_episode_steps']} steps "
              f"(eval seed {runs[0]['eval_seed']}); pose error in rad (window {runs[0]['settings']['window_s']:g} s, "
              f"{runs[0]['settings']['pose_mode']}), energy in J (Eq. 11), velocity RMSE in m/s.", ""]
    lines += _table2(res, "Table II: pose error, energy, target-velocity RMSE (Sim, successful episodes)", None)
    lines += _table2(res, "Same metrics over all episodes (Sim)", "all_episodes")
    lines += _table3(res)
    lines += _skill_episodes(res)
    lines += _gait_table(res)
    lines += _collapse_table(res)
    return "\n".join(lines)


def _row(cells: list[str]) -> str:
    return "| " + " | ".join(cells) + " |"


def _header(cells: list[str]) -> list[str]:
    return [_row(cells), "|" + "---|" * len(cells)]


def _table2(res: dict[str, Any], title: str, key: str | None) -> list[str]:
    """Table II (pose error, energy, velocity RMSE per skill), with the paper's row when it has one."""
    summ, skills, n = res["summary"], res["evaluated_skills"], res["summary"]["runs"]
    lines = [f"## {title}", ""]
    lines += _header(["robot"] + [f"{lab} {_abbrev(s)}" for lab in ("pose error", "energy", "velocity RMSE")
                                  for s in skills])
    src = summ["sim"]["skills"]
    row = [res["robot"]]
    for m in TABLE2_METRICS:
        for s in skills:
            stat = src[s][m] if key is None else src[s][key][m]
            txt = _fmt(stat, DIGITS[m])
            if 0 < stat["n"] < n:  # defined in some runs only (no successful episode in the others)
                txt += f" (n={stat['n']})"
            row.append(txt)
    lines.append(_row(row))
    if key is None:  # the paper's row for this robot (Table II, 5 seeds), where it has one
        from trainer.paper_results import table2_row

        ref = [table2_row(res["robot"], m, s) for m in TABLE2_METRICS for s in skills]
        if any(v is not None for v in ref):
            lines.append(_row([f"paper ({res['robot']}, 5 seeds)"] + [
                "–" if v is None else (f"{v:.0f}" if m == "energy" else f"{v:.2f}")
                for v, m in zip(ref, [m for m in TABLE2_METRICS for _ in skills])]))
    return lines + [""]


def _table3(res: dict[str, Any]) -> list[str]:
    """Table III: success rates in Sim (and Sim-DR), with the paper's row for the mode."""
    from trainer.paper_results import TABLE3

    summ, runs = res["summary"], res["runs"]
    lines = ["## Table III: success rate (episode survives the time limit)", ""]
    lines += _header(["policy", "Sim"] + (["Sim-DR"] if summ["sim_dr"] is not None else []))
    row = [f"{res['robot']} ({runs[0]['mode']})", _fmt(summ["sim"]["all"]["success_rate"], 2)]
    if summ["sim_dr"] is not None:
        row.append(_fmt(summ["sim_dr"]["all"]["success_rate"], 2))
    lines.append(_row(row))
    if runs[0]["mode"] in TABLE3:
        sim, sim_dr = TABLE3[runs[0]["mode"]]
        lines.append(_row([f"paper ({runs[0]['mode']})", f"{sim:.2f}"]
                          + ([f"{sim_dr:.2f}"] if summ["sim_dr"] is not None else [])))
    return lines + [""]


def _skill_episodes(res: dict[str, Any]) -> list[str]:
    """Per skill: success rate and mean episode length in each setting."""
    summ = res["summary"]
    lines = ["## Per skill: success rate and mean episode length (steps)", ""]
    lines += _header(["skill", "success Sim", "length Sim"] + (["success Sim-DR", "length Sim-DR"]
                                                               if summ["sim_dr"] is not None else []))
    for s in res["evaluated_skills"]:
        row = [s]
        for setting in ("sim", "sim_dr"):
            if summ[setting] is None:
                continue
            row += [_fmt(summ[setting]["skills"][s]["success_rate"], 2),
                    _fmt(summ[setting]["skills"][s]["mean_episode_length"], 1)]
        lines.append(_row(row))
    return lines + [""]


def _gait_table(res: dict[str, Any]) -> list[str]:
    """Gait of the policy (Sim, all episodes after their first second) beside the skill's reference clips."""
    summ = res["summary"]
    ref_gait = summ.get("reference_gait") or {}
    lines = ["## Gait (Sim, all episodes after their first second): policy vs the skill's reference clips", "",
             "Cadence in touchdowns a minute, stance and swing in s (complete phases), double support and "
             "flight as shares of the time; reference: the reference states, a foot down within [gait] contact_height of the floor (physical contact, as the policy's sensors), steps counted once a sole rose [gait] step_clearance.",
             ""]
    lines += _header(["skill"] + [f"{m} {who}" for m in GAIT_METRICS for who in ("policy", "ref")])
    for s_name in res["evaluated_skills"]:
        g = summ["sim"]["skills"][s_name].get("gait", {})
        row = [s_name]
        for m in GAIT_METRICS:
            digits = 0 if m == "cadence" else 2
            row.append(_fmt(g[m], digits) if m in g else "-")
            row.append(_fmt(ref_gait.get(s_name, {}).get(m), digits))
        lines.append(_row(row))
    return lines + [""]


def _collapse_table(res: dict[str, Any]) -> list[str]:
    """The mode-collapse matrix (Fig. 5), each row's minimum in bold, and the verdict."""
    col, names, n = res["summary"]["collapse"], res["skill_names"], res["summary"]["runs"]
    lines = ["## Mode collapse (Fig. 5): pose error of each skill's policy motion vs each reference", ""]
    lines += ["| policy \\ reference | " + " | ".join(names) + " |", "|" + "---|" * (len(names) + 1)]
    for i, s in enumerate(col["row_skills"]):
        vals = col["matrix"][i]
        finite = [v for v in vals if v is not None and math.isfinite(v)]
        lo = min(finite) if finite else None
        cells = []
        for v in vals:
            txt = _fmt(v, 3)
            if lo is not None and v is not None and math.isfinite(v) and v <= lo:
                txt = f"**{txt}**"
            cells.append(txt)
        lines.append(f"| {names[s]} | " + " | ".join(cells) + " |")
    lines.append("")
    verdict = "no mode collapse: every skill's own reference is its row minimum" if col["ok"] else \
        "MODE COLLAPSE: the motion commanded as " + ", ".join(
            names[s] for s, ok in zip(col["row_skills"], col["row_ok"]) if not ok) + \
        " is closer to another skill's reference than to its own"
    lines.append(f"Verdict ({'mean matrix' if n > 1 else 'this run'}): {verdict}."
                 + (f" Runs without collapse: {col['runs_ok']} of {n}." if n > 1 else ""))
    return lines + [""]


def plot_collapse(res: dict[str, Any], path: str | Path, force: bool = False) -> Path:
    """Heatmap of the (mean) collapse matrix with the verdict in the title (matplotlib Agg)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.patches import Rectangle

    col = res["summary"]["collapse"]
    names = res["skill_names"]
    m = np.array([[np.nan if v is None else v for v in row] for row in col["matrix"]], dtype=float)
    rows = col["row_skills"]
    fig = Figure(figsize=(1.6 + 1.3 * len(names), 1.4 + 1.1 * len(rows)), layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.subplots()
    im = ax.imshow(m, cmap="viridis_r", aspect="auto")
    fig.colorbar(im, ax=ax, label="pose error [rad]")
    ax.set_xticks(range(len(names)), [_abbrev(s) for s in names])
    ax.set_yticks(range(len(rows)), [_abbrev(names[s]) for s in rows])
    ax.set_xlabel("reference motion")
    ax.set_ylabel("policy skill")
    finite = m[np.isfinite(m)]
    mid = float(finite.mean()) if finite.size else 0.0
    for i in range(m.shape[0]):
        for j in range(m.shape[1]):
            if np.isfinite(m[i, j]):
                ax.text(j, i, f"{m[i, j]:.2f}", ha="center", va="center",
                        color="white" if m[i, j] > mid else "black", fontweight="bold" if j == rows[i] else None)
        if np.isfinite(m[i]).any():  # frame the row minimum: green on the own skill, red elsewhere
            j = int(np.nanargmin(m[i]))
            ok = m[i, rows[i]] <= m[i, j]
            ax.add_patch(Rectangle((j - 0.48, i - 0.48), 0.96, 0.96, fill=False, lw=2.5,
                                   edgecolor="tab:green" if ok else "tab:red"))
    verdict = "no mode collapse" if col["ok"] else "MODE COLLAPSE (" + ", ".join(
        _abbrev(names[s]) for s, ok in zip(rows, col["row_ok"]) if not ok) + ")"
    ax.set_title(f"{res['robot']}: {verdict}\n(boxes: row minimum)", fontsize=10)
    path = Path(path)
    with atomic_output(path, force=force) as tmp:
        fig.savefig(tmp, format="png", dpi=100)
    return path


def default_out_dir(path: str | Path) -> Path:
    """``RUN/eval`` for a run directory, ``RUN/checkpoints/x.pt`` or ``RUN/x.pt``."""
    p = Path(path)
    run = p if p.is_dir() else (p.parent.parent if p.parent.name == "checkpoints" else p.parent)
    return run / "eval"


def write_outputs(res: dict[str, Any], out_dir: str | Path, force: bool = False) -> list[Path]:
    """``eval.json``, ``eval.md`` and ``collapse.png`` in ``out_dir`` (atomic; existing files need ``force``)."""
    out_dir = Path(out_dir)
    check_outputs(out_dir, force)
    paths = []
    with atomic_output(out_dir / "eval.json", force=force) as tmp:
        tmp.write_text(json.dumps(_json_safe(res), indent=1, allow_nan=False) + "\n")
    paths.append(out_dir / "eval.json")
    with atomic_output(out_dir / "eval.md", force=force) as tmp:
        tmp.write_text(render_markdown(res))
    paths.append(out_dir / "eval.md")
    methods = res.get("methods") or []
    if len(methods) <= 1:
        paths.append(plot_collapse(res, out_dir / "collapse.png", force=force))
    else:
        for k, m in enumerate(methods):
            name = "".join(c if c.isalnum() or c in "-_" else "_" for c in m["method"])
            paths.append(plot_collapse(method_result(res, k), out_dir / f"collapse_{name}.png", force=force))
    return paths


def check_outputs(out_dir: str | Path, force: bool) -> None:
    """Refuse (one line) before any work when an output exists and ``force`` is not given."""
    if force:
        return
    for p in [Path(out_dir) / name for name in OUTPUT_FILES] + sorted(Path(out_dir).glob("collapse_*.png")):
        if p.exists():
            raise MotionkitError("output exists; use --force to overwrite", p)

