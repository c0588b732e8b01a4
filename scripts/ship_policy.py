"""Ship a trained run as the repo's policy for its environment and algorithm, with its training record.

    python scripts/ship_policy.py RUN_DIR [--checkpoint best|last|STEP] [--episodes 20]
    python scripts/ship_policy.py --reevaluate policies/shipped/ENV/ALGO.onnx [--episodes K]

Runs the project's own commands on the run folder that ``swarm train`` wrote: ``swarm export``
(to policies/shipped/<env>/<algo>.onnx and its .onnx.json sidecar), then ``swarm evaluate`` on the
run's scenario over the given episodes (seeds 0..K-1), and writes beside the policy:

* ``<algo>.record.json`` -- the training command, seed, steps, resolved config, the checkpoint
  shipped and its training evaluation, and the final evaluation summary (UAVs completed, crashed,
  collision rate, return, the paper's metrics with 95% intervals);
* ``<algo>.curves.csv`` -- the run's learning curves (eval/*, train/episode_return,
  train/success_rate rows of metrics.csv: step, wall time, key, value).

and rewrites ``policies/shipped/README.md``: one table of every shipped policy's record.
``--reevaluate`` runs the evaluation of a policy already shipped again with the current code (after a
change to its environment's rules, say) and replaces its record's evaluation, keeping the training
record; the episodes default to the record's.
``swarm compare --reuse`` and ``make demo`` read these files; nothing needs training.
"""

from __future__ import annotations

import argparse
import csv
import json
import shlex
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # run from a checkout without installing
from swarmcli.export_cmd import checkpoint_choice  # noqa: E402 - after the path above

SHIPPED = ROOT / "policies" / "shipped"
CURVE_KEYS = ("eval/", "train/episode_return", "train/success_rate")
PLATEAU_EVALS = 5  # evaluations compared in the README's convergence column
HELDOUT_PAGES = (("p2d", "P2D on maps training never saw"), ("course3d", "Course3D on courses training never saw"))
"""The held-out pages (scripts/p2d_heldout.py, scripts/course3d_heldout.py) the README inlines after its table."""


def swarm(*argv: str) -> None:
    """Run one ``swarm`` command (as ``python -m swarmcli``); exit with its status when it fails."""
    cmd = [sys.executable, "-m", "swarmcli", *argv]
    print("$ swarm " + " ".join(shlex.quote(a) for a in argv), flush=True)
    rc = subprocess.run(cmd, cwd=ROOT).returncode
    if rc != 0:
        sys.exit(rc)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="ship_policy.py", description=__doc__.split("\n\n")[0])
    p.add_argument("run_dir", type=Path, nargs="?", help="a run folder written by 'swarm train'")
    p.add_argument("--table", action="store_true", help="only rewrite the README table from the records")
    p.add_argument("--reevaluate", type=Path, metavar="ONNX", help="evaluate a shipped policy again, update its record")
    p.add_argument("--checkpoint", type=checkpoint_choice, default="best", metavar="{best,last,STEP}",
                   help="which weights (default best; STEP: an evaluation's kept weights, RUN_DIR/evals/)")  # fmt: skip
    p.add_argument("--episodes", type=int, help="evaluation episodes (default 20; --reevaluate: the record's)")
    p.add_argument("--dest", type=Path, default=SHIPPED, help="shipped-policy folder (default policies/shipped)")
    p.add_argument("--eval-scenario", metavar="FILE", default=None,
                   help="scenario of the record's evaluation for a run without one (procedural P2D worlds; "
                   "default scenarios/p2d/map01_n6.toml)")  # fmt: skip
    p.add_argument("--note", default="", help="what the record's command does not say (a resume with a new --steps, "
                   "say): kept in the record, listed under the README's table")  # fmt: skip
    args = p.parse_args(argv)
    if args.table:
        write_table(args.dest)
        return 0
    if args.episodes is not None and args.episodes < 1:
        print(f"ship_policy.py: --episodes: expected >= 1, got {args.episodes}", file=sys.stderr)
        return 2
    if args.reevaluate is not None:
        return reevaluate(args.reevaluate, args.episodes, args.dest)
    if args.run_dir is None:
        p.error("RUN_DIR is required (or --table, --reevaluate)")
    if args.episodes is None:
        args.episodes = 20
    meta_path = args.run_dir / "run.json"
    if not meta_path.is_file():
        print(f"ship_policy.py: {args.run_dir}: not a training run folder (no run.json)", file=sys.stderr)
        return 2
    meta = json.loads(meta_path.read_text())
    env, algo, train_scenario = meta["env"], meta["algo"], meta["scenario"]
    # the record's evaluation flies the training scenario, or (procedural worlds) a test map
    scenario = train_scenario or args.eval_scenario or "scenarios/p2d/map01_n6.toml"
    dest = args.dest / env
    dest.mkdir(parents=True, exist_ok=True)
    onnx = dest / f"{algo}.onnx"
    swarm("export", str(args.run_dir), "--checkpoint", args.checkpoint, "--out", str(onnx))
    evaluation = evaluate(onnx, scenario, args.episodes)
    sidecar = json.loads((dest / f"{algo}.onnx.json").read_text())
    # the sidecar names the run folder on the machine that trained it: keep it relative to the repo when it can be
    rel = Path(sidecar["run_dir"])
    sidecar["run_dir"] = str(rel.relative_to(ROOT)) if rel.is_relative_to(ROOT) else rel.name
    (dest / f"{algo}.onnx.json").write_text(json.dumps(sidecar, indent=2) + "\n")
    record = {
        "env": env,
        "algo": algo,
        "scenario": scenario,
        "seed": meta["seed"],
        "steps": meta["steps"],
        # the log's last row can be a little before the step a stopped run checkpointed
        "steps_trained": max(_steps_trained(args.run_dir), sidecar["checkpoint_step"]),
        "num_envs": meta["num_envs"],
        "num_agents": meta["num_agents"],
        "train_worlds": meta.get("env_options", {}).get("worlds", "scenario"),
        "train_command": _train_command(meta),
        "config": meta["config"],
        "config_source": meta.get("config_source", ""),
        "checkpoint": sidecar["checkpoint"],
        "checkpoint_step": sidecar["checkpoint_step"],
        "checkpoint_eval": sidecar.get("checkpoint_eval"),
        "evaluation": evaluation,
        **({"note": args.note} if args.note else {}),
    }
    (dest / f"{algo}.record.json").write_text(json.dumps(record, indent=2) + "\n")
    curves = dest / f"{algo}.curves.csv"
    with (args.run_dir / "metrics.csv").open(newline="") as src, curves.open("w", newline="") as f:
        w = csv.writer(f)
        for row in csv.reader(src):
            if row[:1] == ["step"] or (len(row) > 2 and row[2].startswith(CURVE_KEYS)):
                w.writerow(row)
    for extra in ("config.toml",):
        if (args.run_dir / extra).is_file():
            shutil.copyfile(args.run_dir / extra, dest / f"{algo}.{extra}")
    write_table(args.dest)
    _report(f"shipped {onnx}", evaluation)
    return 0


