"""What a run file says in a few numbers and lines: ``torchagent report``'s summary and the lines
``plan``, ``replay`` and ``adapt`` print when they have written a run."""
from __future__ import annotations

import numpy as np

from .backends import build_of, describe_build
from .runfile import belief_errors, cycle_starts, escalation_summary, estimate_errors


def run_summary(run) -> dict:
    """What ``torchagent report`` prints, as a dict."""
    bl = float(run["body_length"]) if "body_length" in run else 1.0
    out = {
        "file": run.source,
        "cycles": int(len(run["strokes"])),
        "steps": int(len(run["time"]) - 1),
        "duration_s": float(run["time"][-1] - run["time"][0]),
        "body_length_m": bl,
        "moved_m": float(np.linalg.norm(run["position"][-1] - run["position"][0])),
        "step": describe_build(build_of(run)),  # what chose the strokes (simulate: what swam them)
    }
    starts = run["position"][cycle_starts(run)]
    if len(starts) > 1:
        out["advance_per_cycle_bl"] = float(np.linalg.norm(np.diff(starts, axis=0), axis=1).mean() / bl)
    if "distance" in run:
        out.update({
            "reached": bool(run["reached"]),
            "interrupted": bool(run["interrupted"]) if "interrupted" in run else False,
            "mean_distance_bl": float(run["distance"].mean() / bl),
            "max_distance_bl": float(run["distance"].max() / bl),
            "penalty": [float(p) for p in run["penalty"]],
        })
    if "current_estimate" in run and "cycle_start" in run:
        out["current_estimate_error_m_s"] = [float(e) for e in estimate_errors(run)]
        out["rollouts_per_cycle"] = float(np.mean(run["rollouts"])) if "rollouts" in run else None
    felt = np.linalg.norm(np.asarray(run["current"]), axis=-1) if "current" in run else np.zeros(1)
    out["water_speed_m_s"] = [float(felt.min()), float(felt.mean()), float(felt.max())]  # felt at the centre
    scene = run.scene_dict() if "scene" in run else {}
    if isinstance(scene, dict):
        water = scene.get("water") if isinstance(scene.get("water"), dict) else {}
        truth = scene.get("truth") if isinstance(scene.get("truth"), dict) else {}
        out["field"] = field_kinds(truth.get("current", water.get("current")))  # the water swum: the truth's
        out["truth"] = {k: v for k, v in (scene.get("truth") or {}).items()}
        out["observation_noise"] = {k: v for k, v in (scene.get("observation_noise") or {}).items()}
    out.update(belief_errors(run))
    out.update(escalation_summary(run))
    out.update(prediction_summary(run, bl))
    return out


def prediction_summary(run, body_length: float) -> dict:
    """The horizon (H of ``sequence``, 1 without one) and, with a sequence, how far each look-ahead
    h = 1 .. H lay from what happened (:func:`torchagent.prediction.prediction_errors`), or why
    the prediction could not be made (the scene's water cannot be read again)."""
    from .config import ConfigError
    from .prediction import horizon_of, predict, prediction_errors

    out: dict = {"horizon": horizon_of(run)}
    if "sequence" not in run:
        return out
    try:
        out["prediction_error"] = prediction_errors(run, predict(run), body_length)
    except ConfigError as err:
        out["prediction_note"] = f"not predicted: {err}"
    return out


def field_kinds(current) -> list[str]:
    """The part kinds of a ``water.current`` value that is a field mapping (``[]`` otherwise)."""
    if not isinstance(current, dict):
        return []
    if current.get("field") == "sum":
        return [k for part in current.get("parts") or [] for k in field_kinds(part)]
    return [str(current.get("field"))]


def _reached_line(source: str, run, cycles: int) -> str:
    bl = run["body_length"]
    state = "reached the end" if run["reached"] else "did NOT reach the end"
    return (f"{source}: {state} in {cycles} cycles; distance to path mean {run['distance'].mean() / bl:.3f}, "
            f"max {run['distance'].max() / bl:.3f} body lengths")


def swim_line(source: str, run, path) -> str:
    """The line ``plan`` and ``replay`` print for a swum scene's run written to ``path``."""
    return f"{_reached_line(source, run, len(run['penalty']))}; wrote {path}"


def adapt_line(source: str, run, path) -> str:
    """The line ``adapt`` prints: the swim's, with the controller's rollouts and time per cycle and
    how far off its current estimate was."""
    err = estimate_errors(run)[1:]  # from the first cycle that could sense
    later = slice(1, None) if len(err) else slice(None)
    return (f"{_reached_line(source, run, len(run['strokes']))}; {run['rollouts'].mean():.0f} rollouts and "
            f"{np.median(run['controller_ms'][later]):.0f} ms per cycle (median); current estimate off by "
            f"{err.mean() if len(err) else 0.0:.4f} m/s on average; wrote {path}")


