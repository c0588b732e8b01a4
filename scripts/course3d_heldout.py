"""Issue 16's judgement of Course3D policies: the shipped course, the test courses, the bars, one Markdown page.

    python scripts/course3d_heldout.py --policy policies/shipped/course3d/ppo.onnx --policy ... [--policy scripted]
        [--episodes 20] [--test-episodes 5] [--severity 4] [--jobs 2] [--write policies/shipped/course3d/heldout.md]

Runs the project's commands: ``swarm evaluate`` with every policy on the paper's course
(``scenarios/course3d.toml``, ``--episodes`` episodes: turbulence seeds 0..), on each test course
(``scenarios/course3d_test/``: generator seeds training never draws, ``--test-episodes`` each), then the
best algorithm on the paper's course again at turbulence severity ``--severity``
(``--scenario-set wind.turbulence_severity=N``), and checks ``experiments/presets/course3d_bars.toml``
(:func:`experiments.bars.check_course3d_bars`). Prints the bars, one per line, and with ``--write``
writes the page: the commands, the tables, the bars. Exit status 0 whether or not the bars pass (1 with
``--strict`` when one fails).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # run from a checkout without installing

from p2d_heldout import run_table, write_page  # noqa: E402  (this folder is the script's sys.path[0])

SHIPPED = "scenarios/course3d.toml"
TESTS = sorted(str(p.relative_to(ROOT)) for p in (ROOT / "scenarios" / "course3d_test").glob("test_*.toml"))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="course3d_heldout.py", description=__doc__.split("\n\n")[0])
    p.add_argument("--policy", action="append", required=True, help="an exported .onnx policy or 'scripted' (repeat)")
    p.add_argument("--episodes", type=int, default=20, help="episodes on the shipped course (default 20)")
    p.add_argument("--test-episodes", type=int, default=5, help="episodes on each test course (default 5)")
    p.add_argument("--severity", type=int, default=4, help="turbulence severity of the best algorithm's check "
                   "on the shipped course (default 4; 0 skips it)")  # fmt: skip
    p.add_argument("--seed", type=int, default=0, help="first evaluation seed (default 0)")
    p.add_argument("--out", type=Path, default=Path("runs/course3d_heldout"), help="run folder")
    p.add_argument("--write", type=Path, help="write the Markdown page here")
    p.add_argument("--strict", action="store_true", help="exit 1 when a bar fails")
    p.add_argument("--jobs", type=int, default=1, help="policies evaluated at once (default 1; one core each)")
    p.add_argument("--reuse", action="store_true", help="keep the tables in --out of policies whose arguments, "
                   "policy file and code are unchanged (a new policy among shipped ones flies alone)")  # fmt: skip
    args = p.parse_args(argv)
    if args.episodes < 1 or args.test_episodes < 1:
        p.error("--episodes and --test-episodes: expected >= 1")
    if not 0 <= args.severity <= 7:
        p.error(f"--severity: expected 0..7 (MIL-F-8785C's levels; 0 skips the check), got {args.severity}")
    from experiments.bars import best_policy, check_course3d_bars
    from experiments.table import Table

    pols = list(args.policy)
    cmd_s = run_table(pols, [SHIPPED], args.episodes, args.seed, args.out / "shipped", args.jobs, reuse=args.reuse)
    cmd_t = run_table(pols, TESTS, args.test_episodes, args.seed, args.out / "tests", args.jobs, reuse=args.reuse)
    shipped, tests = Table.read(args.out / "shipped"), Table.read(args.out / "tests")
    best = best_policy(Table(cells=shipped.cells + tests.cells))
    severe, cmd_v = None, ""
    if args.severity and best is not None:
        k = shipped.policies.index(best)
        extra = ("--scenario-set", f"wind.turbulence_severity={args.severity}")
        cmd_v = run_table([pols[k]], [SHIPPED], args.episodes, args.seed, args.out / "severe", 1, extra, args.reuse)
        severe = Table.read(args.out / "severe")
    bars = check_course3d_bars(shipped, tests, severe)
    for b in bars:
        print(b.line())
    if args.write is not None:
        page = [
            "# Course3D policies on courses they never saw",
            "",
            "Written by `scripts/course3d_heldout.py`. Training drew procedural courses only (`--worlds",
            "procedural`, `flightsim/course_gen.py`); the paper's course and the test courses",
            "(`scenarios/course3d_test/`, generator seeds training never draws) are flown here with turbulence",
            f"seeds {args.seed}..: {args.episodes} episodes on the paper's course, {args.test_episodes} on each "
            "test course.",
            "",
            "```",
            cmd_s,
            cmd_t,
            *([cmd_v] if cmd_v else []),
            "```",
            "",
            "## The paper's course (`scenarios/course3d.toml`)",
            "",
            shipped.markdown(),
            "## The test courses",
            "",
            tests.markdown(),
        ]
        if severe is not None:
            page += [f"## The paper's course at turbulence severity {args.severity} (the best algorithm, {best})", "",
                     severe.markdown()]  # fmt: skip
        write_page(args.write, page, bars, "experiments/presets/course3d_bars.toml")
    return 1 if args.strict and not all(b.passed for b in bars) else 0


if __name__ == "__main__":
    sys.exit(main())
