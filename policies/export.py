"""Export a run's actor to ONNX (deterministic action: the mean / argmax) with a JSON sidecar.

The ONNX graph maps ``obs`` (batch, obs_dim) float32 to ``action`` (batch, act_dim): float32 in
[-1, 1] for continuous actions, int64 choice indices for discrete ones. Observation
normalisation, when the run used it, is inside the graph. The sidecar ``<file>.json`` holds the
SpaceSpec fields, environment, algorithm, scenario, run folder, checkpoint step and the file's
sha256; :mod:`deploy.onnx_policy` reads both without torch.
"""

from __future__ import annotations

import hashlib
import json
import os
import time
import warnings
from pathlib import Path
from typing import Any

import torch
from torch import nn

from deploy.onnx_policy import POLICY_FORMAT, sidecar_path
from policies.train import agent_from_run


class _Deterministic(nn.Module):
    def __init__(self, actor: nn.Module) -> None:
        super().__init__()
        self.actor = actor

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        out: torch.Tensor = self.actor(obs)
        return out


def export_onnx(module: nn.Module, obs_dim: int, path: Path) -> None:
    """torch.onnx.export of obs (batch, obs_dim) -> action, dynamic batch, written atomically."""
    wrapped = _Deterministic(module).eval()
    tmp = path.with_name(path.name + f".tmp{os.getpid()}")
    with warnings.catch_warnings():
        # the TorchScript exporter is deprecated in favour of dynamo, which needs onnxscript (not a dependency)
        warnings.simplefilter("ignore")
        torch.onnx.export(
            wrapped,
            (torch.zeros(1, obs_dim),),
            str(tmp),
            input_names=["obs"],
            output_names=["action"],
            dynamic_axes={"obs": {0: "batch"}, "action": {0: "batch"}},
            opset_version=17,
            dynamo=False,
        )
    os.replace(tmp, path)


def export_run(run_dir: Path, out: Path, checkpoint: str = "last") -> dict[str, Any]:
    """Write ``out`` (ONNX) and ``out.json`` (sidecar) from the run's checkpoint; returns the sidecar.

    checkpoint: "last" (the end of training), "best" (the run's best periodic evaluation) or an
    evaluation's env step as digits (its kept weights, ``evals/``).
    """
    agent, meta = agent_from_run(Path(run_dir), checkpoint)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    export_onnx(agent.export_module(), int(meta["spec"]["obs_dim"]), out)
    spec = meta["spec"]
    sidecar = {
        "format": POLICY_FORMAT,
        "spec": spec,
        "env": meta["env"],
        "algo": meta["algo"],
        "scenario": meta.get("scenario"),
        # e.g. worlds: procedural (where the policy trained); not how many processes stepped it
        "env_options": {k: v for k, v in meta.get("env_options", {}).items() if k != "workers"},
        "run_dir": str(Path(run_dir).resolve()),
        "seed": meta["seed"],
        "num_agents": meta["num_agents"],
        "checkpoint_step": meta["checkpoint_step"],
        "checkpoint": meta["checkpoint"],
        "checkpoint_eval": meta.get("checkpoint_eval"),
        "config": meta["config"],
        "input": {"name": "obs", "shape": ["batch", spec["obs_dim"]], "dtype": "float32"},
        "output": {
            "name": "action",
            "shape": ["batch", spec["act_dim"]],
            "dtype": "int64" if spec["discrete"] else "float32",
            "range": [0, spec["n_choices"] - 1] if spec["discrete"] else [-1.0, 1.0],
        },
        "onnx_sha256": hashlib.sha256(out.read_bytes()).hexdigest(),
        "created_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }
    side = sidecar_path(out)
    tmp = side.with_name(side.name + f".tmp{os.getpid()}")
    tmp.write_text(json.dumps(sidecar, indent=2) + "\n")
    os.replace(tmp, side)
    return sidecar
