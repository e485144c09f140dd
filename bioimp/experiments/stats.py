"""Statistics over seeds (``bioimp experiment … --seeds N``): per claim the pass rate, the
margin distribution and whether it holds (>= statistics.holds_fraction of the seeds,
thresholds_v2.toml), and per claim and control how often the control passed it."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from bioimp.experiments.claims_v2 import thresholds


def _quantiles(values: list[float]) -> dict[str, float | None]:
    if not values:
        return {"min": None, "median": None, "max": None}
    a = np.asarray(values, dtype=float)
    return {
        "min": round(float(a.min()), 4),
        "median": round(float(np.median(a)), 4),
        "max": round(float(a.max()), 4),
    }


def aggregate(
    experiment: str, summaries: dict[int, dict[str, Any]], stack_failed: list[int] | None = None
) -> dict[str, Any]:
    holds_at = float(thresholds()["statistics"]["holds_fraction"])
    seeds = sorted(summaries)
    ids = [c["id"] for c in summaries[seeds[0]]["claims"]]
    rows = []
    for cid in ids:
        verdicts, margins, failing = [], [], []
        for seed in seeds:
            claim = next(c for c in summaries[seed]["claims"] if c["id"] == cid)
            verdicts.append(claim["verdict"] == "pass")
            if claim["values"].get("margin") is not None:
                margins.append(float(claim["values"]["margin"]))
            if claim["verdict"] != "pass":
                failing.append(seed)
        designated = next(c for c in summaries[seeds[0]]["claims"] if c["id"] == cid)["values"][
            "controls"
        ]
        controls: dict[str, dict[str, Any]] = {}
        for seed in seeds:
            for control, judged in summaries[seed].get("controls", {}).items():
                entry = controls.setdefault(
                    control,
                    {"designated": control in designated, "passes": 0, "runs": 0, "margins": []},
                )
                if cid in judged:
                    entry["runs"] += 1
                    entry["passes"] += judged[cid]["verdict"] == "pass"
                    if judged[cid]["margin"] is not None:
                        entry["margins"].append(float(judged[cid]["margin"]))
        for entry in controls.values():
            entry["margins"] = _quantiles(entry.pop("margins"))
            entry["holds_under_control"] = (
                entry["runs"] > 0 and entry["passes"] >= holds_at * entry["runs"]
            )
        rate = float(np.mean(verdicts))
        cannot_fail = [
            k for k, v in controls.items() if v["designated"] and v["holds_under_control"]
        ]
        weak = [
            k
            for k, v in controls.items()
            if v["designated"] and v["passes"] > 0 and not v["holds_under_control"]
        ]
        holds = rate >= holds_at
        text = f"{'holds' if holds else 'does NOT hold'} ({sum(verdicts)}/{len(seeds)} seeds)"
        if cannot_fail:
            text += f"; cannot fail: holds under {', '.join(cannot_fail)}"
        if weak:
            text += f"; passes {', '.join(weak)} on some seeds"
        rows.append(
            {
                "id": cid,
                "pass_rate": round(rate, 3),
                "holds": holds,
                "failing_seeds": failing,
                "margin": _quantiles(margins),
                "controls": controls,
                "cannot_fail": cannot_fail,
                "holds_text": text,
            }
        )
    return {
        "experiment": experiment,
        "seeds": seeds,
        "stack_failed_seeds": stack_failed or [],
        "holds_fraction": holds_at,
        "effects": summaries[seeds[0]]["config"].get("effects"),
        "duration_s": summaries[seeds[0]]["config"].get("duration_s"),
        "passed": all(r["holds"] and not r["cannot_fail"] for r in rows),
        "claims": rows,
        "statements": {c["id"]: c["statement"] for c in summaries[seeds[0]]["claims"]},
    }


def _m(x: float | None) -> str:
    return "-" if x is None else f"{x:+.3f}"


def markdown(stats: dict[str, Any]) -> str:
    n = len(stats["seeds"])
    lines = [
        f"# bioimp experiment {stats['experiment']}: {n} seeds",
        "",
        f"Seeds {stats['seeds'][0]}-{stats['seeds'][-1]}, {stats['duration_s']} s simulated each, "
        f"effects `{stats['effects']}`. A claim holds when it passes on >= "
        f"{stats['holds_fraction']:.0%} of the seeds; margin >= 0 is a pass "
        "(bioimp/experiments/claims_v2.py)."
        + (
            f" Seeds whose stack failed (left out, not verdicts): {stats['stack_failed_seeds']}."
            if stats.get("stack_failed_seeds")
            else ""
        ),
        "",
        "| claim | statement | pass rate | holds | margin min / median / max | failing seeds | designated controls: passes / runs |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in stats["claims"]:
        m = r["margin"]
        controls = (
            ", ".join(
                f"{k} {v['passes']}/{v['runs']}"
                + (" **cannot fail**" if k in r["cannot_fail"] else "")
                for k, v in r["controls"].items()
                if v["designated"]
            )
            or "not run"
        )
        lines.append(
            f"| {r['id']} | {stats['statements'][r['id']]} | {r['pass_rate']:.0%} | "
            f"{'yes' if r['holds'] else '**no**'} | {_m(m['min'])} / {_m(m['median'])} / "
            f"{_m(m['max'])} | {', '.join(map(str, r['failing_seeds'])) or '-'} | {controls} |"
        )
    others = [
        f"{r['id']} under {k}: {v['passes']}/{v['runs']}"
        for r in stats["claims"]
        for k, v in r["controls"].items()
        if not v["designated"]
    ]
    if others:
        lines += ["", "Non-designated controls (information only): " + "; ".join(others) + "."]
    lines.append("")
    return "\n".join(lines)


def write_stats(
    out: Path,
    experiment: str,
    summaries: dict[int, dict[str, Any]],
    stack_failed: list[int] | None = None,
) -> dict[str, Any]:
    stats = aggregate(experiment, summaries, stack_failed)
    out.mkdir(parents=True, exist_ok=True)
    (out / "stats.json").write_text(json.dumps(stats, indent=2) + "\n")
    (out / "stats.md").write_text(markdown(stats))
    return stats


def main(argv: list[str] | None = None) -> int:
    """``python -m bioimp.experiments.stats OUT SUMMARY.json...``: the statistics over seeds
    run separately (by several ``--seeds`` runs, or after a stack failure), one summary.json per
    seed; a seed given twice is refused."""
    import argparse

    parser = argparse.ArgumentParser(
        prog="python -m bioimp.experiments.stats", description=main.__doc__
    )
    parser.add_argument("out", type=Path, help="where stats.json and stats.md are written")
    parser.add_argument("summaries", type=Path, nargs="+", help="each seed's summary.json")
    args = parser.parse_args(argv)
    summaries: dict[int, dict[str, Any]] = {}
    for path in args.summaries:
        summary = json.loads(path.read_text())
        seed = int(summary["config"]["seed"])
        if seed in summaries:
            parser.error(f"seed {seed} given twice ({path})")
        summaries[seed] = summary
    experiments = {s["experiment"] for s in summaries.values()}
    if len(experiments) != 1:
        parser.error(f"summaries of several experiments: {sorted(experiments)}")
    stats = write_stats(args.out, experiments.pop(), summaries)
    for row in stats["claims"]:
        print(f"  {row['id']}: {row['holds_text']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
