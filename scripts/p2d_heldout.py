"""Issue 15's held-out judgement of P2D policies: the test maps, the bars, one Markdown page.

    python scripts/p2d_heldout.py --policy policies/shipped/p2d/ppo.onnx --policy ... [--policy scripted]
        [--episodes 5] [--seed 0] [--out DIR] [--write policies/shipped/p2d/heldout.md]

Runs the project's commands: ``swarm evaluate`` with every policy on the 6-UAV test maps (the paper's
ten, ``scenarios/p2d/map01..10_n6.toml``, and ten generated from seeds training never draws,
``scenarios/p2d/heldout/held01..10_n6.toml``), then on the 20-UAV scenarios of map 1 and map 7, over
``--episodes`` episodes with seeds ``--seed``.. (evaluation seeds training never uses), and checks
``experiments/presets/p2d_bars.toml`` (:mod:`experiments.bars`). Prints the bars, one per line, and
with ``--write`` writes the page: the commands, both tables, the bars. Exit status 0 whether or not
the bars pass (1 with ``--strict`` when one fails).
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import shlex
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # run from a checkout without installing

N6 = [f"scenarios/p2d/{k}" for i in range(1, 11) for k in (f"map{i:02d}_n6.toml", f"heldout/held{i:02d}_n6.toml")]
N20 = ["scenarios/p2d/map01_n20.toml", "scenarios/p2d/map07_n20.toml"]


def command(
    policies: list[str], scenarios: list[str], episodes: int, seed: int, out: Path, extra: tuple[str, ...] = ()
) -> list[str]:
    """``swarm evaluate`` arguments: every policy on every scenario into ``out`` (``extra``: more arguments)."""
    argv = ["evaluate"] + [a for p in policies for a in ("--policy", p)]
    argv += [a for s in scenarios for a in ("--scenario", s)]
    return argv + ["--episodes", str(episodes), "--seed", str(seed), "--out", str(out), "--quiet", *extra]


CODE_DIRS = ("flightsim", "experiments", "swarmcli", "scenarios")
"""What an evaluation's result depends on besides its arguments and policy file (``--reuse``'s key)."""
REUSE_KEY = "reuse_key.json"


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def code_hash() -> str:
    """sha256 over the evaluation's code and data (:data:`CODE_DIRS`: every .py and .toml, by path)."""
    h = hashlib.sha256()
    for d in CODE_DIRS:
        for f in sorted((ROOT / d).rglob("*")):
            if f.suffix in (".py", ".toml") and f.is_file():
                h.update(str(f.relative_to(ROOT)).encode() + b"\0" + f.read_bytes() + b"\0")
    return h.hexdigest()


def part_key(argv: list[str], policy: str, code: str) -> dict[str, Any]:
    """What makes a part's table: its ``swarm evaluate`` arguments (but the folder), the policy file's
    sha256 (and its sidecar's) and :func:`code_hash`."""
    files = {} if policy == "scripted" else {
        q: _sha256(ROOT / q) for q in (policy, policy + ".json") if (ROOT / q).is_file()
    }  # fmt: skip
    i = argv.index("--out")
    return {"argv": argv[:i] + argv[i + 2 :], "files": files, "code": code}


def run_table(
    policies: list[str],
    scenarios: list[str],
    episodes: int,
    seed: int,
    out: Path,
    jobs: int,
    extra: tuple[str, ...] = (),
    reuse: bool = False,
) -> str:
    """The policies x scenarios table in ``out`` (table.json): one ``swarm evaluate`` per policy, ``jobs``
    at a time (each in out/part-<policy>-<hash>/), merged in the given order; returns the one-command
    equivalent. extra: more ``swarm evaluate`` arguments (``--scenario-set ...``). reuse: keep a part
    whose folder holds a table made with the same key (:func:`part_key`: arguments, policy file, code)
    instead of flying it again."""
    from experiments.table import Table

    dirs = [out / f"part-{Path(p).stem}-{hashlib.sha256(p.encode()).hexdigest()[:8]}" for p in policies]
    parts = [command([p], scenarios, episodes, seed, d, extra) for p, d in zip(policies, dirs, strict=True)]
    code = code_hash()
    keys = [part_key(argv, p, code) for argv, p in zip(parts, policies, strict=True)]

    def run(job: tuple[list[str], dict[str, Any], Path]) -> int:
        argv, key, d = job
        saved = d / REUSE_KEY
        if reuse and (d / "table.json").is_file() and saved.is_file() and json.loads(saved.read_text()) == key:
            print(f"reused {d} (same arguments, policy file and code)", flush=True)
            return 0
        (d / REUSE_KEY).unlink(missing_ok=True)
        print("$ swarm " + " ".join(shlex.quote(a) for a in argv), flush=True)
        rc = subprocess.run([sys.executable, "-m", "swarmcli", *argv], cwd=ROOT).returncode
        if rc == 0:
            (d / REUSE_KEY).write_text(json.dumps(key, indent=1) + "\n")
        return rc

    with ThreadPoolExecutor(max_workers=max(1, jobs)) as pool:
        codes = list(pool.map(run, zip(parts, keys, dirs, strict=True)))
    if any(codes):
        sys.exit(next(c for c in codes if c))
    merged = Table(episodes=episodes, seed=seed)
    for d, pol in zip(dirs, policies, strict=True):
        cells = Table.read(d).cells
        if cells and cells[0].policy in merged.policies:  # two files of one algorithm: name by file
            cells = [dataclasses.replace(c, policy=Path(pol).stem) for c in cells]
        merged.cells += cells
    merged.write(out)
    return "swarm " + " ".join(shlex.quote(a) for a in command(policies, scenarios, episodes, seed, out, extra))


