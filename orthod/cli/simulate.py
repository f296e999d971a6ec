"""``orthod simulate STUDY.yaml [--json]``: run a simulation study (docs/reference.md §7)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Any

import typer

from orthod.errors import OrthodError


def _fmt3(d: dict[str, float]) -> str:
    return "  ".join(f"{k} {v:+.4f}" for k, v in d.items())


def format_sensitivity(result: dict[str, Any]) -> str:
    rows = []
    for c in result["cases"]:
        rows.append(f"case {c['name']}")
        rows.append("  true      " + "  ".join(f"{k} {v:.4f}" for k, v in c["true_deg"].items()))
        rows.append(
            "  measured  " + "  ".join(f"{k} {v:.4f}" for k, v in c["measured_deg"].items())
        )
        rows.append("  delta     " + _fmt3(c["delta_deg"]))
        for name, ang in c["fitted_direction_angles_deg"].items():
            rows.append(f"  fitted {name}  " + ", ".join(f"{a:.4f}" for a in ang))
        if c.get("calibrated"):
            rows.append("  calibrated delta " + _fmt3(c["calibrated"]["delta_deg"]))
    rows.append("angles in deg; delta = measured − true; calibrated: encoder-referenced scale")
    return "\n".join(rows)


def format_monte_carlo(result: dict[str, Any]) -> str:
    rows = [
        f"{result['campaigns']} simulated campaigns; errors = estimate − truth, deg; "
        f"coverage of ±U (k = {result['k']:g})",
        f"{'pair':<6}{'true':>10}{'bias':>11}{'± se':>10}{'sd':>10}{'95% err':>10}"
        f"{'mean U':>10}{'coverage':>10}",
    ]
    for pair, a in result["angles"].items():
        rows.append(
            f"{pair:<6}{a['true_deg']:>10.4f}{a['bias_deg']:>+11.5f}{a['bias_se_deg']:>10.5f}"
            f"{a['sd_deg']:>10.5f}{a['error95_deg']:>10.5f}{a['mean_U_deg']:>10.5f}"
            f"{a['coverage']:>10.3f}"
        )
    if "predicted_drift_bias_deg" in next(iter(result["angles"].values()), {}):
        rows.append(
            "predicted drift bias (not removed: one pass), deg: "
            + "  ".join(
                f"{p} {a.get('predicted_drift_bias_deg', 0.0):+.5f}"
                for p, a in result["angles"].items()
            )
        )
    if "drift" in result:
        rows.append(
            "drift estimated from the two passes, mm/min (mean error ± sd; mean u; coverage):"
        )
        for name, d in result["drift"].items():
            rows.append(
                f"  {name}: true {d['true_mm_per_min']:+.5f}  error {d['mean_error_mm_per_min']:+.6f}"
                f" ± {d['sd_mm_per_min']:.6f}  u {d['mean_u_mm_per_min']:.6f}  {d['coverage']:.3f}"
            )
    times = "  ".join(f"{n} {t:.1f} s" for n, t in result["time_per_line_s"].items())
    rows.append(
        f"passes {result['passes']}, {result['samples_per_point']} reads per point, module "
        f"period {result['sample_period_s']:g} s; time per line: {times}"
    )
    return "\n".join(rows)


def simulate(
    study: Annotated[Path, typer.Argument(help="study file (YAML)")],
    json_out: bool = typer.Option(False, "--json", help="print the results as JSON"),
) -> None:
    """Run a simulation study: sensitivity (paper Tables 2–3) or monte-carlo."""
    from orthod.study.sensitivity import load_study, run_study

    try:
        result = run_study(load_study(study))
    except OrthodError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(exc.exit_code) from None
    for warning in result.get("warnings", []):
        typer.echo(f"warning: {warning}", err=True)
    if json_out:
        typer.echo(json.dumps(result))
    elif result["study"] == "sensitivity":
        typer.echo(format_sensitivity(result))
    else:
        typer.echo(format_monte_carlo(result))
