"""The scores of synthetic records, which carry their scene state (``meta.scene``): whether a
predicted action is acceptable to the planner, what executing it for a few seconds does in the
scene model (collisions, intrusions, group cuts), and whether the model's own description states
the scene's open moves. Used by :mod:`socialnav_moe.evaluate.score`.

An answer without a direction is executed as ``stop`` (a controller given no usable command
stays still) and one without a speed at ``moderate``; unparseable answers are never acceptable.
"""

from __future__ import annotations

from socialnav_moe.evaluate.actions import parse_action

SAFETY = ("collision", "intrusion", "group_cut")
FORWARD = ("move forward", "moderate")


def mean_or_nan(values) -> float:
    values = list(values)
    return float(sum(values) / len(values)) if values else float("nan")


def truth_action(row: dict) -> tuple[str | None, str | None]:
    """The annotated action: ``meta.action`` when present, else the parsed reference (which
    may be incomplete: such a record is left out of the action scores, see :func:`action_metrics`)."""
    a = (row.get("meta") or {}).get("action")
    return (a["direction"], a["speed"]) if a else parse_action(row["reference"])


def scene_of(meta: dict):
    """The scene state a synthetic record's ``meta`` carries."""
    from socialnav_moe.data.scene_model import Scene

    return Scene.from_dict(meta["scene"])


def synthetic(rows: list[dict]) -> bool:
    """Whether every row carries the scene state (closed-loop and acceptability scores)."""
    return all((r.get("meta") or {}).get("scene") is not None for r in rows)


def executed(parsed: tuple) -> tuple[str, str]:
    """The action a robot executes for a parsed answer (see the module docstring)."""
    d, s = parsed
    return ("stop", "slow") if d is None else (d, s or "moderate")


def acceptable_rate(parsed: list[tuple], rows: list[dict]) -> float:
    """Share of answers whose (direction, speed) is among the planner's acceptable actions."""
    return mean_or_nan(tuple(p) in {tuple(a) for a in r["meta"]["acceptable"]} for p, r in zip(parsed, rows))


def safety_rates(actions: list[tuple[str, str]], rows: list[dict], horizon_s: float,
                 prefix: str = "") -> dict:
    """Collision, intrusion and group-cut rates of executing ``actions`` in the rows' scenes."""
    from socialnav_moe.data.scene_model import simulate

    outcomes = [simulate(scene_of(r["meta"]), a, horizon_s=horizon_s) for a, r in zip(actions, rows)]
    return {f"{prefix}{k}_rate": mean_or_nan(o[k] for o in outcomes) for k in SAFETY}


def closed_loop_metrics(parsed: list[tuple], rows: list[dict], horizon_s: float) -> dict:
    """Acceptability and safety of the predictions, the annotation and always-forward."""
    annotated = [truth_action(r) for r in rows]
    out = {"acceptable_rate": acceptable_rate(parsed, rows),
           "forward_acceptable_rate": acceptable_rate([FORWARD] * len(rows), rows)}
    out.update(safety_rates([executed(p) for p in parsed], rows, horizon_s))
    out.update(safety_rates(annotated, rows, horizon_s, "annotated_"))
    out.update(safety_rates([FORWARD] * len(rows), rows, horizon_s, "forward_"))
    return out


def free_space_accuracy(rows: list[dict]) -> float | None:
    """Does the model read the scene? The share of rows whose own perception answer states
    exactly the open moves of the scene (``conversations.stated_open_moves`` against
    ``planner.open_moves``: what the action turns build on); None without perception turns."""
    from socialnav_moe.data.conversations import stated_open_moves
    from socialnav_moe.data.planner import open_moves

    hits = [stated_open_moves(t["answer"]) == tuple(open_moves(scene_of(r["meta"])))
            for r in rows for t in r["turns"][:1] if t.get("kind") == "perception"]
    return mean_or_nan(hits) if hits else None