def write_page(path: Path, page: list[str], bars: list[Any], bars_file: str) -> None:
    """Write a judgement page: ``page``'s lines, then the bars (:class:`experiments.bars.Bar`) from bars_file."""
    page = [*page, f"## Bars (`{bars_file}`)", "", "```", *(b.line() for b in bars), "```", ""]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(page))
    print(f"wrote {path}")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="p2d_heldout.py", description=__doc__.split("\n\n")[0])
    p.add_argument("--policy", action="append", required=True, help="an exported .onnx policy or 'scripted' (repeat)")
    p.add_argument("--episodes", type=int, default=5, help="episodes per policy and map (default 5)")
    p.add_argument("--seed", type=int, default=0, help="first evaluation seed (default 0)")
    p.add_argument("--out", type=Path, default=Path("runs/p2d_heldout"), help="run folder (default runs/p2d_heldout)")
    p.add_argument("--write", type=Path, help="write the Markdown page here")
    p.add_argument("--no-n20", action="store_true", help="skip the 20-UAV scenarios")
    p.add_argument("--maps", type=int, default=10, help="map pairs flown: paper map k and held-out map k, k <= K "
                   "(default 10: all; fewer only for a quick look, the bars need all)")  # fmt: skip
    p.add_argument("--strict", action="store_true", help="exit 1 when a bar fails")
    p.add_argument("--jobs", type=int, default=1, help="policies evaluated at once (default 1; one core each)")
    p.add_argument("--reuse", action="store_true", help="keep the tables in --out of policies whose arguments, "
                   "policy file and code are unchanged (a new policy among shipped ones flies alone)")  # fmt: skip
    args = p.parse_args(argv)
    if args.episodes < 1:
        p.error(f"--episodes: expected >= 1, got {args.episodes}")
    if not 1 <= args.maps <= 10:
        p.error(f"--maps: expected 1..10, got {args.maps}")
    from experiments.bars import check_p2d_bars
    from experiments.table import Table

    n6_maps = N6[: 2 * args.maps]
    cmd6 = run_table(args.policy, n6_maps, args.episodes, args.seed, args.out / "n6", args.jobs, reuse=args.reuse)
    n6 = Table.read(args.out / "n6")
    n20 = None
    cmd20 = ""
    if not args.no_n20:
        cmd20 = run_table(args.policy, N20, args.episodes, args.seed, args.out / "n20", args.jobs, reuse=args.reuse)
        n20 = Table.read(args.out / "n20")
    bars = check_p2d_bars(n6, n20)
    for b in bars:
        print(b.line())
    if args.write is not None:
        page = [
            "# P2D policies on maps they never saw",
            "",
            "Written by `scripts/p2d_heldout.py`. Training drew procedural worlds only; these are the paper's",
            "ten maps and ten maps generated from seeds training never draws (`scenarios/p2d/heldout/`: generator",
            "seeds 1-10; every seed below 1,000,000 is reserved for test maps, `flightsim/envs/p2d_worlds.py`),",
            f"flown with evaluation seeds {args.seed}..{args.seed + args.episodes - 1}, which training never uses.",
            "",
            "```",
            cmd6,
            *([cmd20] if cmd20 else []),
            "```",
            "",
            "## 6 UAVs",
            "",
            n6.markdown(),
            f"### Over the {len(n6.scenarios)} maps",
            "",
            n6.intervals_markdown(),
        ]
        if n20 is not None:
            page += ["## 20 UAVs", "", n20.markdown()]
        write_page(args.write, page, bars, "experiments/presets/p2d_bars.toml")
    return 1 if args.strict and not all(b.passed for b in bars) else 0


if __name__ == "__main__":
    sys.exit(main())