def evaluate(onnx: Path, scenario: str, episodes: int) -> dict:
    """``swarm evaluate`` of a policy over seeds 0..episodes-1: the record's evaluation entry."""
    with tempfile.TemporaryDirectory() as tmp:
        ev_dir = Path(tmp) / "eval"
        swarm("evaluate", "--policy", str(onnx), "--scenario", scenario, "--episodes", str(episodes),
              "--seed", "0", "--out", str(ev_dir), "--quiet")  # fmt: skip
        ev = json.loads((ev_dir / "metrics.json").read_text())
    from flightsim.scenario import load_scenario

    return {
        "uavs": load_scenario(scenario).fleet.count,
        "command": f"swarm evaluate --policy {onnx.relative_to(ROOT) if onnx.is_relative_to(ROOT) else onnx} "
        f"--scenario {scenario} --episodes {episodes} --seed 0",
        "episodes": episodes,
        "summary": {k: v for k, v in ev["summary"].items() if isinstance(v, dict)},
    }


def reevaluate(onnx: Path, episodes: int | None, dest: Path) -> int:
    """Evaluate a shipped policy again and replace its record's evaluation (the training part stays)."""
    onnx = onnx.resolve()
    rec_path = onnx.with_name(onnx.name.removesuffix(".onnx") + ".record.json")
    if not onnx.is_file() or not rec_path.is_file():
        print(f"ship_policy.py: --reevaluate: {onnx}: not a shipped policy with a record beside it", file=sys.stderr)
        return 2
    record = json.loads(rec_path.read_text())
    record["evaluation"] = evaluate(onnx, record["scenario"], episodes or int(record["evaluation"]["episodes"]))
    rec_path.write_text(json.dumps(record, indent=2) + "\n")
    write_table(dest)
    _report(f"re-evaluated {onnx}", record["evaluation"])
    return 0


def _report(what: str, evaluation: dict) -> None:
    s = evaluation["summary"]
    c, x = s.get("completed", {}), s.get("collision_rate", {})
    print(f"{what}: {c.get('mean', float('nan')):.2f} UAVs completed per episode, "
          f"collision rate {x.get('mean', float('nan')):.1%} over {evaluation['episodes']} episodes")  # fmt: skip


def _steps_trained(run_dir: Path) -> int:
    """The last step the run logged (a run stopped early has fewer than its --steps)."""
    with (run_dir / "metrics.csv").open(newline="") as f:
        return max((int(r["step"]) for r in csv.DictReader(f)), default=0)


