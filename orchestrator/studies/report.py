"""Figures in the papers' style and the ``report.md`` of an experiment.

Figures (PNG, matplotlib Agg):

* ``errors_q<i>.png`` — tracking error of joint i for every run (SOF-PD
  paper Figs. 4–5, 11–12; SINH paper Figs. 4, 8, 12–14);
* ``torque_<run>.png`` — commanded torque per joint with the actuator limits
  (Figs. 6–7, 13–14; SINH Figs. 5, 9);
* ``gains_<run>.png`` — kp and kv per joint for variable-gain laws (Figs. 8–9;
  SINH Figs. 6–7, 10–11);
* ``l2.png`` — L2 norms, whole run and each window (Figs. 10, 15; SINH 15–16);
* ``cartesian.png`` — tip paths for the circle (SINH Fig. 17).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np


def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def write_figures_and_report(
    exp: Any, outcomes: list[Any], summary: dict[str, Any], out: Path
) -> list[str]:
    """Write every figure and ``report.md``; return the figure file names."""
    from orchestrator.studies.metrics import (
        cartesian_error,
        tip_positions,
        torque_limits,
        tracking_error,
    )

    plt = _plt()
    figs: list[str] = []
    n = exp.n
    ok = [o for o in outcomes if len(o.result.time) > 1]
    for i in range(n):
        fig, ax = plt.subplots(figsize=(7, 3.2))
        for o in ok:
            e = tracking_error(exp, o.result)
            ax.plot(o.result.time, e[:, i], label=o.label, lw=1)
        ax.set_xlabel("time [s]")
        ax.set_ylabel(f"q̃{i + 1} [rad]")
        ax.set_title(f"{exp.name}: tracking error on q{i + 1}")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8)
        fig.tight_layout()
        name = f"errors_q{i + 1}.png"
        fig.savefig(out / name, dpi=110)
        plt.close(fig)
        figs.append(name)
    limits = torque_limits(exp.robot)
    for o in ok:
        tau = o.result.signal("controller", "tau", n)
        fig, axes = plt.subplots(n, 1, figsize=(7, 2.2 * n), sharex=True)
        for i, ax in enumerate(np.atleast_1d(axes)):
            ax.plot(o.result.time, tau[:, i], lw=1)
            for s in (-1, 1):
                ax.axhline(s * limits[i], color="r", ls="--", lw=0.8)
            ax.set_ylabel(f"τ{i + 1} [N m]")
            ax.grid(True, alpha=0.3)
        np.atleast_1d(axes)[0].set_title(f"{exp.name}: torques, {o.label} (dashed: limits)")
        np.atleast_1d(axes)[-1].set_xlabel("time [s]")
        fig.tight_layout()
        name = f"torque_{o.name}.png"
        fig.savefig(out / name, dpi=110)
        plt.close(fig)
        figs.append(name)
        if "controller.kp[1]" in o.result.names:
            kp = o.result.signal("controller", "kp", n)
            kv = o.result.signal("controller", "kv", n)
            if np.ptp(kp) > 0 or np.ptp(kv) > 0:
                fig, axes = plt.subplots(2, 1, figsize=(7, 4.4), sharex=True)
                for i in range(n):
                    axes[0].plot(o.result.time, kp[:, i], label=f"kp{i + 1}", lw=1)
                    axes[1].plot(o.result.time, kv[:, i], label=f"kv{i + 1}", lw=1)
                axes[0].set_ylabel("kp [N m/rad]")
                axes[1].set_ylabel("kv [N m s/rad]")
                axes[1].set_xlabel("time [s]")
                for ax in axes:
                    ax.grid(True, alpha=0.3)
                    ax.legend(fontsize=8)
                axes[0].set_title(f"{exp.name}: gains, {o.label}")
                fig.tight_layout()
                name = f"gains_{o.name}.png"
                fig.savefig(out / name, dpi=110)
                plt.close(fig)
                figs.append(name)
    # L2 bars: whole run and every window.
    windows = ["whole"] + list(exp.windows)
    runs = [o for o in ok if "l2" in o.metrics]
    if runs:
        fig, axes = plt.subplots(1, len(windows), figsize=(3.2 * len(windows) + 1, 3.4))
        for ax, w in zip(np.atleast_1d(axes), windows, strict=True):
            width = 0.8 / n
            x = np.arange(len(runs))
            positive = False
            for i in range(n):
                vals = [
                    (
                        o.metrics["l2_per_joint"]
                        if w == "whole"
                        else o.metrics["l2_windows"][w]["l2_per_joint"]
                    )[i]
                    for o in runs
                ]
                ax.bar(x + (i - (n - 1) / 2) * width, vals, width, label=f"q{i + 1}")
                positive = positive or any(np.isfinite(v) and v > 0 for v in vals)
            ax.set_xticks(x, [o.name for o in runs], rotation=30)
            ax.set_title(f"L2 norm ({w})")
            ax.set_ylabel("rad")
            if positive:  # a window the run did not reach has no positive value
                ax.set_yscale("log")
            else:
                ax.text(
                    0.5,
                    0.5,
                    "no samples in this window",
                    transform=ax.transAxes,
                    ha="center",
                    va="center",
                )
            ax.grid(True, axis="y", alpha=0.3)
        np.atleast_1d(axes)[0].legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(out / "l2.png", dpi=110)
        plt.close(fig)
        figs.append("l2.png")
    if exp.cartesian and ok:
        fig, ax = plt.subplots(figsize=(5, 5))
        first = ok[0].result
        pd = tip_positions(exp, first.signal("reference", "qd", n))
        ax.plot(pd[:, 0], pd[:, 1], "k--", lw=1.2, label="desired")
        for o in ok:
            ce = cartesian_error(exp, o.result)
            p = pd[: len(ce)] - ce
            ax.plot(p[:, 0], p[:, 1], lw=1, label=o.label)
        ax.set_aspect("equal")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("z [m]")
        ax.set_title(f"{exp.name}: tip path")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7)
        fig.tight_layout()
        fig.savefig(out / "cartesian.png", dpi=110)
        plt.close(fig)
        figs.append("cartesian.png")
    _write_report(exp, summary, figs, out)
    return figs


def _fmt(x: Any) -> str:
    return "—" if x is None else f"{x:.4g}"


def certificate_lines(certs: dict[str, dict[str, Any]]) -> list[str]:
    """The ``## Stability certificates`` section: per run, its conditions and bound vs measured."""
    if not certs:
        return []
    lines = [
        "",
        "## Stability certificates",
        "",
        "The paper's conditions evaluated on the parameters each run simulated, and its "
        "bound beside the error the run measured.",
    ]
    for name, c in certs.items():
        verdict = {True: "**all conditions hold**", False: "**a condition fails**"}.get(
            c.get("holds"), "not evaluated"
        )
        lines += ["", f"### `{name}`: {c['theory']}", ""]
        if c.get("note"):
            lines.append(f"{c['note']}.")
            continue
        if c.get("constants"):
            lines.append(f"Constants: {c['constants']}.  Verdict: {verdict}.")
        if c.get("alpha") is not None:
            lines.append(f"Best alpha of (27): {c['alpha']:.6g}.")
        lines += ["", "| condition | holds | values |", "|---|---|---|"]
        for ch in c["checks"]:
            mark = "yes" if ch["holds"] else "**no**"
            lines.append(f"| {ch['name']} | {mark} | {ch['detail']} |".replace("||", "‖"))
        bound, measured = c.get("ultimate_bound"), c.get("measured")
        lines.append("")
        if c.get("bound_of"):
            lines.append(f"Bound on {c['bound_of']}: {_fmt(bound)}.".replace("||", "‖"))
        if measured:
            inside = {True: "inside the bound", False: "**outside the bound**"}.get(
                c.get("inside"), "no bound to compare with"
            )
            extra = ""
            if measured.get("max_error_norm") is not None:
                extra = f"; of it, max ‖q~‖ = {_fmt(measured['max_error_norm'])} rad"
            text = f"Measured {measured['quantity']}: {_fmt(measured['value'])}{extra} ({inside})."
            lines.append(text.replace("||", "‖"))
        for d in c.get("derived", []):
            how = "set by the experiment" if d["set"] else "derived"
            agree = "agrees" if d["agrees"] else "**disagrees**"
            lines.append(
                f"- `{d['parameter']}` = {d['value']:.6g} ({how}); {d['rule']} = "
                f"{d['derived']:.6g}: {agree}."
            )
    return lines