def simulate_line(run, cycles: int, body_length: float, path) -> str:
    """The line ``simulate`` prints: cycles, steps and how far the agent moved."""
    x = run["position"]
    moved = float(((x[-1] - x[0]) ** 2).sum() ** 0.5)
    return (f"simulated {cycles} cycles ({len(x) - 1} steps): moved {moved:.3f} m "
            f"({moved / body_length:.2f} body lengths); wrote {path}")


def report_lines(s: dict) -> list[str]:
    """``torchagent report``'s text of a :func:`run_summary`."""
    lines = [f"{s['file']}: {s['cycles']} cycles, {s['steps']} steps, {s['duration_s']:.1f} s simulated, "
             f"moved {s['moved_m']:.3f} m ({s['moved_m'] / s['body_length_m']:.2f} body lengths)"
             + (f", {s['advance_per_cycle_bl']:.3f} body lengths per cycle" if "advance_per_cycle_bl" in s else "")]
    lines.append(f"  made with {s['step']}")
    if "reached" in s:
        lines.append(f"  reached the end: {'yes' if s['reached'] else 'NO'}"
                     + ("  (interrupted)" if s["interrupted"] else ""))
        lines.append(f"  distance to the path: mean {s['mean_distance_bl']:.3f}, max {s['max_distance_bl']:.3f} "
                     "body lengths")
        lines.append("  penalty per cycle: " + " ".join(f"{p:.4f}" for p in s["penalty"]))
    if s.get("field") or "water_speed_m_s" in s:
        lo, mean, hi = s["water_speed_m_s"]
        lines.append(f"  water felt at the centre: speed {mean:.4f} m/s on average ({lo:.4f} ... {hi:.4f})"
                     + (f"; a field: {' + '.join(s['field'])}" if s.get("field") else ""))
    if "current_estimate_error_m_s" in s:
        lines.append("  current estimate off by (m/s, per cycle; the first believes still water): "
                     + " ".join(f"{e:.4f}" for e in s["current_estimate_error_m_s"]))
    if s.get("truth"):
        lines.append("  the truth differed from the scene: " + ", ".join(f"{k} {v}" for k, v in s["truth"].items()))
    if s.get("observation_noise"):
        lines.append("  observation noise (sd): "
                     + ", ".join(f"{k} {v}" for k, v in s["observation_noise"].items()))
    if "force_scale_estimate" in s:
        f = s["force_scale_estimate"]
        lines.append(f"  force scale believed: {f[-1]:.3f} +- {s['force_scale_std'][-1]:.3f} at the last cycle; "
                     "per cycle: " + " ".join(f"{e:.3f}" for e in f))
    if "lift_factor_estimate" in s:
        f = s["lift_factor_estimate"]
        lines.append(f"  lift factor believed (on the lift, on top of the force scale): {f[-1]:.3f} +- "
                     f"{s['lift_factor_std'][-1]:.3f} at the last cycle; per cycle: " + " ".join(f"{e:.3f}" for e in f))
    if "escalated_cycles" in s:
        lines.append(escalation_line(s))
    if "horizon" in s:
        lines.append(prediction_line(s))
    for what in ("belief", "observation"):
        if f"{what}_position_error_m" in s:
            lines.append(f"  {what} off the true state (rms over cycle starts): position "
                         f"{s[f'{what}_position_error_m']:.4f} m, velocity {s[f'{what}_velocity_error_m_s']:.4f} "
                         f"m/s, heading {s[f'{what}_heading_error_deg']:.2f} deg")
    return lines


def prediction_line(s: dict) -> str:
    """The horizon and how good its predictions were, from a :func:`run_summary`."""
    H = s["horizon"]
    head = f"  horizon: {H} cycle" + ("s" if H > 1 else "")
    if "prediction_note" in s:
        return f"{head}; {s['prediction_note']}"
    if "prediction_error" not in s:
        return head + " (no sequence recorded: the controller looked one cycle ahead)"
    parts = [f"{e['ahead']} ahead {e['mean_bl']:.4f} / {e['max_bl']:.4f} ({e['pairs']})" if e["pairs"] else
             f"{e['ahead']} ahead: no pair inside the run" for e in s["prediction_error"]]
    return head + "; predicted cycle ends off by (mean / max body lengths, cycles compared): " + ", ".join(parts)


def escalation_line(s: dict) -> str:
    """How often an adaptive swim escalated and what its searches spent, from a :func:`run_summary`
    that holds ``escalated_cycles``."""
    short = ", ".join(f"{k} {n}" for k, n in s["short_in"].items() if n)
    parts = [f"escalated in {s['escalated_cycles']} of {s['cycles']} cycles ({100 * s['escalated_share']:.0f}%"
             + (f"; short in: {short})" if short else ")")]
    if s["rollouts_per_escalated_cycle"] is not None:
        parts.append(f"{s['rollouts_per_escalated_cycle']:.0f} rollouts searching per escalated cycle")
    if s.get("rollouts_per_cycle") is not None:
        parts.append(f"{s['rollouts_per_cycle']:.1f} rollouts a cycle in all")
    if s["rollouts_not_escalated"] is not None:
        parts.append(f"{s['rollouts_not_escalated']:.1f} in the cycles that did not escalate")
    return "  " + ", ".join(parts)