def write_table(dest: Path) -> None:
    """policies/shipped/README.md: what is shipped, how it was trained and how it flies."""
    rows = []
    records = sorted(dest.glob("*/*.record.json"))
    for rec_path in records:
        r = json.loads(rec_path.read_text())
        s = r["evaluation"]["summary"]

        def m(key: str, fmt: str, s: dict = s) -> str:
            v = s.get(key, {}).get("mean")
            return "–" if v is None else format(v, fmt)

        cells = [
            r["env"], r["algo"], f"{r.get('steps_trained', r['steps']):,} of {r['steps']:,}",
            _plateau(rec_path.with_name(f"{r['algo']}.curves.csv")),
            str(r["seed"]), f"{r['checkpoint']} @ {r['checkpoint_step']:,}",
            str(r["evaluation"]["episodes"]),
            f"{m('completed', '.2f')} / {r['evaluation'].get('uavs', r['num_agents'])}",
            m("collision_rate", ".1%"), m("return", ".2f"),
        ]
        rows.append("| " + " | ".join(cells) + " |")
    text = (
        "# Shipped policies\n\n"
        "Exported by `scripts/ship_policy.py RUN_DIR` from runs of `swarm train` (the command, config and seed\n"
        "of each are in `<algo>.record.json`, the learning curves in `<algo>.curves.csv`), and evaluated there\n"
        "with `swarm evaluate` over the episodes listed (seeds 0..K-1). `swarm compare --reuse` and `make demo`\n"
        "fly these.\n\n"
        f"The training evaluation's success rate over its last k evaluations (k <= {PLATEAU_EVALS}) against the k "
        "before them shows where\na run stopped on a plateau (the run's own periodic evaluation: procedural worlds "
        "or courses for runs\non them, the training scenario otherwise).\n\n"
        "| env | algo | steps trained of --steps | eval success, last k vs k before "
        "| seed | weights | episodes | UAVs completed | collision rate | return per UAV |\n"
        "|---|---|---|---|---|---|---|---|---|---|\n" + "\n".join(rows) + "\n"
    )
    notes = [(r["env"], r["algo"], r["note"]) for r in map(json.loads, map(Path.read_text, records)) if r.get("note")]
    if notes:
        text += "\n" + "".join(f"- {env} {algo}: {note}\n" for env, algo, note in notes)
    for env, title in HELDOUT_PAGES:
        heldout = dest / env / "heldout.md"
        if heldout.is_file():
            # the page's own title becomes this section's; its sections one level down
            body = heldout.read_text().split("\n", 1)[1]
            body = "\n".join("#" + line if line.startswith("#") else line for line in body.split("\n"))
            text += f"\n## {title} ([{env}/heldout.md]({env}/heldout.md))\n" + body.rstrip() + "\n"
    (dest / "README.md").write_text(text)


def _plateau(curves: Path) -> str:
    """Mean eval/success_rate of the last k evaluations and of the k before, k = min(PLATEAU_EVALS, n // 2),
    as 'last vs before (k + k)' ('–' with fewer than 4 evaluations)."""
    if not curves.is_file():
        return "–"
    with curves.open(newline="") as f:
        values = [float(row["value"]) for row in csv.DictReader(f) if row["key"] == "eval/success_rate"]
    k = min(PLATEAU_EVALS, len(values) // 2)
    if k < 2:
        return "–"
    last, before = values[-k:], values[-2 * k : -k]
    return f"{sum(last) / k:.2f} vs {sum(before) / k:.2f} ({k} + {k})"


def _train_command(meta: dict) -> str:
    """The ``swarm train`` command line that makes the run again (env options and --set overrides included)."""
    opts = dict(meta.get("env_options", {}))
    worlds = opts.pop("worlds", None)
    cmd = f"swarm train --env {meta['env']} --algo {meta['algo']}"
    cmd += f" --scenario {meta['scenario']}" if meta.get("scenario") else ""
    cmd += f" --worlds {worlds}" if worlds else ""
    cmd += f" --steps {meta['steps']} --seed {meta['seed']}"
    cmd += " --allow-test-map" if meta.get("allow_test_map") else ""
    cmd += "".join(f" --env-opt {k}={json.dumps(v)}" for k, v in sorted(opts.items()))
    return cmd + "".join(f" --set {k}={json.dumps(v)}" for k, v in sorted(_overrides(meta).items()))


def _overrides(meta: dict) -> dict:
    """Config fields that differ from the preset the run started from (what --set changed)."""
    from policies.base import algo_module
    from policies.config import load_config

    base, _ = load_config(algo_module(meta["algo"]).Config, meta["env"], meta["algo"], [])
    out = {}
    for k, v in meta["config"].items():
        b = getattr(base, k, None)
        b = list(b) if isinstance(b, tuple) else b
        if k != "total_steps" and b != v:
            out[k] = v
    return out


if __name__ == "__main__":
    sys.exit(main())