def _write_report(exp: Any, summary: dict[str, Any], figs: list[str], out: Path) -> None:
    lines = [
        f"# {exp.name}",
        "",
        exp.description,
        "",
        f"Robot `{exp.robot}`, step {exp.step_size * 1e3:g} ms, stop time {summary['stop_time']} s, "
        f"mode `{summary['mode']}`.",
        "",
    ]
    windows = list(exp.windows)
    head = "| run | L2 whole [rad] | per joint [rad] | " + " | ".join(
        f"L2 {w} [rad]" for w in windows
    )
    head += " | max abs tau [N m] | saturated |"
    lines += [head, "|" + "---|" * (5 + len(windows))]
    for name, m in summary["runs"].items():
        if "l2" not in m:
            lines.append(f"| {name} | failed: {m.get('error')} |")
            continue
        cells = [name, f"{m['l2']:.5g}", ", ".join(f"{x:.4g}" for x in m["l2_per_joint"])]
        cells += [f"{m['l2_windows'][w]['l2']:.4g}" for w in windows]
        cells += [
            ", ".join(f"{x:.4g}" for x in m["max_abs_tau"]),
            "yes" if m["saturated"] else "no",
        ]
        lines.append("| " + " | ".join(cells) + " |")
    if exp.cartesian:
        lines += [
            "",
            "Cartesian tracking error (m): "
            + ", ".join(
                f"{name} {m['cartesian_l2']:.4g}"
                for name, m in summary["runs"].items()
                if "cartesian_l2" in m
            ),
        ]
    lines += certificate_lines(summary.get("certificates", {}))
    lines += ["", "## Paper claims", ""]
    claims = summary.get("claims", [])
    if claims:
        lines += [
            "Every claim with the number the paper prints, the value this run reproduces, "
            "the tolerance of the check and the verdict.  *holds by construction* marks a "
            "claim the shipped code satisfies for every state (the simulation cannot "
            "contradict it, so it is not evidence).",
            "",
            "| # | claim | printed | reproduced | tolerance | verdict |",
            "|---|---|---|---|---|---|",
        ]
        for i, c in enumerate(claims, 1):
            status = c.get("status", "reproduced" if c["reproduced"] else "not reproduced")
            cells = [
                str(i),
                c["text"],
                c.get("printed", "") or "—",
                c.get("value", "") or "—",
                c.get("tolerance", "") or "—",
                f"**{status}**",
            ]
            lines.append("| " + " | ".join(x.replace("|", "/") for x in cells) + " |")
        lines += ["", "Details:", ""]
        for i, c in enumerate(claims, 1):
            extra = ""
            if c.get("by_construction"):
                extra += f" By construction: {c['by_construction']}."
            if c.get("note"):
                extra += f" Note: {c['note']}."
            lines.append(f"{i}. {c['detail']}.{extra}")
    else:
        lines.append("- not evaluated (a run did not complete)")
    failed = [f"- `{n}`: {m['error']}" for n, m in summary["runs"].items() if not m["completed"]]
    if failed:
        lines += ["", "## Failed runs", ""] + failed
    lines += ["", "## Figures", ""] + [f"![{f}]({f})" for f in figs]
    (out / "report.md").write_text("\n".join(lines) + "\n")
