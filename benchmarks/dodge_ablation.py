"""What removes the hits by dynamic obstacles under the certified check: the dodge's points and horizon.

    python benchmarks/dodge_ablation.py RUN [--agent-seeds 0] [--episodes 400] [--variants NAME ...] [--name NAME]
                                            [--all-cases]

On a trained run's actor, table more_obst's two dynamic cases (3 and 4 dynamic obstacles; with --all-cases
the five static ones too, where a dodge should change nothing), certified,
on the same trials as `python -m jaxform.evaluate RUN --protocol more_obstacles` (the same keys, the
first --episodes of them), for each variant of the filter's prediction and dodge (VARIANTS). Writes
benchmarks/results/dodge_ablation.json (or NAME.json): success / collision / timeout per case, variant and seed.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from common import (BOUNCE, BOX, HOLD, ORACLE_RAYS_3S, RELEASE, SCAN_RAYS_3S, TURNS, TURNS_ALL,  # noqa: E402
                    filter_overrides, parse_seeds, write_results)

ORACLE = dict(prediction="oracle")
RAYS = {**ORACLE, "dodge_rays": True}
SETTINGS = {  # FilterParams fields, as the --set overrides of VARIANTS
    "none": {},  # the check alone: passive safety
    "oracle": ORACLE,  # the dodge on the nearest obstacle point, held 1 s
    "oracle_3s": {**ORACLE, "dodge_steps": 30},
    "scan": dict(prediction="scan"),
    "scan_3s": dict(prediction="scan", dodge_steps=30),
    "rays": RAYS,  # every moving return (its 8 nearest), held 1 s
    "rays_2s": {**RAYS, "dodge_steps": 20},
    "rays_3s": ORACLE_RAYS_3S,
    "rays_3s_all_points": {**ORACLE_RAYS_3S, "dodge_points": 40},
    # every return from the robot's own scans (tracker.ray_velocities), over k = 5 or 10 steps
    "scan_rays_3s_k5": {k: v for k, v in SCAN_RAYS_3S.items() if k != "track_steps"},
    "scan_rays_3s": SCAN_RAYS_3S,
    # and kept off the walls (filter.dodge_box), with turns in place before driving away (filter.dodge_turns)
    "rays_3s_box": {**ORACLE_RAYS_3S, **BOX},
    "rays_3s_box_turns": {**ORACLE_RAYS_3S, **BOX, **TURNS},
    "rays_3s_turns": {**ORACLE_RAYS_3S, **TURNS},
    "scan_rays_3s_turns": {**SCAN_RAYS_3S, **TURNS},
    "scan_rays_3s_box": {**SCAN_RAYS_3S, **BOX},
    "scan_rays_3s_box_turns": {**SCAN_RAYS_3S, **BOX, **TURNS},
    # a dodge that starts earlier: a predicted pass within 0.15 + 0.2 or 0.3 m (default 0.1)
    "scan_rays_3s_box_turns_m20": {**SCAN_RAYS_3S, **BOX, **TURNS, "dodge_margin": 0.2},
    "scan_rays_3s_box_turns_m30": {**SCAN_RAYS_3S, **BOX, **TURNS, "dodge_margin": 0.3},
    # turns of every length, closed under the receding horizon's shift (docs/safety.md)
    "rays_3s_box_turns_all": {**ORACLE_RAYS_3S, **BOX, **TURNS_ALL},
    "scan_rays_3s_box_turns_all": {**SCAN_RAYS_3S, **BOX, **TURNS_ALL},
    # and the bodies predicted turning back off the arena's walls, as the dynamic obstacles do (filter.dodge_bounce)
    "rays_3s_box_turns_bounce": {**ORACLE_RAYS_3S, **BOX, **TURNS, **BOUNCE},
    "scan_rays_3s_box_turns_bounce": {**SCAN_RAYS_3S, **BOX, **TURNS, **BOUNCE},
    # and each dodge held on for 1 or 0.5 s after its trigger, not handing back at once (filter.dodge_hold)
    "rays_3s_box_turns_hold": {**ORACLE_RAYS_3S, **BOX, **TURNS, "dodge_hold": 10},
    "scan_rays_3s_box_turns_hold": {**SCAN_RAYS_3S, **BOX, **TURNS, "dodge_hold": 10},
    "rays_3s_box_turns_hold5": {**ORACLE_RAYS_3S, **BOX, **TURNS, **HOLD},
    "scan_rays_3s_box_turns_hold5": {**SCAN_RAYS_3S, **BOX, **TURNS, **HOLD},
    # both: held on, and the bodies' turn back predicted
    "rays_3s_box_turns_hold5_bounce": {**ORACLE_RAYS_3S, **BOX, **TURNS, **HOLD, **BOUNCE},
    "scan_rays_3s_box_turns_hold5_bounce": {**SCAN_RAYS_3S, **BOX, **TURNS, **HOLD, **BOUNCE},
    # held on for up to 1 or 2 s, but only while the chosen action passes within 0.25 + 0.25 m of a moving
    # point (filter.dodge_release): back to the policy once it is clear
    **{f"{base}_hold{h}_release": {**kw, **BOX, **TURNS, "dodge_hold": h, **RELEASE}
       for base, kw in (("rays_3s_box_turns", ORACLE_RAYS_3S), ("scan_rays_3s_box_turns", SCAN_RAYS_3S)) for h in (10, 20)},
}
VARIANTS = {name: filter_overrides(kw) for name, kw in SETTINGS.items()}
DYNAMIC_CASES = ("3 dynamic", "4 dynamic")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("run")
    ap.add_argument("--agent-seeds", default="0")
    ap.add_argument("--episodes", type=int, default=400)
    ap.add_argument("--seed", type=int, default=0, help="the evaluation seed (evaluate's --seed)")
    ap.add_argument("--variants", nargs="+", choices=list(VARIANTS), default=list(VARIANTS))
    ap.add_argument("--name", default="dodge_ablation", help="results file: benchmarks/results/NAME.json")
    ap.add_argument("--all-cases", action="store_true", help="the static cases too")
    args = ap.parse_args(argv)
    seeds = parse_seeds(args.agent_seeds)

    from jaxform.evaluate import case_records, cases, policy_and_sections, summarise

    t_all = time.perf_counter()
    records = []
    for s in seeds:
        for name in args.variants:
            act, sections, _ = policy_and_sections(args.run, overrides=VARIANTS[name], agent_seed=s)
            fp = sections["filter"].replace(mode="certified")
            every = cases("more_obstacles", sections["env"], args.episodes, sections["train"].eval_steps)
            row = {"agent_seed": s, "variant": name, "overrides": VARIANTS[name]}
            for i, case in enumerate(every):
                if case.label not in DYNAMIC_CASES and not args.all_cases:
                    continue
                t0 = time.perf_counter()
                r = summarise(case, case_records(act, case, fp, args.seed, i))  # evaluate's first --episodes trials
                row[case.label] = {k: r[k] for k in ("episodes", "success", "collision", "timeout")}
                row[case.label]["wall_s"] = round(time.perf_counter() - t0, 2)
            records.append(row)
            print(f"seed {s} {name:19s}: " + "; ".join(
                f"{c}: {100 * row[c]['success']:.1f} / {100 * row[c]['collision']:.1f} / {100 * row[c]['timeout']:.1f}%"
                for c in row if isinstance(row[c], dict)) + " (success / collision / timeout)")
    write_results(args.name, records, {"run": args.run, "episodes": args.episodes, "eval_seed": args.seed,
                                              "wall_s": round(time.perf_counter() - t_all, 1)})
    return 0


if __name__ == "__main__":
    sys.exit(main())
